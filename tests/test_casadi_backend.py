"""The Ipopt backend: optimum checked by a second backend, statuses, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench import registry
from mpcbench.errors import ConfigError, SolverUnavailableError, UnknownPluginError
from mpcbench.solution import Status
from mpcbench.solvers.casadi_nlp import CasadiNlpSolver


def _x0(problem):
    problem.plant.reset(np.random.default_rng(0))
    x0 = problem.estimator.reset(problem.plant)
    x0[1:8] += np.linspace(-0.5, 0.6, 7)  # levels off reference, one near the limit
    x0[8:] = np.linspace(0.02, 0.3, 7)
    return x0


def test_ipopt_optimum_is_confirmed_by_casadi_sqpmethod(small_1s):
    problem, tr = small_1s
    x0 = _x0(problem)
    ip = CasadiNlpSolver("ipopt")
    # no bound relaxation, so that Ipopt's point is feasible to round-off
    ip.setup(tr, {"tol": 1e-11, "acceptable_iter": 0, "bound_relax_factor": 0.0})
    a = ip.solve(x0, None, None)
    sq = CasadiNlpSolver("sqpmethod")
    sq.setup(tr, {"max_iter": 200, "tol_du": 1e-12, "tol_pr": 1e-12})
    b = sq.solve(x0, None, a)  # start near: the comparison checks the *same* local optimum
    assert a.status is Status.SUCCESS and b.ok
    assert abs(a.cost - b.cost) <= 1e-9 * abs(a.cost)
    # The last robot velocity only meets its own cost r_r u^4 / 4, whose minimum at 0 is
    # quartic-flat: solvers stop anywhere within ~1e-3 of it. Every other input is sharp.
    nr = len(problem.ocp.input_groups["robot_velocity"])
    assert np.max(np.abs(a.U[:, nr:] - b.U[:, nr:])) <= 1e-5
    assert np.max(np.abs(a.U[:-1, :nr] - b.U[:-1, :nr])) <= 1e-5
    ev = tr.evaluate(a.X, a.U, x0)
    assert ev.max_violation < 1e-8 and ev.cost == pytest.approx(a.cost, rel=1e-10)


def test_warm_start_needs_fewer_iterations(small_1s):
    problem, tr = small_1s
    x0 = _x0(problem)
    ip = CasadiNlpSolver("ipopt")
    ip.setup(tr, {})
    cold = ip.solve(x0, None, None)
    warm = ip.solve(x0, None, cold)
    assert warm.ok and warm.iterations < cold.iterations


def test_iteration_limit_is_reported_not_raised(small_1s):
    problem, tr = small_1s
    ip = CasadiNlpSolver("ipopt")
    ip.setup(tr, {"max_iter": 1})
    sol = ip.solve(_x0(problem), None, None)
    assert sol.status is Status.MAX_ITER and not sol.ok


def test_nan_state_is_invalid_input(small_1s):
    problem, tr = small_1s
    ip = CasadiNlpSolver("ipopt")
    ip.setup(tr, {})
    x0 = _x0(problem)
    x0[3] = np.nan
    sol = ip.solve(x0, None, None)
    assert sol.status is Status.INVALID_INPUT
    assert "level_P3" in sol.extras["message"]


def test_bad_option_is_a_config_error(small_1s):
    _, tr = small_1s
    with pytest.raises(ConfigError, match="casadi:ipopt"):
        CasadiNlpSolver("ipopt").setup(tr, {"no_such_option": 1})


def test_registry_names():
    assert registry.solver("casadi:ipopt").name == "casadi:ipopt"
    with pytest.raises(UnknownPluginError, match="casadi:ipopt"):
        registry.solver("casadi:nope")
    with pytest.raises(UnknownPluginError, match="installed"):
        registry.solver("nosuch:thing")
    with pytest.raises(SolverUnavailableError):
        CasadiNlpSolver("snopt")


def test_fatrop_solves_the_same_problem(small_1s):
    problem, tr = small_1s
    if "fatrop" not in CasadiNlpSolver.available_variants():
        pytest.skip("fatrop not in this CasADi build")
    x0 = _x0(problem)
    ip = CasadiNlpSolver("ipopt")
    ip.setup(tr, {"tol": 1e-9})
    a = ip.solve(x0, None, None)
    fa = CasadiNlpSolver("fatrop")
    fa.setup(tr, {"tol": 1e-9})
    b = fa.solve(x0, None, None)
    assert b.ok, b.extras
    assert b.cost == pytest.approx(a.cost, rel=1e-6)
