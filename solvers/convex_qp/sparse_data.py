"""Stage data of the convex QP as cvxpy parameters of their structural nonzeros only.

cvxpy sizes its canonicalisation by the number of parameter entries (its quadratic-term
extraction allocates variables × parameter entries), and a dense parameter matrix
makes every entry a structural nonzero of the solver's data. Two pieces keep both
to what the OCP's sparsity needs:

* :class:`SparseStageMatrix` — the stage matrices of the linearised dynamics (4.36)/(4.37)
  ``A_k``, ``B_k`` (and path-constraint Jacobians) as one ``(N, nnz)`` parameter of
  their structural nonzeros, applied as ``M_k v_k = S_r (m_k ⊙ S_c v_k)`` with constant
  0/1 selectors ``S_c`` (column of each nonzero) and ``S_r`` (sum into its row), DPP
  for all stages at once.
* :class:`FactoredCost` — the convexified cost Hessian ``H⁺ = V max(Λ, 0) Vᵀ`` of the
  stage cost (4.35), split into diagonal entries and coupled blocks
  (:func:`hessian_blocks`), each block entering as ``½ ‖R Δz_b‖²`` with a factor ``R``
  of only as many rows as ``H⁺`` of that block can have positive eigenvalues
  (:func:`psd_rank_bound`): a robot's distance-times-variance term couples its position
  with every pool's variance, but the variances have no curvature among themselves,
  so the block of ``1 + n`` variables has at most one positive eigenvalue per position
  coordinate and its factor ``1 + n`` entries per coordinate instead of ``(1 + n)²``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

SetValue = Callable[[Any, np.ndarray], None]


def psd_factor(H: np.ndarray, rank: int | None = None) -> np.ndarray:
    """Factors ``R`` with ``RᵀR = V max(Λ, 0) Vᵀ`` for a stack of symmetric ``H (…, n, n)``.

    With ``rank``, ``R`` has that many rows, from the largest eigenvalues: exact when
    ``H`` has at most ``rank`` positive eigenvalues (:func:`psd_rank_bound`).
    """
    H = 0.5 * (H + np.swapaxes(H, -1, -2))
    lam, V = np.linalg.eigh(H)  # ascending
    if rank is not None:
        lam, V = lam[..., lam.shape[-1] - rank:], V[..., :, V.shape[-1] - rank:]
    return np.sqrt(np.maximum(lam, 0.0))[..., :, None] * np.swapaxes(V, -1, -2)


def hessian_blocks(pattern: ca.Sparsity) -> tuple[np.ndarray, list[np.ndarray]]:
    """Split a symmetric sparsity pattern into diagonal entries and dense coupled blocks.

    Returns the indices of 1×1 components with a structural diagonal entry and the
    index arrays of the larger connected components (variables absent from the
    pattern have no curvature and appear in neither).
    """
    from scipy.sparse.csgraph import connected_components

    n = pattern.size1()
    rows, cols = (np.asarray(v, dtype=int) for v in pattern.get_triplet())
    graph = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    diag, blocks = [], []
    has_entry = np.zeros(n, dtype=bool)
    has_entry[rows] = True
    for c in np.unique(labels):
        idx = np.flatnonzero((labels == c) & has_entry)
        if idx.size == 1:
            diag.append(int(idx[0]))
        elif idx.size > 1:
            blocks.append(idx)
    return np.array(sorted(diag), dtype=int), blocks


def psd_rank_bound(pattern: ca.Sparsity, block: np.ndarray) -> int:
    """An upper bound on the positive eigenvalues of any matrix with this block's pattern.

    If the quadratic form vanishes on a subspace of dimension ``m`` (variables with no
    diagonal entry and no entry among each other), at most ``size − m`` eigenvalues
    are positive (a positive eigenvector cannot lie in that subspace). The set is
    grown greedily, fewest neighbours first, so the bound is valid, not always tight.
    """
    rows, cols = (np.asarray(v, dtype=int) for v in pattern.get_triplet())
    inside = np.isin(rows, block) & np.isin(cols, block)
    rows, cols = rows[inside], cols[inside]
    neighbours: dict[int, set[int]] = {int(i): set() for i in block}
    curved = set()
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        if i == j:
            curved.add(i)
        else:
            neighbours[i].add(j)
            neighbours[j].add(i)
    flat = sorted((i for i in neighbours if i not in curved), key=lambda i: len(neighbours[i]))
    chosen: set[int] = set()
    for i in flat:
        if not neighbours[i] & chosen:
            chosen.add(i)
    return int(block.size - len(chosen))


def selector(idx: np.ndarray, n: int) -> sp.csr_matrix:
    """Constant ``(n, len(idx))`` 0/1 matrix ``S`` with ``(M S)[:, j] = M[:, idx[j]]``."""
    idx = np.asarray(idx, dtype=int)
    return sp.csr_matrix((np.ones(idx.size), (idx, np.arange(idx.size))), shape=(n, idx.size))


class SparseStageMatrix:
    """``N`` matrices of one sparsity pattern as a cvxpy ``(N, nnz)`` parameter.

    ``pattern`` is the structural pattern (``casadi.Sparsity``) shared by every stage;
    ``name`` names the parameter. Without structural nonzeros there is no parameter
    and :meth:`times` is zero.
    """

    def __init__(self, cp: Any, pattern: ca.Sparsity, n_stages: int, name: str):
        self.cp, self.n_stages = cp, n_stages
        self.shape = (pattern.size1(), pattern.size2())
        self.rows, self.cols = (np.asarray(v, dtype=int) for v in pattern.get_triplet())
        nnz = self.rows.size
        self.param = cp.Parameter((n_stages, nnz), name=name) if nnz else None
        #: ``V @ pick`` gathers column ``cols[j]`` of ``V`` into column ``j``
        self._pick = selector(self.cols, self.shape[1])
        #: ``W @ scatter`` sums column ``j`` of ``W`` into column ``rows[j]``
        self._scatter = selector(self.rows, self.shape[0]).T.tocsr()

    def times(self, V: Any) -> Any:
        """The expression whose row ``k`` is ``M_k V[k]`` for a ``(N, ncols)`` expression ``V``."""
        if self.param is None:
            return np.zeros((self.n_stages, self.shape[0]))
        return self.cp.multiply(self.param, V @ self._pick) @ self._scatter

    def fill(self, set_value: SetValue, M: np.ndarray) -> None:
        """Give the parameter the nonzeros of the dense stack ``M (N, nrows, ncols)``."""
        if self.param is not None:
            set_value(self.param, M[:, self.rows, self.cols])

    def dense(self, values: np.ndarray) -> np.ndarray:
        """The dense stack ``(N, nrows, ncols)`` of parameter values ``(N, nnz)``."""
        M = np.zeros((self.n_stages, *self.shape))
        M[:, self.rows, self.cols] = values
        return M


class FactoredCost:
    """``½ Δzᵀ H⁺ Δz`` per stage for Hessians of one pattern (module docstring).

    ``pattern`` is the Hessian's structural pattern over ``n`` variables; ``name``
    prefixes the parameters. Diagonal entries get a nonnegative ``(N, n_diag)``
    parameter of square roots, each coupled block a :class:`SparseStageMatrix` of its
    ``rank × size`` factor.
    """

    def __init__(self, cp: Any, pattern: ca.Sparsity, n_stages: int, name: str):
        self.cp = cp
        self.diag_idx, self.blocks = hessian_blocks(pattern)
        self.ranks = [psd_rank_bound(pattern, b) for b in self.blocks]
        self.diag = (cp.Parameter((n_stages, self.diag_idx.size), name=f"{name}_diag",
                                  nonneg=True) if self.diag_idx.size else None)
        self.factors = [
            SparseStageMatrix(cp, ca.Sparsity.dense(r, b.size), n_stages, f"{name}_block{j}")
            for j, (b, r) in enumerate(zip(self.blocks, self.ranks, strict=True))]
        self.curved = self.diag is not None or bool(self.blocks)

    def expr(self, Z: Any) -> Any:
        """The cost ``Σ_k ½ Δz_kᵀ H_k⁺ Δz_k`` for a ``(N, n)`` expression ``Z`` of steps."""
        cp, cost = self.cp, 0
        if self.diag is not None:
            cost += 0.5 * cp.sum_squares(cp.multiply(self.diag, Z[:, self.diag_idx]))
        for b, factor in zip(self.blocks, self.factors, strict=True):
            cost += 0.5 * cp.sum_squares(factor.times(Z[:, b]))
        return cost

    def fill(self, set_value: SetValue, H: np.ndarray) -> None:
        """Give the parameters the factors of the stack ``H (N, n, n)``."""
        if self.diag is not None:
            d = self.diag_idx
            set_value(self.diag, np.sqrt(np.maximum(H[:, d, d], 0.0)))
        for b, r, factor in zip(self.blocks, self.ranks, self.factors, strict=True):
            factor.fill(set_value, psd_factor(H[:, b[:, None], b[None, :]], rank=r))
