"""Sparsity-preserving convexification of the multiple-shooting QP (backward Riccati sweep).

Block-wise eigenvalue clipping (:mod:`mpcbench.solvers.sqp.hessian`) changes the QP
wherever a stage block is indefinite — for the canal that is *every* stage,
because the variance-distance term ``½ q_v d(r, m)² v`` (4.35) couples robot
position and variances bilinearly — so SQP loses its Newton-type convergence
even where the *reduced* Hessian (on the linearised dynamics) is positive
definite. This module moves curvature between stages instead, in the spirit of
Verschueren et al., "A sparsity preserving convexification procedure for
indefinite quadratic programs arising in direct optimal control" (SIAM J. Optim.
27(3), 2017):

With stage variables ``z_k = (x_k, u_k)``, stage Hessian blocks ``H_k``, terminal
block ``H_N`` and linearised dynamics ``x_{k+1} = G_k z_k + c_k`` (``G_k = [A_k B_k]``),
sweep backward from ``P_N = H_N``::

    M_k = H_k + G_kᵀ P_{k+1} G_k = [[Q̃, S̃ᵀ], [S̃, R̃]]
    R̃  ← R̃ made positive definite (eigenvalues ≥ δ) if its Cholesky test fails
    P_k = Q̃ − S̃ᵀ R̃⁻¹ S̃

and replace the QP data by

    H̃_k = M_k − diag(P_k, 0) = [[S̃ᵀR̃⁻¹S̃, S̃ᵀ], [S̃, R̃]] ⪰ 0,   H̃_N = 0,
    q̃_k = q_k + G_kᵀ P_{k+1} c_k.

The added terms telescope, ``Σ_k [½ r_kᵀ P_{k+1} r_k − ½ x_kᵀ P_k x_k] − ½ x_Nᵀ P_N x_N``
with ``r_k = G_k z_k + c_k``, and vanish up to a constant on the dynamics
(``x_0`` is fixed by the initial-value row), so **whenever no ``R̃`` needed
modification the convexified QP has exactly the solution of the original one**
(for any bounds and path inequalities). Only the equality multipliers change;
they are recovered from stationarity in closed form:

    λ_dyn,k = λ̃_dyn,k − P_{k+1} d_{x,k+1},      λ_x0 = λ̃_x0 − P_0 d_{x,0}.

Where an ``R̃`` is indefinite (a reduced Hessian that is not positive definite)
its eigenvalues are clipped to ``δ`` — the only place the QP is modified. Directions
of modified blocks are decoupled from the states (their rows of ``S̃`` are
projected out) so that ``P_k`` stays bounded. Variables predicted at an active
bound get a proximal curvature first (:meth:`RiccatiConvexifier.recover_bounds`).
The floor ``δ`` is chosen by the caller; :class:`~mpcbench.solvers.sqp.solver.SqpSolver` lets it
vanish with the KKT residual, so the flat quartic robot-effort direction keeps
its exact (tiny) curvature near convergence.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import lapack

_FLUSH = 1e-60


class StructureError(ValueError):
    """The NLP's Hessian or Jacobian is not stage-wise (use the block convexifier)."""


def pivot_test(R: np.ndarray, delta: float) -> tuple[np.ndarray, bool]:
    """``(L, fails)``: the Cholesky factor of ``R̃`` and whether a pivot is below ``δ``.

    The smallest pivot bounds the smallest eigenvalue from above: a cheap
    definiteness test (``R̃`` is accepted when every pivot is ``>= δ``).
    """
    L, info = lapack.dpotrf(R, lower=1, clean=1)
    return L, bool(info != 0 or L.diagonal().min() ** 2 < delta)


def modify_stage(R: np.ndarray, S: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """``R̃`` with its eigenvalues below ``δ`` replaced by ``max(|μ|, δ)``, and ``S̃`` with
    those directions decoupled from the states (new arrays)."""
    mu, V = np.linalg.eigh(R)
    good = mu >= delta
    Rm = (V * np.where(good, mu, np.maximum(np.abs(mu), delta))) @ V.T
    Vb = V[:, ~good]
    return Rm, S - Vb @ (Vb.T @ S)


def _csc_coords(sps: ca.Sparsity) -> tuple[np.ndarray, np.ndarray]:
    rows = np.asarray(sps.row(), dtype=np.int64)
    cols = np.repeat(np.arange(sps.size2()), np.diff(np.asarray(sps.colind())))
    return rows, cols


class RiccatiConvexifier:
    """Convexified QP data on a fixed pattern for the stage-wise NLP of a transcription.

    Parameters
    ----------
    N, nx, nu, n_path
        Horizon, state/input sizes and path inequalities per stage (layout of
        :class:`~mpcbench.transcription.Transcription`).
    hess_sparsity
        Sparsity of the lower-triangular Lagrangian Hessian.
    jac_sparsity
        Sparsity of the constraint Jacobian.

    Raises
    ------
    StructureError
        If a Hessian entry couples two stages or a dynamics row touches anything
        but ``(x_k, u_k)`` and ``x_{k+1}``.
    """

    def __init__(self, N: int, nx: int, nu: int, n_path: int, hess_sparsity: ca.Sparsity,
                 jac_sparsity: ca.Sparsity):
        self.N, self.nx, self.nu = N, nx, nu
        ns = nx + nu
        self.ns = ns
        n = N * ns + nx
        self.n = n
        # ---- Hessian nonzeros -> (stage, i, j); stage N is the terminal x_N block
        hr, hc = _csc_coords(hess_sparsity)
        ks, kc = hr // ns, hc // ns
        if np.any(ks != kc):
            raise StructureError("the Hessian couples different stages")
        self.h_stage, self.h_i, self.h_j = ks, hr - ks * ns, hc - kc * ns
        # ---- dynamics rows of J: row nx + k (nx + n_path) + i, -> G_k[i, j]
        jr, jc = _csc_coords(jac_sparsity)
        self.n_jnz = jr.size
        blk = n_path + nx
        dyn = (jr >= nx) & ((jr - nx) % blk < nx)
        k_row = (jr - nx) // blk
        col_stage = jc // ns
        in_stage = dyn & (col_stage == k_row)
        nxt = dyn & (jc >= (k_row + 1) * ns) & (jc < (k_row + 1) * ns + nx)
        if np.any(dyn & ~in_stage & ~nxt):
            raise StructureError("a dynamics row touches more than (x_k, u_k, x_k+1)")
        self.j_sel = np.flatnonzero(in_stage)
        self.j_stage = k_row[in_stage]
        self.j_i = ((jr - nx) % blk)[in_stage]
        self.j_j = (jc - col_stage * ns)[in_stage]
        self.dyn_rows = (nx + np.arange(N)[:, None] * blk + np.arange(nx)).reshape(-1)
        # ---- fixed upper-triangular pattern of P̃: dense stage blocks + terminal block
        iu, ju = np.triu_indices(ns)
        r_all = (np.arange(N)[:, None] * ns + iu).reshape(-1)
        c_all = (np.arange(N)[:, None] * ns + ju).reshape(-1)
        src = (np.arange(N)[:, None] * ns * ns + iu * ns + ju).reshape(-1)
        it, jt = np.triu_indices(nx)
        r_all = np.concatenate([r_all, N * ns + it])
        c_all = np.concatenate([c_all, N * ns + jt])
        src = np.concatenate([src, N * ns * ns + it * nx + jt])
        order = np.lexsort((r_all, c_all))
        self.src = src[order]
        self.P_indices = r_all[order]
        self.P_indptr = np.searchsorted(c_all[order], np.arange(n + 1)).astype(np.int64)
        self.nnz = order.size
        self._work = np.empty(N * ns * ns + nx * nx)
        self.P = np.zeros((N + 1, nx, nx))  # cost-to-go of the last call
        #: the same transform compiled (:class:`mpcbench.solvers.sqp.compiled.CompiledRiccati`)
        self.kernel: Any = None
        #: stages whose R̃ was modified in the last call / so far
        self.n_modified_last = 0
        self.n_modified = 0

    def transform(self, hess_nz: np.ndarray, jac_nz: np.ndarray, c_dyn: np.ndarray,
                  delta: float, active: np.ndarray | None = None,
                  d_active: np.ndarray | None = None, rho: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Nonzeros of ``P̃`` (pattern ``P_indices/P_indptr``) and the gradient shift.

        Parameters
        ----------
        hess_nz, jac_nz
            Nonzeros of ``tril(∇²L)`` and ``J_g``.
        c_dyn
            Affine terms of the linearised dynamics, ``−g_dyn(w)`` stacked (N·nx).
        delta
            Eigenvalue floor for modified ``R̃`` blocks.
        active, d_active, rho
            Variables predicted to sit at a bound, the step ``d̄`` that keeps them
            there and the curvature ``ρ`` of the proximal term ``½ ρ (d_i − d̄_i)²``
            added for each (see :meth:`recover_bounds`).
        """
        if self.kernel is not None:
            return self.kernel.transform(hess_nz, jac_nz, c_dyn, delta, active, d_active, rho)
        N, nx, ns = self.N, self.nx, self.ns
        H = np.zeros((N + 1, ns, ns))
        H[self.h_stage, self.h_i, self.h_j] = hess_nz
        H[self.h_stage, self.h_j, self.h_i] = hess_nz
        if active is not None and active.size:
            H[active // ns, active % ns, active % ns] += rho
        G = np.zeros((N, nx, ns))
        G[self.j_stage, self.j_i, self.j_j] = -jac_nz[self.j_sel]
        # flush entries far below any meaningful size (the compiled Jacobian has
        # entries like 1e-99): their products turn subnormal and slow BLAS down
        # by orders of magnitude
        G[np.abs(G) < _FLUSH] = 0.0
        H[np.abs(H) < _FLUSH] = 0.0
        Pk = H[N, :nx, :nx].copy()
        Ps = self.P
        Ps[N] = Pk
        Ht = np.empty((N, ns, ns))
        modified = 0
        potrf, trtri = lapack.dpotrf, lapack.dtrtri
        for k in range(N - 1, -1, -1):
            Gk = G[k]
            M = Ht[k]
            np.add(H[k], Gk.T @ Pk @ Gk, out=M)
            R = M[nx:, nx:]
            L, fails = pivot_test(R, delta)
            if fails:
                modified += 1
                Rm, S = modify_stage(R, M[nx:, :nx], delta)
                M[nx:, :nx] = S
                M[:nx, nx:] = S.T
                R[...] = Rm
                L, _ = potrf(R, lower=1, clean=1)
            # L⁻¹ S̃ via the explicit triangular inverse: LAPACK trtrs goes through a
            # multithreaded OpenBLAS trsm that takes milliseconds on a loaded machine
            Y = trtri(L, lower=1)[0] @ M[nx:, :nx]
            SRS = Y.T @ Y                            # S̃ᵀ R̃⁻¹ S̃
            Pk = M[:nx, :nx] - SRS
            Pk = 0.5 * (Pk + Pk.T)
            Pk[np.abs(Pk) < _FLUSH] = 0.0
            Ps[k] = Pk
            M[:nx, :nx] = SRS
        self.n_modified_last = modified
        self.n_modified += modified
        work = self._work
        work[: N * ns * ns] = Ht.reshape(-1)
        work[N * ns * ns :] = 0.0
        dq = np.zeros(self.n)
        Pc = np.einsum("kij,kj->ki", Ps[1:], c_dyn.reshape(N, nx))
        dq[: N * ns] = np.einsum("kij,ki->kj", G, Pc).reshape(-1)
        if active is not None and active.size:
            dq[active] -= rho * d_active
        return work[self.src], dq

    @staticmethod
    def recover_bounds(lam_w: np.ndarray, d: np.ndarray, active: np.ndarray,
                       d_active: np.ndarray, rho: float) -> np.ndarray:
        """Bound multipliers of the original QP: ``λ_w,i += ρ (d_i − d̄_i)`` on ``active``.

        The proximal term ``½ ρ (d_i − d̄_i)²`` on a variable that the QP keeps at
        its bound (``d_i = d̄_i``) changes neither the step nor any multiplier —
        curvature added where it cannot act, so that negative curvature blocked
        by an active bound (the canal's gate flows at zero) does not force a
        modification of ``R̃``. Elsewhere it is a proximal modification.
        """
        lam = lam_w.copy()
        if active.size:
            lam[active] += rho * (d[active] - d_active)
        return lam

    def recover(self, lam_g: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Equality multipliers of the original QP from those of the convexified one."""
        N, nx, ns = self.N, self.nx, self.ns
        lam = lam_g.copy()
        dx = np.concatenate([d[: N * ns].reshape(N, ns)[:, :nx], d[N * ns :][None]])
        corr = np.einsum("kij,kj->ki", self.P, dx)
        lam[:nx] -= corr[0]
        lam[self.dyn_rows] -= corr[1:].reshape(-1)
        return lam
