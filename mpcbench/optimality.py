"""How optimal is a plan? Measured by mpcbench on the common NLP, never by the solver.

For any plan ``(X, U)`` from any backend: its cost and largest constraint
violation on the common NLP (:class:`~mpcbench.transcription.Transcription`) and
its KKT residuals (:mod:`mpcbench.kkt`). A backend that returns multipliers
(``Solution.multipliers["lam_g"]``, ``["lam_x"]``, CasADi's convention) is checked
with them; for one that does not (C/GMRES, the convex QP), mpcbench estimates the
multipliers that fit the plan best — the least-squares solution of
``∇f + J_gᵀ λ_g + λ_w = 0`` with ``λ_w`` free only on the bounds the plan touches —
so that every backend is judged by the same first-order conditions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import lsqr

from mpcbench.kkt import KktResidual, _csc, kkt_from_arrays
from mpcbench.solution import Solution
from mpcbench.transcription import Transcription


@dataclass(frozen=True)
class PlanQuality:
    cost: float
    violation: float
    kkt: KktResidual

    def as_dict(self, prefix: str = "") -> dict[str, float]:
        out = {f"{prefix}cost": self.cost, f"{prefix}violation": self.violation}
        out.update(self.kkt.as_dict(f"{prefix}kkt_"))
        return out


def least_squares_multipliers(nlp: Transcription, w: np.ndarray, par: np.ndarray,
                              active_tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Multipliers ``(λ_g, λ_w)`` that best satisfy stationarity at ``w``.

    Bounds within ``active_tol`` (relative to ``1 + |bound|``) count as active and
    get a free multiplier; all other bound multipliers are zero. The sign of the
    fitted multipliers is not imposed: a wrong sign shows in the complementarity
    residual (see :func:`mpcbench.kkt.complementarity`).
    """
    fns = nlp.functions
    grad = np.asarray(fns["grad_f"](w, par)).reshape(-1)
    jac = _csc(fns["jac_g"](w, par))
    scale_lo = active_tol * (1.0 + np.abs(np.where(np.isfinite(nlp.lbw), nlp.lbw, 0.0)))
    scale_hi = active_tol * (1.0 + np.abs(np.where(np.isfinite(nlp.ubw), nlp.ubw, 0.0)))
    active = (np.isfinite(nlp.lbw) & (w - nlp.lbw <= scale_lo)) | (
        np.isfinite(nlp.ubw) & (nlp.ubw - w <= scale_hi))
    idx = np.flatnonzero(active)
    E = sp.csc_matrix((np.ones(idx.size), (idx, np.arange(idx.size))),
                      shape=(nlp.n_w, idx.size))
    A = sp.hstack([jac.T, E]).tocsr()
    sol = lsqr(A, -grad, atol=1e-15, btol=1e-15, iter_lim=20 * A.shape[1])[0]
    lam_g = sol[: nlp.ng]
    lam_w = np.zeros(nlp.n_w)
    lam_w[idx] = sol[nlp.ng :]
    return lam_g, lam_w


def plan_quality(nlp: Transcription, plan: Solution, x0: np.ndarray,
                 p: np.ndarray | None = None) -> PlanQuality:
    """Cost, violation and KKT residuals of ``plan`` for the OCP from state ``x0``."""
    w = nlp.pack(plan.X, plan.U)
    par = nlp.param_vector(x0, p)
    fns = nlp.functions
    if not np.all(np.isfinite(w)):
        inf = float("inf")
        return PlanQuality(inf, inf, KktResidual(inf, inf, inf))
    mult = plan.multipliers
    if "lam_g" in mult and "lam_x" in mult:
        lam_g, lam_w = np.asarray(mult["lam_g"]), np.asarray(mult["lam_x"])
    else:
        lam_g, lam_w = least_squares_multipliers(nlp, w, par)
    g = np.asarray(fns["g"](w, par)).reshape(-1)
    grad = np.asarray(fns["grad_f"](w, par)).reshape(-1)
    kkt = kkt_from_arrays(w, g, grad, _csc(fns["jac_g"](w, par)), lam_g, lam_w,
                          nlp.lbg, nlp.ubg, nlp.lbw, nlp.ubw)
    return PlanQuality(float(fns["f"](w, par)), kkt.primal, kkt)


def relative_gap(cost: float, best: float) -> float:
    """``(cost − best) / max(1, |best|)``: relative for large costs, absolute near zero."""
    return (cost - best) / max(1.0, abs(best))
