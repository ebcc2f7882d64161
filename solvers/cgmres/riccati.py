"""Riccati preconditioner: the exact Newton matrix of ``F`` factorised stage-wise.

The Jacobian ``J = ∂F/∂U`` of the single-shooting residual is the reduced
Hessian of the (augmented) Lagrangian. It is never formed: it is the matrix of
the linear–quadratic problem (Ohtsuka 2004 §4 notes that C/GMRES needs a good
preconditioner when ``J`` is ill conditioned; the canal's flat quartic robot cost
and the sharp variance-reset potential make it so)

.. math::

    \\min_{δu}\\ \\sum_k \\tfrac12 \\begin{bmatrix}δx_k\\\\δu_k\\end{bmatrix}^T
        \\begin{bmatrix}Q_k & S_k^T\\\\ S_k & R_k\\end{bmatrix}
        \\begin{bmatrix}δx_k\\\\δu_k\\end{bmatrix} - \\tilde r_k^T δu_k
        + \\tfrac12 δx_N^T P_N δx_N
    \\quad\\text{s.t.}\\quad δx_{k+1} = A_k δx_k + B_k δu_k,\\ δx_0 = 0,

with ``A, B`` the Jacobians of the step ``F_Δτ``, ``Q, S, R`` the blocks of
``∇²_{(x,u)} H_k`` and ``P_N = ∇²(φ + Δτ b)(x_N)``, whose solution ``δu`` is
``J_uu^{-1} r``. The dummy unknowns ``(v, μ)`` enter only their own stage's two
equations ``2μ δv + 2v δμ = r_v`` and ``b δu + 2v δv = r_μ`` (``b = 2u − u_min −
u_max``), so they are eliminated per stage before the recursion, adding
``D = μ b² / (2v²)`` to ``R`` and ``−b r_v/(2v) + μ b r_μ/(2v²)`` to ``r̃``, and
recovered after it. Hence ``M = J^{-1}`` exactly at the point of factorisation
(the textbook Riccati recursion of the LQ problem):

* factorisation, once per update (backward, from ``P_N``)::

      R̄ = R + BᵀPB,  G = S + BᵀPA,  K = −R̄⁻¹G,  P ← Q + AᵀPA + GᵀK

* application to a vector, per GMRES iteration (backward then forward)::

      κ = −R̄⁻¹(Bᵀs − r̃),  s ← Aᵀs + Gᵀκ;   δu = K δx + κ,  δx ← A δx + B δu

As a *right* preconditioner of the forward-difference GMRES it leaves the
method matrix-free (every product still one ``F`` evaluation) and makes GMRES
converge in one or two iterations wherever the quadratic model holds. ``R̄`` is
regularised by ``ε_R I`` (option ``riccati_reg``) so a singular or indefinite
block gives a finite preconditioner; GMRES corrects what it gets wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from mpcbench.ocp import OCP
from solvers.cgmres.problem import Augmentation
from solvers.cgmres.residual import hamiltonian


@dataclass
class RiccatiFunctions:
    """SX stage functions of the Riccati factorisation and its application.

    Matrices travel as column-major vectors so that ``mapaccum`` stacks stages
    as columns.
    """

    factor: ca.Function  # (P', x, ū, λ', p, Δτ) -> (P, A, B, G, R̄⁻¹, K)
    terminal: ca.Function  # (x_N, p, Δτ) -> P_N
    backward: ca.Function  # (s', A, B, G, R̄⁻¹, ū, r) -> (s, κ)
    forward: ca.Function  # (δx, A, B, K, κ, ū, r) -> (δx', z)


def riccati_functions(ocp: OCP, aug: Augmentation, integrator: str,
                      reg: float) -> RiccatiFunctions:
    """Build the stage functions (module docstring) for ``ocp`` augmented by ``aug``."""
    nx, nu, nd = ocp.nx, ocp.nu, aug.n_dummy
    nb = nu + 2 * nd
    x = ca.SX.sym("x", nx)
    ub = ca.SX.sym("ubar", nb)
    lam = ca.SX.sym("lam_next", nx)
    dtau = ca.SX.sym("dtau")
    p = ocp.p
    u, v, mu = ub[:nu], ub[nu:nu + nd], ub[nu + nd:]
    H, x_next = hamiltonian(ocp, aug, x, ub, lam, dtau, integrator)
    xu = ca.vertcat(x, u)
    Hxu_full, _ = ca.hessian(H, xu)
    Q, S, R = Hxu_full[:nx, :nx], Hxu_full[nx:, :nx], Hxu_full[nx:, nx:]
    A, B = ca.jacobian(x_next, x), ca.jacobian(x_next, u)
    idx = list(aug.bounded_u)
    b = [2 * u[i] - ocp.u_lb[i] - ocp.u_ub[i] for i in idx]
    vs = [_guard(v[j]) for j in range(nd)]
    Dvec = ca.SX.zeros(nu)
    for j, i in enumerate(idx):
        Dvec[i] = mu[j] * b[j] ** 2 / (2 * vs[j] ** 2)
    R = R + ca.diag(Dvec)

    Pn = ca.SX.sym("P_next", nx * nx)
    Pm = ca.reshape(Pn, nx, nx)
    Rbar = R + B.T @ Pm @ B + reg * ca.SX.eye(nu)
    G = S + B.T @ Pm @ A
    Rinv = ca.solve(Rbar, ca.SX.eye(nu))
    K = -Rinv @ G
    P = Q + A.T @ Pm @ A + G.T @ K
    P = (P + P.T) / 2
    vec = ca.vec
    A_sp, B_sp = A.sparsity(), B.sparsity()
    factor = ca.Function("ric_factor", [Pn, x, ub, lam, p, dtau],
                         [vec(P), _nonzeros(A), _nonzeros(B), vec(G), vec(Rinv), vec(K)])
    phi = ca.Function("phi", [ocp.x, ocp.p], [ocp.l_terminal])
    bar = ca.Function("bar", [ocp.x], [aug.state_barrier(ocp, ocp.x)])
    PN, _ = ca.hessian(phi(x, p) + dtau * bar(x), x)
    terminal = ca.Function("ric_terminal", [x, p, dtau], [vec(PN)])

    # application: vectors r = (r_u, r_v, r_μ) of one stage
    r = ca.SX.sym("r", nb)
    sn = ca.SX.sym("s_next", nx)
    # A and B travel as their structural nonzeros (the canal's A is nearly diagonal):
    # the sweeps then cost O(nnz) instead of O(n_x²) for them
    Av, Bv = ca.SX.sym("A", A_sp.nnz()), ca.SX.sym("B", B_sp.nnz())
    Gv = ca.SX.sym("G", nu * nx)
    Rv, Kv = ca.SX.sym("Rinv", nu * nu), ca.SX.sym("K", nu * nx)
    Am, Bm = ca.SX(A_sp, Av), ca.SX(B_sp, Bv)
    Gm, Rm, Km = ca.reshape(Gv, nu, nx), ca.reshape(Rv, nu, nu), ca.reshape(Kv, nu, nx)
    rt = r[:nu]
    for j, i in enumerate(idx):  # eliminate (δv, δμ): reduced right-hand side r̃
        rv, rm = r[nu + j], r[nu + nd + j]
        rt[i] = rt[i] - b[j] * rv / (2 * vs[j]) + mu[j] * b[j] * rm / (2 * vs[j] ** 2)
    kappa = -Rm @ (Bm.T @ sn - rt)
    s = Am.T @ sn + Gm.T @ kappa
    backward = ca.Function("ric_bwd", [sn, Av, Bv, Gv, Rv, ub, r], [s, kappa])
    dx = ca.SX.sym("dx", nx)
    kap = ca.SX.sym("kappa", nu)
    du = Km @ dx + kap
    z = [du[i] for i in range(nu)] + [ca.SX(0)] * (2 * nd)
    for j, i in enumerate(idx):  # recover (δv, δμ) from δu
        zv = (r[nu + nd + j] - b[j] * du[i]) / (2 * vs[j])
        z[nu + j] = zv
        z[nu + nd + j] = (r[nu + j] - 2 * mu[j] * zv) / (2 * vs[j])
    forward = ca.Function("ric_fwd", [dx, Av, Bv, Kv, kap, ub, r],
                          [Am @ dx + Bm @ du, ca.vertcat(*z)])
    return RiccatiFunctions(factor, terminal, backward, forward)


def _nonzeros(M: ca.SX) -> ca.SX:
    """The structural nonzeros of ``M`` as a column (column-major order)."""
    return ca.vertcat(*M.nonzeros())


def _guard(v: ca.SX, tiny: float = 1e-12) -> ca.SX:
    """``v`` kept away from zero with its sign (dummies are positive on the branch used)."""
    return ca.if_else(ca.fabs(v) > tiny, v, tiny)


class RiccatiPreconditioner:
    """Factorise once at ``(X, Λ, U)``, then apply ``M ≈ J^{-1}`` to MX vectors.

    Parameters
    ----------
    rf
        The stage functions.
    N, nx, nu, nb
        Horizon, state, input and unknowns-per-stage sizes.
    """

    def __init__(self, rf: RiccatiFunctions, N: int, nx: int, nu: int, nb: int):
        self.rf, self.N, self.nx, self.nu, self.nb = rf, N, nx, nu, nb
        self._rev = list(range(N - 1, -1, -1))
        self._factor = rf.factor.mapaccum(N)
        self._bwd = rf.backward.mapaccum(N)
        self._fwd = rf.forward.mapaccum(N)

    def factorise(self, Xs: ca.MX, U: ca.MX, Lam: ca.MX, xN: ca.MX, p: ca.MX,
                  dtau: ca.MX) -> None:
        """``Xs = [x_0..x_{N-1}]``, ``Lam = [λ_1..λ_N]``, ``xN`` the last state."""
        rev = self._rev
        PN = self.rf.terminal(xN, p, dtau)
        _, A, B, G, Ri, K = self._factor(PN, Xs[:, rev], U[:, rev], Lam[:, rev], p, dtau)
        self._A, self._B, self._G, self._Ri = A, B, G, Ri  # reversed stage order
        self._K = K[:, rev]
        self._Af, self._Bf = A[:, rev], B[:, rev]
        self._U, self._Urev = U, U[:, rev]

    def apply(self, r: ca.MX) -> ca.MX:
        """``M r`` for ``r`` an ``(n_ū N) × 1`` vector (stage-major like ``vec(U)``)."""
        rev = self._rev
        Rm = ca.reshape(r, self.nb, self.N)
        _, kap = self._bwd(ca.MX.zeros(self.nx, 1), self._A, self._B, self._G, self._Ri,
                           self._Urev, Rm[:, rev])
        _, z = self._fwd(ca.MX.zeros(self.nx, 1), self._Af, self._Bf, self._K, kap[:, rev],
                         self._U, Rm)
        return ca.reshape(z, self.nb * self.N, 1)
