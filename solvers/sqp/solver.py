"""SQP and SQP-RTI on the common multiple-shooting NLP.

**Full SQP** (``sqp:<qp solver>``). From the shifted guess ``w`` (initial state
set to ``x̂_0``) and the shifted multipliers, repeat:

1. *linearise*: ``f, g, ∇f, J_g`` at ``w``; stop when the KKT residual
   (:mod:`mpcbench.kkt`) is ``<= tol``;
2. *QP build*: ``P`` = exact Lagrangian Hessian (or objective Hessian for
   Gauss–Newton) made positive semidefinite by the sparsity-preserving Riccati
   convexification (:mod:`solvers.sqp.riccati`, exact where the reduced Hessian is
   positive definite; the equality multipliers are mapped back after the QP) or
   block by block (:mod:`solvers.sqp.hessian`);
3. *QP solve* (:mod:`solvers.sqp.qp`) for the step ``d`` and multipliers ``λ_QP``;
4. *globalise*: backtracking line search on the ℓ1 merit function
   ``φ(w) = f(w) + ν ‖c(w)‖₁`` (``c`` the constraint violations, ``ν`` kept at
   ``(1 + margin) ‖λ_QP‖_∞``) with the Armijo condition
   ``φ(w + αd) <= φ(w) + η α (∇fᵀd − ν ‖c(w)‖₁)``; then
   ``w ← w + αd``, ``λ ← λ + α (λ_QP − λ)``.

**SQP-RTI** (``sqp-rti:<qp solver>``, Diehl's real-time iteration): one QP per
control step, split in a *preparation* phase that needs no measurement —
linearise at the shifted guess, build the QP — and a *feedback* phase — insert
the measured state ``x̂_0`` into the initial-value constraint ``x_0 − x̂_0 = 0``
(the only place the state enters: gradient, Jacobian and Hessian do not depend on
it), solve the QP, take the full step. Both phases are timed
(``t_preparation``, ``t_feedback``); with OSQP the QP matrices are loaded (and
factorised) in the preparation phase, so the feedback only updates the bounds.
A cold start runs the full SQP once (``rti_initial_sqp``).

**After a failed solve** (iteration limit, QP failure) neither variant starts
over cold: the next solve keeps the multipliers the failed one started from
(shifted once more, like the closed loop's guess), and where the closed loop has
no plan to offer (no solve has succeeded yet) it continues from the failed
solve's last iterate. So an unconverged cold start spends its iterations over
several steps instead of repeating them, and SQP-RTI keeps iterating in real
time instead of falling back to the cold full SQP step after step.

Extras per solve: ``t_linearize``, ``t_qp_build``, ``t_qp_solve``,
``t_globalize``, ``t_total`` (s), ``qp_iterations`` (summed over the QPs),
``kkt_*`` residuals and ``qp_failures``.
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

import numpy as np

from mpcbench.errors import ConfigError, SolverUnavailableError
from mpcbench.kkt import KktResidual, kkt_from_arrays
from mpcbench.solution import Solution, Status
from mpcbench.transcription import Transcription
from solvers.sqp.active_set import RiccatiActiveSet
from solvers.sqp.evaluator import Linearization, NlpEvaluator
from solvers.sqp.hessian import BlockConvexifier
from solvers.sqp.hpipm import HpipmBackend, hpipm_available
from solvers.sqp.options import SqpOptions
from solvers.sqp.qp import (
    ClarabelFastBackend,
    FallbackQpBackend,
    OsqpFastBackend,
    QpData,
    QpResult,
    QpsolversBackend,
    QpStatus,
    QpStructure,
    preset_settings,
)
from solvers.sqp.riccati import RiccatiConvexifier, StructureError

QP_STATUS = {
    QpStatus.MAX_ITER: Status.NUMERICAL_ERROR,
    QpStatus.INFEASIBLE: Status.INFEASIBLE,
    QpStatus.FAILED: Status.NUMERICAL_ERROR,
}

TIMERS = ("t_linearize", "t_qp_build", "t_qp_solve", "t_globalize")


def _qpsolvers_available() -> list[str]:
    """QP solvers reachable here: qpsolvers' and HPIPM (through CasADi's ``conic``)."""
    try:
        import qpsolvers
        names = list(qpsolvers.available_solvers)
    except ImportError:
        names = []
    return names + (["hpipm"] if hpipm_available() else [])


class SqpSolver:
    """Full SQP with QP subproblems solved by a ``qpsolvers`` solver (see module doc)."""

    family = "sqp"
    #: ``highs`` is not offered: HiGHS' QP solver (through qpsolvers 4.13, HiGHS
    #: 1.16) returns no solution already on the first convexified QP of the canal
    #: (an empty failure status, with either convexification)
    #: ``hpipm`` goes through CasADi's ``conic`` interface (:mod:`solvers.sqp.hpipm`),
    #: the others through qpsolvers
    variants = ("osqp", "clarabel", "piqp", "proxqp", "daqp", "hpipm")
    description = ("SQP (convexified exact Hessian, l1-merit line search) with qpsolvers "
                   "or HPIPM QPs")

    def __init__(self, variant: str = "osqp"):
        if variant not in self.variants:
            raise ConfigError(f"unknown QP solver {variant!r} for {self.family}; use one of "
                              + ", ".join(self.variants))
        if variant not in _qpsolvers_available():
            raise SolverUnavailableError(
                f"{self.family}:{variant} needs the QP solver {variant!r}, which is not "
                f"installed here; available: {', '.join(self.available_variants())}")
        self.variant = variant
        self.name = f"{self.family}:{variant}"
        self._last: dict[str, np.ndarray] | None = None
        self._resume: dict[str, np.ndarray] | None = None
        self._start_lams: dict[str, np.ndarray] | None = None

    @classmethod
    def available_variants(cls) -> list[str]:
        have = set(_qpsolvers_available())
        return [v for v in cls.variants if v in have]

    # ----------------------------------------------------------------- setup
    #: option defaults of this family (on top of :class:`SqpOptions`)
    family_defaults: dict[str, Any] = {}

    def setup(self, transcription: Transcription, options: dict[str, Any] | None = None) -> None:
        self.opts = SqpOptions.from_dict({**self.family_defaults, **(options or {})},
                                         self.name)
        self.nlp = nlp = transcription
        self.ev = NlpEvaluator(nlp)
        self.riccati: RiccatiConvexifier | None = None
        #: path inequalities per stage (layout of the transcription)
        self.n_path = n_path = (nlp.ng - nlp.nx * (nlp.N + 1)) // nlp.N
        if self.opts.convexify == "riccati":
            with contextlib.suppress(StructureError):  # not stage-wise: block clipping
                self.riccati = RiccatiConvexifier(
                    nlp.N, nlp.nx, nlp.nu, n_path, self.ev.hess_sparsity,
                    nlp.functions["jac_g"].sparsity_out(0))
        self.conv = (self.riccati if self.riccati is not None else
                     BlockConvexifier(self.ev.hess_sparsity,
                                      "clip" if self.opts.convexify == "riccati"
                                      else self.opts.convexify, self.opts.regularization))
        j_idx, j_ptr, _ = self.ev.jac_pattern
        self.structure = QpStructure(nlp.n_w, nlp.ng, self.conv.P_indices, self.conv.P_indptr,
                                     j_idx, j_ptr)
        self.active_set: RiccatiActiveSet | None = None
        if self.riccati is not None and self.opts.active_set_step and self.family == "sqp":
            self.active_set = RiccatiActiveSet(self.riccati, nlp.lbw, nlp.ubw, n_path)
        self.qp_backend = self._make_backend()
        if isinstance(self.qp_backend, OsqpFastBackend | HpipmBackend | FallbackQpBackend):
            self.qp_backend.accept_max_iter = (self.family == "sqp" and self.opts.accept_inexact_qp
                                               and self.opts.globalization == "merit")
        self._last = None

    def _make_backend(self):
        primary = self._qp_backend_for(self.variant, dict(self.opts.qp))
        second = self.opts.qp_fallback
        if second is None or second == self.variant:
            return primary
        if second not in _qpsolvers_available():
            raise ConfigError(f"{self.name}: qp_fallback {second!r} is not installed; "
                              f"available: {', '.join(_qpsolvers_available())}")
        return FallbackQpBackend(primary, self._qp_backend_for(second, {}))

    def _qp_backend_for(self, solver: str, user: dict[str, Any]):
        """The QP backend of ``solver`` with the preset's settings and ``user``'s on top."""
        opts, s, nlp = self.opts, self.structure, self.nlp
        qp = {**preset_settings(opts.preset, self.family, solver), **user}
        if solver == "hpipm":  # always on the fixed patterns (no qpsolvers path)
            return HpipmBackend(s, qp, nlp.N, nlp.nx, nlp.nu, self.n_path)
        if opts.fast_path and solver == "osqp":
            return OsqpFastBackend(s, qp)
        if opts.fast_path and solver == "clarabel":
            return ClarabelFastBackend(s, qp, nlp.lbg, nlp.ubg, nlp.lbw, nlp.ubw)
        return QpsolversBackend(solver, s, qp)

    def reset(self) -> None:
        """Forget every run-specific state: multipliers and the QP solver's workspace.

        OSQP's and Clarabel's solver objects keep iterates, step sizes and
        factorisations between calls; a run that reused them would depend on the
        runs before it (``tests/test_reset.py``).
        """
        self._last = self._resume = self._start_lams = None
        self.qp_backend.reset()
        if self.active_set is not None:
            self.active_set.reset()

    # ----------------------------------------------------------------- pieces
    def _start(self, x0: np.ndarray, guess: Solution | None, set_x0: bool
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Primal start (inside the bounds) and shifted multipliers; ``True`` if warm.

        Without a guess, the last iterate of a failed solve (if any) is the start.
        """
        nlp = self.nlp
        last = self._last
        if guess is None and self._resume is not None:
            w = nlp.shift_w(self._resume["w"])
            last = self._resume
        else:
            g = guess if guess is not None else nlp.initial_guess(x0)
            w = nlp.pack(g.X, g.U)
        w = np.clip(w, nlp.lbw, nlp.ubw)
        if set_x0:
            w[: nlp.nx] = x0
        warm = self.opts.warm_start and last is not None and (
            guess is not None or last is self._resume)
        if warm:
            lam_g = nlp.shift_lam_g(last["lam_g"])
            lam_w = nlp.shift_w(last["lam_w"])
            self._start_lams = {"lam_g": lam_g, "lam_w": lam_w}
        else:
            lam_g, lam_w = np.zeros(nlp.ng), np.zeros(nlp.n_w)
            self._start_lams = None
        return w, lam_g, lam_w, warm

    def _kkt(self, w: np.ndarray, lin: Linearization, lam_g: np.ndarray,
             lam_w: np.ndarray) -> KktResidual:
        nlp = self.nlp
        return kkt_from_arrays(w, lin.g, lin.grad_f, self.ev.jac_view(lin.jac_nz), lam_g,
                               lam_w, nlp.lbg, nlp.ubg, nlp.lbw, nlp.ubw)

    def _active(self, w: np.ndarray, lam_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Variables predicted at a bound (multiplier of the right sign, at the bound)."""
        nlp, o = self.nlp, self.opts
        up = (lam_w > o.active_multiplier) & (nlp.ubw - w <= o.active_distance)
        lo = (lam_w < -o.active_multiplier) & (w - nlp.lbw <= o.active_distance)
        idx = np.flatnonzero(up | lo)
        dbar = np.where(up[idx], nlp.ubw[idx], nlp.lbw[idx]) - w[idx]
        return idx, dbar

    def _hessian(self, w: np.ndarray, par: np.ndarray, lam_g: np.ndarray) -> np.ndarray:
        lam = lam_g if self.opts.hessian == "exact" else np.zeros_like(lam_g)
        return self.ev.hessian_nz(w, par, 1.0, lam)

    def _qp(self, w: np.ndarray, par: np.ndarray, lin: Linearization,
            lam_g: np.ndarray, delta: float | None = None,
            lam_w: np.ndarray | None = None, hess: np.ndarray | None = None) -> QpData:
        nlp, o = self.nlp, self.opts
        if hess is None:
            hess = self._hessian(w, par, lam_g)
        q = lin.grad_f
        self._act = None
        if self.riccati is not None:
            delta = o.regularization if delta is None else delta
            act = dbar = None
            if o.active_curvature > 0 and lam_w is not None:
                act, dbar = self._active(w, lam_w)
                self._act = (act, dbar)
            Px, dq = self.riccati.transform(hess, lin.jac_nz, -lin.g[self.riccati.dyn_rows],
                                            delta, act, dbar, o.active_curvature)
            q = q + dq
        else:
            Px = self.conv.convexify(hess)
        return QpData(Px=Px, q=q, Ax=lin.jac_nz, lg=nlp.lbg - lin.g,
                      ug=nlp.ubg - lin.g, lb=nlp.lbw - w, ub=nlp.ubw - w)

    def _active_set_step(self, w: np.ndarray, lin: Linearization, hess: np.ndarray,
                         lam_g: np.ndarray, lam_w: np.ndarray, delta: float,
                         kkt: KktResidual) -> QpResult | None:
        """The QP's solution by a Riccati sweep on the guessed active set, if it passes.

        See :mod:`solvers.sqp.active_set`; ``None`` sends the QP to the QP solver.
        The KKT test of the QP runs at ``min(1e-9, 1e-3 · KKT residual)``, so the
        step is exact relative to the accuracy the SQP still needs.
        """
        if self.active_set is None:
            return None
        nlp, o = self.nlp, self.opts
        t0 = time.perf_counter()
        row_values = None
        if self.n_path:
            def row_values(d: np.ndarray) -> np.ndarray:
                return self.ev.jac_view(lin.jac_nz) @ d
        step = self.active_set.solve(
            hess, lin.jac_nz, lin.grad_f, lin.g, nlp.lbg - lin.g, nlp.ubg - lin.g,
            nlp.lbw - w, nlp.ubw - w, w, lam_w, lam_g, delta, o.active_distance,
            o.active_multiplier, min(1e-9, 1e-3 * kkt.max), row_values)
        if step.d is None:
            return None
        return QpResult(step.d, step.lam_g, step.lam_w, QpStatus.SOLVED, step.sweeps,
                        t_solve=time.perf_counter() - t0, info={"active_set": 1.0})

    def _recover(self, res) -> None:
        """Multipliers of the original QP (the Riccati convexification shifts them)."""
        if self.riccati is not None and res.status.usable:
            res.lam_g = self.riccati.recover(res.lam_g, res.d)
            if self._act is not None:
                res.lam_w = self.riccati.recover_bounds(res.lam_w, res.d, *self._act,
                                                        self.opts.active_curvature)

    def _delta(self, kkt: KktResidual, iteration: int) -> float:
        """Eigenvalue floor: vanishes with the KKT residual (option ``adaptive_regularization``).

        In a solve's first ``regularization_switch`` iterations it is
        ``regularization_start`` (not tied to the KKT residual: a warm start's small
        residual would otherwise bring back the slow floor).
        """
        o = self.opts
        if not o.adaptive_regularization:
            return o.regularization
        if o.regularization_start is not None and iteration < o.regularization_switch:
            return o.regularization_start
        return max(o.regularization_min, min(o.regularization, kkt.max))

    def _violation(self, g: np.ndarray) -> float:
        nlp = self.nlp
        return float(np.sum(np.maximum(nlp.lbg - g, 0.0)) + np.sum(np.maximum(g - nlp.ubg, 0.0)))

    def _line_search(self, w: np.ndarray, par: np.ndarray, lin: Linearization, d: np.ndarray,
                     nu: float, exact: bool = True) -> tuple[float, bool]:
        """Armijo backtracking on the ℓ1 merit function; ``(α, success)``.

        A step that is not a descent direction is taken in full when its QP was
        solved (a point near a solution), and otherwise (an inexact QP) only where
        it does not increase the merit function.
        """
        o = self.opts
        phi0 = lin.f + nu * self._violation(lin.g)
        slope = float(lin.grad_f @ d) - nu * self._violation(lin.g)
        # non-monotone (watchdog-style) reference: the largest merit value of the
        # last ``nonmonotone`` iterates, which lets full steps through where the
        # monotone test would cut them (Maratos effect of the nonlinear dynamics)
        self._merit_hist.append(phi0)
        phi_ref = max(self._merit_hist[-o.nonmonotone:]) if o.nonmonotone > 1 else phi0
        if slope >= 0:
            if exact:
                return 1.0, True
            slope = 0.0
        alpha = 1.0
        nlp = self.nlp
        while alpha >= o.min_step:
            wt = np.clip(w + alpha * d, nlp.lbw, nlp.ubw)
            phi = self.ev.objective(wt, par) + nu * self._violation(self.ev.constraints(wt, par))
            if np.isfinite(phi) and phi <= phi_ref + o.armijo * alpha * slope + 1e-14 * abs(phi0):
                return alpha, True
            alpha *= o.backtrack
        return alpha, False

    def _solution(self, w, lam_g, lam_w, status, iters, t0, timers, extras, cost=None):
        nlp = self.nlp
        X, U = nlp.unpack(w)
        finite = bool(np.all(np.isfinite(w)) and np.all(np.isfinite(lam_g))
                      and np.all(np.isfinite(lam_w)))
        if status.ok and finite:
            self._last = {"lam_g": lam_g.copy(), "lam_w": lam_w.copy()}
            self._resume = None
        else:  # keep going from here next time, never from scratch (module docstring)
            self._last = self._start_lams
            self._resume = ({"w": w.copy(), "lam_g": lam_g.copy(), "lam_w": lam_w.copy()}
                            if finite else None)
        total = time.perf_counter() - t0
        extras = {**timers, **extras, "t_total": total}
        return Solution(X=X, U=U, status=status, iterations=iters, solve_time=total,
                        cost=float("nan") if cost is None else float(cost),
                        multipliers={"lam_g": lam_g, "lam_x": lam_w}, extras=extras)

    def _invalid(self, x0: np.ndarray, t0: float) -> Solution | None:
        if np.all(np.isfinite(x0)) and x0.size == self.nlp.nx:
            return None
        nlp = self.nlp
        X = np.tile(np.nan_to_num(x0.reshape(-1)[: nlp.nx]) if x0.size == nlp.nx
                    else np.zeros(nlp.nx), (nlp.N + 1, 1))
        return Solution(X=X, U=np.zeros((nlp.N, nlp.nu)), status=Status.INVALID_INPUT,
                        solve_time=time.perf_counter() - t0,
                        extras={"message": f"initial state must be {nlp.nx} finite numbers"})

    # ----------------------------------------------------------------- solve
    def solve(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None) -> Solution:
        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        bad = self._invalid(x0, t0)
        if bad is not None:
            return bad
        w, lam_g, lam_w, _ = self._start(x0, guess, set_x0=True)
        return self._sqp(w, lam_g, lam_w, self.nlp.param_vector(x0, p), t0)

    def _sqp(self, w: np.ndarray, lam_g: np.ndarray, lam_w: np.ndarray, par: np.ndarray,
             t0: float) -> Solution:
        o, nlp, ev = self.opts, self.nlp, self.ev
        timers = dict.fromkeys(TIMERS, 0.0)
        qp_iters, nu, it, kkt, active_set_steps = 0, 0.0, 0, None, 0
        status, cost = Status.MAX_ITER, float("nan")
        lin = None
        d_prev = None
        self._merit_hist: list[float] = []
        message = ""
        while True:
            ta = time.perf_counter()
            try:
                lin = ev.linearize(w, par)
                kkt = self._kkt(w, lin, lam_g, lam_w)
            except RuntimeError:  # evaluation error inside CasADi
                status = Status.NUMERICAL_ERROR
                break
            timers["t_linearize"] += time.perf_counter() - ta
            cost = lin.f
            if not np.isfinite(kkt.max):
                status = Status.NUMERICAL_ERROR
                break
            if kkt.max <= o.tol:
                status = Status.SUCCESS
                break
            out_of_time = o.time_limit is not None and time.perf_counter() - t0 > o.time_limit
            if it >= o.max_iter or out_of_time:
                fail = Status.TIME_LIMIT if out_of_time else Status.MAX_ITER
                status = Status.ACCEPTABLE if kkt.max <= o.acceptable_tol else fail
                break
            tb = time.perf_counter()
            delta = self._delta(kkt, it)
            hess = self._hessian(w, par, lam_g)
            res = self._active_set_step(w, lin, hess, lam_g, lam_w, delta, kkt)
            if res is None:  # the QP solver
                qp = self._qp(w, par, lin, lam_g, delta, lam_w, hess)
                t_hess = time.perf_counter() - tb
                res = self.qp_backend.solve(qp, d_prev, lam_g if o.warm_start else None,
                                            lam_w if o.warm_start else None)
                self._recover(res)
                res.t_build += t_hess
            else:
                active_set_steps += 1
            timers["t_qp_build"] += res.t_build
            timers["t_qp_solve"] += res.t_solve
            qp_iters += res.iterations
            it += 1
            if not res.status.usable:
                status = (Status.ACCEPTABLE if kkt.max <= o.acceptable_tol
                          else QP_STATUS[res.status])
                message = f"QP {res.status.value}: {res.message}"
                break
            tc = time.perf_counter()
            alpha, ok = 1.0, True
            if o.globalization == "merit":
                need = (1.0 + o.penalty_margin) * float(np.max(np.abs(res.lam_g), initial=0.0))
                nu = max(need, 0.5 * (nu + need)) if o.penalty_update == "powell" \
                    else max(nu, need)
                alpha, ok = self._line_search(w, par, lin, res.d, nu,
                                              res.status == QpStatus.SOLVED)
            timers["t_globalize"] += time.perf_counter() - tc
            if not ok:
                status = Status.ACCEPTABLE if kkt.max <= o.acceptable_tol else Status.DIVERGED
                message = "line search failed"
                break
            w = np.clip(w + alpha * res.d, nlp.lbw, nlp.ubw)
            lam_g = lam_g + alpha * (res.lam_g - lam_g)
            lam_w = lam_w + alpha * (res.lam_w - lam_w)
            d_prev = None
        extras: dict[str, float] = {"qp_iterations": float(qp_iters), "penalty": nu,
                                    "active_set_steps": float(active_set_steps)}
        if kkt is not None:
            extras.update(kkt.as_dict())
        if message:
            extras["message"] = message  # type: ignore[assignment]
        return self._solution(w, lam_g, lam_w, status, it, t0, timers, extras, cost)


class SqpRtiSolver(SqpSolver):
    """SQP real-time iteration: one QP per control step (see module docstring)."""

    family = "sqp-rti"
    description = ("SQP real-time iteration (one convexified QP per step) with qpsolvers "
                   "or HPIPM QPs")
    #: block-wise clipping: one undamped step per sample, so the more conservative
    #: curvature (no line search to catch an over-long exact-Newton step along the
    #: flat robot-effort direction) and the cheaper preparation
    family_defaults = {"convexify": "clip", "qp_fallback": "clarabel"}

    def solve(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None) -> Solution:
        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        bad = self._invalid(x0, t0)
        if bad is not None:
            return bad
        nlp, ev, o = self.nlp, self.ev, self.opts
        w, lam_g, lam_w, warm = self._start(x0, guess, set_x0=False)
        if not warm and o.rti_initial_sqp:
            w[: nlp.nx] = x0
            sol = self._sqp(w, lam_g, lam_w, nlp.param_vector(x0, p), t0)
            sol.extras["rti_initial_sqp"] = 1.0
            return sol
        timers = dict.fromkeys(TIMERS, 0.0)
        # ---- preparation: linearise at the shifted guess, with x̂_0 := its own x_0
        ta = time.perf_counter()
        par = nlp.param_vector(w[: nlp.nx], p)
        try:
            lin = ev.linearize(w, par)
        except RuntimeError:
            return self._solution(w, lam_g, lam_w, Status.NUMERICAL_ERROR, 0, t0, timers, {})
        tb = time.perf_counter()
        qp = self._qp(w, par, lin, lam_g, None, lam_w)
        t_load = 0.0
        if hasattr(self.qp_backend, "prepare"):  # OSQP: matrices (and factorisation) now
            t_load = self.qp_backend.prepare(qp)
        tc = time.perf_counter()
        timers["t_linearize"] = tb - ta
        timers["t_qp_build"] = tc - tb - t_load
        timers["t_qp_solve"] = t_load
        # ---- feedback: the measured state enters the initial-value rows only
        delta0 = x0 - w[: nlp.nx]
        qp.lg = qp.lg.copy()
        qp.ug = qp.ug.copy()
        qp.lg[: nlp.nx] += delta0
        qp.ug[: nlp.nx] += delta0
        res = self.qp_backend.solve(qp, None, lam_g if o.warm_start else None,
                                    lam_w if o.warm_start else None)
        self._recover(res)
        td = time.perf_counter()
        timers["t_qp_build"] += res.t_build
        timers["t_qp_solve"] += res.t_solve
        extras = {"qp_iterations": float(res.iterations), "t_preparation": tc - ta,
                  "t_feedback": td - tc, "qp_fallbacks": res.info.get("fallback", 0.0)}
        if extras["qp_fallbacks"]:  # the fallback QP solver made this step's plan
            extras.update(assisted=1.0, assisted_time=res.info.get("fallback_time", 0.0))
        if not res.status.usable:
            extras["message"] = f"QP {res.status.value}: {res.message}"  # type: ignore
            return self._solution(w, lam_g, lam_w, QP_STATUS[res.status], 1, t0, timers,
                                  extras)
        w = np.clip(w + res.d, nlp.lbw, nlp.ubw)
        lam_g, lam_w = res.lam_g, res.lam_w
        par = nlp.param_vector(x0, p)
        cost = ev.objective(w, par)
        sol = self._solution(w, lam_g, lam_w, Status.SUCCESS, 1, t0, timers, extras, cost)
        if o.report_kkt:
            lin = ev.linearize(w, par)
            sol.extras.update(self._kkt(w, lin, lam_g, lam_w).as_dict())
        return sol
