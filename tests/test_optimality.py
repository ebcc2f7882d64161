"""Plan quality measured by mpcbench: KKT with fitted multipliers, reference checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mpcbench.closed_loop import run_closed_loop
from mpcbench.metrics import run_metrics
from mpcbench.optimality import least_squares_multipliers, plan_quality, relative_gap
from mpcbench.solution import Solution
from mpcbench.solvers.casadi_nlp import CasadiNlpSolver


@pytest.fixture(scope="module")
def solved(small_1s):
    problem, tr = small_1s
    problem.plant.reset(np.random.default_rng(0))
    x0 = problem.estimator.reset(problem.plant)
    x0[8:] = np.linspace(0.02, 0.3, 7)
    ip = CasadiNlpSolver("ipopt")
    ip.setup(tr, {"tol": 1e-10, "acceptable_iter": 0, "bound_relax_factor": 0.0})
    return problem, tr, x0, ip, ip.solve(x0, None, None)


def test_fitted_multipliers_reproduce_ipopts(solved):
    _, tr, x0, _, sol = solved
    par = tr.param_vector(x0, None)
    lam_g, lam_w = least_squares_multipliers(tr, tr.pack(sol.X, sol.U), par)
    np.testing.assert_allclose(lam_g, sol.multipliers["lam_g"], atol=1e-6)
    with_own = plan_quality(tr, sol, x0)
    fitted = plan_quality(tr, dataclasses.replace(sol, multipliers={}), x0)
    assert with_own.kkt.stationarity < 1e-7
    # Without its multipliers, a flow Ipopt left 2e-5 above its bound (multiplier 2e-6,
    # product ~ the final barrier parameter) is not "active": its gradient stays unfitted.
    assert fitted.kkt.max < 1e-5
    assert fitted.cost == pytest.approx(sol.cost, rel=1e-12)


def test_a_perturbed_plan_is_seen_as_worse(solved):
    _, tr, x0, _, sol = solved
    U = sol.U.copy()
    U[:, 3] = np.clip(U[:, 3] + 0.01, tr.ocp.u_lb[3], tr.ocp.u_ub[3])
    plan = Solution(X=tr.simulate(x0, U), U=U, status=sol.status)
    q = plan_quality(tr, plan, x0)
    assert q.cost > sol.cost
    assert q.kkt.stationarity > 1e-4
    assert q.violation < 1e-12  # still feasible: simulated from x0
    assert relative_gap(q.cost, sol.cost) > 0


def test_wrong_sign_bound_multiplier_shows_in_complementarity(solved):
    _, tr, x0, _, sol = solved
    lam_x = sol.multipliers["lam_x"].copy()
    i = int(np.argmax(np.abs(lam_x)))
    lam_x[i] = -lam_x[i]
    bad = dataclasses.replace(sol, multipliers={"lam_g": sol.multipliers["lam_g"],
                                                "lam_x": lam_x})
    assert plan_quality(tr, bad, x0).kkt.max > 1e-3


def test_reference_checks_along_the_closed_loop(small_1s):
    problem, tr = small_1s
    solver = CasadiNlpSolver("ipopt")
    solver.setup(tr, {})
    reference = CasadiNlpSolver("ipopt")
    reference.setup(tr, {"tol": 1e-10, "acceptable_iter": 0})
    trace = run_closed_loop(problem, solver, tr, seed=0, steps=9, reference=reference,
                            reference_every=4)
    checked = trace.dropna(subset=["opt_cost"])
    assert checked["step"].tolist() == [0, 4, 8]
    assert (checked["ref_status"] == "success").all()
    assert checked["opt_cost_gap"].abs().max() < 1e-5  # both Ipopt: the same optimum
    m = run_metrics(problem.metrics, trace, problem.ocp.state_names, 1.0)
    assert m["opt_checks"] == 3 and m["opt_violation_max"] < 1e-6
