"""First-order optimality (KKT) residuals of the common NLP, computed by mpcbench itself.

The NLP of :class:`~mpcbench.transcription.Transcription` is::

    min_w  f(w)   s.t.  lbg <= g(w) <= ubg,   lbw <= w <= ubw

with Lagrangian (CasADi's sign convention, the one ``nlpsol`` returns)::

    L(w, λ_g, λ_w) = f(w) + λ_gᵀ g(w) + λ_wᵀ w

A multiplier is positive where its upper bound is active and negative where its
lower bound is active. The residuals, all in the infinity norm, are

* **stationarity** ``‖∇f(w) + J_g(w)ᵀ λ_g + λ_w‖_∞`` (``= ‖∇_w L‖_∞``),
* **primal feasibility** the largest violation of a constraint or bound,
* **complementarity** ``max_i max(λ_i⁺ (ub_i − v_i), λ_i⁻ (v_i − lb_i))`` over every
  inequality and bound ``lb_i <= v_i <= ub_i``, with ``λ⁺ = max(λ, 0)``,
  ``λ⁻ = max(−λ, 0)``; a multiplier pushing against an *infinite* bound (which no
  solution can activate) counts with its full size, so the measure also covers the
  sign condition of the multipliers. Equality rows (``lb = ub``) have none.

The residuals are absolute (unscaled), so a tolerance means the same thing for
every backend. They are the KKT conditions of the thesis' discretised OCP
(4.34)–(4.36) in the multiple-shooting form of :mod:`mpcbench.transcription`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mpcbench.transcription import Transcription


@dataclass(frozen=True)
class KktResidual:
    """KKT residuals of a primal-dual point (infinity norms, absolute)."""

    stationarity: float
    primal: float
    complementarity: float

    @property
    def max(self) -> float:
        """The largest of the three residuals."""
        return max(self.stationarity, self.primal, self.complementarity)

    def as_dict(self, prefix: str = "kkt_") -> dict[str, float]:
        return {
            f"{prefix}stationarity": self.stationarity,
            f"{prefix}primal": self.primal,
            f"{prefix}complementarity": self.complementarity,
        }


def bound_violation(v: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> float:
    """Largest violation of ``lb <= v <= ub`` (0 when satisfied)."""
    if v.size == 0:
        return 0.0
    return float(max(np.max(lb - v), np.max(v - ub), 0.0))


def complementarity(v: np.ndarray, lam: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> float:
    """``max_i max(λ_i⁺ (ub_i − v_i), λ_i⁻ (v_i − lb_i))``, equality rows skipped.

    A positive multiplier on a row with ``ub = +∞`` (or negative with
    ``lb = −∞``) contributes ``|λ_i|``.
    """
    if v.size == 0:
        return 0.0
    ineq = lb < ub
    lam_up = np.maximum(lam, 0.0)
    lam_lo = np.maximum(-lam, 0.0)
    with np.errstate(invalid="ignore"):
        gap_up = np.where(np.isfinite(ub), np.abs(ub - v), 1.0)
        gap_lo = np.where(np.isfinite(lb), np.abs(v - lb), 1.0)
    res = np.maximum(lam_up * gap_up, lam_lo * gap_lo)
    res = np.where(ineq, res, 0.0)
    return float(np.max(res, initial=0.0))


def lagrangian_gradient(grad_f: np.ndarray, jac_g: sp.spmatrix | np.ndarray,
                        lam_g: np.ndarray, lam_w: np.ndarray) -> np.ndarray:
    """``∇_w L = ∇f + J_gᵀ λ_g + λ_w``."""
    return np.asarray(grad_f).reshape(-1) + jac_g.T @ lam_g + lam_w


def kkt_from_arrays(
    w: np.ndarray, g: np.ndarray, grad_f: np.ndarray, jac_g: sp.spmatrix | np.ndarray,
    lam_g: np.ndarray, lam_w: np.ndarray,
    lbg: np.ndarray, ubg: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
) -> KktResidual:
    """KKT residuals from already evaluated NLP quantities (see module docstring)."""
    stat = lagrangian_gradient(grad_f, jac_g, lam_g, lam_w)
    primal = max(bound_violation(g, lbg, ubg), bound_violation(w, lbw, ubw))
    comp = max(complementarity(g, lam_g, lbg, ubg), complementarity(w, lam_w, lbw, ubw))
    return KktResidual(float(np.max(np.abs(stat), initial=0.0)), primal, comp)


def _csc(dm) -> sp.csc_matrix:
    """A CasADi sparse matrix as SciPy CSC (both are compressed-column)."""
    sps = dm.sparsity()
    return sp.csc_matrix(
        (np.asarray(dm.nonzeros()), np.asarray(sps.row()), np.asarray(sps.colind())),
        shape=(sps.size1(), sps.size2()),
    )


def kkt_residual(nlp: Transcription, w: np.ndarray, par: np.ndarray,
                 lam_g: np.ndarray, lam_w: np.ndarray) -> KktResidual:
    """KKT residuals of ``(w, λ_g, λ_w)`` on the common NLP with parameters ``par``.

    Parameters
    ----------
    nlp
        The transcription (its compiled ``g``, ``grad_f`` and ``jac_g`` are used).
    w
        Decision vector, layout of :meth:`Transcription.pack`.
    par
        ``[x̂_0; p]`` from :meth:`Transcription.param_vector`.
    lam_g, lam_w
        Constraint and bound multipliers in CasADi's convention (``lam_g``,
        ``lam_x`` of ``nlpsol``).
    """
    fns = nlp.functions
    w = np.asarray(w, dtype=float).reshape(-1)
    g = np.asarray(fns["g"](w, par)).reshape(-1)
    grad_f = np.asarray(fns["grad_f"](w, par)).reshape(-1)
    jac = _csc(fns["jac_g"](w, par))
    return kkt_from_arrays(w, g, grad_f, jac, np.asarray(lam_g, float).reshape(-1),
                           np.asarray(lam_w, float).reshape(-1),
                           nlp.lbg, nlp.ubg, nlp.lbw, nlp.ubw)


def lagrangian(nlp: Transcription, w: np.ndarray, par: np.ndarray,
               lam_g: np.ndarray, lam_w: np.ndarray) -> float:
    """``L(w, λ_g, λ_w) = f(w) + λ_gᵀ g(w) + λ_wᵀ w`` (for checks by finite differences)."""
    fns = nlp.functions
    w = np.asarray(w, dtype=float).reshape(-1)
    g = np.asarray(fns["g"](w, par)).reshape(-1)
    return float(fns["f"](w, par)) + float(lam_g @ g) + float(lam_w @ w)
