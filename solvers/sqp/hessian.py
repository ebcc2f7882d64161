"""Positive-definite QP Hessians from the exact Lagrangian Hessian, block by block.

The Lagrangian Hessian ``∇²_ww L`` of the multiple-shooting NLP is block
diagonal: stage ``k`` couples only ``(x_k, u_k)`` (dynamics and stage cost are
stage-wise). Its sparsity graph splits further into *connected components*
(for the 1D canal: one 15×15 block per stage — robot position, levels and
variances coupled through the potential (4.15) and barrier (4.31) — and every
input alone). Each component block ``B`` is made positive definite on its own
by an eigen-decomposition ``B = V diag(μ) Vᵀ`` and

* ``clip``:   ``μ_i ← max(μ_i, δ)``  (keeps positive curvature, drops negative),
* ``mirror``: ``μ_i ← max(|μ_i|, δ)`` (flips negative curvature),

applied only to blocks that fail a Cholesky test of ``B − δI`` (the others are
left exact),

with ``δ`` the option ``regularization`` (default ``1e-8``). Because the fixed
point of SQP only depends on the gradients, the modification changes the
convergence rate, never the solution. Every variable gets a diagonal entry, so
the QP Hessian is positive definite and its sparsity pattern (the dense upper
triangles of the components) is the same at every iteration — what the OSQP
fast path needs.

The components are found from the pattern alone, so this works for any
formulation; a formulation that couples stages just gets bigger blocks.

Unlike the Riccati convexification (:mod:`mpcbench.solvers.sqp.riccati`, the default of
full SQP) this modifies every indefinite block — for the canal every stage, at
every iterate — so full SQP with it converges only linearly; it is the default
of SQP-RTI, where its extra curvature damps the single undamped step.
"""

from __future__ import annotations

from typing import Literal

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.sparse.csgraph import connected_components

Convexify = Literal["clip", "mirror"]


class BlockConvexifier:
    """Maps nonzeros of ``tril(∇²L)`` to the nonzeros of a PD upper-triangular ``P``.

    Parameters
    ----------
    sparsity
        CasADi sparsity of the lower-triangular Hessian (``hess_lag`` output).
    method
        ``"clip"`` or ``"mirror"`` (see module docstring).
    regularization
        Smallest eigenvalue ``δ > 0`` of every block.
    """

    def __init__(self, sparsity: ca.Sparsity, method: Convexify = "clip",
                 regularization: float = 1e-8):
        self.method = method
        self.delta = float(regularization)
        n = sparsity.size1()
        self.n = n
        rows = np.asarray(sparsity.row(), dtype=np.int64)
        cols = np.repeat(np.arange(n), np.diff(np.asarray(sparsity.colind())))
        adj = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
        n_comp, label = connected_components(adj + adj.T + sp.eye(n), directed=False)
        members = [np.flatnonzero(label == c) for c in range(n_comp)]
        sizes = np.array([m.size for m in members])
        # singletons: diagonal entries; groups of equal-size blocks: batched eigh
        self.single_vars = np.array(sorted(m[0] for m in members if m.size == 1), dtype=np.int64)
        self.groups: list[dict[str, np.ndarray]] = []
        where = np.full((n, 3), -1, dtype=np.int64)  # var -> (group, block, local)
        single_pos = np.full(n, -1, dtype=np.int64)
        single_pos[self.single_vars] = np.arange(self.single_vars.size)
        for s in sorted(set(sizes[sizes > 1].tolist())):
            blocks = np.array([m for m in members if m.size == s])  # (m, s), sorted vars
            gi = len(self.groups)
            for b, vars_ in enumerate(blocks):
                where[vars_, 0] = gi
                where[vars_, 1] = b
                where[vars_, 2] = np.arange(s)
            self.groups.append({"vars": blocks})
        # scatter maps for the Hessian nonzeros
        self.single_nz = np.full(self.single_vars.size, -1, dtype=np.int64)
        for k, (r, c) in enumerate(zip(rows, cols, strict=True)):
            if r == c and single_pos[r] >= 0:
                self.single_nz[single_pos[r]] = k
        for gi, grp in enumerate(self.groups):
            sel = np.flatnonzero(where[rows, 0] == gi)
            grp["nz"] = sel
            grp["block"] = where[rows[sel], 1]
            grp["i"] = where[rows[sel], 2]
            grp["j"] = where[cols[sel], 2]
        # the fixed upper-triangular pattern of P and where each entry comes from
        sv = self.single_vars
        src_r, src_c, src = [sv], [sv], [np.arange(sv.size)]
        offset = self.single_vars.size
        for grp in self.groups:
            blocks = grp["vars"]
            m, s = blocks.shape
            iu, ju = np.triu_indices(s)
            src_r.append(blocks[:, iu].reshape(-1))
            src_c.append(blocks[:, ju].reshape(-1))
            src.append((offset + np.arange(m)[:, None] * s * s + iu * s + ju).reshape(-1))
            offset += m * s * s
        r_all, c_all, s_all = map(np.concatenate, (src_r, src_c, src))
        order = np.lexsort((r_all, c_all))  # CSC: by column, then row
        self.src = s_all[order]
        P = sp.csc_matrix((np.arange(1, order.size + 1, dtype=float),
                           (r_all[order], c_all[order])), shape=(n, n))
        P.sort_indices()
        assert np.array_equal(P.data, np.arange(1, order.size + 1)), "P pattern not in CSC order"
        self.P_indices, self.P_indptr = P.indices.copy(), P.indptr.copy()
        self.nnz = order.size
        self._work = np.empty(offset)
        #: blocks eigen-modified so far (diagnostics)
        self.n_modified = 0

    # ------------------------------------------------------------------ use
    def _modify(self, mu: np.ndarray) -> np.ndarray:
        if self.method == "mirror":
            mu = np.abs(mu)
        return np.maximum(mu, self.delta)

    def _not_pd(self, B: np.ndarray) -> np.ndarray:
        """Indices of the blocks with an eigenvalue below ``δ`` (Cholesky test).

        A batched Cholesky of ``B − δI`` settles the common all-definite case in one
        call; otherwise each block is tested on its own (LAPACK ``potrf``), so only
        the indefinite ones pay for an eigen-decomposition.
        """
        shifted = B - self.delta * np.eye(B.shape[1])
        try:
            np.linalg.cholesky(shifted)
            return np.empty(0, dtype=np.int64)
        except np.linalg.LinAlgError:
            pass
        return np.array([b for b in range(B.shape[0]) if lapack.dpotrf(shifted[b], lower=1)[1]],
                        dtype=np.int64)

    def convexify(self, hess_nz: np.ndarray) -> np.ndarray:
        """Nonzeros of the PD upper-triangular ``P`` (fixed pattern, CSC order).

        Blocks that are already positive definite (smallest eigenvalue ``>= δ``) are
        kept as they are: the exact Hessian wherever it is convex.
        """
        work = self._work
        ns = self.single_vars.size
        diag = np.where(self.single_nz >= 0, hess_nz[np.maximum(self.single_nz, 0)], 0.0)
        work[:ns] = self._modify(diag)
        offset = ns
        for grp in self.groups:
            m, s = grp["vars"].shape
            B = np.zeros((m, s, s))
            vals = hess_nz[grp["nz"]]
            B[grp["block"], grp["i"], grp["j"]] = vals
            B[grp["block"], grp["j"], grp["i"]] = vals
            bad = self._not_pd(B)
            if bad.size:
                mu, V = np.linalg.eigh(B[bad])
                B[bad] = (V * self._modify(mu)[:, None, :]) @ V.transpose(0, 2, 1)
            self.n_modified += int(bad.size)
            work[offset : offset + m * s * s] = B.reshape(-1)
            offset += m * s * s
        return work[self.src]

    def upper(self, Px: np.ndarray) -> sp.csc_matrix:
        """``P`` (upper triangle) as a CSC matrix."""
        return sp.csc_matrix((Px, self.P_indices, self.P_indptr), shape=(self.n, self.n))

    def full(self, Px: np.ndarray) -> sp.csc_matrix:
        """``P`` symmetric (both triangles), for solvers that want the full matrix."""
        U = self.upper(Px)
        return (U + sp.triu(U, k=1).T).tocsc()


def lower_to_dense(sparsity: ca.Sparsity, nz: np.ndarray) -> np.ndarray:
    """Dense symmetric matrix from lower-triangle nonzeros (tests and debugging)."""
    n = sparsity.size1()
    rows = np.asarray(sparsity.row())
    cols = np.repeat(np.arange(n), np.diff(np.asarray(sparsity.colind())))
    H = np.zeros((n, n))
    H[rows, cols] = nz
    H[cols, rows] = nz
    return H
