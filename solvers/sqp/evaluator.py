"""Fast evaluation of the common NLP's compiled functions at one primal-dual point.

Every call goes through :class:`mpcbench.fastcall.FastCall` (NumPy buffers bound
once, no ``DM`` conversion); Jacobian and Hessian nonzeros arrive in SciPy's CSC
order, so sparse matrices are rebuilt on fixed patterns without any index work.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from mpcbench.fastcall import FastCall
from mpcbench.transcription import Transcription


def csc_pattern(sps: ca.Sparsity) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """``(indices, indptr, shape)`` of a CasADi sparsity in SciPy CSC form."""
    return (np.asarray(sps.row(), dtype=np.int64), np.asarray(sps.colind(), dtype=np.int64),
            (sps.size1(), sps.size2()))


@dataclass
class Linearization:
    """The NLP at one point: values, gradient and Jacobian (nonzeros, fixed pattern).

    From the compiled preparation (:mod:`mpcbench.solvers.sqp.compiled`) also the Hessian
    nonzeros and, with block convexification, the QP Hessian ``Px``; both are views
    of buffers that the next preparation overwrites.
    """

    f: float
    g: np.ndarray
    grad_f: np.ndarray
    jac_nz: np.ndarray
    hess_nz: np.ndarray | None = None
    Px: np.ndarray | None = None


class NlpEvaluator:
    """Evaluates ``f, g, ∇f, J_g, ∇²L`` of a :class:`Transcription` on fixed patterns."""

    def __init__(self, nlp: Transcription):
        fns = nlp.functions
        self.nlp = nlp
        self._f = FastCall(fns["f"])
        self._g = FastCall(fns["g"])
        self._grad = FastCall(fns["grad_f"])
        self._jac = FastCall(fns["jac_g"])
        self._hess = FastCall(fns["hess_lag"])
        self.jac_pattern = csc_pattern(fns["jac_g"].sparsity_out(0))
        self.hess_sparsity = fns["hess_lag"].sparsity_out(0)
        self._jac_reused: sp.csc_matrix | None = None

    def jac_matrix(self, nz: np.ndarray) -> sp.csc_matrix:
        idx, ptr, shape = self.jac_pattern
        return sp.csc_matrix((nz, idx, ptr), shape=shape)

    def jac_view(self, nz: np.ndarray) -> sp.csc_matrix:
        """``J_g`` with nonzeros ``nz`` in one reused matrix (no construction per call).

        For transient use only: the next call overwrites it.
        """
        if self._jac_reused is None:
            self._jac_reused = self.jac_matrix(np.zeros(self.jac_pattern[0].size))
        self._jac_reused.data[:] = nz
        return self._jac_reused

    def objective(self, w: np.ndarray, par: np.ndarray) -> float:
        return float(self._f(w, par)[0][0])

    def constraints(self, w: np.ndarray, par: np.ndarray) -> np.ndarray:
        return self._g(w, par)[0].copy()

    def linearize(self, w: np.ndarray, par: np.ndarray) -> Linearization:
        f = self.objective(w, par)
        g = self.constraints(w, par)
        grad = self._grad(w, par)[0].copy()
        jac = self._jac(w, par)[0].copy()
        return Linearization(f=f, g=g, grad_f=grad, jac_nz=jac)

    def hessian_nz(self, w: np.ndarray, par: np.ndarray, sigma: float,
                   lam_g: np.ndarray) -> np.ndarray:
        """Nonzeros of the lower triangle of ``∇²_ww (σ f + λ_gᵀ g)``."""
        return self._hess(w, par, sigma, lam_g)[0].copy()
