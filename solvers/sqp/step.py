"""The QP step of the SQP backends: convexified QP at a linearisation, and its solution.

At an iterate ``w`` with multipliers ``(λ_g, λ_w)``, :class:`QpStep` builds the QP
``min ½ dᵀPd + qᵀd`` s.t. the linearised constraints and bounds, where ``P`` is the
exact Lagrangian Hessian (or the objective's, for Gauss–Newton) made positive
semidefinite by the sparsity-preserving Riccati convexification
(:mod:`mpcbench.solvers.sqp.riccati`; exact where the reduced Hessian is positive definite,
the equality multipliers mapped back after the QP) or block by block
(:mod:`mpcbench.solvers.sqp.hessian`), and solves it: first by one Riccati sweep on the
guessed active set (:mod:`mpcbench.solvers.sqp.active_set`, full SQP), otherwise by the QP
solver of the variant (:mod:`mpcbench.solvers.sqp.qp`, :mod:`mpcbench.solvers.sqp.hpipm`), with an
optional second QP solver behind it.
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

import numpy as np

from mpcbench.errors import ConfigError
from mpcbench.kkt import KktResidual
from mpcbench.solvers.sqp.active_set import RiccatiActiveSet
from mpcbench.solvers.sqp.compiled import (
    CompiledPreparation,
    compiled_preparation,
    compiled_riccati,
)
from mpcbench.solvers.sqp.evaluator import Linearization, NlpEvaluator
from mpcbench.solvers.sqp.hessian import BlockConvexifier
from mpcbench.solvers.sqp.hpipm import HpipmBackend, hpipm_available
from mpcbench.solvers.sqp.options import SqpOptions
from mpcbench.solvers.sqp.qp import (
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
from mpcbench.solvers.sqp.riccati import RiccatiConvexifier, StructureError
from mpcbench.transcription import Transcription


def qp_solvers_available() -> list[str]:
    """QP solvers reachable here: qpsolvers' and HPIPM (through CasADi's ``conic``)."""
    try:
        import qpsolvers
        names = list(qpsolvers.available_solvers)
    except ImportError:
        names = []
    return names + (["hpipm"] if hpipm_available() else [])


class QpStep:
    """Builds and solves the SQP's QP subproblems on one transcription.

    ``family`` is ``"sqp"`` or ``"sqp-rti"`` (the QP settings preset and the
    active-set step depend on it), ``solver`` the QP solver, ``name`` the backend's
    name (for messages).
    """

    def __init__(self, nlp: Transcription, ev: NlpEvaluator, opts: SqpOptions, family: str,
                 solver: str, name: str):
        self.nlp, self.ev, self.opts, self.family, self.name = nlp, ev, opts, family, name
        self.riccati: RiccatiConvexifier | None = None
        #: path inequalities per stage (layout of the transcription)
        self.n_path = n_path = (nlp.ng - nlp.nx * (nlp.N + 1)) // nlp.N
        if opts.convexify == "riccati":
            with contextlib.suppress(StructureError):  # not stage-wise: block clipping
                self.riccati = RiccatiConvexifier(
                    nlp.N, nlp.nx, nlp.nu, n_path, ev.hess_sparsity,
                    nlp.functions["jac_g"].sparsity_out(0))
        self.conv = (self.riccati if self.riccati is not None else
                     BlockConvexifier(ev.hess_sparsity,
                                      "clip" if opts.convexify == "riccati" else opts.convexify,
                                      opts.regularization))
        j_idx, j_ptr, _ = ev.jac_pattern
        self.structure = QpStructure(nlp.n_w, nlp.ng, self.conv.P_indices, self.conv.P_indptr,
                                     j_idx, j_ptr)
        self.active_set: RiccatiActiveSet | None = None
        if self.riccati is not None and opts.active_set_step and family == "sqp":
            self.active_set = RiccatiActiveSet(self.riccati, nlp.lbw, nlp.ubw, n_path)
        self.qp_backend = self._backend(solver)
        #: the preparation in one compiled call (``None``: NumPy path)
        self.prep: CompiledPreparation | None = None
        if opts.compiled_preparation:
            self.prep = compiled_preparation(
                nlp, self.conv if isinstance(self.conv, BlockConvexifier) else None)
            if self.riccati is not None:
                self.riccati.kernel = compiled_riccati(self.riccati)
        if self.prep is not None and hasattr(self.qp_backend, "bind"):
            self.qp_backend.bind(self.prep, nlp.nx)
        if isinstance(self.qp_backend, OsqpFastBackend | HpipmBackend | FallbackQpBackend):
            self.qp_backend.accept_max_iter = (family == "sqp" and opts.accept_inexact_qp
                                               and opts.globalization == "merit")
        self._act: tuple[np.ndarray, np.ndarray] | None = None
        #: the Hessian nonzeros and eigenvalue floor of the last :meth:`step`
        self._last: tuple[np.ndarray, float] | None = None

    # ----------------------------------------------------------- QP solvers
    def _backend(self, solver: str) -> Any:
        primary = self._backend_for(solver, dict(self.opts.qp))
        second = self.opts.qp_fallback
        if second is None or second == solver:
            return primary
        if second not in qp_solvers_available():
            raise ConfigError(f"{self.name}: qp_fallback {second!r} is not installed; "
                              f"available: {', '.join(qp_solvers_available())}")
        return FallbackQpBackend(primary, self._backend_for(second, {}))

    def _backend_for(self, solver: str, user: dict[str, Any]) -> Any:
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
        """Forget the QP solver's workspace and the active-set step's state."""
        self.qp_backend.reset()
        if self.active_set is not None:
            self.active_set.reset()

    # ------------------------------------------------------------ the QP
    def delta(self, kkt: KktResidual, iteration: int) -> float:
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

    def active(self, w: np.ndarray, lam_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Variables predicted at a bound (multiplier of the right sign, at the bound)."""
        nlp, o = self.nlp, self.opts
        up = (lam_w > o.active_multiplier) & (nlp.ubw - w <= o.active_distance)
        lo = (lam_w < -o.active_multiplier) & (w - nlp.lbw <= o.active_distance)
        idx = np.flatnonzero(up | lo)
        dbar = np.where(up[idx], nlp.ubw[idx], nlp.lbw[idx]) - w[idx]
        return idx, dbar

    def linearize(self, w: np.ndarray, par: np.ndarray, lam_g: np.ndarray) -> Linearization:
        """``f, g, ∇f, J_g`` at ``w``; with the compiled preparation in the same call
        also the Hessian (:meth:`hessian`), its convexification and the QP data."""
        prep = self.prep
        if prep is None:
            return self.ev.linearize(w, par)
        prep(w, par, lam_g if self.opts.hessian == "exact" else np.zeros_like(lam_g))
        return Linearization(f=float(prep.f_buf[0]), g=prep.g.copy(), grad_f=prep.grad_f.copy(),
                             jac_nz=prep.jac_nz.copy(), hess_nz=prep.hess_nz, Px=prep.Px)

    def hessian(self, w: np.ndarray, par: np.ndarray, lam_g: np.ndarray) -> np.ndarray:
        """The Lagrangian Hessian (``exact``) or the objective's (``gauss-newton``), nonzeros."""
        lam = lam_g if self.opts.hessian == "exact" else np.zeros_like(lam_g)
        return self.ev.hessian_nz(w, par, 1.0, lam)

    def build(self, w: np.ndarray, par: np.ndarray, lin: Linearization, lam_g: np.ndarray,
              delta: float | None = None, lam_w: np.ndarray | None = None,
              hess: np.ndarray | None = None) -> QpData:
        """The convexified QP at ``w`` (``delta``: eigenvalue floor, default ``regularization``)."""
        nlp, o = self.nlp, self.opts
        if hess is None:
            hess = lin.hess_nz if lin.hess_nz is not None else self.hessian(w, par, lam_g)
        q = lin.grad_f
        self._act = None
        if self.riccati is not None:
            delta = o.regularization if delta is None else delta
            act = dbar = None
            if o.active_curvature > 0 and lam_w is not None:
                act, dbar = self.active(w, lam_w)
                self._act = (act, dbar)
            Px, dq = self.riccati.transform(hess, lin.jac_nz, -lin.g[self.riccati.dyn_rows],
                                            delta, act, dbar, o.active_curvature)
            q = q + dq
        elif lin.Px is not None:  # convexified in the compiled preparation
            Px = lin.Px
        else:
            Px = self.conv.convexify(hess)
        prep = self.prep
        if prep is not None and lin.hess_nz is prep.hess_nz:  # bounds computed there too
            return QpData(Px=Px, q=q, Ax=lin.jac_nz, lg=prep.lg, ug=prep.ug, lb=prep.lb,
                          ub=prep.ub)
        return QpData(Px=Px, q=q, Ax=lin.jac_nz, lg=nlp.lbg - lin.g,
                      ug=nlp.ubg - lin.g, lb=nlp.lbw - w, ub=nlp.ubw - w)

    def recover(self, res: QpResult) -> None:
        """Multipliers of the original QP (the Riccati convexification shifts them)."""
        if self.riccati is not None and res.status.usable:
            res.lam_g = self.riccati.recover(res.lam_g, res.d)
            if self._act is not None:
                res.lam_w = self.riccati.recover_bounds(res.lam_w, res.d, *self._act,
                                                        self.opts.active_curvature)

    def solve_qp(self, qp: QpData, d_prev: np.ndarray | None, lam_g: np.ndarray,
                 lam_w: np.ndarray) -> QpResult:
        """``qp`` by the QP solver (warm-started where ``warm_start``), multipliers recovered."""
        warm = self.opts.warm_start
        res = self.qp_backend.solve(qp, d_prev, lam_g if warm else None, lam_w if warm else None)
        self.recover(res)
        return res

    def active_set_step(self, w: np.ndarray, lin: Linearization, hess: np.ndarray,
                        lam_g: np.ndarray, lam_w: np.ndarray, delta: float,
                        kkt: KktResidual) -> QpResult | None:
        """The QP's solution by a Riccati sweep on the guessed active set, if it passes.

        See :mod:`mpcbench.solvers.sqp.active_set`; ``None`` sends the QP to the QP solver.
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

    def correction(self, w: np.ndarray, par: np.ndarray, lin: Linearization,
                   lam_g: np.ndarray, lam_w: np.ndarray, d: np.ndarray,
                   w_trial: np.ndarray, g_trial: np.ndarray) -> np.ndarray | None:
        """The second-order correction of the last :meth:`step` ``d`` (Nocedal & Wright
        (18.51)), or ``None``.

        The QP of ``w`` with the constraint values ``c(w_trial) − J (w_trial − w)`` in
        place of ``c(w)`` and the last step's Hessian and floor: its step keeps ``d``'s
        model but meets the constraints' curvature at the trial point ``w_trial`` (``w +
        d`` within the bounds). Solved by the QP solver (warm-started at ``d``); ``None``
        if it fails.
        """
        hess, delta = self._last
        jac = self.ev.jac_view(lin.jac_nz)
        # no Hessian in the shifted point: its bounds are computed here, not taken from prep
        shifted = Linearization(f=lin.f, g=g_trial - jac @ (w_trial - w), grad_f=lin.grad_f,
                                jac_nz=lin.jac_nz, Px=lin.Px)
        qp = self.build(w, par, shifted, lam_g, delta, lam_w, hess)
        res = self.solve_qp(qp, d, lam_g, lam_w)
        return res.d if res.status == QpStatus.SOLVED else None

    def step(self, w: np.ndarray, par: np.ndarray, lin: Linearization, lam_g: np.ndarray,
             lam_w: np.ndarray, kkt: KktResidual, iteration: int,
             d_prev: np.ndarray | None = None) -> QpResult:
        """One full-SQP step: the active-set sweep if it passes, else the QP solver.

        The Hessian evaluation and the QP build count into ``t_build`` of the result.
        """
        tb = time.perf_counter()
        delta = self.delta(kkt, iteration)
        hess = lin.hess_nz if lin.hess_nz is not None else self.hessian(w, par, lam_g)
        self._last = (hess, delta)  # for a correction of this step (:meth:`correction`)
        res = self.active_set_step(w, lin, hess, lam_g, lam_w, delta, kkt)
        if res is None:
            qp = self.build(w, par, lin, lam_g, delta, lam_w, hess)
            t_hess = time.perf_counter() - tb
            res = self.solve_qp(qp, d_prev, lam_g, lam_w)
            res.t_build += t_hess
        return res
