"""The SQP's QP solved by one Riccati sweep on a guessed active set (QP solver skipped).

Near a solution the set of active bounds stops changing from one SQP iterate to
the next (for the canal: gate flows at zero). With a guessed set ``A`` of
*inputs* fixed at a bound (``d_i = d̄_i``) and no other inequality active, the
QP of :mod:`mpcbench.solvers.sqp.qp` is equality constrained and stage-wise, and one
backward Riccati sweep with the fixed inputs eliminated solves it. With stage
blocks ``H_k`` of ``∇²L``, gradient blocks ``q_k`` and linearised dynamics
``x_{k+1} = G_k z_k + c_k`` (as in :mod:`mpcbench.solvers.sqp.riccati`), from
``P_N = H_N``, ``p_N = q_N``::

    M_k = H_k + G_kᵀ P_{k+1} G_k,    m_k = q_k + G_kᵀ (P_{k+1} c_k + p_{k+1}) + M_k,·A d̄_A
    R̃ = M_k,FF,  S̃ = M_k,Fx,  r̃ = m_k,F          (F: the free inputs of stage k)
    K_k = R̃⁻¹ S̃,  k_k = R̃⁻¹ r̃,  P_k = M_k,xx − S̃ᵀ K_k,  p_k = m_k,x − S̃ᵀ k_k

and forward ``d_x0`` from the initial-value row, ``u_F = −K_k x_k − k_k``,
``u_A = d̄_A``, ``x_{k+1} = G_k z_k + c_k``. Multipliers (CasADi convention, from
stationarity): ``λ_gap,k = −(P_{k+1} x_{k+1} + p_{k+1})``, ``λ_x0 = −(P_0 x_0 +
p_0)``, ``λ_w,A = −(H_k z_k + q_k)_A + G_k,Aᵀ λ_gap,k``, all others zero.

An ``R̃`` that fails the Cholesky pivot test (pivots ``>= δ``, the test of
:mod:`mpcbench.solvers.sqp.riccati`) is modified as there — eigenvalues clipped to ``δ``,
the clipped directions decoupled from the states — but on the free inputs only,
so the step is the solution of a QP convexified relative to the active set (the
QP solver's QP carries a proximal term on the fixed inputs instead); where no
stage is modified both are the exact-Hessian QP and the steps agree. Accepted,
the step is a KKT point of that QP with every reduced Hessian on the active
set's null space positive definite (pivots ``>= δ``): its strict local, and on
the active face unique, minimiser.

**The step is accepted only if it satisfies the QP's KKT conditions** — every free
variable inside its bounds, every fixed input's multiplier of the sign of its
bound, every path inequality inside its bounds (to ``tol``) — and then it *is*
that convex QP's solution. Otherwise the guess is updated as in a primal-dual
active-set method (Hintermüller, Ito & Kunisch, SIAM J. Optim. 13(3), 2002):
violated free inputs are fixed at the violated bound, fixed inputs with a
wrong-sign multiplier are freed, and the sweep is repeated, at most
``max_sweeps`` times; a state bound or a path inequality that would be active
ends the attempt. Then the QP goes to the QP solver as before.

The backward sweep runs in compiled code: one stage as a CasADi SX function (the
stage patterns of ``H_k`` and ``G_k`` exploited; fixed inputs enter through a
0/1 mask, so the code has no branches), folded over the horizon with
``mapaccum``. A stage that fails the pivot test is redone in NumPy with the
modification and the fold is run again with the stages done so far passed
through; the forward sweep and the test are NumPy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcbench.codegen import compile_functions
from mpcbench.fastcall import FastCall
from mpcbench.solvers.sqp.riccati import _FLUSH, RiccatiConvexifier, modify_stage, pivot_test


@dataclass
class ActiveSetStep:
    """Outcome of :meth:`RiccatiActiveSet.solve` (``d is None``: not accepted)."""

    d: np.ndarray | None
    lam_g: np.ndarray | None = None
    lam_w: np.ndarray | None = None
    sweeps: int = 0
    reason: str = ""


def _stage_data(nx: int, nu: int, H_sp: ca.Sparsity, G_sp: ca.Sparsity) -> tuple[ca.SX, ...]:
    """Symbols of one stage: ``H_k``, ``G_k`` (on their patterns), ``q_k``, ``c_k``, mask, ``d̄``."""
    return (ca.SX.sym("H", H_sp), ca.SX.sym("G", G_sp), ca.SX.sym("q", nx + nu),
            ca.SX.sym("c", nx), ca.SX.sym("fixed", nu), ca.SX.sym("dbar", nu))


def _stage_function(nx: int, nu: int, H_sp: ca.Sparsity, G_sp: ca.Sparsity) -> ca.Function:
    """One backward Riccati stage with masked (fixed) inputs, as an SX function."""
    acc = ca.SX.sym("acc", nx * nx + nx)
    P1 = ca.reshape(acc[: nx * nx], nx, nx)
    p1 = acc[nx * nx :]
    H, G, q, c, fixed, dbar = _stage_data(nx, nu, H_sp, G_sp)
    skip = ca.SX.sym("skip")
    acc_over = ca.SX.sym("acc_over", nx * nx + nx)
    M = ca.densify(H + G.T @ P1 @ G)
    m = q + G.T @ (P1 @ c + p1) + M[:, nx:] @ (fixed * dbar)
    free = 1 - fixed
    R = ca.diag(free) @ M[nx:, nx:] @ ca.diag(free) + ca.diag(fixed)
    S = ca.diag(free) @ M[nx:, :nx]
    r = free * m[nx:]
    # Cholesky R = L Lᵀ; the pivots L_jj² (before the square root) for the test
    L = ca.SX.zeros(nu, nu)
    piv = []
    for j in range(nu):
        s = R[j, j] - sum((L[j, k] ** 2 for k in range(j)), ca.SX(0))
        piv.append(s)
        L[j, j] = ca.sqrt(ca.fmax(s, 1e-300))
        for i in range(j + 1, nu):
            L[i, j] = (R[i, j] - sum((L[i, k] * L[j, k] for k in range(j)), ca.SX(0))) / L[j, j]
    min_piv = ca.mmin(ca.vertcat(*piv))

    def lsolve(B):  # L⁻¹ B by forward substitution
        Y = ca.SX.zeros(B.shape)
        zero = ca.SX.zeros(1, B.shape[1])
        for i in range(nu):
            Y[i, :] = (B[i, :] - sum((L[i, k] * Y[k, :] for k in range(i)), zero)) / L[i, i]
        return Y

    def ltsolve(B):  # L⁻ᵀ B by back substitution
        X = ca.SX.zeros(B.shape)
        for i in reversed(range(nu)):
            X[i, :] = (B[i, :] - sum((L[k, i] * X[k, :] for k in range(i + 1, nu)),
                                     ca.SX.zeros(1, B.shape[1]))) / L[i, i]
        return X

    Y = lsolve(S)
    v = lsolve(r)
    P = M[:nx, :nx] - Y.T @ Y
    P = 0.5 * (P + P.T)
    P = ca.if_else(ca.fabs(P) < _FLUSH, 0, P)
    p = m[:nx] - Y.T @ v
    K = ltsolve(Y)
    k = ltsolve(v)
    out = ca.if_else(skip, acc_over, ca.vertcat(ca.vec(P), p))
    return ca.Function("riccati_as_stage", [acc, H, G, q, c, fixed, dbar, skip, acc_over],
                       [out, ca.vec(K), k, min_piv])


def _forward_function(nx: int, nu: int, H_sp: ca.Sparsity, G_sp: ca.Sparsity) -> ca.Function:
    """One forward stage: the inputs, the next state and the stage's multipliers."""
    x = ca.SX.sym("x", nx)
    H, G, q, c, fixed, dbar = _stage_data(nx, nu, H_sp, G_sp)
    K = ca.reshape(ca.SX.sym("K", nu * nx), nu, nx)
    k = ca.SX.sym("k", nu)
    Pn = ca.reshape(ca.SX.sym("Pn", nx * nx), nx, nx)
    pn = ca.SX.sym("pn", nx)
    u = (1 - fixed) * (-K @ x - k) + fixed * dbar
    z = ca.vertcat(x, u)
    x_next = G @ z + c
    lam_gap = -(Pn @ x_next + pn)
    lam_u = fixed * (-(H @ z + q)[nx:] + G[:, nx:].T @ lam_gap)
    return ca.Function("riccati_as_forward", [x, H, G, q, c, fixed, dbar, ca.vec(K), k,
                                              ca.vec(Pn), pn],
                       [x_next, u, lam_gap, lam_u])


class RiccatiActiveSet:
    """Riccati solve of the SQP's QP on a guessed active set (see module docstring).

    Parameters
    ----------
    riccati
        The convexifier of the same transcription (its index maps are reused).
    lbw, ubw
        NLP bounds (which inputs and states have finite bounds).
    n_path
        Path inequalities per stage.
    max_sweeps
        Active-set updates (sweeps) before the attempt is given up.
    max_modified
        Stages with a modified ``R̃`` (each costs one more pass of the fold) before
        the attempt is given up.
    """

    def __init__(self, riccati: RiccatiConvexifier, lbw: np.ndarray, ubw: np.ndarray,
                 n_path: int, max_sweeps: int = 3, max_modified: int = 3):
        self.rc = rc = riccati
        self.N, self.nx, self.nu, self.ns = rc.N, rc.nx, rc.nu, rc.ns
        N, nx, nu, ns = self.N, self.nx, self.nu, self.ns
        self.n_path = n_path
        self.max_sweeps = max_sweeps
        self.max_modified = max_modified
        self.n_modified_last = 0
        self._last_stage_modified = False
        self.lbw, self.ubw = lbw, ubw
        # stage patterns (union over stages) of H_k (both triangles) and G_k
        st = rc.h_stage < N
        hi = np.concatenate([rc.h_i[st], rc.h_j[st]])
        hj = np.concatenate([rc.h_j[st], rc.h_i[st]])
        H_sp = ca.Sparsity.triplet(ns, ns, hi.tolist(), hj.tolist())
        G_sp = ca.Sparsity.triplet(nx, ns, rc.j_i.tolist(), rc.j_j.tolist())
        self._H_rows = np.asarray(H_sp.row(), dtype=np.int64)
        self._H_cols = np.repeat(np.arange(ns), np.diff(np.asarray(H_sp.colind())))
        self._G_rows = np.asarray(G_sp.row(), dtype=np.int64)
        self._G_cols = np.repeat(np.arange(ns), np.diff(np.asarray(G_sp.colind())))
        # where every stage nonzero comes from in hess_nz / jac_nz (last index: a zero)
        n_h = rc.h_stage.size
        h_src = np.full((N + 1, ns, ns), n_h, dtype=np.int64)
        h_src[rc.h_stage, rc.h_i, rc.h_j] = np.arange(n_h)
        h_src[rc.h_stage, rc.h_j, rc.h_i] = np.arange(n_h)
        self._h_take = h_src[:N][:, self._H_rows, self._H_cols].T  # (nnz, N), stage order
        self._hN_take = h_src[N, :nx, :nx]
        g_src = np.full((N, nx, ns), rc.n_jnz, dtype=np.int64)
        g_src[rc.j_stage, rc.j_i, rc.j_j] = rc.j_sel
        self._g_take = g_src[:, self._G_rows, self._G_cols].T
        self._hpad = np.zeros(n_h + 1)
        self._jpad = np.zeros(rc.n_jnz + 1)
        (sweep, forward) = compile_functions(
            [_stage_function(nx, nu, H_sp, G_sp).mapaccum("riccati_as_sweep", N),
             _forward_function(nx, nu, H_sp, G_sp).mapaccum("riccati_as_rollout", N)],
            f"riccati_as_{N}_{nx}_{nu}_{H_sp.nnz()}_{G_sp.nnz()}")
        self._sweep = FastCall(sweep)
        self._forward = FastCall(forward)
        self.u_idx = (np.arange(N)[:, None] * ns + nx + np.arange(nu)).reshape(-1)
        self.x_idx = np.concatenate([(np.arange(N)[:, None] * ns + np.arange(nx)).reshape(-1),
                                     N * ns + np.arange(nx)])
        blk = nx + n_path
        self.path_rows = (nx + np.arange(N)[:, None] * blk + nx + np.arange(n_path)).reshape(-1)
        self.attempts = 0
        self.accepted = 0

    # ------------------------------------------------------------- pieces
    def _stage_numpy(self, Hk, Gk, qk, ck, fk, dk, P1, p1, delta, test=False):
        """One stage with ``R̃`` modified (it failed the pivot test in the compiled sweep).

        ``test``: apply the pivot test here and modify only if it fails; returns
        whether it did as a fourth value.
        """
        nx = self.nx
        M = Hk + Gk.T @ P1 @ Gk
        m = qk + Gk.T @ (P1 @ ck + p1) + M[:, nx:] @ (fk * dk)
        free = 1.0 - fk
        R = free[:, None] * M[nx:, nx:] * free[None, :] + np.diag(fk)
        S = free[:, None] * M[nx:, :nx]
        r = free * m[nx:]
        modify = pivot_test(R, delta)[1] if test else True
        if modify:
            R, S = modify_stage(R, S, delta)
        K = np.linalg.solve(R, S)
        kk = np.linalg.solve(R, r)
        P = M[:nx, :nx] - S.T @ K
        P = 0.5 * (P + P.T)
        P[np.abs(P) < _FLUSH] = 0.0
        out = np.concatenate([P.reshape(-1, order="F"), m[:nx] - S.T @ kk])
        return (out, K, kk, modify) if test else (out, K, kk)

    def _dense(self, vals, rows, cols, shape):
        out = np.zeros(shape)
        out[rows, cols] = vals
        return out

    def _backward(self, data, fixed, dbar, delta):
        """Per stage (natural order, columns): ``[vec P_k; p_k]``, ``vec K_k``, ``k_k``.

        ``None`` if more than ``max_modified`` stages fail the pivot test. A failed
        stage is redone in NumPy with the modification; the fold then runs again
        with the stages done so far passed through (``skip``).
        """
        N, nx, nu, ns = self.N, self.nx, self.nu, self.ns
        Hn, Gn, q, c, accN = data
        rev = slice(None, None, -1)  # the fold runs k = N-1 .. 0
        args = [accN, Hn[:, rev], Gn[:, rev], q[:, rev], c[:, rev], fixed[:, rev],
                dbar[:, rev]]
        skip = np.zeros(N)
        over = np.zeros((nx * nx + nx, N))
        mods: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        n_mod, last_mod = 0, False
        if self._last_stage_modified:  # likely again: do it here, one fold pass saved
            out, Kj, kj, modified = self._stage_numpy(
                self._dense(Hn[:, N - 1], self._H_rows, self._H_cols, (ns, ns)),
                self._dense(Gn[:, N - 1], self._G_rows, self._G_cols, (nx, ns)),
                q[:, N - 1], c[:, N - 1], fixed[:, N - 1], dbar[:, N - 1],
                accN[: nx * nx].reshape(nx, nx, order="F"), accN[nx * nx :], delta, test=True)
            skip[0] = 1.0
            over[:, 0] = out
            mods[0] = (Kj, kj)
            n_mod += int(modified)
            last_mod = modified
        for _ in range(self.max_modified + 1):
            acc, K, kk, piv = self._sweep(*args, skip, over)
            acc = acc.reshape(N, nx * nx + nx).T.copy()  # column j: stage k = N-1-j
            bad = np.flatnonzero((piv < delta) & (skip == 0))
            if bad.size == 0:
                break
            j = int(bad[0])
            k = N - 1 - j
            prev = accN if j == 0 else acc[:, j - 1]
            out, Kj, kj = self._stage_numpy(
                self._dense(Hn[:, k], self._H_rows, self._H_cols, (ns, ns)),
                self._dense(Gn[:, k], self._G_rows, self._G_cols, (nx, ns)), q[:, k],
                c[:, k], fixed[:, k], dbar[:, k], prev[: nx * nx].reshape(nx, nx, order="F"),
                prev[nx * nx :], delta)
            skip[: j + 1] = 1.0
            over[:, :j] = acc[:, :j]
            over[:, j] = out
            mods[j] = (Kj, kj)
            n_mod += 1
            last_mod = last_mod or j == 0
        else:
            return None
        K = K.reshape(N, nu * nx).T.copy()
        kk = kk.reshape(N, nu).T.copy()
        for j, (Kj, kj) in mods.items():
            K[:, j] = Kj.reshape(-1, order="F")
            kk[:, j] = kj
        self.n_modified_last = n_mod
        self._last_stage_modified = last_mod
        return acc[:, rev], K[:, rev], kk[:, rev]

    # ----------------------------------------------------------------- use
    def reset(self) -> None:
        """Forget the previous call (a new closed-loop run starts).

        Whether the last stage needed the pivot modification last time decides
        the order of work in the next call (and so the last bits of the step).
        """
        self._last_stage_modified = False

    def solve(self, hess_nz: np.ndarray, jac_nz: np.ndarray, grad: np.ndarray,
              g: np.ndarray, lg: np.ndarray, ug: np.ndarray, lb: np.ndarray, ub: np.ndarray,
              w: np.ndarray, lam_w: np.ndarray, lam_g: np.ndarray, delta: float,
              active_distance: float, active_multiplier: float, tol: float,
              row_values: Callable[[np.ndarray], np.ndarray] | None = None) -> ActiveSetStep:
        """The QP step and multipliers if a guessed active set passes the KKT test.

        ``lg, ug, lb, ub`` are the QP's row and variable bounds (``lbg − g`` ...),
        ``w, lam_w, lam_g`` the iterate and its multipliers (the guess: inputs within
        ``active_distance`` of a bound whose multiplier is not of the wrong sign by
        more than ``active_multiplier``); ``row_values(d)`` gives ``J_g d`` (needed
        only with path inequalities).
        """
        self.attempts += 1
        N, nx, nu, ns = self.N, self.nx, self.nu, self.ns
        rc = self.rc
        lbw, ubw = self.lbw, self.ubw
        # state bounds or path inequalities predicted active: not for this method
        xi = self.x_idx
        at_x = (((ubw[xi] - w[xi]) <= active_distance) & (lam_w[xi] > active_multiplier)) | \
               (((w[xi] - lbw[xi]) <= active_distance) & (lam_w[xi] < -active_multiplier))
        if at_x.any():
            return ActiveSetStep(None, reason="a state bound is active")
        if self.n_path and np.any(np.abs(lam_g[self.path_rows]) > active_multiplier):
            return ActiveSetStep(None, reason="a path inequality is active")
        ui = self.u_idx
        at_up = ((ubw[ui] - w[ui]) <= active_distance) & (lam_w[ui] >= -active_multiplier)
        at_lo = ((w[ui] - lbw[ui]) <= active_distance) & (lam_w[ui] <= active_multiplier) \
            & ~at_up
        # stage data on the compiled functions' patterns (columns: stages)
        hp, jp = self._hpad, self._jpad
        hp[:-1] = hess_nz
        jp[:-1] = jac_nz
        Hn = hp[self._h_take]
        Gn = -jp[self._g_take]
        Hn[np.abs(Hn) < _FLUSH] = 0.0
        Gn[np.abs(Gn) < _FLUSH] = 0.0
        q = grad[: N * ns].reshape(N, ns).T
        c = -g[rc.dyn_rows].reshape(N, nx).T
        accN = np.concatenate([hp[self._hN_take].reshape(-1, order="F"), grad[N * ns :]])
        data = (Hn, Gn, q, c, accN)
        lb_u, ub_u = lb[ui], ub[ui]
        d = np.empty(w.size)
        for sweep in range(1, self.max_sweeps + 1):
            fixed = (at_up | at_lo).astype(float)
            dbar = np.where(at_up, ub_u, np.where(at_lo, lb_u, 0.0))
            F, D = fixed.reshape(N, nu).T, dbar.reshape(N, nu).T
            out = self._backward(data, F, D, delta)
            if out is None:
                return ActiveSetStep(None, sweeps=sweep, reason="too many modified stages")
            acc, K, kk = out  # natural stage order
            Pn = np.hstack([acc[:, 1:], accN[:, None]])
            x0 = lg[:nx]  # the initial-value rows fix d_x0
            X, U, lam_gap, lam_u = self._forward(x0, Hn, Gn, q, c, F, D, K, kk,
                                                 Pn[: nx * nx], Pn[nx * nx :])
            X = X.reshape(N, nx)
            stages = d[: N * ns].reshape(N, ns)
            stages[0, :nx] = x0
            stages[1:, :nx] = X[:-1]
            stages[:, nx:] = U.reshape(N, nu)
            d[N * ns :] = X[-1]
            if not np.all(np.isfinite(d)):
                return ActiveSetStep(None, sweeps=sweep, reason="non-finite step")
            lam_u = lam_u.copy()
            # KKT test of the QP
            du = d[ui]
            free = ~(at_up | at_lo)
            viol_up = free & (du > ub_u + tol)
            viol_lo = free & (du < lb_u - tol)
            wrong_up = at_up & (lam_u < -tol)
            wrong_lo = at_lo & (lam_u > tol)
            dx = d[xi]
            if np.any(dx > ub[xi] + tol) or np.any(dx < lb[xi] - tol):
                return ActiveSetStep(None, sweeps=sweep, reason="a state bound would be violated")
            if self.n_path:
                gp = row_values(d)[self.path_rows]
                pr = self.path_rows
                if np.any(gp > ug[pr] + tol) or np.any(gp < lg[pr] - tol):
                    return ActiveSetStep(None, sweeps=sweep,
                                         reason="a path inequality would be violated")
            if not (viol_up.any() or viol_lo.any() or wrong_up.any() or wrong_lo.any()):
                lam_w_out = np.zeros_like(w)
                lam_w_out[ui] = np.where(at_up, np.maximum(lam_u, 0.0),
                                         np.where(at_lo, np.minimum(lam_u, 0.0), 0.0))
                lam_g_out = np.zeros(g.size)
                P0 = acc[: nx * nx, 0].reshape(nx, nx, order="F")
                lam_g_out[:nx] = -(P0 @ x0 + acc[nx * nx :, 0])
                lam_g_out[rc.dyn_rows] = lam_gap
                self.accepted += 1
                return ActiveSetStep(d.copy(), lam_g_out, lam_w_out, sweep)
            at_up = (at_up & ~wrong_up) | viol_up
            at_lo = (at_lo & ~wrong_lo) | viol_lo
        return ActiveSetStep(None, sweeps=self.max_sweeps, reason="active set not found")
