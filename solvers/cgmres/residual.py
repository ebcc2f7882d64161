"""The optimality residual ``F`` of the Euler-discretised problem, over the whole horizon.

Unknowns per stage ``ū_k = [u_k; v_k; μ_k]`` (inputs, dummies, dummy multipliers);
``U = [ū_0, ..., ū_{N-1}]`` is an ``(n_ū, N)`` matrix. With the discrete Hamiltonian
(Ohtsuka 2004, eq. (5) discretised; thesis ch. 5)

.. math::

    H_k = Δτ\\,\\big(L(x_k, u_k) + b(x_k) - r_v 1^T v_k\\big)
          + λ_{k+1}^T F_{Δτ}(x_k, u_k) + μ_k^T c(u_k, v_k),

with ``F_Δτ`` the transcription's step (explicit Euler ``x + Δτ f`` by default),
the first-order conditions are::

    x_{k+1} = F_Δτ(x_k, u_k),  x_0 = x              (states, forward)
    λ_N = ∂φ/∂x(x_N) + Δτ ∂b/∂x(x_N),  λ_k = ∂H_k/∂x  (costates, backward)
    ∂H_k/∂ū_k = 0                                    (F, per stage)

These are exactly the KKT conditions of the common NLP augmented as in
:mod:`.problem`: ``∂H_k/∂u_k`` is the gradient of its Lagrangian with respect to
``u_k`` and ``λ_k`` equals minus the transcription's multiplier of
``x_k - F(x_{k-1}, u_{k-1}) = 0``.

**Single shooting** eliminates states and costates: ``F(U, x) = [∂H_k/∂ū_k]_k``.
**Multiple shooting** keeps ``X = [x_1..x_N]`` and ``Λ = [λ_1..λ_N]`` as unknowns with
residuals ``E_k = x_{k+1} - F_Δτ(x_k, u_k)`` and ``R_k = λ_k - ∂H_k/∂x_k`` and is
condensed (Katayama & Ohtsuka): the recursions are run with the residuals added,
``x̂_{k+1} = F_Δτ(x̂_k, û_k) + c E_k`` and ``λ̂_k = ∂H/∂x + c R_k``, so that with
``c = 1 - hζ`` a finite-difference step along ``U̇`` makes ``E`` and ``R`` decay as
``Ė = -ζE``, ``Ṙ = -ζR``, and GMRES works in dimension ``N n_ū`` only.

Everything is built from two small SX stage functions evaluated over the horizon with
``mapaccum`` (forward states, reversed backward costates), so that generated C stays
the size of one stage and loops over stages. The forward stage hands the step's
``tanh`` and ``exp`` values on to the backward stage, which differentiates through
them instead of evaluating them again (:mod:`.tape`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from mpcbench.ocp import OCP
from mpcbench.solvers.cgmres.problem import Augmentation
from mpcbench.solvers.cgmres.replay import stage_function
from mpcbench.solvers.cgmres.tape import Outsourced, outsource


def step_expr(ocp: OCP, x: ca.SX, u: ca.SX, dtau: ca.SX, integrator: str) -> ca.SX:
    """``F_Δτ(x, u, p)`` with a symbolic interval (a growing horizon changes Δτ)."""
    f = ca.Function("f", [ocp.x, ocp.u, ocp.p], [ocp.f])
    p = ocp.p
    if integrator == "euler":
        return x + dtau * f(x, u, p)
    k1 = f(x, u, p)
    k2 = f(x + dtau / 2 * k1, u, p)
    k3 = f(x + dtau / 2 * k2, u, p)
    k4 = f(x + dtau * k3, u, p)
    return x + dtau / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def hamiltonian(ocp: OCP, aug: Augmentation, x: ca.SX, ub: ca.SX, lam: ca.SX, dtau: ca.SX,
                integrator: str, step: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
    """``(H_k, F_Δτ(x_k, u_k))``: the discrete Hamiltonian of the module docstring.

    ``ub = [u; v; μ]`` holds inputs, dummies and dummy multipliers, ``lam`` is
    ``λ_{k+1}``. ``step`` is the step's expression if it is given (the step with its
    handed-on values as symbols, :mod:`.tape`).
    """
    nu, nd = ocp.nu, aug.n_dummy
    u, v, mu = ub[:nu], ub[nu:nu + nd], ub[nu + nd:]
    lfun = ca.Function("l", [ocp.x, ocp.u, ocp.p], [ocp.l])
    bar = ca.Function("bar", [ocp.x], [aug.state_barrier(ocp, ocp.x)])
    x_next = step_expr(ocp, x, u, dtau, integrator) if step is None else step
    H = dtau * (lfun(x, u, ocp.p) + bar(x) - aug.r_v * ca.sum1(v)) + ca.dot(lam, x_next)
    if nd:
        H += ca.dot(mu, aug.dummy_constraint(ocp, u, v))
    return H, x_next


@dataclass
class StageFunctions:
    """SX stage functions of the C/GMRES conditions (inputs use ``p`` and ``Δτ`` last)."""

    fwd: ca.Function  # (x, ū, e, p, Δτ) -> (F_Δτ(x, u) + e, t)   [t: .tape, handed on]
    bwd: ca.Function  # (λ', x, ū, r, t, p, Δτ) -> (H_x + r, H_ū)
    stage: ca.Function  # (x, ū, λ', p, Δτ) -> (H_x, H_ū)     [no accumulator]
    terminal: ca.Function  # (x_N, p, Δτ) -> φ_x + Δτ b_x
    cost: ca.Function  # (x, u, p, Δτ) -> Δτ L  (the common NLP's stage cost)
    merit: ca.Function  # (x, ū, p, Δτ) -> Δτ (L + b - r_v 1ᵀv)  (the augmented stage cost)
    terminal_merit: ca.Function  # (x_N, p, Δτ) -> φ + Δτ b
    terminal_cost: ca.Function  # (x_N, p) -> φ
    dyn: ca.Function  # (x, u, p) -> f
    hess_diag: ca.Function  # (x, ū, λ', p, Δτ) -> diag ∂²H/∂u²
    precond: ca.Function  # (a, ū, r) -> block-diagonal inverse applied to r


def stage_functions(ocp: OCP, aug: Augmentation, integrator: str = "euler") -> StageFunctions:
    """Build the stage functions of the discrete Hamiltonian ``H_k``."""
    nx, nu, nd = ocp.nx, ocp.nu, aug.n_dummy
    x = ca.SX.sym("x", nx)
    ub = ca.SX.sym("ubar", nu + 2 * nd)
    lam = ca.SX.sym("lam_next", nx)
    e = ca.SX.sym("e", nx)
    r = ca.SX.sym("r", nx)
    dtau = ca.SX.sym("dtau")
    p = ocp.p
    u, v, mu = ub[:nu], ub[nu:nu + nd], ub[nu + nd:]
    lfun = ca.Function("l", [ocp.x, ocp.u, ocp.p], [ocp.l])
    bar = ca.Function("bar", [ocp.x], [aug.state_barrier(ocp, ocp.x)])
    H, x_next = hamiltonian(ocp, aug, x, ub, lam, dtau, integrator)
    Hx, Hub = ca.gradient(H, x), ca.gradient(H, ub)
    # the backward stage takes the step's tanh/exp values from the forward stage
    try:
        tape = outsource(x_next, [x, ub, p, dtau])
    except NotImplementedError:
        tape = Outsourced(x_next, x_next, *(ca.SX(0, 1),) * 4)
    H_t, _ = hamiltonian(ocp, aug, x, ub, lam, dtau, integrator, step=tape.expr)
    grad_t = tape.gradient(H_t, ca.vertcat(x, ub))
    phi = ca.Function("phi", [ocp.x, ocp.p], [ocp.l_terminal])
    lamN = ca.gradient(phi(x, p) + dtau * bar(x), x)
    # Preconditioner: per stage and bounded input the 3×3 block of ∂²H/∂ū² in
    # (u_i, v_i, μ_i) with the exact diagonal a_i = ∂²H/∂u_i², inverted by Cramer's
    # rule (identity where singular). It fixes the scale of the flat directions
    # (a quartic robot-effort cost has ∂²L/∂u² ≈ 0 at rest) that stall GMRES.
    a = ca.SX.sym("a", nu)
    rr = ca.SX.sym("r", nu + 2 * nd)
    z = [None] * (nu + 2 * nd)
    tiny = 1e-12
    bounded = set(aug.bounded_u)
    for i in range(nu):
        if i not in bounded:
            z[i] = ca.if_else(ca.fabs(a[i]) > tiny, rr[i] / a[i], rr[i])
    for j, i in enumerate(aug.bounded_u):  # B = [[a, 0, b], [0, m, d], [b, d, 0]]
        ai, m = a[i], 2 * mu[j]
        bi, di = 2 * u[i] - ocp.u_lb[i] - ocp.u_ub[i], 2 * v[j]
        r1, r2, r3 = rr[i], rr[nu + j], rr[nu + nd + j]
        det = -ai * di**2 - m * bi**2
        ok = ca.fabs(det) > tiny
        z[i] = ca.if_else(ok, (-di**2 * r1 + bi * di * r2 - m * bi * r3) / det, r1)
        z[nu + j] = ca.if_else(ok, (bi * di * r1 - bi**2 * r2 - ai * di * r3) / det, r2)
        z[nu + nd + j] = ca.if_else(ok, (-m * bi * r1 - ai * di * r2 + ai * m * r3) / det, r3)
    Huu = ca.diag(ca.hessian(H, u)[0])
    return StageFunctions(
        fwd=stage_function("cg_fwd", [x, ub, e, p, dtau], [tape.value + e, tape.handed]),
        bwd=stage_function("cg_bwd", [lam, x, ub, r, tape.t, p, dtau],
                           [grad_t[:nx] + r, grad_t[nx:]]),
        stage=stage_function("cg_stage", [x, ub, lam, p, dtau], [Hx, Hub]),
        terminal=stage_function("cg_terminal", [x, p, dtau], [lamN]),
        cost=stage_function("cg_cost", [x, u, p, dtau], [dtau * lfun(x, u, p)]),
        merit=stage_function("cg_merit_stage", [x, ub, p, dtau],
                             [dtau * (lfun(x, u, p) + bar(x) - aug.r_v * ca.sum1(v))]),
        terminal_merit=stage_function("cg_merit_terminal", [x, p, dtau],
                                      [phi(x, p) + dtau * bar(x)]),
        terminal_cost=stage_function("cg_phi", [x, p], [phi(x, p)]),
        dyn=stage_function("cg_f", [ocp.x, ocp.u, ocp.p], [ocp.f]),
        hess_diag=stage_function("cg_hdiag", [x, ub, lam, p, dtau], [Huu]),
        precond=stage_function("cg_prec", [a, ub, rr], [ca.vertcat(*z)]),
    )


class HorizonResidual:
    """``F`` over the horizon as MX expressions of horizon-sized symbols.

    Parameters
    ----------
    sf
        Stage functions.
    N, nx, nu
        Horizon length and sizes (``nu`` the physical inputs).
    """

    def __init__(self, sf: StageFunctions, N: int, nx: int, nu: int):
        self.sf, self.N, self.nx, self.nu = sf, N, nx, nu
        self._fwd = sf.fwd.mapaccum(N)
        self._bwd = sf.bwd.mapaccum(N)
        self._stage = sf.stage.map(N)
        self._cost = sf.cost.map(N)
        self._merit = sf.merit.map(N)
        self._rev = list(range(N - 1, -1, -1))

    def condensed(self, U: ca.MX, x0: ca.MX, E: ca.MX, R: ca.MX, p: ca.MX,
                  dtau: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        """``(H_ū, X̂, Λ̂)`` from the recursions with residuals ``E``, ``R`` added.

        With ``E = R = 0`` this is the single-shooting ``F(U, x0)``; with the
        residuals of a multiple-shooting iterate it reproduces that iterate's states
        and costates (module docstring).
        """
        N, nx = self.N, self.nx
        Xn, T = self._fwd(x0, U, E, p, dtau)  # x_1 .. x_N, the values handed on
        Xs = ca.horzcat(x0, Xn[:, : N - 1])  # x_0 .. x_{N-1}
        lamN = self.sf.terminal(Xn[:, N - 1], p, dtau) + R[:, N - 1]
        Rb = ca.horzcat(ca.MX.zeros(nx, 1), R[:, : N - 1])  # r for λ_0 .. λ_{N-1}
        rev = self._rev
        lam_rev, hu_rev = self._bwd(lamN, Xs[:, rev], U[:, rev], Rb[:, rev], T[:, rev], p,
                                    dtau)
        lam = lam_rev[:, self._rev]  # λ_0 .. λ_{N-1}
        Lam = ca.horzcat(lam[:, 1:], lamN)  # λ_1 .. λ_N
        return hu_rev[:, self._rev], Xn, Lam

    def residuals(self, U: ca.MX, X: ca.MX, Lam: ca.MX, x0: ca.MX, p: ca.MX,
                  dtau: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        """Multiple-shooting residuals ``(H_ū, E, R)`` at the unknowns ``(U, X, Λ)``."""
        N = self.N
        Xs = ca.horzcat(x0, X[:, : N - 1])
        E = X - self._fwd_map(Xs, U, p, dtau)
        Hx, Hu = self._stage(Xs, U, Lam, p, dtau)
        R = ca.horzcat(Lam[:, : N - 1] - Hx[:, 1:],
                       Lam[:, N - 1] - self.sf.terminal(X[:, N - 1], p, dtau))
        return Hu, E, R

    def _fwd_map(self, Xs: ca.MX, U: ca.MX, p: ca.MX, dtau: ca.MX) -> ca.MX:
        return self.sf.fwd.map(self.N)(Xs, U, ca.MX.zeros(self.nx, self.N), p, dtau)[0]

    def cost(self, X: ca.MX, U: ca.MX, x0: ca.MX, p: ca.MX, dtau: ca.MX) -> ca.MX:
        """The common NLP's objective ``Σ Δτ L(x_k, u_k) + φ(x_N)`` of a trajectory."""
        Xs = ca.horzcat(x0, X[:, : self.N - 1])
        return ca.sum2(self._cost(Xs, U[: self.nu, :], p, dtau)) + self.sf.terminal_cost(
            X[:, self.N - 1], p)

    def merit(self, U: ca.MX, x0: ca.MX, p: ca.MX, dtau: ca.MX) -> ca.MX:
        """The augmented problem's cost of the rollout of ``U``: the corrector's merit.

        ``Σ Δτ (L + b(x_k) - r_v 1ᵀv_k) + φ(x_N) + Δτ b(x_N)`` (the ``H_k`` of the module
        docstring without the multiplier terms; for the canal ``L, φ`` are the cost
        (4.35) with the chance barrier (4.31)). On the dummies' manifold
        (:meth:`.continuation.Continuation.condense`) it is the cost of
        :func:`.problem.augmented_ocp` and its gradient in ``u`` is the ``u`` rows of
        the single-shooting ``F``.
        """
        zero = ca.MX.zeros(self.nx, self.N)
        X, _ = self._fwd(x0, U, zero, p, dtau)
        Xs = ca.horzcat(x0, X[:, : self.N - 1])
        return ca.sum2(self._merit(Xs, U, p, dtau)) + self.sf.terminal_merit(
            X[:, self.N - 1], p, dtau)
