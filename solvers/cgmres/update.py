"""The whole C/GMRES update as one CasADi function (compiled to C by the backend).

One call does, for the current unknowns ``U`` (and ``X, Λ`` in multiple shooting)
and the measured state ``x`` (Ohtsuka 2004, §3; thesis ch. 5):

1. ``F = F(U, x, t)`` — the optimality residual of the plan applied now;
2. ``ẋ = f(x, u_0)`` and ``F_xt = F(U, x + hẋ, t + h)``;
3. ``b = -ζ F - (F_xt - F)/h``; ``A v = |v| (F(U + h v/|v|, x + hẋ, t + h) - F_xt)/h``
   (the step normalised, so that a large preconditioned direction keeps the
   difference in its linear range);
4. ``k`` GMRES iterations for ``A U̇ = b`` from the previous ``U̇``, right-
   preconditioned by the Riccati factorisation of the exact Newton matrix at
   ``(U, x)`` (:mod:`.riccati`, factorised once per update);
5. ``U ← U + Δt U̇`` (and ``X, Λ`` along their condensed directions).

That is ``k + 3`` evaluations of ``F`` per update. With ``ẋ`` switched off and
``ζ = 1/Δt`` the same function is one inexact Newton–GMRES step on ``F(·, x) = 0``,
which is how the backend initialises.
"""

from __future__ import annotations

import casadi as ca

from solvers.cgmres.gmres import fdgmres
from solvers.cgmres.residual import HorizonResidual
from solvers.cgmres.riccati import RiccatiFunctions, RiccatiPreconditioner

UPDATE_INPUTS = ["U", "X", "Lam", "x", "p", "Udot0", "dtau", "dtau_h", "h", "zeta", "Dt",
                 "xdot_on"]
UPDATE_OUTPUTS = ["U_next", "Udot", "X_next", "Lam_next", "X_plan", "Lam_plan", "F_norm", "Fu_norm",
                  "gmres_residual", "cost"]


def build_update(hr: HorizonResidual, nb: int, np_: int, k: int, multiple: bool,
                 name: str, precondition: str = "riccati",
                 riccati: RiccatiFunctions | None = None) -> ca.Function:
    """The update function; inputs :data:`UPDATE_INPUTS`, outputs :data:`UPDATE_OUTPUTS`.

    Parameters
    ----------
    hr
        The horizon residual builder.
    nb
        Unknowns per stage ``n_u + 2 n_dummy``.
    np_
        Number of OCP parameters.
    k
        GMRES iterations.
    multiple
        Multiple shooting (``X``, ``Λ`` are unknowns) or single shooting (they are
        ignored on input and returned as the rollout / costates of ``U``).
    precondition
        Right preconditioner of GMRES: ``"riccati"`` the exact inverse of the Newton
        matrix at the current iterate, factorised once per update
        (:mod:`.riccati`, needs ``riccati``); ``"block"`` the stage-wise block
        inverse of ``∂²H/∂ū²`` (:func:`.residual.stage_functions`); ``"none"``.
        Products stay one ``F`` evaluation each.
    riccati
        Stage functions of the Riccati preconditioner.
    """
    if precondition == "riccati" and riccati is None:
        raise ValueError("precondition='riccati' needs the Riccati stage functions")
    N, nx, nu = hr.N, hr.nx, hr.nu
    U = ca.MX.sym("U", nb, N)
    X = ca.MX.sym("X", nx, N)
    Lam = ca.MX.sym("Lam", nx, N)
    x = ca.MX.sym("x", nx)
    p = ca.MX.sym("p", np_)
    Udot0 = ca.MX.sym("Udot0", nb, N)
    dtau, dtau_h, h, zeta, Dt, xdot_on = (ca.MX.sym(n) for n in UPDATE_INPUTS[6:])
    zero = ca.MX.zeros(nx, N)
    if multiple:
        Fu, E, R = hr.residuals(U, X, Lam, x, p, dtau)
        Xb, Lb = X, Lam
        F_norm = ca.sqrt(ca.sumsqr(Fu) + ca.sumsqr(E) + ca.sumsqr(R))
        c = 1 - h * zeta
        cE, cR = c * E, c * R
    else:
        Fu, Xb, Lb = hr.condensed(U, x, zero, zero, p, dtau)
        F_norm = ca.norm_fro(Fu)
        cE = cR = zero
    xdot = xdot_on * hr.sf.dyn(x, U[:nu, 0], p)
    xh = x + h * xdot
    Fxt, Xxt, Lxt = hr.condensed(U, xh, cE, cR, p, dtau_h)
    n = nb * N
    b = ca.reshape(-zeta * Fu - (Fxt - Fu) / h, n, 1)
    side: list[tuple[ca.MX, ca.MX]] = []

    def apply_a(v: ca.MX) -> ca.MX:
        # the difference step is h in norm whatever |v| (a preconditioned direction
        # can be large): A v ≈ |v| (F(U + h v/|v|) - F_xt) / h
        nv = ca.norm_2(v)
        scale = ca.if_else(nv > 1e-300, nv, 1)
        Fv, Xv, Lv = hr.condensed(U + (h / scale) * ca.reshape(v, nb, N), xh, cE, cR, p,
                                  dtau_h)
        side.append((Xxt + scale * (Xv - Xxt), Lxt + scale * (Lv - Lxt)))
        return ca.reshape(scale * (Fv - Fxt) / h, n, 1)

    if precondition == "riccati":
        pc = RiccatiPreconditioner(riccati, N, nx, nu, nb)
        pc.factorise(ca.horzcat(x, Xb[:, : N - 1]), U, Lb, Xb[:, N - 1], p, dtau)
        precond = pc.apply
    elif precondition == "block":
        Xs = ca.horzcat(x, Xb[:, : N - 1])
        A_diag = hr.sf.hess_diag.map(N)(Xs, U, Lb, p, dtau)
        prec_map = hr.sf.precond.map(N)

        def precond(v: ca.MX) -> ca.MX:
            return ca.reshape(prec_map(A_diag, U, ca.reshape(v, nb, N)), n, 1)
    else:
        precond = None
    udot, res, y, _ = fdgmres(apply_a, b, ca.reshape(Udot0, n, 1), k, precond)
    Udot = ca.reshape(udot, nb, N)
    U_next = U + Dt * Udot
    if multiple:
        Xh = side[0][0] + sum((y[j] * (side[j + 1][0] - Xxt) for j in range(k)), ca.MX(0))
        Lh = side[0][1] + sum((y[j] * (side[j + 1][1] - Lxt) for j in range(k)), ca.MX(0))
        X_next = X + Dt * (Xh - X) / h
        L_next = Lam + Dt * (Lh - Lam) / h
    else:
        X_next, L_next = Xb, Lb
    cost = hr.cost(Xb, U, x, p, dtau)
    return ca.Function(
        name, [U, X, Lam, x, p, Udot0, dtau, dtau_h, h, zeta, Dt, xdot_on],
        [U_next, Udot, X_next, L_next, Xb, Lb, F_norm, ca.norm_fro(Fu), res, cost],
        UPDATE_INPUTS, UPDATE_OUTPUTS,
    )


def build_residual(hr: HorizonResidual, nb: int, np_: int, multiple: bool,
                   name: str) -> ca.Function:
    """One evaluation of ``F`` (the unit of the speed benchmark).

    Single shooting: ``(U, x, p, dtau) -> (H_ū, X, Λ)``; multiple shooting:
    ``(U, X, Λ, x, p, dtau) -> (H_ū, E, R)``.
    """
    N, nx = hr.N, hr.nx
    U = ca.MX.sym("U", nb, N)
    X = ca.MX.sym("X", nx, N)
    Lam = ca.MX.sym("Lam", nx, N)
    x = ca.MX.sym("x", nx)
    p = ca.MX.sym("p", np_)
    dtau = ca.MX.sym("dtau")
    if multiple:
        out = hr.residuals(U, X, Lam, x, p, dtau)
        return ca.Function(name, [U, X, Lam, x, p, dtau], list(out),
                           ["U", "X", "Lam", "x", "p", "dtau"], ["Fu", "E", "R"])
    zero = ca.MX.zeros(nx, N)
    out = hr.condensed(U, x, zero, zero, p, dtau)
    return ca.Function(name, [U, x, p, dtau], list(out), ["U", "x", "p", "dtau"],
                       ["Fu", "X", "Lam"])
