"""Tests of pure C/GMRES (``cgmres:*-pure``): its pieces against independent truth.

* the cost merit against the augmented NLP of :func:`mpcbench.solvers.cgmres.problem.augmented_ocp`
  (the dummies eliminated by hand, solved by the common transcription), and its
  gradient against finite differences of that NLP's cost;
* the Levenberg–Marquardt step against a dense solve of ``(J + ρ P_u) d = -F`` with ``J``
  from finite differences of ``F`` (the shifted Riccati factors are tested in
  ``tests/test_cgmres.py``);
* a short closed loop with no Ipopt call at all, its cost against Ipopt's.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import ConfigError
from mpcbench.metrics import assisted_metrics, pools_visited
from mpcbench.solvers.cgmres import CgmresSolver
from mpcbench.solvers.cgmres.problem import augmented_ocp
from mpcbench.transcription import Transcription


@pytest.fixture(scope="module")
def problem():
    settings = {"N": 10, "regime": "calm"}
    return registry.formulation("canal", network="1d", settings=settings).build("1S")


@pytest.fixture(scope="module")
def nlp(problem):
    return Transcription(problem.solver_ocp)


def _solver(nlp, variant="single-pure", **opts):
    s = CgmresSolver(variant)
    s.setup(nlp, opts)
    return s


def _interior_inputs(kn, rng):
    lo, hi = kn.ocp.u_lb, kn.ocp.u_ub
    return lo + (hi - lo) * rng.uniform(0.05, 0.95, size=(kn.N, kn.nu))


def _x0(problem):
    return np.array(problem.estimator.reset(problem.plant), dtype=float)


def test_merit_is_the_augmented_cost_and_F_its_gradient(problem, nlp):
    """On the dummies' manifold the merit is the cost of the augmented NLP (dummies
    eliminated in closed form) and ``F``'s ``u`` rows are its gradient (central
    differences of that NLP's cost); ``F``'s ``v``, ``μ`` rows vanish."""
    s = _solver(nlp)
    kn = s.kernel
    x0, p = _x0(problem), kn.ocp.p_default
    U = _interior_inputs(kn, np.random.default_rng(7))
    aug = Transcription(augmented_ocp(kn.ocp, kn.aug), compiled=False)

    def cost(Uz):
        return aug.cost(aug.simulate(x0, Uz, p), Uz, x0, p)

    Ub = kn.condense(np.vstack([U.T, np.zeros((2 * kn.nd, kn.N))]), 0.0)
    assert kn.merit(Ub, x0, p, 0.0) == pytest.approx(cost(U), rel=1e-12)
    st = {"U": Ub, "X": None, "Lam": None, "t": 0.0}
    G = kn.residual_parts(st, x0, p)[4]
    assert np.max(np.abs(G[kn.nu:])) <= 1e-12
    eps = 1e-6
    fd = np.empty_like(U)
    for idx in np.ndindex(U.shape):
        up, dn = U.copy(), U.copy()
        up[idx] += eps
        dn[idx] -= eps
        fd[idx] = (cost(up) - cost(dn)) / (2 * eps)
    np.testing.assert_allclose(G[: kn.nu].T, fd, rtol=1e-5, atol=1e-8)


def test_an_input_a_hair_from_its_bound_is_set_from_its_dummy(problem, nlp):
    """Within ``NEAR`` of a bound ``condense`` keeps the given dummy and puts the input
    on ``c(u, v) = 0``: the ``v``, ``μ`` rows still vanish and the input's ``F`` row is a
    smooth function of the dummy (its derivative that of the ``μ`` term in closed form),
    where ``u_max - u`` alone would resolve ``v`` to a few digits only. Far from the
    bounds the dummy follows the input as before."""
    from mpcbench.solvers.cgmres.continuation import NEAR

    s = _solver(nlp)
    kn = s.kernel
    x0, p, t = _x0(problem), kn.ocp.p_default, 0.0
    U = _interior_inputs(kn, np.random.default_rng(5))
    Ub = kn.condense(np.vstack([U.T, np.zeros((2 * kn.nd, kn.N))]), t)
    j = list(kn.aug.bounded_u)[0]
    lo, hi = kn.ocp.u_lb[j], kn.ocp.u_ub[j]
    width = hi - lo
    far = Ub.copy()
    far[kn.nu, 1] = 0.5 * far[kn.nu, 1]  # a dummy off its manifold, far from a bound
    assert kn.condense(far, t)[kn.nu, 1] == Ub[kn.nu, 1]

    def pushed(v):
        W = Ub.copy()
        W[j, 0], W[kn.nu, 0] = hi - 1e-13 * width, v
        return kn.condense(W, t)

    v = 1e-6 * width  # gap v²/width = 1e-12 of the range
    W = pushed(v)
    assert W[kn.nu, 0] == v and hi - W[j, 0] < NEAR * width
    assert (W[j, 0] - lo) * (hi - W[j, 0]) == pytest.approx(v**2, rel=1e-3)
    G = kn.residual_parts({"U": W, "X": None, "Lam": None, "t": t}, x0, p)[4]
    assert np.max(np.abs(G[kn.nu:])) <= 1e-10
    h = 1e-6
    Gp, Gm = (kn.residual_parts({"U": pushed(v * (1 + e)), "X": None, "Lam": None, "t": t},
                                x0, p)[4][j, 0] for e in (h, -h))
    mu_term = -kn.dtau(t) * kn.opts.r_v * (2 * W[j, 0] - lo - hi) / (2 * v**2)
    assert (Gp - Gm) / (2 * h * v) == pytest.approx(mu_term, rel=1e-3)


@pytest.mark.parametrize(("variant", "products"), [("single-pure", "exact"),
                                                   ("multiple-pure", "exact"),
                                                   ("single-pure", "difference")])
def test_levenberg_marquardt_update_solves_the_shifted_system(problem, nlp, variant, products):
    """The compiled update with ``ρ > 0`` and ``ẋ`` off returns ``U̇`` with
    ``(J + ρ P_u) U̇ = -ζ F`` (``J`` by central differences of the single-shooting ``F``,
    solved densely), with exact and with forward-difference GMRES products."""
    s = _solver(nlp, variant, k=5, products=products)
    kn = s.kernel
    x0, p, rho = _x0(problem), kn.ocp.p_default, 0.05
    U = _interior_inputs(kn, np.random.default_rng(11))
    st = kn.state_from(U, x0, p)
    out = kn.update(st, x0, p, kn.zeta, kn.Dt, 0.0, 0.0, rho)
    if variant.startswith("multiple"):  # at the rollout E = R = 0: the same system
        assert out["F_norm"] == pytest.approx(kn.residual(st, x0, p)[0], rel=1e-12)

    def F(z):
        return np.asarray(kn.rollout_fn(z.reshape(kn.nb, kn.N, order="F"), x0, p,
                                       kn.ocp.dt)[0]).reshape(-1, order="F")

    z0, n, eps = st["U"].reshape(-1, order="F"), st["U"].size, 1e-6
    J = np.column_stack([(F(z0 + eps * e) - F(z0 - eps * e)) / (2 * eps) for e in np.eye(n)])
    Pu = np.diag((np.arange(n) % kn.nb < kn.nu).astype(float))
    d = np.linalg.solve(J + rho * Pu, -kn.zeta * F(z0))
    np.testing.assert_allclose(out["Udot"].reshape(-1, order="F"), d, rtol=0,
                               atol=1e-5 * np.max(np.abs(d)))


def test_pure_closed_loop_needs_no_other_solver(problem, nlp):
    """60 s of closed loop by Newton–GMRES alone: no Ipopt call (assisted count 0), every
    step's ‖F‖ ≤ 1e-1, no fallback, and a closed-loop cost within 5 % of Ipopt's."""
    s = _solver(nlp)
    s.initialiser.ipopt_plan = None  # any Ipopt call would raise
    trace = run_closed_loop(problem, s, nlp, seed=0, steps=60)
    assert assisted_metrics(trace)["assisted_steps"] == 0
    assert "extra_assisted" not in trace
    F = trace["extra_F_norm"].to_numpy()
    assert np.all(np.isfinite(F)) and F.max() <= 1e-1 and np.median(F) <= 1e-3
    assert not trace["fallback"].any()
    ipopt = registry.solver("casadi:ipopt")
    ipopt.setup(nlp, {})
    ref = run_closed_loop(problem, ipopt, nlp, seed=0, steps=60)
    assert trace["stage_cost"].sum() <= 1.05 * ref["stage_cost"].sum()


def test_predictor_substeps_keep_F_bounded(problem, nlp):
    """Ohtsuka's predictor with two updates per sampling period stays on track here."""
    s = _solver(nlp, "single", mode="predictor", substeps=2)
    trace = run_closed_loop(problem, s, nlp, seed=0, steps=40)
    F = trace["extra_F_norm"].to_numpy()
    assert np.all(np.isfinite(F)) and F.max() <= 0.3
    assert (trace["extra_updates"] == 2).all()


def test_pure_variants_and_option_errors(nlp):
    for variant in ("single-pure", "multiple-pure"):
        assert registry.solver(f"cgmres:{variant}").name == f"cgmres:{variant}"
    s = _solver(nlp, newton_iter=40)
    assert (s.opts.preset, s.opts.init, s.opts.reinit_tol) == ("pure", "newton", None)
    assert s.opts.newton_iter == 40  # an option given beside the preset wins
    assert _solver(nlp, "single", preset="pure").opts.merit == "cost"
    assert _solver(nlp, "single").opts.init == "ipopt"  # the assisted default
    cases = [({"merit": "cost"}, "merit"), ({"boundary_rule": "clip"}, "boundary_rule"),
             ({"preset": "fast"}, "preset"), ({"lm_shift": -1.0}, "lm_shift"),
             ({"lm_max": 0.0}, "lm_max"), ({"substeps": 0}, "substeps"),
             ({"saturation": "smooth"}, "saturation"),
             ({"preset": "pure", "saturation": "dummy"}, "merit")]
    for opts, field in cases:
        with pytest.raises(ConfigError, match=f"option '{field}'"):
            CgmresSolver("single").setup(nlp, opts)


#: the goals of pure C/GMRES over a 2000 s run (docs/cgmres.md has the measured values)
F_MEDIAN_GOAL, F_MAX_GOAL = 1e-3, 1e-1


@pytest.mark.slow
def test_long_pure_closed_loop_1S():
    """2000 s on 1D ``1S`` (N = 30, binding regime): no Ipopt, ‖F‖ at the goals, the
    pools Ipopt visits visited, the closed-loop cost within 5 % of Ipopt's."""
    problem = registry.formulation("canal", network="1d").build("1S")
    nlp = Transcription(problem.solver_ocp)
    s = _solver(nlp)
    trace = run_closed_loop(problem, s, nlp, seed=0)
    F = trace["extra_F_norm"].to_numpy()
    assert len(trace) == problem.steps and np.all(np.isfinite(F))
    assert np.median(F) <= F_MEDIAN_GOAL and F.max() <= F_MAX_GOAL
    assert assisted_metrics(trace)["assisted_steps"] == 0 and not trace["fallback"].any()
    ipopt = registry.solver("casadi:ipopt")
    ipopt.setup(nlp, {})
    ref = run_closed_loop(problem, ipopt, nlp, seed=0)
    assert trace["stage_cost"].sum() <= 1.05 * ref["stage_cost"].sum()
    points = np.asarray(problem.info["map"]["points"], dtype=float)
    names = problem.ocp.state_names
    seen = pools_visited(problem.metrics, trace, names, points, 1.0)
    seen_ref = pools_visited(problem.metrics, ref, names, points, 1.0)
    assert sum(seen) >= sum(seen_ref)


def test_the_pure_corrector_holds_a_hard_pushed_gate_without_diverging():
    """2D ``1SA``, binding regime, seed 3: at t = 83 s the line search needs a
    Levenberg–Marquardt shift above 1e4, and at t = 92–94 s a gate pushed with a
    gradient of several hundred sits 2e-14 below its bound, where the flow alone does
    not resolve ``F`` (``docs/cgmres.md``). Before ``lm_max = 1e6`` and the dummy-based
    condensation near the bounds this run diverged from step 83 (with ``lm_max = 1e4``
    from step 94) and never recovered."""
    problem = registry.formulation("canal", network="2d",
                                   settings={"regime": "binding"}).build("1SA")
    nlp = Transcription(problem.solver_ocp)
    trace = run_closed_loop(problem, _solver(nlp), nlp, seed=3, steps=100)
    F = trace["extra_F_norm"].to_numpy()
    assert set(trace["status"].astype(str)) == {"success"}
    assert F.max() <= F_MAX_GOAL and np.median(F) <= F_MEDIAN_GOAL
    assert assisted_metrics(trace)["assisted_steps"] == 0
