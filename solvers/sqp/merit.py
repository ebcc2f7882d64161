"""Globalisation of the full SQP: the ℓ1 merit function and its backtracking line search.

``φ(w) = f(w) + ν ‖c(w)‖₁`` with ``c`` the constraint violations; the penalty is kept
at ``ν >= (1 + margin) ‖λ_QP‖_∞`` (Powell's rule or monotone, Nocedal & Wright §18.3),
which makes the SQP step a descent direction of ``φ``; the Armijo condition
``φ(w + αd) <= φ_ref + η α (∇fᵀd − ν ‖c(w)‖₁)`` is tested against the largest merit
value of the last ``nonmonotone`` iterates (a watchdog-style reference that lets full
steps through where the nonlinear dynamics would make the monotone test cut them).
When the full step fails that test, one second-order correction (Nocedal & Wright
§18.3, (18.51)) is tried before backtracking: the step of the same QP with the
constraint values at the trial point less their linear prediction, ``c(w + d) − J d``,
in place of ``c(w)``, taken in full if it passes the same test.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mpcbench.solvers.sqp.evaluator import Linearization, NlpEvaluator
from mpcbench.solvers.sqp.options import SqpOptions
from mpcbench.transcription import Transcription


class MeritLineSearch:
    """The ℓ1 merit function of one NLP and the line search on it, one solve at a time."""

    def __init__(self, nlp: Transcription, ev: NlpEvaluator, opts: SqpOptions):
        self.nlp, self.ev, self.opts = nlp, ev, opts
        self.history: list[float] = []

    def start(self) -> None:
        """A new solve: forget the merit values of the previous one."""
        self.history = []

    def violation(self, g: np.ndarray) -> float:
        """``‖c(w)‖₁``: how far the constraint values ``g`` lie outside ``[lbg, ubg]``."""
        nlp = self.nlp
        return float(np.sum(np.maximum(nlp.lbg - g, 0.0)) + np.sum(np.maximum(g - nlp.ubg, 0.0)))

    def penalty(self, nu: float, lam_qp: np.ndarray) -> float:
        """The penalty after a QP with multipliers ``lam_qp`` (option ``penalty_update``)."""
        o = self.opts
        need = (1.0 + o.penalty_margin) * float(np.max(np.abs(lam_qp), initial=0.0))
        return max(need, 0.5 * (nu + need)) if o.penalty_update == "powell" else max(nu, need)

    def search(self, w: np.ndarray, par: np.ndarray, lin: Linearization, d: np.ndarray,
               nu: float, exact: bool = True,
               correction: Callable[[np.ndarray, np.ndarray], np.ndarray | None] | None = None
               ) -> tuple[float, bool, np.ndarray]:
        """Armijo backtracking on the ℓ1 merit function; ``(α, success, step)``.

        ``step`` is ``d``, or the second-order correction taken in full (``α = 1``):
        ``correction(w_trial, g_trial)`` gives the corrected step for the rejected full
        step's point and constraint values, or ``None``. A step that is not a descent
        direction is taken in full when its QP was solved (a point near a solution),
        and otherwise (an inexact QP) only where it does not increase the merit function.
        """
        o, nlp = self.opts, self.nlp
        phi0 = lin.f + nu * self.violation(lin.g)
        slope = float(lin.grad_f @ d) - nu * self.violation(lin.g)
        self.history.append(phi0)
        phi_ref = max(self.history[-o.nonmonotone:]) if o.nonmonotone > 1 else phi0
        if slope >= 0:
            if exact:
                return 1.0, True, d
            slope = 0.0

        def passes(step: np.ndarray, alpha: float) -> tuple[bool, np.ndarray, np.ndarray]:
            wt = np.clip(w + alpha * step, nlp.lbw, nlp.ubw)
            g = self.ev.constraints(wt, par)
            phi = self.ev.objective(wt, par) + nu * self.violation(g)
            ok = np.isfinite(phi) and phi <= phi_ref + o.armijo * alpha * slope + 1e-14 * abs(phi0)
            return bool(ok), wt, g

        ok, wt, g = passes(d, 1.0)
        if ok:
            return 1.0, True, d
        if correction is not None:
            corrected = correction(wt, g)
            if corrected is not None and passes(corrected, 1.0)[0]:
                return 1.0, True, corrected
        alpha = o.backtrack
        while alpha >= o.min_step:
            if passes(d, alpha)[0]:
                return alpha, True, d
            alpha *= o.backtrack
        return alpha, False, d
