"""Tests of the C/GMRES backend against independent truth.

* ``F`` against finite differences of the common NLP's Lagrangian (transcription
  functions, plus the augmentation terms written again in NumPy);
* GMRES against a dense solve;
* continuation at a frozen state against Ipopt's optimum of the same problem;
* a short closed loop on 1D ``1S``: no NaN and ``‖F‖`` under a documented bound.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import ConfigError
from mpcbench.metrics import pools_visited
from mpcbench.solution import Status
from mpcbench.solvers.casadi_nlp import CasadiNlpSolver
from mpcbench.solvers.cgmres import CgmresSolver
from mpcbench.solvers.cgmres.gmres import fdgmres
from mpcbench.solvers.cgmres.problem import augmented_ocp, margin_barrier, margin_barrier_np
from mpcbench.solvers.cgmres.residual import HorizonResidual, stage_functions
from mpcbench.solvers.cgmres.riccati import RiccatiPreconditioner, riccati_functions
from mpcbench.transcription import Transcription

N_TEST = 10


@pytest.fixture(scope="module")
def problem():
    settings = {"N": N_TEST, "regime": "calm"}
    return registry.formulation("canal", network="1d", settings=settings).build("1S")


@pytest.fixture(scope="module")
def nlp(problem):
    return Transcription(problem.solver_ocp)


def _solver(nlp, variant, **opts):
    s = CgmresSolver(variant)
    s.setup(nlp, opts)
    return s


def _random_unknowns(s, rng):
    kn = s.kernel
    ocp = kn.ocp
    lo, hi = ocp.u_lb, ocp.u_ub
    U = lo + (hi - lo) * rng.uniform(0.1, 0.9, size=(kn.N, kn.nu))
    V = rng.uniform(0.1, 1.0, size=(kn.N, kn.nd))
    M = rng.uniform(-0.5, 0.5, size=(kn.N, kn.nd))
    return U, V, M


def _aug_terms(s, X, U, V, M):
    """Barrier, dummy penalty and μᵀc of a trajectory, in NumPy (independent of CasADi)."""
    kn = s.kernel
    ocp, aug, dt = kn.ocp, kn.aug, kn.ocp.dt
    total = 0.0
    for k in range(kn.N + 1):
        b = 0.0
        for i in aug.bounded_x_lo:
            b += margin_barrier_np((X[k, i] - ocp.x_lb[i]) / aug.margin, aug.delta).item()
        for i in aug.bounded_x_hi:
            b += margin_barrier_np((ocp.x_ub[i] - X[k, i]) / aug.margin, aug.delta).item()
        total += dt * aug.gamma_x * b
    idx = list(aug.bounded_u)
    c = (U[:, idx] - ocp.u_lb[idx]) * (U[:, idx] - ocp.u_ub[idx]) + V**2
    return total - dt * aug.r_v * V.sum() + float(np.sum(M * c))


def test_margin_barrier_is_c2_and_matches_numpy():
    s = ca.SX.sym("s")
    b = margin_barrier(s, 1e-3)
    fun = ca.Function("b", [s], [b, ca.gradient(b, s), ca.hessian(b, s)[0]])
    for point in (1.0, 1e-3):  # the two junctions: value, slope, curvature continuous
        lo = [float(v) for v in fun(point - 1e-9)]
        hi = [float(v) for v in fun(point + 1e-9)]
        np.testing.assert_allclose(lo, hi, rtol=1e-5, atol=1e-5)
    grid = np.linspace(-0.5, 1.5, 41)
    np.testing.assert_allclose([float(fun(g)[0]) for g in grid],
                               margin_barrier_np(grid, 1e-3), rtol=1e-12, atol=1e-12)
    assert float(fun(1.2)[0]) == 0.0 and np.isfinite(float(fun(-5.0)[0]))


def test_fdgmres_solves_small_system_exactly():
    rng = np.random.default_rng(0)
    n = 6
    A = rng.normal(size=(n, n)) + 3 * np.eye(n)
    b = rng.normal(size=n)
    x0 = rng.normal(size=n)
    bs, xs = ca.MX.sym("b", n), ca.MX.sym("x0", n)
    x, res, _, _ = fdgmres(lambda v: ca.mtimes(ca.DM(A), v), bs, xs, n)
    fun = ca.Function("g", [bs, xs], [x, res])
    sol, r = fun(b, x0)
    np.testing.assert_allclose(np.asarray(sol).ravel(), np.linalg.solve(A, b), rtol=1e-9)
    assert float(r) < 1e-9
    # zero right-hand side from the exact solution: no NaN, zero correction
    sol0, r0 = fun(A @ x0, x0)
    np.testing.assert_allclose(np.asarray(sol0).ravel(), x0, atol=1e-12)


@pytest.mark.parametrize("rho", [0.0, 0.3])
def test_riccati_preconditioner_inverts_the_newton_matrix(problem, nlp, rho):
    """``M`` from the Riccati recursion equals ``(∂F/∂U + ρ P_u)^{-1}`` (F differenced
    centrally; ``P_u`` the physical inputs' rows, ``ρ`` the Levenberg–Marquardt shift)."""
    s = _solver(nlp, "single")
    kn = s.kernel
    rng = np.random.default_rng(3)
    U, V, M = _random_unknowns(s, rng)
    M = np.abs(M) + 0.05  # μ > 0: the branch of the optimum
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    Ub = np.vstack([U.T, V.T, M.T])
    n = Ub.size

    def F(z):
        return np.asarray(kn.rollout_fn(z.reshape(kn.nb, kn.N, order="F"), x0, [],
                                       kn.ocp.dt)[0]).reshape(-1, order="F")

    z0, eps = Ub.reshape(-1, order="F"), 1e-6
    J = np.column_stack([(F(z0 + eps * e) - F(z0 - eps * e)) / (2 * eps) for e in np.eye(n)])
    rf = riccati_functions(kn.ocp, kn.aug, "euler", 1e-10)
    pc = RiccatiPreconditioner(rf, kn.N, kn.nx, kn.nu, kn.nb)
    Um, xs, r = ca.MX.sym("U", kn.nb, kn.N), ca.MX.sym("x", kn.nx), ca.MX.sym("r", n)
    hr = HorizonResidual(stage_functions(kn.ocp, kn.aug), kn.N, kn.nx, kn.nu)
    zero = ca.MX.zeros(kn.nx, kn.N)
    _, Xn, Lam = hr.condensed(Um, xs, zero, zero, ca.MX(0, 1), kn.ocp.dt)
    factors = pc.factorise(ca.horzcat(xs, Xn[:, : kn.N - 1]), Um, Lam, Xn[:, kn.N - 1],
                           ca.MX(0, 1), kn.ocp.dt, rho)
    apply = ca.Function("apply", [Um, xs, r], [pc.apply(factors, r)])
    Mmat = np.column_stack([np.asarray(apply(Ub, x0, e)).ravel() for e in np.eye(n)])
    Pu = np.diag((np.arange(n) % kn.nb < kn.nu).astype(float))
    np.testing.assert_allclose(Mmat @ (J + rho * Pu), np.eye(n), atol=1e-5)


@pytest.mark.parametrize(("variant", "precondition", "products"),
                         [("single", "riccati", "difference"),
                          ("multiple", "riccati", "difference"),
                          ("single", "none", "difference"), ("multiple", "block", "difference"),
                          ("single", "riccati", "exact"), ("multiple", "riccati", "exact")])
def test_compiled_driver_matches_the_unrolled_graph(problem, nlp, variant, precondition,
                                                    products):
    """The update with its GMRES loop in C (``native``) computes what the unrolled CasADi
    graph computes in CasADi's virtual machine (another implementation of the same steps),
    with a Levenberg–Marquardt shift ``ρ = 0.05``."""
    rng = np.random.default_rng(5)
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    outs = []
    for compiled in (True, False):
        s = _solver(nlp, variant, k=3, precondition=precondition, compiled=compiled,
                    products=products)
        kn = s.kernel
        U, _, _ = _random_unknowns(s, rng)
        st = kn.state_from(U, x0, kn.ocp.p_default)
        X = st["X"] * (1 + 1e-3 * rng.standard_normal(st["X"].shape))  # E ≠ 0
        Udot0 = 1e-3 * rng.standard_normal(st["U"].shape)
        outs.append(kn.update_call.arrays(st["U"], X, st["Lam"], x0, kn.ocp.p_default, Udot0,
                                         kn.ocp.dt, kn.ocp.dt, s.opts.h, kn.zeta, kn.Dt, 1.0, 0.05))
        rng = np.random.default_rng(5)  # the same inputs for the second implementation
    native, graph = outs
    F_norm = float(graph[6].item())
    assert F_norm > 1e-2  # far from the optimum: GMRES has something to do
    for i, (a, b) in enumerate(zip(native, graph, strict=True)):
        if i == 8:  # GMRES residual, at the rounding level when M inverts A exactly
            assert abs(a.item() - b.item()) <= 1e-9 * F_norm
        else:
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-7 * max(np.max(np.abs(b)), 1e-12))


def test_corrector_update_reuses_F_as_F_xt(problem, nlp):
    """With ẋ switched off the single-shooting update skips ``F_xt`` (it equals ``F``):
    the result is the one of the full computation (``ẋ`` scaled by 1e-300, which leaves
    ``x + hẋ = x`` but takes the branch that evaluates ``F_xt``)."""
    s = _solver(nlp, "single", k=3)
    kn = s.kernel
    U, _, _ = _random_unknowns(s, np.random.default_rng(5))
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    st = kn.state_from(U, x0, kn.ocp.p_default)
    args = (st["U"], st["X"], st["Lam"], x0, kn.ocp.p_default, st["Udot"], kn.ocp.dt, kn.ocp.dt,
            s.opts.h, kn.zeta, kn.Dt)
    skipped = kn.update_call.arrays(*args, 0.0, 0.0)
    full = kn.update_call.arrays(*args, 1e-300, 0.0)
    assert float(full[6].item()) > 1e-2
    for a, b in zip(skipped, full, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("robot_x", [1.25, -9.8])  # -9.8: inside the barrier margin
def test_single_shooting_F_is_gradient_of_lagrangian(problem, nlp, robot_x):
    s = _solver(nlp, "single")
    kn = s.kernel
    rng = np.random.default_rng(1)
    U, V, M = _random_unknowns(s, rng)
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    x0[0] = robot_x
    if robot_x < -9:  # drift slowly inwards: states inside the margin, barrier active
        U[:, 0] = rng.uniform(0.0, 0.04, size=kn.N)
    Ub = np.vstack([U.T, V.T, M.T])
    Fu = np.asarray(kn.rollout_fn(Ub, x0, [], kn.ocp.dt)[0])

    def lagrangian(z):
        Zb = z.reshape(kn.nb, kn.N, order="F")
        Uz, Vz, Mz = Zb[: kn.nu].T, Zb[kn.nu : kn.nu + kn.nd].T, Zb[kn.nu + kn.nd :].T
        X = nlp.simulate(x0, Uz)
        return nlp.cost(X, Uz, x0) + _aug_terms(s, X, Uz, Vz, Mz)

    z = Ub.reshape(-1, order="F")
    eps = 1e-6
    fd = np.empty_like(z)
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = eps
        fd[i] = (lagrangian(z + e) - lagrangian(z - e)) / (2 * eps)
    np.testing.assert_allclose(Fu.reshape(-1, order="F"), fd, rtol=1e-5, atol=1e-8)


def test_multiple_shooting_residuals_are_kkt_of_common_nlp(problem, nlp):
    s = _solver(nlp, "multiple")
    kn = s.kernel
    rng = np.random.default_rng(2)
    U, V, M = _random_unknowns(s, rng)
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    Xf = nlp.simulate(x0, U) + rng.normal(scale=1e-2, size=(kn.N + 1, kn.nx))
    Xf[0] = x0
    Lam = rng.normal(scale=0.1, size=(kn.N, kn.nx))  # λ_1 .. λ_N
    Ub = np.vstack([U.T, V.T, M.T])
    Hu, E, R = (np.asarray(o) for o in kn.residual_fn(Ub, Xf[1:].T, Lam.T, x0, [], kn.ocp.dt))
    par = nlp.param_vector(x0, None)
    # the transcription's multiplier of x_{k+1} - F(x_k, u_k) = 0 is -λ_{k+1}
    lam_g = np.concatenate([np.zeros(kn.nx), -Lam.reshape(-1)])
    g = np.asarray(nlp.functions["g"](nlp.pack(Xf, U), par)).ravel()
    np.testing.assert_allclose(E.T.reshape(-1), g[kn.nx :], atol=1e-12)

    def lagrangian(X, Uz, Vz, Mz):
        w = nlp.pack(X, Uz)
        gw = np.asarray(nlp.functions["g"](w, par)).ravel()
        return (float(nlp.functions["f"](w, par)) + lam_g @ gw
                + _aug_terms(s, X, Uz, Vz, Mz))

    eps = 1e-6
    base = (Xf, U, V, M)
    for blk, arr in enumerate(base):
        fd = np.zeros_like(arr)
        for idx in np.ndindex(arr.shape):
            if blk == 0 and idx[0] == 0:
                continue  # x_0 is the parameter
            up = [a.copy() for a in base]
            dn = [a.copy() for a in base]
            up[blk][idx] += eps
            dn[blk][idx] -= eps
            fd[idx] = (lagrangian(*up) - lagrangian(*dn)) / (2 * eps)
        if blk == 0:  # ∂ℒ/∂x_k = ∂H_k/∂x - λ_k = -R_k
            np.testing.assert_allclose(fd[1:], -R.T, rtol=1e-5, atol=1e-8)
        else:
            rows = {1: slice(0, kn.nu), 2: slice(kn.nu, kn.nu + kn.nd),
                    3: slice(kn.nu + kn.nd, kn.nb)}[blk]
            np.testing.assert_allclose(fd, Hu[rows].T, rtol=1e-5, atol=1e-8)


@pytest.fixture(scope="module")
def ipopt_reference(problem, nlp):
    """Ipopt's optimum of the C/GMRES problem (dummies eliminated) and of the common NLP."""
    s = _solver(nlp, "single")
    kn = s.kernel
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    out = {}
    for key, ocp in (("augmented", augmented_ocp(problem.ocp, kn.aug)), ("common", problem.ocp)):
        ip = CasadiNlpSolver("ipopt")
        ip.setup(Transcription(ocp, compiled=False), {"compiled": False, "tol": 1e-11,
                                                      "mu_init": 1e-1})
        sol = ip.solve(x0, None, None)
        assert sol.status.ok
        out[key] = sol.U
    return x0, out


#: largest input difference to Ipopt on the *common* NLP caused by the dummy penalty
#: r_v (the C/GMRES problem is the common one plus -r_v Σ sqrt((u-lo)(hi-u))); measured
#: 1.03e-2 at the default r_v = 1e-3 (robot velocity, quartic cost flat at rest; gate flows
#: at their zero bound are lifted by 8.6e-3), 9.2e-3 at r_v = 1e-4
DUMMY_BIAS_BOUND = 2e-2


@pytest.mark.parametrize("variant", ["single", "multiple"])
def test_frozen_state_continuation_reaches_ipopt_optimum(nlp, ipopt_reference, variant):
    x0, ref = ipopt_reference
    s = _solver(nlp, variant, mode="corrector", shift=False, newton_iter=1, reinit_tol=None)
    x_other = x0.copy()  # initialise (Ipopt) at another state, then track x0
    x_other[0] += 0.3
    x_other[1:8] += 0.02
    x_other[8:] *= 1.2
    s.solve(x_other, None, None)
    for _ in range(40):
        sol = s.solve(x0, None, None)
        assert sol.status != Status.DIVERGED
    assert sol.extras["F_norm"] < 1e-7
    assert np.max(np.abs(sol.U - ref["augmented"])) <= 1e-4
    assert np.max(np.abs(sol.U - ref["common"])) <= DUMMY_BIAS_BOUND


#: documented closed-loop bound of ‖F‖ on 1D 1S (N = 10, plant noise, default options)
F_BOUND_CLOSED_LOOP = 0.3


@pytest.mark.parametrize("variant", ["single", "multiple"])
@pytest.mark.parametrize("mode", ["predictor", "corrector"])
def test_short_closed_loop_1S_has_bounded_F(problem, nlp, variant, mode):
    s = _solver(nlp, variant, mode=mode)
    trace = run_closed_loop(problem, s, nlp, seed=0, steps=40)
    F = trace["extra_F_norm"].to_numpy()
    assert len(trace) == 40 and np.all(np.isfinite(F))
    assert not trace["fallback"].any()
    assert F.max() <= F_BOUND_CLOSED_LOOP
    states = trace[[c for c in trace.columns if c.startswith("state_")]].to_numpy()
    assert np.all(np.isfinite(states))


def test_divergence_is_a_status_not_an_exception(problem, nlp):
    s = _solver(nlp, "single", init="newton", init_iter=0, f_max=1e-12)
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    sol = s.solve(x0, None, None)
    assert sol.status == Status.DIVERGED and not sol.ok
    assert s.state is None  # re-initialised at the next call
    bad = s.solve(np.full_like(x0, np.nan), None, None)
    assert bad.status == Status.INVALID_INPUT


def test_stalled_corrector_is_re_solved_by_ipopt(problem, nlp):
    """A corrector that cannot reach ``reinit_tol`` hands over to Ipopt and gets back a plan
    whose ``‖F‖`` is lower than the Newton one's."""
    s = _solver(nlp, "single", newton_iter=1, reinit_tol=1e-14)
    x0 = np.array(problem.estimator.reset(problem.plant), dtype=float)
    s.solve(x0, None, None)
    x1 = x0.copy()
    x1[1:8] += 0.05  # a jump of every level: one Newton step does not converge
    sol = s.solve(x1, None, None)
    assert sol.ok and sol.extras["reinit"] == 1.0
    assert sol.extras["F_norm"] < sol.extras["F_norm_newton"]
    assert sol.extras["F_norm"] < 1e-6


def test_entry_point_and_option_errors(nlp):
    for variant in ("single", "multiple"):
        assert registry.solver(f"cgmres:{variant}").name == f"cgmres:{variant}"
    s = CgmresSolver("single")
    with pytest.raises(ConfigError, match="zeta"):
        s.setup(nlp, {"zeta": -1})
    with pytest.raises(ConfigError, match="unknown option"):
        s.setup(nlp, {"zetta": 1})
    with pytest.raises(ConfigError, match="'k'"):
        s.setup(nlp, {"k": 2.5})
    with pytest.raises(ConfigError, match="precondition"):
        s.setup(nlp, {"precondition": "ilu"})
    with pytest.raises(ConfigError, match="newton_iter"):
        s.setup(nlp, {"newton_iter": 0})
    with pytest.raises(ConfigError, match="mode"):
        s.setup(nlp, {"mode": "fast"})
    with pytest.raises(ConfigError, match="variant"):
        CgmresSolver("triple")


#: the backend's closed-loop goal: median ‖F‖ over a 2000 s run (measured 1.5e-9 on seed 0)
F_MEDIAN_GOAL = 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["single", "multiple"])
def test_long_closed_loop_1S(variant):
    """2000 s on 1D ``1S`` (N = 30): finite, median ‖F‖ at the goal, every pool visited."""
    problem = registry.formulation("canal", network="1d", settings={"regime": "calm"}).build("1S")
    nlp = Transcription(problem.solver_ocp)
    s = _solver(nlp, variant)
    trace = run_closed_loop(problem, s, nlp, seed=0)
    F = trace["extra_F_norm"].to_numpy()
    assert len(trace) == problem.steps and np.all(np.isfinite(F))
    assert np.median(F) <= F_MEDIAN_GOAL
    assert trace["fallback"].sum() <= 0.01 * len(trace)
    points = np.asarray(problem.info["map"]["points"], dtype=float)
    assert all(pools_visited(problem.metrics, trace, problem.ocp.state_names, points, 1.0))
