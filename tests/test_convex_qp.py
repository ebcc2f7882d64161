"""Tests of the convex-relaxed QP backend (``convex-qp:clarabel``, ``convex-qp:osqp``).

Truth comes from outside the backend: finite differences of the transcription's
step and cost, the normal CDF in closed form, and Ipopt (``casadi:ipopt``) on a
convex special case of the canal NLP whose barrier is replaced by the same linear
tightening as a path constraint.
"""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import ConfigError, SolverUnavailableError
from mpcbench.solution import Status
from mpcbench.solvers.convex_qp import ConvexQpSolver, hessian_blocks, psd_factor, tightening_z
from mpcbench.transcription import Transcription

VARIANTS = ConvexQpSolver.available_variants()
N = 10


def phi(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


@pytest.fixture(scope="module")
def problem():
    settings = {"N": N, "regime": "calm"}
    return registry.formulation("canal", network="1d", settings=settings).build("1S")


@pytest.fixture(scope="module")
def nlp(problem):
    return Transcription(problem.solver_ocp)


def x0_of(problem) -> np.ndarray:
    problem.plant.reset(np.random.default_rng(0))
    return problem.estimator.reset(problem.plant)


def make(variant: str, nlp: Transcription, **options) -> ConvexQpSolver:
    solver = registry.solver(f"convex-qp:{variant}")
    solver.setup(nlp, options)
    return solver


# ----------------------------------------------------------------- pieces
@pytest.mark.parametrize("theta", [0.5, 0.8, 0.95])
@pytest.mark.parametrize("n", [1, 7])
def test_tightening_z_closed_form(theta, n):
    z_b = tightening_z(theta, n, "bonferroni")
    z_i = tightening_z(theta, n, "independent")
    assert phi(z_b) == pytest.approx(1 - (1 - theta) / n, abs=1e-12)
    assert phi(z_i) ** n == pytest.approx(theta, abs=1e-12)
    if n == 1:
        assert z_b == pytest.approx(z_i, abs=1e-12)
    else:
        assert z_b > z_i  # the union bound is the more conservative split


def test_psd_factor_is_projection():
    rng = np.random.default_rng(1)
    M = rng.normal(size=(4, 6, 6))
    H = M + np.swapaxes(M, 1, 2)
    R = psd_factor(H)
    P = np.swapaxes(R, 1, 2) @ R
    lam, V = np.linalg.eigh(H)
    want = V @ (np.maximum(lam, 0)[..., None] * np.swapaxes(V, 1, 2))
    np.testing.assert_allclose(P, want, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(P) > -1e-12)
    # a PSD matrix is left unchanged
    np.testing.assert_allclose(np.swapaxes(psd_factor(M @ np.swapaxes(M, 1, 2)), 1, 2)
                               @ psd_factor(M @ np.swapaxes(M, 1, 2)),
                               M @ np.swapaxes(M, 1, 2), atol=1e-10)


def test_hessian_blocks_split():
    x = ca.SX.sym("x", 5)
    expr = x[0] ** 2 + x[1] * x[3] + x[3] ** 2 + 3 * x[4]  # x2 absent, x4 linear
    H = ca.hessian(expr, x)[0]
    diag, blocks = hessian_blocks(H.sparsity())
    assert diag.tolist() == [0]
    assert [b.tolist() for b in blocks] == [[1, 3]]


@pytest.mark.parametrize("variant", VARIANTS[:1])
def test_linearisation_matches_finite_differences(variant, problem, nlp):
    solver = make(variant, nlp, mode="rti")
    x0 = x0_of(problem)
    rng = np.random.default_rng(2)
    U = np.clip(rng.uniform(-0.5, 0.5, (N, nlp.nu)), problem.ocp.u_lb, problem.ocp.u_ub)
    X = nlp.simulate(x0, U)
    solver.qp.linearise(x0, problem.ocp.p_default, X, U)
    par = solver.qp.params
    step = nlp.functions["step"]
    k, h = 3, 1e-6
    p = problem.ocp.p_default
    F0 = np.asarray(step(X[k], U[k], p)).reshape(-1)
    A_fd = np.column_stack([
        (np.asarray(step(X[k] + h * e, U[k], p)).reshape(-1) - F0) / h for e in np.eye(nlp.nx)
    ])
    B_fd = np.column_stack([
        (np.asarray(step(X[k], U[k] + h * e, p)).reshape(-1) - F0) / h for e in np.eye(nlp.nu)
    ])
    val = solver.qp.value_of
    np.testing.assert_allclose(solver.qp.stage_matrices("A")[k], A_fd, atol=1e-5)
    np.testing.assert_allclose(solver.qp.stage_matrices("B")[k], B_fd, atol=1e-5)
    np.testing.assert_allclose(val(par["gap"])[k], F0 - X[k + 1], atol=1e-12)
    # gradient of dt * (L - barrier) by central differences
    ocp = problem.ocp
    lm = ca.Function("lm", [ocp.x, ocp.u], [ocp.dt * (ocp.l - ocp.cost_terms["barrier"])])
    zk = np.concatenate([X[k], U[k]])

    def f(z):
        return float(lm(z[: nlp.nx], z[nlp.nx:]))

    q_fd = np.array([(f(zk + h * e) - f(zk - h * e)) / (2 * h) for e in np.eye(zk.size)])
    np.testing.assert_allclose(val(par["q"])[k], q_fd, atol=1e-7)


# -------------------------------------------------------------- DPP contract
@pytest.mark.parametrize("variant", VARIANTS)
def test_problem_is_dpp_and_refilled_not_rebuilt(variant, problem, nlp):
    solver = make(variant, nlp, mode="rti")
    prob = solver.qp.problem
    assert prob.is_dpp()
    params = list(prob.parameters())
    x = x0_of(problem)
    sol = solver.solve(x, None, None)
    assert sol.status.ok
    prog = prob._cache.param_prog  # cvxpy's canonicalised parametric program
    assert prog is not None
    val = solver.qp.value_of
    A_before = solver.qp.stage_matrices("A")[0].copy()
    room_before = val(solver.qp.params["room"]).copy()
    problem.plant.step(sol.U[0], problem.sampling_time, np.random.default_rng(3))
    x = problem.estimator.update(sol.U[0], problem.plant, problem.sampling_time)
    sol2 = solver.solve(x, None, sol.shifted())
    assert sol2.status.ok
    assert solver.qp.problem is prob
    assert prob._cache.param_prog is prog  # not canonicalised again
    assert all(a is b for a, b in zip(prob.parameters(), params, strict=True))
    changed = not (np.array_equal(A_before, solver.qp.stage_matrices("A")[0])
                   and np.array_equal(room_before, val(solver.qp.params["room"])))
    assert changed


# --------------------------------------------------------- convex special case
def still_robot_ocps(problem, x_max: float):
    """The canal OCP with the robot held still and the barrier replaced.

    Returns the OCP for the QP (no path constraint; the backend tightens) and the
    OCP for Ipopt, whose path constraint is the same tightening
    ``x_µ + z √v ≤ x_max`` stated nonlinearly.
    """
    ocp = problem.ocp
    vel = list(ocp.input_groups["robot_velocity"])
    u_lb, u_ub = ocp.u_lb.copy(), ocp.u_ub.copy()
    u_lb[vel] = 0.0
    u_ub[vel] = 0.0
    terms = {k: v for k, v in ocp.cost_terms.items() if k != "barrier"}
    l = ocp.l - ocp.cost_terms["barrier"]
    base = replace(ocp, u_lb=u_lb, u_ub=u_ub, l=l, cost_terms=terms, name=ocp.name + "_still")
    z = tightening_z(0.8, len(ocp.state_groups["level_mean"]), "bonferroni")
    mu = ocp.x[list(ocp.state_groups["level_mean"])]
    v = ocp.x[list(ocp.state_groups["level_variance"])]
    g = mu + z * ca.sqrt(ca.fmax(v, 5e-4)) - x_max
    tight = replace(base, g=g, name=ocp.name + "_still_tight")
    return base, tight, z


@pytest.fixture(scope="module")
def special_case(problem):
    x_max = 10.1
    base, tight, z = still_robot_ocps(problem, x_max)
    x0 = x0_of(problem)
    mu = list(base.state_groups["level_mean"])
    x0[mu] = 9.7 + 0.02 * np.arange(len(mu))  # below the tightened limit at k = 0
    nlp_qp, nlp_ip = Transcription(base), Transcription(tight)
    ipopt = registry.solver("casadi:ipopt")
    ipopt.setup(nlp_ip, {"tol": 1e-10, "acceptable_iter": 0, "max_iter": 1000, "mu_init": 0.1,
                         "warm_start_init_point": "no"})
    ref = ipopt.solve(x0, None, None)
    assert ref.status is Status.SUCCESS
    g = np.asarray(ca.Function("g", [tight.x], [tight.g])(ref.X[:-1].T)).T
    return dict(x_max=x_max, z=z, x0=x0, nlp=nlp_qp, ref=ref, g=g, ipopt_nlp=nlp_ip)


def test_special_case_has_active_tightening(special_case):
    # the test is only meaningful if the constraint binds somewhere
    assert np.max(special_case["g"]) > -1e-6
    assert np.max(special_case["g"]) < 1e-6


@pytest.mark.parametrize("variant", VARIANTS)
def test_convex_special_case_matches_ipopt(variant, special_case):
    sc = special_case
    solver = make(variant, sc["nlp"], mode="scp", x_max=sc["x_max"], theta=0.8,
                  terminal_tightening=False, drop_cost_terms=(), max_iter=30, tol=1e-9,
                  tol_objective=1e-12, slack_weight=None)
    sol = solver.solve(sc["x0"], None, None)
    assert sol.status is Status.SUCCESS, sol.extras.get("message")
    ref_cost = sc["nlp"].cost(sc["ref"].X, sc["ref"].U, sc["x0"])
    assert sol.cost == pytest.approx(ref_cost, rel=1e-6)
    assert sol.extras["nlp_cost"] == sol.cost
    # the QP plan is feasible for Ipopt's NLP (dynamics and nonlinear tightening)
    ev = sc["ipopt_nlp"].evaluate(sol.X, sol.U, sc["x0"])
    assert ev.max_violation < 1e-6
    np.testing.assert_allclose(sol.U, sc["ref"].U, atol=1e-4)


@pytest.mark.parametrize("variant", VARIANTS[:1])
def test_rti_is_one_qp_and_scp_reaches_a_fixed_point(variant, problem, nlp):
    x0 = x0_of(problem)
    rti = make(variant, nlp, mode="rti").solve(x0, None, None)
    assert rti.status.ok and rti.iterations == 1
    scp_solver = make(variant, nlp, mode="scp", max_iter=50)
    scp = scp_solver.solve(x0, None, None)
    assert scp.status is Status.SUCCESS
    assert scp.iterations > 1
    assert scp.extras["nlp_violation"] < 1e-6  # dynamics gaps closed by re-linearising
    again = scp_solver.solve(x0, None, scp)  # restarting at the fixed point: no progress
    assert again.iterations <= 2
    assert abs(again.extras["predicted_change"]) < 1e-8 * max(1.0, abs(again.cost))


# --------------------------------------------------------- failures and config
@pytest.mark.parametrize("variant", VARIANTS)
def test_infeasible_qp_maps_to_status(variant, problem, nlp):
    solver = make(variant, nlp, mode="rti", slack_weight=None)
    x0 = x0_of(problem)
    mu = list(problem.ocp.state_groups["level_mean"])
    x0[mu] = 12.0  # far above x_max = 11; one step cannot drain it
    sol = solver.solve(x0, None, None)
    assert sol.status in (Status.INFEASIBLE, Status.NUMERICAL_ERROR)
    assert not sol.ok
    assert sol.X.shape == (N + 1, nlp.nx) and sol.U.shape == (N, nlp.nu)
    # softened (the default), the same state gives a plan
    soft = make(variant, nlp, mode="rti").solve(x0, None, None)
    assert soft.ok and soft.extras["slack_max"] > 0.5


def test_solver_error_maps_to_numerical_error(problem, nlp, monkeypatch):
    solver = make(VARIANTS[0], nlp, mode="scp")

    def boom(*args, **kwargs):
        raise cp.error.SolverError("simulated failure")

    monkeypatch.setattr(solver.qp.problem, "solve", boom)
    if solver.qp._direct is not None:  # Clarabel: the canonical program, not Problem.solve
        monkeypatch.setattr(solver.qp._direct, "solver", SimpleNamespace(
            is_data_update_allowed=lambda: True, update=boom))
    sol = solver.solve(x0_of(problem), None, None)
    assert sol.status is Status.NUMERICAL_ERROR
    assert "simulated failure" in sol.extras["message"]


def test_out_of_memory_canonicalisation_is_a_clear_setup_error(nlp, monkeypatch):
    """cvxpy's quadratic-term extraction is dense in variables × parameters (45 GB
    for a 60-pool canal): setup says so instead of failing inside the first solve."""
    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(cp.Problem, "get_problem_data", no_memory)
    with pytest.raises(SolverUnavailableError, match="out of memory.*parameter entries"):
        make(VARIANTS[0], nlp)


def test_invalid_input(problem, nlp):
    solver = make(VARIANTS[0], nlp)
    x0 = x0_of(problem)
    x0[3] = np.nan
    assert solver.solve(x0, None, None).status is Status.INVALID_INPUT


@pytest.mark.parametrize("options, name", [
    ({"mode": "sqp"}, "mode"),
    ({"risk_split": "sidak"}, "risk_split"),
    ({"theta": 1.5}, "theta"),
    ({"x_max": [11.0, 12.0]}, "x_max"),
    ({"trust_region": 0}, "trust_region"),
    ({"max_iters": 3}, "max_iters"),
    ({"drop_cost_terms": ("nope",)}, "drop_cost_terms"),
])
def test_bad_options_raise_config_error(options, name, nlp):
    solver = ConvexQpSolver(VARIANTS[0])
    with pytest.raises(ConfigError, match=name):
        solver.setup(nlp, options)


def test_unknown_variant():
    with pytest.raises(ConfigError, match="variant"):
        ConvexQpSolver("gurobi")


# ------------------------------------------------------------- closed loop
@pytest.mark.parametrize("variant", VARIANTS)
def test_short_closed_loop(variant, problem, nlp):
    solver = make(variant, nlp, mode="rti")
    trace = run_closed_loop(problem, solver, nlp, seed=0, steps=8)
    assert len(trace) == 8
    assert int(trace["fallback"].sum()) == 0
    assert np.all(np.isfinite(trace["extra_nlp_cost"]))
    assert trace["extra_nlp_violation"].max() < 1e-3


# ------------------------------------------------ limits from the formulation
def test_tightening_limits_come_from_the_ocps_chance_constraint(problem):
    from mpcbench.formulations.canal import CanalFormulation
    from mpcbench.formulations.canal.network import Network, chain_network

    data = chain_network(4, 1)
    for i, pool in enumerate(data["pools"]):
        pool["max"] = 10.5 + 0.25 * i
    calm = {"N": 6, "regime": "calm"}
    prob = CanalFormulation(Network.from_dict(data), settings=calm).build("1S")
    cc = prob.ocp.chance_constraint
    assert cc.upper == (10.5, 10.75, 11.0, 11.25) and cc.theta == 0.8
    solver = make("clarabel", Transcription(prob.solver_ocp), mode="rti")
    np.testing.assert_array_equal(solver.tightening.x_max, cc.upper)
    assert solver.tightening.z == pytest.approx(tightening_z(0.8, 4, "bonferroni"))
    # an option still overrides the formulation's limits and level
    solver = make("clarabel", Transcription(prob.solver_ocp), mode="rti", x_max=10.0, theta=0.9)
    np.testing.assert_array_equal(solver.tightening.x_max, np.full(4, 10.0))
    assert solver.tightening.z == pytest.approx(tightening_z(0.9, 4, "bonferroni"))


def test_an_ocp_without_a_chance_constraint_is_tightened_only_on_named_groups(problem):
    bare = replace(problem.ocp, chance_constraint=None, name="canal_without_cc")
    assert make("clarabel", Transcription(bare), mode="rti").tightening.n_pools == 0
    groups = {"mean_group": "level_mean", "variance_group": "level_variance"}
    with pytest.raises(ConfigError, match="states no chance constraint.*'x_max' and 'theta'"):
        make("clarabel", Transcription(bare), mode="rti", **groups)
    solver = make("clarabel", Transcription(bare), mode="rti", x_max=11.0, theta=0.8,
                  **groups)
    assert solver.tightening.x_max.shape == (len(problem.ocp.state_groups["level_mean"]),)


# ------------------------------------------------- Clarabel on the canonical data
@pytest.mark.skipif("clarabel" not in VARIANTS, reason="needs cvxpy's Clarabel")
def test_direct_data_equal_cvxpys_parameter_map(problem, nlp):
    """The labelled gathers give exactly the data of ``ParamConeProg.apply_parameters``."""
    solver = make("clarabel", nlp, mode="rti")
    x0 = x0_of(problem)
    guess = nlp.initial_guess(x0)
    solver.qp.linearise(x0, problem.ocp.p_default, guess.X, guess.U)
    direct = solver.qp._direct
    vals = solver.qp._vals
    P, q, d, A, b = direct.problem_data(vals)
    P_ref, q_ref, d_ref, A_ref, b_ref = direct.prog.apply_parameters(
        vals, keep_zeros=True, quad_obj=True)
    np.testing.assert_array_equal((A + A_ref).toarray(), 0.0)  # Clarabel: A x + s = b
    np.testing.assert_array_equal(b, b_ref)
    np.testing.assert_array_equal(q, q_ref)
    assert d == pytest.approx(float(d_ref), rel=0, abs=0)
    np.testing.assert_array_equal(P.toarray(), np.triu(P_ref.toarray()))


@pytest.mark.skipif("clarabel" not in VARIANTS, reason="needs cvxpy's Clarabel")
def test_direct_closed_loop_equals_problem_solve(problem, nlp):
    """Same seed: the canonical-data path applies the inputs ``Problem.solve`` does."""
    fast = make("clarabel", nlp, mode="rti")
    slow = make("clarabel", nlp, mode="rti")
    slow.qp._direct = None  # through Problem.solve(warm_start=True)
    a = run_closed_loop(problem, fast, nlp, seed=1, steps=6)
    b = run_closed_loop(problem, slow, nlp, seed=1, steps=6)
    cols = [c for c in a.columns if c.startswith("input_")]
    np.testing.assert_allclose(a[cols].to_numpy(), b[cols].to_numpy(), rtol=0, atol=1e-9)
