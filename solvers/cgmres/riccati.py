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

      R̄ = R + BᵀPB,  G = S + BᵀPA,  R̄ = L D Lᵀ,  W̃ = D⁻¹L⁻¹G,
      K = −R̄⁻¹G = −L⁻ᵀW̃,  P ← Q + AᵀPA + GᵀK = Q + AᵀPA − (L⁻¹G)ᵀW̃

* application to a vector, per GMRES iteration (backward then forward)::

      q = Bᵀs − r̃,  κ = −R̄⁻¹q,  s ← Aᵀs + Kᵀq;   δu = K δx + κ,  δx ← A δx + B δu

(``Kᵀq = −GᵀR̄⁻¹q = Gᵀκ``: the sweeps need ``K`` and ``R̄⁻¹`` only, as dense
products without the dependency chains of triangular solves.) ``R̄`` is
factorised by ``LDLᵀ`` without pivoting, which needs no definiteness: away from
an optimum the Newton matrix may be indefinite, and the preconditioner is then
still its exact inverse. Only the lower triangles of the symmetric ``P`` and
``R̄⁻¹`` are computed and passed on.

**Levenberg–Marquardt shift.** ``R̄`` gets ``ρ I`` added at factorisation time
(``ρ`` an input of the update, 0 by default): since the ``R_k`` are the diagonal
blocks of the LQ problem's Hessian in ``δu``, the recursion then inverts
``J_uu + ρ I`` — with the dummies eliminated as above, ``J + ρ P_u`` of the full
unknowns, ``P_u`` the physical inputs' rows — which is what the update's products
compute when the same ``ρ`` is given to them (:mod:`.update`).

As a *right* preconditioner of the forward-difference GMRES it leaves the
method matrix-free (every product still one ``F`` evaluation) and makes GMRES
converge in one or two iterations wherever the quadratic model holds. ``R̄`` is
regularised by ``ε_R I`` (option ``riccati_reg``) and a pivot of ``D`` smaller
than ``1e-12`` in magnitude is replaced by ``1e-12``, so a singular block gives a
finite preconditioner; GMRES corrects what it gets wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from mpcbench.ocp import OCP
from mpcbench.solvers.cgmres.problem import Augmentation
from mpcbench.solvers.cgmres.replay import stage_function
from mpcbench.solvers.cgmres.residual import hamiltonian


@dataclass
class RiccatiFunctions:
    """SX stage functions of the Riccati factorisation and its application.

    Matrices travel as column-major vectors so that ``mapaccum`` stacks stages
    as columns: ``P`` and ``R̄⁻¹`` as their lower triangles, ``A`` and ``B`` as
    their structural nonzeros. ``C`` holds the dummies' elimination coefficients
    ``b/(2v), μb/(2v²), 1/(2v), μ/v``, computed once per factorisation, so that the
    sweeps neither divide nor read ``ū``.
    """

    factor: ca.Function  # (P', x, ū, λ', p, Δτ, ρ) -> (P, A, B, R̄⁻¹, K, C)
    terminal: ca.Function  # (x_N, p, Δτ) -> P_N
    backward: ca.Function  # (s', A, B, R̄⁻¹, K, C, r) -> (s, κ)
    forward: ca.Function  # (δx, A, B, K, κ, C, r) -> (δx', z)


def riccati_functions(ocp: OCP, aug: Augmentation, integrator: str,
                      reg: float) -> RiccatiFunctions:
    """Build the stage functions (module docstring) for ``ocp`` augmented by ``aug``."""
    nx, nu, nd = ocp.nx, ocp.nu, aug.n_dummy
    nb = nu + 2 * nd
    x = ca.SX.sym("x", nx)
    ub = ca.SX.sym("ubar", nb)
    lam = ca.SX.sym("lam_next", nx)
    dtau = ca.SX.sym("dtau")
    rho = ca.SX.sym("rho")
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

    low = _lower_indices(nx)
    Pn = ca.SX.sym("P_next", len(low))
    Pm = _symmetric(Pn, nx)
    PA, PB = Pm @ A, Pm @ B
    Rbar = R + B.T @ PB + (reg + rho) * ca.SX.eye(nu)
    G = S + B.T @ PA
    Lm, d = _ldl(Rbar)
    Linv = _forward_unit(Lm, ca.SX.eye(nu))
    Wl = Linv @ G  # L⁻¹G
    Wt = ca.diag(1 / d) @ Wl  # D⁻¹L⁻¹G
    P = Q + A.T @ PA - Wl.T @ Wt  # only its lower triangle is kept
    Rinv = Linv.T @ ca.diag(1 / d) @ Linv  # likewise
    K = -Linv.T @ Wt
    A_sp, B_sp = A.sparsity(), B.sparsity()
    low_u = _lower_indices(nu)
    # the dummies' elimination coefficients b/(2v), μb/(2v²), 1/(2v), μ/v (module docstring)
    coef = [ca.vertcat(*[b[j] / (2 * vs[j]) for j in range(nd)]),
            ca.vertcat(*[mu[j] * b[j] / (2 * vs[j] ** 2) for j in range(nd)]),
            ca.vertcat(*[1 / (2 * vs[j]) for j in range(nd)]),
            ca.vertcat(*[mu[j] / vs[j] for j in range(nd)])]
    factor = stage_function("ric_factor", [Pn, x, ub, lam, p, dtau, rho],
                            [_entries(P, low), _nonzeros(A), _nonzeros(B),
                             _entries(Rinv, low_u), ca.vec(K),
                             ca.densify(ca.vertcat(*coef)) if nd else ca.SX(0, 1)])
    phi = ca.Function("phi", [ocp.x, ocp.p], [ocp.l_terminal])
    bar = ca.Function("bar", [ocp.x], [aug.state_barrier(ocp, ocp.x)])
    PN, _ = ca.hessian(phi(x, p) + dtau * bar(x), x)
    terminal = stage_function("ric_terminal", [x, p, dtau], [_entries(PN, low)])

    # application: vectors r = (r_u, r_v, r_μ) of one stage
    r = ca.SX.sym("r", nb)
    sn = ca.SX.sym("s_next", nx)
    # A and B travel as their structural nonzeros (the canal's A is nearly diagonal):
    # the sweeps then cost O(nnz) instead of O(n_x²) for them
    Av, Bv = ca.SX.sym("A", A_sp.nnz()), ca.SX.sym("B", B_sp.nnz())
    Rv, Kv = ca.SX.sym("Rinv", len(low_u)), ca.SX.sym("K", nu * nx)
    Cv = ca.SX.sym("C", 4 * nd)
    c1, c2, c3, c4 = (Cv[m * nd:(m + 1) * nd] for m in range(4))
    Am, Bm = ca.SX(A_sp, Av), ca.SX(B_sp, Bv)
    Rm, Km = _symmetric(Rv, nu), ca.reshape(Kv, nu, nx)
    rt = r[:nu]
    for j, i in enumerate(idx):  # eliminate (δv, δμ): reduced right-hand side r̃
        rt[i] = rt[i] - c1[j] * r[nu + j] + c2[j] * r[nu + nd + j]
    q = Bm.T @ sn - rt
    backward = stage_function("ric_bwd", [sn, Av, Bv, Rv, Kv, Cv, r],
                              [Am.T @ sn + Km.T @ q, -Rm @ q])
    dx = ca.SX.sym("dx", nx)
    kap = ca.SX.sym("kappa", nu)
    du = Km @ dx + kap
    z = [du[i] for i in range(nu)] + [ca.SX(0)] * (2 * nd)
    for j, i in enumerate(idx):  # recover (δv, δμ) from δu
        zv = c3[j] * r[nu + nd + j] - c1[j] * du[i]
        z[nu + j] = zv
        z[nu + nd + j] = c3[j] * r[nu + j] - c4[j] * zv
    forward = stage_function("ric_fwd", [dx, Av, Bv, Kv, kap, Cv, r],
                             [Am @ dx + Bm @ du, ca.vertcat(*z)])
    return RiccatiFunctions(factor, terminal, backward, forward)


def _lower_indices(n: int) -> list[tuple[int, int]]:
    """``(i, j)`` of the lower triangle of an ``n × n`` matrix, column by column."""
    return [(i, j) for j in range(n) for i in range(j, n)]


def _entries(M: ca.SX, index: list[tuple[int, int]]) -> ca.SX:
    """The entries ``M[i, j]`` listed in ``index``, as a dense column."""
    return ca.densify(ca.vertcat(*[M[i, j] for i, j in index]))


def _symmetric(v: ca.SX, n: int) -> ca.SX:
    """The symmetric ``n × n`` matrix whose lower triangle (column by column) is ``v``."""
    M = ca.SX.zeros(n, n)
    for m, (i, j) in enumerate(_lower_indices(n)):
        M[i, j] = v[m]
        M[j, i] = v[m]
    return M


def _ldl(M: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``M = L diag(d) Lᵀ`` with ``L`` unit lower triangular, no pivoting.

    Pivots smaller than 1e-12 in magnitude are replaced by 1e-12 (module docstring).
    """
    n = M.shape[0]
    L = ca.SX.eye(n)
    d = [ca.SX(0)] * n
    for j in range(n):
        dj = M[j, j] - sum((L[j, m] ** 2 * d[m] for m in range(j)), ca.SX(0))
        d[j] = _guard(dj)
        for i in range(j + 1, n):
            lij = M[i, j] - sum((L[i, m] * L[j, m] * d[m] for m in range(j)), ca.SX(0))
            L[i, j] = lij / d[j]
    return L, ca.vertcat(*d)


def _forward_unit(L: ca.SX, B: ca.SX) -> ca.SX:
    """``L⁻¹B`` for ``L`` unit lower triangular (forward substitution, row by row)."""
    rows = []
    for i in range(L.shape[0]):
        row = B[i, :]
        for m in range(i):
            row = row - L[i, m] * rows[m]
        rows.append(row)
    return ca.vertcat(*rows)


def _nonzeros(M: ca.SX) -> ca.SX:
    """The structural nonzeros of ``M`` as a column (column-major order)."""
    return ca.vertcat(*M.nonzeros())


def _guard(v: ca.SX, tiny: float = 1e-12) -> ca.SX:
    """``v`` kept away from zero with its sign (dummies are positive on the branch used)."""
    return ca.if_else(ca.fabs(v) > tiny, v, tiny)


class RiccatiPreconditioner:
    """Factorise once at ``(X, Λ, U)``, then apply ``M ≈ J^{-1}`` to MX vectors.

    The factorisation is a list of horizon arrays (:meth:`factorise`), so that it can
    be computed in one function and applied in another.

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
                  dtau: ca.MX, rho: ca.MX | float = 0.0) -> list[ca.MX]:
        """The factors at ``Xs = [x_0..x_{N-1}]``, ``Lam = [λ_1..λ_N]``, ``xN`` the last state.

        ``rho`` shifts every ``R̄`` by ``ρ I``: the factors then invert ``J + ρ P_u``
        (the Levenberg–Marquardt matrix of the physical inputs, module docstring).

        ``[A, B, R̄⁻¹, K, C]``, one column per stage in the order the recursion meets
        them (reversed: column ``r`` is stage ``N - 1 - r``).
        """
        rev = self._rev
        PN = self.rf.terminal(xN, p, dtau)
        _, A, B, Ri, K, C = self._factor(PN, Xs[:, rev], U[:, rev], Lam[:, rev], p, dtau, rho)
        return [A, B, Ri, K, C]

    def apply(self, factors: list[ca.MX], r: ca.MX) -> ca.MX:
        """``M r`` for ``r`` an ``(n_ū N) × 1`` vector (stage-major like ``vec(U)``)."""
        rev = self._rev
        A, B, Ri, K, C = factors
        Rm = ca.reshape(r, self.nb, self.N)
        _, kap = self._bwd(ca.MX.zeros(self.nx, 1), A, B, Ri, K, C, Rm[:, rev])
        _, z = self._fwd(ca.MX.zeros(self.nx, 1), A[:, rev], B[:, rev], K[:, rev],
                         kap[:, rev], C[:, rev], Rm)
        return ca.reshape(z, self.nb * self.N, 1)
