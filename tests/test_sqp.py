"""SQP / SQP-RTI backends and the KKT residual, checked against independent truth.

Truth: finite differences of the Lagrangian, dense eigen-decompositions, Ipopt
(tight tolerances, no bound relaxation) on instances sampled from closed-loop
Ipopt runs of the 1D scenarios.

Note on the input tolerance: the robot-velocity cost ``r_r u⁴/4`` is flat at
``u = 0`` (the optimum of the last stage's robot velocity, which only moves the
uncosted ``x_N``), so a KKT tolerance ``ε`` determines that input only to
``(ε / r_r)^{1/3}``. Matching inputs to 1e-4 therefore needs stationarity near
1e-13, which is why the comparisons run with ``tol`` 1e-13 (Clarabel's QP accuracy
stops it a little above, at ACCEPTABLE with ``acceptable_tol`` 1e-8).
"""

from __future__ import annotations

from types import SimpleNamespace

import casadi as ca
import numpy as np
import pandas as pd
import pytest
from sqp_settings import OLDER_FULL_SQP

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import ConfigError
from mpcbench.kkt import (
    complementarity,
    kkt_from_arrays,
    kkt_residual,
    lagrangian,
    lagrangian_gradient,
)
from mpcbench.solution import Status
from mpcbench.solvers.sqp import SqpRtiSolver, SqpSolver
from mpcbench.solvers.sqp.evaluator import NlpEvaluator
from mpcbench.solvers.sqp.hessian import BlockConvexifier, lower_to_dense
from mpcbench.solvers.sqp.hpipm import HpipmBackend, stage_row_order
from mpcbench.solvers.sqp.qp import QpData, QpResult, QpsolversBackend, QpStatus
from mpcbench.transcription import Transcription

SCENARIOS = ("none", "1S", "2S", "1SA", "2SA")
#: the QP solver solves every QP (the default tries the Riccati active-set step first)
QP_ONLY = {"active_set_step": False}
CLARABEL_TIGHT = {"tol_feas": 1e-12, "tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12}
TIGHT = {
    "osqp": {"tol": 1e-13, "max_iter": 300, "regularization": 1e-12},
    "clarabel": {"tol": 1e-13, "max_iter": 150, "regularization": 1e-12,
                 "acceptable_tol": 1e-8, "qp": CLARABEL_TIGHT},
    "hpipm": {"tol": 1e-13, "max_iter": 150, "regularization": 1e-12,
              "acceptable_tol": 1e-8},
}


def _problem(scenario: str, N: int):
    settings = {"N": N, "regime": "calm"}
    prob = registry.formulation("canal", network="1d", settings=settings).build(scenario)
    return prob, Transcription(prob.solver_ocp)


def _instances(scenario: str, N: int, steps: int, picks: list[int]):
    """States sampled from a short closed-loop Ipopt run."""
    prob, tr = _problem(scenario, N)
    ip = registry.solver("casadi:ipopt")
    ip.setup(tr, {})
    trace = run_closed_loop(prob, ip, tr, seed=3, steps=steps)
    cols = [f"state_{n}" for n in prob.ocp.state_names]
    return prob, tr, trace[cols].to_numpy()[picks]


def _ipopt_reference(tr: Transcription, x0: np.ndarray):
    S = ca.nlpsol("ref", "ipopt", tr.nlp_dict(), {
        "print_time": False,
        "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-14, "max_iter": 500,
                  "bound_relax_factor": 0.0}})
    g0 = tr.initial_guess(x0)
    par = tr.param_vector(x0, None)
    r = S(x0=tr.pack(g0.X, g0.U), p=par, lbx=tr.lbw, ubx=tr.ubw, lbg=tr.lbg, ubg=tr.ubg)
    assert S.stats()["success"], S.stats()["return_status"]
    w = np.asarray(r["x"]).ravel()
    return {"w": w, "f": float(r["f"]), "U": tr.unpack(w)[1], "par": par,
            "lam_g": np.asarray(r["lam_g"]).ravel(), "lam_x": np.asarray(r["lam_x"]).ravel()}


@pytest.fixture(scope="module")
def small():
    prob, tr, states = _instances("1S", 10, 25, [4, 24])
    return prob, tr, states, [_ipopt_reference(tr, x) for x in states]


# ------------------------------------------------------------------- KKT
def test_lagrangian_gradient_matches_finite_differences(small):
    _, tr, states, refs = small
    rng = np.random.default_rng(0)
    ref = refs[0]
    w = ref["w"] + 1e-3 * rng.standard_normal(tr.n_w)
    lam_g = rng.standard_normal(tr.ng)
    lam_w = rng.standard_normal(tr.n_w)
    fns = tr.functions
    J = NlpEvaluator(tr).jac_matrix(np.asarray(fns["jac_g"](w, ref["par"]).nonzeros()))
    grad = lagrangian_gradient(np.asarray(fns["grad_f"](w, ref["par"])).ravel(), J, lam_g, lam_w)
    h = 1e-6
    idx = rng.choice(tr.n_w, 40, replace=False)
    fd = np.empty(idx.size)
    for k, i in enumerate(idx):
        e = np.zeros(tr.n_w)
        e[i] = h
        fd[k] = (lagrangian(tr, w + e, ref["par"], lam_g, lam_w)
                 - lagrangian(tr, w - e, ref["par"], lam_g, lam_w)) / (2 * h)
    np.testing.assert_allclose(grad[idx], fd, rtol=1e-6, atol=1e-7)
    res = kkt_residual(tr, w, ref["par"], lam_g, lam_w)
    assert res.stationarity == pytest.approx(np.max(np.abs(grad)), rel=1e-12)


def test_kkt_small_at_ipopt_optimum_and_large_elsewhere(small):
    _, tr, _, refs = small
    ref = refs[0]
    at = kkt_residual(tr, ref["w"], ref["par"], ref["lam_g"], ref["lam_x"])
    assert at.max < 1e-8
    off = kkt_residual(tr, ref["w"] + 1e-2, ref["par"], ref["lam_g"], ref["lam_x"])
    assert off.stationarity > 1e-5 and off.primal > 1e-4


def test_kkt_closed_form_box_qp():
    # min ½(w−2)² s.t. w <= 1  ->  w* = 1, λ* = 1 (upper bound active, positive)
    w, lb, ub = np.array([1.0]), np.array([-np.inf]), np.array([1.0])
    empty = np.zeros(0)
    J = np.zeros((0, 1))
    good = kkt_from_arrays(w, empty, w - 2, J, empty, np.array([1.0]), empty, empty, lb, ub)
    assert good.max == 0.0
    wrong_sign = kkt_from_arrays(w, empty, w - 2, J, empty, np.array([-1.0]), empty, empty,
                                 lb, ub)
    assert wrong_sign.stationarity == pytest.approx(2.0)
    assert wrong_sign.complementarity == pytest.approx(1.0)  # pushes on an infinite bound
    inner = np.array([0.5])
    comp = complementarity(inner, np.array([1.0]), lb, ub)
    assert comp == pytest.approx(0.5)  # λ (ub − w) = 1 · 0.5
    infeasible = kkt_from_arrays(np.array([1.5]), empty, np.array([-0.5]), J, empty,
                                 np.zeros(1), empty, empty, lb, ub)
    assert infeasible.primal == pytest.approx(0.5)


# --------------------------------------------------------------- Hessian
@pytest.mark.parametrize("method", ["clip", "mirror"])
def test_block_convexification_equals_dense_eigen_modification(small, method):
    _, tr, _, refs = small
    ev = NlpEvaluator(tr)
    rng = np.random.default_rng(1)
    nz = ev.hessian_nz(refs[0]["w"], refs[0]["par"], 1.0, 10 * rng.standard_normal(tr.ng))
    H = lower_to_dense(ev.hess_sparsity, nz)
    conv = BlockConvexifier(ev.hess_sparsity, method, 1e-6)
    P = conv.full(conv.convexify(nz)).toarray()
    mu, V = np.linalg.eigh(H)  # H is block diagonal: dense modification = blockwise
    mu = np.abs(mu) if method == "mirror" else mu
    np.testing.assert_allclose(P, V @ np.diag(np.maximum(mu, 1e-6)) @ V.T, atol=1e-10)
    assert np.linalg.eigvalsh(P).min() >= 1e-6 * (1 - 1e-6)


def test_definite_blocks_are_left_exact(small):
    _, tr, _, refs = small
    ev = NlpEvaluator(tr)
    nz = ev.hessian_nz(refs[0]["w"], refs[0]["par"], 1.0, np.zeros(tr.ng))
    conv = BlockConvexifier(ev.hess_sparsity, "clip", 1e-8)
    H = lower_to_dense(ev.hess_sparsity, nz) + np.eye(tr.n_w)  # shift: all blocks PD
    shifted = nz.copy()
    rows = np.asarray(ev.hess_sparsity.row())
    cols = np.repeat(np.arange(tr.n_w), np.diff(np.asarray(ev.hess_sparsity.colind())))
    shifted[rows == cols] += 1.0
    missing = np.setdiff1d(np.arange(tr.n_w), rows[rows == cols])
    H[missing, missing] = 1e-8  # structurally empty diagonal gets δ
    P = conv.full(conv.convexify(shifted)).toarray()
    np.testing.assert_allclose(P, H, atol=1e-14)
    assert conv.n_modified == 0


def test_riccati_convexification_keeps_the_qp_solution(small):
    """Dense KKT solves of the original (indefinite) QP and of the convexified one.

    With bounds fixed at ``d̄`` on the active set (equality rows) and no ``R̃``
    modified, both QPs must have the same step, and the recovered multipliers
    must be the original QP's (closed form of :mod:`mpcbench.solvers.sqp.riccati`).
    """
    _, tr, _, refs = small
    ref = refs[1]
    s = SqpSolver("osqp")
    s.setup(tr, {"active_curvature": 10.0})
    rng = np.random.default_rng(4)
    w, par = ref["w"], ref["par"]
    lam_g = ref["lam_g"] * (1 + 0.1 * rng.standard_normal(tr.ng))
    lin = s.ev.linearize(w, par)
    act, _ = s.step.active(w, ref["lam_x"])
    assert act.size > 0  # gate flows at zero
    dbar = 1e-2 * rng.standard_normal(act.size)
    R = s.step.riccati
    hess = s.ev.hessian_nz(w, par, 1.0, lam_g)
    Px, dq = R.transform(hess, lin.jac_nz, -lin.g[R.dyn_rows], 1e-14, act, dbar, 10.0)
    assert R.n_modified_last == 0
    H = lower_to_dense(s.ev.hess_sparsity, hess)
    assert np.linalg.eigvalsh(H).min() < -1e-8  # the exact Hessian is indefinite
    Pt = _dense_upper(R, Px)
    assert np.linalg.eigvalsh(Pt).min() > -1e-10
    J = s.ev.jac_matrix(lin.jac_nz).toarray()
    E = np.eye(tr.n_w)[act]
    n, m, a = tr.n_w, tr.ng, act.size

    def kkt_solve(Hm, q):
        K = np.block([[Hm, J.T, E.T], [J, np.zeros((m, m + a))],
                      [E, np.zeros((a, m + a))]])
        sol = np.linalg.solve(K, np.concatenate([-q, -lin.g, dbar]))
        return sol[:n], sol[n : n + m], sol[n + m :]

    d, lam, mu = kkt_solve(H, lin.grad_f)
    dt, lamt, mut = kkt_solve(Pt, lin.grad_f + dq)
    np.testing.assert_allclose(dt, d, atol=1e-8 * max(1.0, np.abs(d).max()))
    np.testing.assert_allclose(R.recover(lamt, dt), lam, atol=1e-8)
    lam_w = np.zeros(n)
    lam_w[act] = mut
    np.testing.assert_allclose(R.recover_bounds(lam_w, dt, act, dbar, 10.0)[act], mu,
                               atol=1e-8)


def test_active_set_step_is_the_qp_solution(small):
    """The Riccati active-set step against a dense KKT solve and against OSQP.

    At a perturbed optimum (gate flows at zero: inputs fixed at their bounds) with
    nothing modified (δ tiny), the step must be the QP's solution: equal to the
    dense solve with the fixed inputs as equality rows, no worse than OSQP's
    solution of the same QP, and its multipliers equal to OSQP's. A guess with two
    bound multipliers of the wrong sign is repaired by the active-set updates; with
    one sweep allowed it is refused (the QP then goes to the QP solver), never
    accepted wrong.
    """
    _, tr, _, refs = small
    ref = refs[1]
    s = SqpSolver("osqp")
    s.setup(tr, {"tol": 1e-10})
    rng = np.random.default_rng(7)
    w = np.clip(ref["w"] + 1e-5 * rng.standard_normal(tr.n_w), tr.lbw, tr.ubw)
    at = (np.abs(ref["w"] - tr.lbw) < 1e-9) | (np.abs(ref["w"] - tr.ubw) < 1e-9)
    w[at] = ref["w"][at]  # keep the active bounds active
    par, lam_g, lam_w = ref["par"], ref["lam_g"], ref["lam_x"]
    lin = s.ev.linearize(w, par)
    hess = s.ev.hessian_nz(w, par, 1.0, lam_g)
    AS = s.step.active_set
    args = (hess, lin.jac_nz, lin.grad_f, lin.g, tr.lbg - lin.g, tr.ubg - lin.g,
            tr.lbw - w, tr.ubw - w, w)
    step = AS.solve(*args, lam_w, lam_g, 1e-14, 1e-6, 1e-6, 1e-11)
    assert step.d is not None, step.reason
    assert AS.n_modified_last == 0
    fixed = np.flatnonzero(step.lam_w != 0)
    assert fixed.size > 0
    # dense KKT solve with the fixed inputs as equality rows
    H = lower_to_dense(s.ev.hess_sparsity, hess)
    J = s.ev.jac_matrix(lin.jac_nz).toarray()
    E = np.eye(tr.n_w)[fixed]
    n, m, a = tr.n_w, tr.ng, fixed.size
    K = np.block([[H, J.T, E.T], [J, np.zeros((m, m + a))], [E, np.zeros((a, m + a))]])
    rhs = np.concatenate([-lin.grad_f, -lin.g, step.d[fixed]])
    sol = np.linalg.solve(K, rhs)
    np.testing.assert_allclose(step.d, sol[:n], atol=1e-9 * max(1.0, np.abs(sol[:n]).max()))
    np.testing.assert_allclose(step.lam_g, sol[n : n + m], atol=1e-9)
    np.testing.assert_allclose(step.lam_w[fixed], sol[n + m :], atol=1e-9)
    # OSQP on the convexified QP (nothing modified: the same QP)
    qp = s.step.build(w, par, lin, lam_g, 1e-14, lam_w, hess)
    assert s.step.riccati.n_modified_last == 0
    res = s.step.qp_backend.solve(qp, None, lam_g, lam_w)
    s.step.recover(res)
    assert res.status == QpStatus.SOLVED
    # OSQP (ADMM) is inexact along the uncosted, curvature-free x_N directions: compare
    # the QP objective (the step may only be better) and the multipliers
    def model(d):
        return 0.5 * d @ H @ d + lin.grad_f @ d

    assert model(step.d) <= model(res.d) + 1e-12 * abs(model(res.d))
    np.testing.assert_allclose(step.lam_g, res.lam_g, atol=1e-7)
    # a wrong guess (two bound multipliers of the wrong sign: those inputs start free)
    # is repaired, or refused
    flipped = lam_w.copy()
    flipped[fixed[:2]] *= -1
    AS.max_sweeps = 8
    again = AS.solve(*args, flipped, lam_g, 1e-14, 1e-6, 1e-6, 1e-11)
    assert again.d is not None and again.sweeps > 1
    np.testing.assert_allclose(again.d, step.d, atol=1e-12)
    AS.max_sweeps = 1
    refused = AS.solve(*args, flipped, lam_g, 1e-14, 1e-6, 1e-6, 1e-11)
    assert refused.d is None and refused.reason


def _dense_upper(R, Px):
    U = np.zeros((R.n, R.n))
    cols = np.repeat(np.arange(R.n), np.diff(R.P_indptr))
    U[R.P_indices, cols] = Px
    return U + np.triu(U, 1).T


# ---------------------------------------------------------- vs Ipopt
def _check_against(tr, x0, ref, variant, options):
    s = SqpSolver(variant)
    s.setup(tr, options)
    sol = s.solve(x0, None, None)
    assert sol.status.ok, (variant, sol.status, sol.extras.get("message"))
    rel = abs(sol.cost - ref["f"]) / abs(ref["f"])
    du = float(np.max(np.abs(sol.U - ref["U"])))
    return rel, du, sol


@pytest.mark.parametrize("variant, active_set", [("osqp", True), ("osqp", False),
                                                 ("clarabel", False), ("hpipm", False)])
def test_sqp_reaches_ipopt_optimum_small(small, variant, active_set):
    _, tr, states, refs = small
    for x0, ref in zip(states, refs, strict=True):
        rel, du, sol = _check_against(tr, x0, ref, variant,
                                      {**TIGHT[variant], "active_set_step": active_set})
        if active_set:
            assert sol.extras["active_set_steps"] >= 1
        assert rel <= 1e-6 and du <= 1e-4, (rel, du)
        X = tr.simulate(x0, sol.U)
        assert np.max(np.abs(X - sol.X)) < 1e-8  # the plan is dynamically consistent


@pytest.mark.parametrize("variant", ["osqp", "clarabel"])
def test_fast_path_and_qpsolvers_path_agree(small, variant):
    _, tr, states, _ = small
    sols = []
    for fast in (True, False):
        s = SqpSolver(variant)
        s.setup(tr, {"tol": 1e-9, "fast_path": fast, **QP_ONLY})
        sols.append(s.solve(states[1], None, None))
    assert all(sol.status == Status.SUCCESS for sol in sols)
    assert abs(sols[0].cost - sols[1].cost) <= 1e-9 * abs(sols[0].cost)
    assert sols[0].iterations == sols[1].iterations


@pytest.mark.parametrize("variant", ["piqp", "proxqp", "daqp"])
def test_other_qp_solvers_reach_the_optimum(small, variant):
    if variant not in SqpSolver.available_variants():
        pytest.skip(f"{variant} not installed")
    _, tr, states, refs = small
    s = SqpSolver(variant)
    s.setup(tr, {"tol": 1e-9, "max_iter": 100, **QP_ONLY})
    sol = s.solve(states[0], None, None)
    assert sol.status.ok
    assert abs(sol.cost - refs[0]["f"]) <= 1e-6 * abs(refs[0]["f"])


def test_gauss_newton_and_mirror_reach_the_same_optimum(small):
    _, tr, states, refs = small
    for opts in ({"hessian": "gauss-newton"}, {"convexify": "mirror"}):
        s = SqpSolver("osqp")
        s.setup(tr, {"tol": 1e-9, "max_iter": 200, **opts})
        sol = s.solve(states[0], None, None)
        assert sol.status.ok, opts
        assert abs(sol.cost - refs[0]["f"]) <= 1e-6 * abs(refs[0]["f"])


def test_timing_split_and_warm_start(small):
    prob, tr, states, _ = small
    # the pure Newton floor (no early cap): there a warm start saves iterations
    opts = {"tol": 1e-8, "regularization_start": None}
    s = SqpSolver("osqp")
    s.setup(tr, opts)
    first = s.solve(states[0], None, None)
    keys = ("t_linearize", "t_qp_build", "t_qp_solve", "t_globalize", "t_total",
            "qp_iterations")
    assert all(k in first.extras for k in keys)
    parts = sum(first.extras[k] for k in keys[:4])
    assert parts <= first.extras["t_total"] + 1e-9
    # warm start from the shifted plan at the predicted next state: fewer iterations
    # than a cold start at that state
    again = s.solve(first.X[1], None, first.shifted())
    cold = SqpSolver("osqp")
    cold.setup(tr, opts)
    assert again.status == Status.SUCCESS
    assert again.iterations < cold.solve(first.X[1], None, None).iterations


# ---------------------------------------------------------------- RTI
def test_rti_closed_loop_tracks_full_sqp():
    prob, tr = _problem("1S", 10)
    runs = {}
    for name in ("sqp:osqp", "sqp-rti:osqp"):
        s = registry.solver(name)
        s.setup(tr, {"tol": 1e-8})
        runs[name] = run_closed_loop(prob, s, tr, seed=5, steps=25)
    rti = runs["sqp-rti:osqp"]
    assert not rti["fallback"].any()
    assert (rti["iterations"] == 1).iloc[1:].all()
    for col in ("extra_t_preparation", "extra_t_feedback", "extra_t_qp_solve"):
        assert col in rti and rti[col].iloc[1:].notna().all()
    cols = [c for c in rti if c.startswith("input_")]
    # same plant noise, so the applied inputs stay close to the converged controller's
    gap = np.abs(rti[cols].to_numpy() - runs["sqp:osqp"][cols].to_numpy()).max()
    assert gap < 5e-3


def test_full_sqp_converges_along_an_actuating_closed_loop():
    """Binding regime, ``1SA``: the robot operates the gates, so the optima have gate flows
    held at zero with tiny multipliers and negative curvature along them. With the
    proximal curvature on predicted-active bounds (``active_curvature``,
    ``active_multiplier``) full SQP meets its tolerance along the loop; with the older
    defaults ``(1, 1e-6)`` and 50 iterations nearly every step ended at the iteration
    limit."""
    prob = registry.formulation("canal", network="1d",
                                settings={"regime": "binding"}).build("1SA")
    tr = Transcription(prob.solver_ocp)
    runs = {}
    for label, extra in (("defaults", {}),
                         ("older", OLDER_FULL_SQP)):
        s = registry.solver("sqp:osqp")
        s.setup(tr, {"preset": "mpc", **extra})
        runs[label] = run_closed_loop(prob, s, tr, seed=0, steps=20)
    solved = {k: float((t["status"] == "success").mean()) for k, t in runs.items()}
    iters = {k: float(t["iterations"].mean()) for k, t in runs.items()}
    assert solved["defaults"] >= 0.85, (solved, iters)
    assert iters["defaults"] < 0.6 * iters["older"], (solved, iters)


def test_rti_step_contracts_the_kkt_residual(small):
    """One RTI QP from the shifted converged plan is a (convexified) Newton step.

    (Inputs need not contract uniformly: the robot velocity's quartic cost is
    nearly flat, so a single step can move it a lot; the KKT residual must drop.)
    """
    _, tr, states, _ = small
    rti = SqpRtiSolver("osqp")
    rti.setup(tr, {"tol": 1e-10, "report_kkt": True})
    first = rti.solve(states[0], None, None)  # cold start: full SQP
    assert first.extras.get("rti_initial_sqp") == 1.0
    guess = first.shifted()
    x1 = first.X[1]  # the predicted next state
    par = tr.param_vector(x1, None)
    before = kkt_residual(tr, tr.pack(guess.X, guess.U), par,
                          tr.shift_lam_g(first.multipliers["lam_g"]),
                          tr.shift_w(first.multipliers["lam_x"]))
    step = rti.solve(x1, None, guess)
    assert step.status == Status.SUCCESS and step.iterations == 1
    assert step.extras["t_preparation"] + step.extras["t_feedback"] <= step.extras["t_total"]
    after = max(step.extras[k] for k in ("kkt_stationarity", "kkt_primal",
                                         "kkt_complementarity"))
    assert after < 0.05 * before.max, (before, after)


# ------------------------------------------------- failures and config
#: QP settings that stop every QP after one iteration
CAPPED_QP = {"osqp": {"max_iter": 1, "polishing": False}, "hpipm": {"iter_max": 1}}


@pytest.mark.parametrize("variant", ["osqp", "hpipm"])
def test_qp_failure_maps_to_status_and_never_raises(small, variant):
    _, tr, states, _ = small
    s = SqpSolver(variant)
    s.setup(tr, {"tol": 1e-12, "accept_inexact_qp": False, "qp": CAPPED_QP[variant],
                 **QP_ONLY})
    sol = s.solve(states[0], None, None)
    assert not sol.status.ok
    assert sol.status == Status.NUMERICAL_ERROR
    assert "QP" in sol.extras["message"]
    # inexact QPs accepted: the line search judges the steps; still no exception,
    # and no false success
    s.setup(tr, {"tol": 1e-12, "max_iter": 5, "qp": CAPPED_QP[variant], **QP_ONLY})
    sol = s.solve(states[0], None, None)
    assert not sol.status.ok


def test_a_qp_the_first_solver_cannot_solve_goes_to_the_fallback():
    """OSQP capped at 1 ADMM iteration fails every QP; Clarabel behind it solves them,
    so the closed loop equals SQP-RTI on Clarabel alone, step for step."""
    prob, tr = _problem("1S", 10)
    runs = {}
    for name, opts in (("sqp-rti:osqp", {"qp": {"max_iter": 1, "polishing": False}}),
                       ("sqp-rti:clarabel", {})):
        s = registry.solver(name)
        s.setup(tr, {"preset": "mpc", **opts})
        runs[name] = run_closed_loop(prob, s, tr, seed=2, steps=12)
    capped = runs["sqp-rti:osqp"]
    assert not capped["fallback"].any()
    assert (capped["extra_qp_fallbacks"].iloc[1:] == 1.0).all()
    cols = [c for c in capped if c.startswith("input_")]
    np.testing.assert_allclose(capped[cols].to_numpy(), runs["sqp-rti:clarabel"][cols].to_numpy(),
                               atol=1e-7)
    # without the fallback the same capped QPs are failed steps
    s = registry.solver("sqp-rti:osqp")
    s.setup(tr, {"preset": "mpc", "qp_fallback": None,
                 "qp": {"max_iter": 1, "polishing": False}})
    assert run_closed_loop(prob, s, tr, seed=2, steps=4)["fallback"].iloc[1:].all()
    with pytest.raises(ConfigError, match="qp_fallback 'nosuch' is not installed"):
        registry.solver("sqp-rti:osqp").setup(tr, {"qp_fallback": "nosuch"})


@pytest.fixture(scope="module")
def field_cold():
    """The field formulation's cold start: a poor guess with huge first multipliers."""
    prob = registry.formulation("field").build("fixed")
    tr = Transcription(prob.solver_ocp)
    return tr, np.asarray(prob.estimator.reset(prob.plant), dtype=float)


def test_powell_penalty_converges_from_the_field_cold_start(field_cold):
    """The monotone ℓ1 penalty stays at the cold start's ~1e6 multipliers and cuts every
    step (no convergence in 50 iterations); Powell's rule lets it decay."""
    tr, x0 = field_cold
    result = {}
    for rule in ("powell", "monotone"):
        s = SqpSolver("osqp")
        s.setup(tr, {"preset": "mpc", "penalty_update": rule})
        result[rule] = s.solve(x0, None, None)
    assert result["powell"].status == Status.SUCCESS
    assert result["powell"].extras["penalty"] < 1e3
    assert result["monotone"].status == Status.MAX_ITER
    assert result["monotone"].extras["penalty"] > 1e5
    # with second-order corrections: the same optimum in fewer iterations (24, 33)
    s = SqpSolver("osqp")
    s.setup(tr, {"preset": "mpc", "second_order_correction": True})
    corrected = s.solve(x0, None, None)
    assert corrected.status == Status.SUCCESS and corrected.extras["corrections_taken"] >= 1
    assert corrected.iterations < result["powell"].iterations
    assert corrected.cost == pytest.approx(result["powell"].cost, rel=1e-6)


def test_a_failed_solve_is_continued_not_restarted(field_cold):
    """With no plan to start from, each solve resumes the last failed iterate, so an
    iteration limit below what the cold start needs is spread over a few calls."""
    tr, x0 = field_cold
    s = SqpSolver("osqp")
    s.setup(tr, {"preset": "mpc", "max_iter": 12})
    statuses = [s.solve(x0, None, None).status for _ in range(6)]
    assert statuses[0] == Status.MAX_ITER
    assert Status.SUCCESS in statuses
    s.reset()  # a new run starts cold again
    assert s.solve(x0, None, None).status == Status.MAX_ITER


def test_rti_keeps_iterating_after_a_failed_qp(small):
    """A failed RTI step is followed by RTI steps (shifted multipliers kept), not by
    the cold full SQP of a first call."""
    _, tr, states, _ = small
    s = SqpRtiSolver("osqp")
    s.setup(tr, {"preset": "mpc", "qp_fallback": None})
    sol = s.solve(states[0], None, None)
    assert sol.extras.get("rti_initial_sqp") == 1.0
    good = sol.shifted()
    real_solve = s.step.qp_backend.solve
    n, m = tr.n_w, tr.ng
    s.step.qp_backend.solve = lambda *a, **k: QpResult(np.zeros(n), np.zeros(m), np.zeros(n),
                                                  QpStatus.FAILED, message="injected")
    assert not s.solve(states[0], None, good).status.ok
    s.step.qp_backend.solve = real_solve
    nxt = s.solve(states[0], None, good.shifted())
    assert nxt.status.ok and nxt.iterations == 1
    assert "rti_initial_sqp" not in nxt.extras


@pytest.mark.parametrize("variant", ["clarabel", "hpipm"])
def test_infeasible_qp_is_reported_not_raised(small, variant):
    _, tr, _, _ = small
    s = SqpSolver(variant)
    s.setup(tr, {"fast_path": False})
    backend = s.step.qp_backend
    assert isinstance(backend, QpsolversBackend if variant == "clarabel" else HpipmBackend)
    n, m = tr.n_w, tr.ng
    qp = QpData(Px=np.ones(s.step.conv.nnz), q=np.zeros(n), Ax=np.ones(s.ev.jac_pattern[0].size),
                lg=np.zeros(m), ug=np.zeros(m), lb=np.ones(n), ub=-np.ones(n))
    res = backend.solve(qp, None, None, None)
    assert res.status in (QpStatus.INFEASIBLE, QpStatus.FAILED)


def test_invalid_state_is_reported(small):
    _, tr, states, _ = small
    for cls in (SqpSolver, SqpRtiSolver):
        s = cls("osqp")
        s.setup(tr, {})
        x0 = states[0].copy()
        x0[2] = np.nan
        assert s.solve(x0, None, None).status == Status.INVALID_INPUT


@pytest.mark.parametrize("options, needle", [
    ({"tolerance": 1e-6}, "tolerance"),
    ({"hessian": "bfgs"}, "hessian"),
    ({"max_iter": 0}, "max_iter"),
    ({"armijo": 0.9}, "armijo"),
    ({"fast_path": "yes"}, "fast_path"),
    ({"regularization_start": -1e-5}, "regularization_start"),
    ({"regularization_switch": 0}, "regularization_switch"),
])
def test_bad_options_raise_config_error(small, options, needle):
    _, tr, _, _ = small
    with pytest.raises(ConfigError, match=needle):
        SqpSolver("osqp").setup(tr, options)


def test_names_resolve_through_the_registry():
    for name in ("sqp:osqp", "sqp:clarabel", "sqp-rti:osqp", "sqp-rti:clarabel", "sqp:hpipm",
                 "sqp-rti:hpipm"):
        s = registry.solver(name)
        assert s.name == name
    assert {"osqp", "clarabel", "hpipm"} <= set(SqpSolver.available_variants())


def test_hpipm_row_order_and_bad_settings(small):
    """Initial-value rows go behind the first gap (HPIPM's stage order), every row once;
    the multipliers come back in the transcription's order (equal to OSQP's)."""
    _, tr, states, _ = small
    n_path = (tr.ng - tr.nx * (tr.N + 1)) // tr.N
    order = stage_row_order(tr.N, tr.nx, n_path)
    assert np.array_equal(np.sort(order), np.arange(tr.ng))
    assert np.array_equal(order[tr.nx : 2 * tr.nx], np.arange(tr.nx))
    sols = {}
    for variant in ("osqp", "hpipm"):
        s = SqpSolver(variant)
        s.setup(tr, {**TIGHT[variant], "tol": 1e-8, **QP_ONLY} if variant == "hpipm"
                else {"tol": 1e-8, **QP_ONLY})
        sols[variant] = s.solve(states[1], None, None)
    assert all(sol.status.ok for sol in sols.values())
    lam = {v: sol.multipliers["lam_g"] for v, sol in sols.items()}
    # both solved to KKT 1e-8 (a wrong permutation would be off by ~|λ| ~ 1e-3)
    np.testing.assert_allclose(lam["hpipm"], lam["osqp"], atol=1e-8)
    with pytest.raises(ConfigError, match="HPIPM"):
        SqpSolver("hpipm").setup(tr, {"qp": {"no_such_setting": 1}})


# ------------------------------------------------------------------ slow
SLOW_TIGHT = {
    "osqp": {**TIGHT["osqp"], "max_iter": 500, "acceptable_tol": 1e-11,
             "qp": {"max_iter": 100000, "eps_abs": 1e-10, "eps_rel": 1e-10}},
    "clarabel": {**TIGHT["clarabel"], "max_iter": 500},
    # HPIPM's interior-point QP solutions are accurate to about 1e-9, so the SQP
    # KKT residual stalls near 1e-8 and cannot be certified at 1e-13; its status is
    # judged at 1e-7 (the optimum itself is checked against Ipopt's as for the others)
    "hpipm": {**TIGHT["hpipm"], "max_iter": 150, "acceptable_tol": 1e-7},
}


@pytest.mark.slow
@pytest.mark.parametrize("variant, active_set", [
    ("osqp", True), ("osqp", False), ("clarabel", False), ("hpipm", False)],
    ids=["osqp-active-set", "osqp", "clarabel", "hpipm"])
def test_sqp_reaches_ipopt_optimum_on_20_instances(variant, active_set):
    """20 instances: 4 states from each of the 5 1D scenarios (N = 30).

    Every instance is solved and reported (scenario, status, iterations, KKT,
    cost gap, input gap) before anything is asserted. The input gap is split:
    the last stage's robot velocity (cost ``r_r u⁴/4``, flat at its optimum 0;
    stationarity 1e-13 fixes it only to ~1e-4, for Ipopt's reference as well) is
    reported on its own and checked to 1e-3, every other input to 1e-4.
    """
    rows = []
    for scenario in SCENARIOS:
        prob, tr, states = _instances(scenario, 30, 40, [5, 15, 25, 39])
        flat = list(prob.ocp.input_groups.get("robot_velocity", ()))
        for i, x0 in enumerate(states):
            ref = _ipopt_reference(tr, x0)
            s = SqpSolver(variant)
            s.setup(tr, {**SLOW_TIGHT[variant], "active_set_step": active_set})
            sol = s.solve(x0, None, None)
            gap = np.abs(sol.U - ref["U"])
            flat_gap = float(gap[-1, flat].max()) if flat else 0.0
            gap[-1, flat] = 0.0
            kkt = max(sol.extras.get(k, np.nan) for k in
                      ("kkt_stationarity", "kkt_primal", "kkt_complementarity"))
            rows.append({"scenario": scenario, "instance": i, "status": sol.status.name,
                         "iterations": sol.iterations, "kkt": kkt,
                         "rel_cost": abs(sol.cost - ref["f"]) / abs(ref["f"]),
                         "du": float(gap.max()), "du_flat": flat_gap})
    table = pd.DataFrame(rows)
    print(f"\nSQP ({variant}) vs Ipopt, N = 30:\n" + table.to_string(index=False))
    bad = table[~(table.status.isin(["SUCCESS", "ACCEPTABLE"]) & (table.rel_cost <= 1e-6)
                  & (table.du <= 1e-4) & (table.du_flat <= 1e-3))]
    assert len(table) == 20
    assert bad.empty, "\n" + bad.to_string(index=False)


def test_eigenvalue_floor_cap_is_relaxed_after_the_first_iterations(small):
    """δ is ``regularization_start`` early in a solve, then ``min(regularization, KKT)``."""
    _, tr, _, _ = small
    s = SqpSolver("osqp")
    s.setup(tr, {"regularization": 1e-8, "regularization_start": 1e-5,
                 "regularization_switch": 15, "regularization_min": 1e-14})
    big, tiny = SimpleNamespace(max=1.0), SimpleNamespace(max=1e-9)
    assert s.step.delta(big, 0) == 1e-5 and s.step.delta(tiny, 14) == 1e-5
    assert s.step.delta(big, 15) == 1e-8
    assert s.step.delta(tiny, 15) == 1e-9  # vanishes with the KKT residual
    s.setup(tr, {"regularization": 1e-8, "regularization_start": "none"})
    assert s.step.delta(big, 0) == 1e-8 and s.step.delta(tiny, 0) == 1e-9


def test_full_sqp_allows_more_iterations_than_the_rti_cold_start():
    """Full SQP's iteration limit is 100; SQP-RTI's cold-start SQP keeps 50."""
    assert SqpSolver.parse_options({}).max_iter == 100
    assert SqpRtiSolver.parse_options({}).max_iter == 50
    assert SqpSolver.parse_options({"max_iter": 7}).max_iter == 7
