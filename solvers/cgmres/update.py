"""The C/GMRES update: its pieces as CasADi expressions, and the update as one function.

One update does, for the current unknowns ``U`` (and ``X, Λ`` in multiple shooting)
and the measured state ``x`` (Ohtsuka 2004, §3; thesis ch. 5):

1. ``F = F(U, x, t)`` — the optimality residual of the plan applied now;
2. ``ẋ = f(x, u_0)`` and ``F_xt = F(U, x + hẋ, t + h)``;
3. ``b = -ζ F - (F_xt - F)/h``; ``A v = |v| (F(U + h v/|v|, x + hẋ, t + h) - F_xt)/h``
   (the step normalised, so that a large preconditioned direction keeps the
   difference in its linear range);
4. ``k`` GMRES iterations for ``(A + ρ P_u) U̇ = b`` from the previous ``U̇``,
   right-preconditioned by the Riccati factorisation of the exact Newton matrix at
   ``(U, x)`` shifted alike (:mod:`.riccati`, factorised once per update); ``P_u``
   selects the physical inputs' rows and ``ρ ≥ 0`` is a Levenberg–Marquardt shift
   (input ``rho``; ``ρ = 0`` is Ohtsuka's method);
5. ``U ← U + Δt U̇`` (and ``X, Λ`` along their condensed directions).

That is ``k + 3`` evaluations of ``F`` per update. With ``ẋ`` switched off and
``ζ = 1/Δt`` the same function is one inexact Newton–GMRES step on ``F(·, x) = 0``,
which is how the backend initialises and corrects; in single shooting ``F_xt = F``
is then not evaluated again (``k + 2`` evaluations).

:class:`UpdateGraph` states steps 1–3 and the preconditioner once. Two functions are
built from it: :func:`build_update`, the whole update as one CasADi graph with the
GMRES iterations unrolled (:mod:`.gmres`; it runs in CasADi's virtual machine when no
compiler is available), and :func:`build_update_parts`, the three pieces that the
compiled driver of :mod:`.native` calls from its GMRES loop in C.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from mpcbench.solvers.cgmres.gmres import fdgmres
from mpcbench.solvers.cgmres.residual import HorizonResidual
from mpcbench.solvers.cgmres.riccati import RiccatiFunctions, RiccatiPreconditioner

UPDATE_INPUTS = ["U", "X", "Lam", "x", "p", "Udot0", "dtau", "dtau_h", "h", "zeta", "Dt",
                 "xdot_on", "rho"]
UPDATE_OUTPUTS = ["U_next", "Udot", "X_next", "Lam_next", "X_plan", "Lam_plan", "F_norm", "Fu_norm",
                  "gmres_residual", "cost"]
#: what a product ``A v`` needs besides ``v`` (outputs of the "pre" piece); the last
#: four only in multiple shooting
PRODUCT_CONTEXT = ["U", "xh", "p", "dtau_h", "h", "Fxt", "rho", "E_scaled", "R_scaled", "Xxt",
                   "Lxt"]
#: how many of :data:`PRODUCT_CONTEXT` a single-shooting product needs
SINGLE_CONTEXT = 7
#: the other outputs of the "pre" piece (the update's outputs that do not depend on GMRES)
PRE_OUTPUTS = ["b", "X_plan", "Lam_plan", "F_norm", "Fu_norm", "cost"]


@dataclass
class ProductContext:
    """The point at which ``A v`` is differenced (names: :data:`PRODUCT_CONTEXT`)."""

    U: ca.MX
    xh: ca.MX
    p: ca.MX
    dtau_h: ca.MX
    h: ca.MX
    Fxt: ca.MX
    rho: ca.MX  # Levenberg–Marquardt shift ρ of A + ρ P_u
    E_scaled: ca.MX  # (1 - hζ) E, multiple shooting
    R_scaled: ca.MX  # (1 - hζ) R
    Xxt: ca.MX
    Lxt: ca.MX

    @staticmethod
    def names(multiple: bool) -> list[str]:
        return PRODUCT_CONTEXT if multiple else PRODUCT_CONTEXT[:SINGLE_CONTEXT]

    def values(self, multiple: bool) -> list[ca.MX]:
        return [getattr(self, name) for name in self.names(multiple)]


class UpdateGraph:
    """Steps 1–3 of the module docstring and the preconditioner, as MX expressions.

    Parameters
    ----------
    hr
        The horizon residual builder.
    nb
        Unknowns per stage ``n_u + 2 n_dummy``.
    np_
        Number of OCP parameters.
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
    products
        ``"difference"`` (forward differences of ``F``) or ``"exact"`` (forward-mode
        directional derivatives) for ``A v`` (:meth:`product`).
    """

    def __init__(self, hr: HorizonResidual, nb: int, np_: int, multiple: bool,
                 precondition: str = "riccati", riccati: RiccatiFunctions | None = None,
                 products: str = "difference"):
        if precondition == "riccati" and riccati is None:
            raise ValueError("precondition='riccati' needs the Riccati stage functions")
        self.hr, self.nb, self.multiple, self.precondition = hr, nb, multiple, precondition
        self.products = products
        N, nx, nu = hr.N, hr.nx, hr.nu
        self.n = nb * N
        on_u = ca.DM.zeros(nb, N)
        on_u[:nu, :] = 1
        self._on_u = on_u  # P_u: the physical inputs' rows of a stage matrix
        U = ca.MX.sym("U", nb, N)
        X = ca.MX.sym("X", nx, N)
        Lam = ca.MX.sym("Lam", nx, N)
        x = ca.MX.sym("x", nx)
        p = ca.MX.sym("p", np_)
        Udot0 = ca.MX.sym("Udot0", nb, N)
        dtau, dtau_h, h, zeta, Dt, xdot_on, rho = (ca.MX.sym(n) for n in UPDATE_INPUTS[6:])
        self.inputs = [U, X, Lam, x, p, Udot0, dtau, dtau_h, h, zeta, Dt, xdot_on, rho]
        zero = ca.MX.zeros(nx, N)
        if multiple:
            Fu, E, R = hr.residuals(U, X, Lam, x, p, dtau)
            Xb, Lb = X, Lam
            F_norm = ca.sqrt(ca.sumsqr(Fu) + ca.sumsqr(E) + ca.sumsqr(R))
            c = 1 - h * zeta
            cE, cR = c * E, c * R
        else:
            Fu, Xb, Lb = hr.condensed(U, x, zero, zero, p, dtau)
            cE = cR = zero
        xdot = xdot_on * hr.sf.dyn(x, U[:nu, 0], p)
        xh = x + h * xdot
        if multiple:
            Fxt, Xxt, Lxt = hr.condensed(U, xh, cE, cR, p, dtau_h)
        else:  # with ẋ switched off and Δτ unchanged (the corrector) F_xt is F itself
            same = ca.logic_and(xdot_on == 0, dtau_h == dtau)
            Fxt, Xxt, Lxt = _unless(same, hr, (Fu, Xb, Lb), U, xh, p, dtau_h)
        self.ctx = ProductContext(U, xh, p, dtau_h, h, Fxt, rho, cE, cR, Xxt, Lxt)
        self.b = ca.reshape(-zeta * Fu - (Fxt - Fu) / h, self.n, 1)
        self.Xb, self.Lb, self.Fu_norm = Xb, Lb, ca.norm_fro(Fu)
        self.F_norm = F_norm if multiple else self.Fu_norm
        self.cost = hr.cost(Xb, U, x, p, dtau)
        self.factors: list[ca.MX] = []
        if precondition == "riccati":
            self._ric = RiccatiPreconditioner(riccati, N, nx, nu, nb)
            self.factors = self._ric.factorise(ca.horzcat(x, Xb[:, : N - 1]), U, Lb,
                                               Xb[:, N - 1], p, dtau, rho)
        elif precondition == "block":
            Xs = ca.horzcat(x, Xb[:, : N - 1])
            self.factors = [hr.sf.hess_diag.map(N)(Xs, U, Lb, p, dtau)]

    def pre_values(self) -> list[ca.MX]:
        """The expressions named by :data:`PRE_OUTPUTS`."""
        return [self.b, self.Xb, self.Lb, self.F_norm, self.Fu_norm, self.cost]

    def product(self, ctx: ProductContext, v: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        """``(A v, X̂, Λ̂)``: the product and the condensed states and costates along ``v``.

        ``products = "difference"`` (Ohtsuka's FDGMRES): the difference step is ``h`` in
        norm whatever ``|v|`` (a preconditioned direction can be large),
        ``A v ≈ |v| (F(U + h v/|v|) - F_xt) / h``; ``"exact"``: ``A v = (∂F/∂U) v`` by
        CasADi's forward mode at ``(U, x + hẋ)``, exact where an input so close to its
        bound that its dummy is below ``h`` makes the difference meaningless. Either
        way ``+ ρ P_u v``, with ``P_u`` the projection on the physical inputs' rows and
        ``ρ`` the Levenberg–Marquardt shift (input ``rho``, 0 for the plain method).
        The multiple-shooting update combines ``X̂, Λ̂`` of the products linearly.
        """
        hr, nb = self.hr, self.nb
        N = hr.N
        V = ca.reshape(v, nb, N)
        shift = ctx.rho * self._on_u * V
        if self.products == "exact":
            dF, dX, dL = self._directional()(ctx.U, ctx.xh, ctx.E_scaled, ctx.R_scaled, ctx.p,
                                             ctx.dtau_h, V)
            return (ca.reshape(dF + shift, self.n, 1), ctx.Xxt + ctx.h * dX,
                    ctx.Lxt + ctx.h * dL)
        nv = ca.norm_2(v)
        scale = ca.if_else(nv > 1e-300, nv, 1)
        Fv, Xv, Lv = hr.condensed(ctx.U + (ctx.h / scale) * V, ctx.xh,
                                  ctx.E_scaled, ctx.R_scaled, ctx.p, ctx.dtau_h)
        Av = ca.reshape((Fv - ctx.Fxt) * (scale / ctx.h) + shift, self.n, 1)
        return Av, ctx.Xxt + scale * (Xv - ctx.Xxt), ctx.Lxt + scale * (Lv - ctx.Lxt)

    def _directional(self) -> ca.Function:
        """``(U, x, E, R, p, Δτ, V) -> ∂(F, X̂, Λ̂)/∂U · V`` with ``x, E, R`` held (as the
        differences hold them), built once."""
        if getattr(self, "_jvp", None) is None:
            hr = self.hr
            N, nx = hr.N, hr.nx
            U, V = ca.MX.sym("U", self.nb, N), ca.MX.sym("V", self.nb, N)
            x, dtau = ca.MX.sym("x", nx), ca.MX.sym("dtau")
            p = ca.MX.sym("p", self.inputs[4].shape[0])
            E, R = ca.MX.sym("E", nx, N), ca.MX.sym("R", nx, N)
            outs = hr.condensed(U, x, E, R, p, dtau)
            self._jvp = ca.Function("cg_directional", [U, x, E, R, p, dtau, V],
                                    [ca.jtimes(e, U, V) for e in outs])
        return self._jvp

    def precond(self, factors: list[ca.MX], U: ca.MX, v: ca.MX) -> ca.MX:
        """``M v`` for the factors of :attr:`factors` (``v`` itself without a preconditioner)."""
        if self.precondition == "riccati":
            return self._ric.apply(factors, v)
        if self.precondition == "block":
            N = self.hr.N
            z = self.hr.sf.precond.map(N)(factors[0], U, ca.reshape(v, self.nb, N))
            return ca.reshape(z, self.n, 1)
        return v

    def finish(self, udot: ca.MX, Dt: ca.MX, sides: list[tuple[ca.MX, ca.MX]],
               y: list[ca.MX]) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
        """``(U_next, U̇, X_next, Λ_next)`` from the GMRES solution (step 5).

        ``sides`` are the ``(X̂, Λ̂)`` of the products on ``U̇_0, M V_0, .., M V_{k-1}``.
        """
        U, X, Lam = self.inputs[:3]
        Udot = ca.reshape(udot, self.nb, self.hr.N)
        if not self.multiple:
            return U + Dt * Udot, Udot, self.Xb, self.Lb
        h, Xxt, Lxt = self.ctx.h, self.ctx.Xxt, self.ctx.Lxt
        k = len(y)
        Xh = sides[0][0] + sum((y[j] * (sides[j + 1][0] - Xxt) for j in range(k)), ca.MX(0))
        Lh = sides[0][1] + sum((y[j] * (sides[j + 1][1] - Lxt) for j in range(k)), ca.MX(0))
        return U + Dt * Udot, Udot, X + Dt * (Xh - X) / h, Lam + Dt * (Lh - Lam) / h


def _unless(same: ca.MX, hr: HorizonResidual, known: tuple[ca.MX, ca.MX, ca.MX], U: ca.MX,
            x: ca.MX, p: ca.MX, dtau: ca.MX) -> tuple[ca.MX, ...]:
    """``known`` where ``same`` holds, else the single-shooting ``(F, X, Λ)`` at ``(U, x, Δτ)``.

    A conditional call: only the chosen branch is evaluated.
    """
    syms = [ca.MX.sym(f"a{i}", e.sparsity()) for i, e in enumerate([U, x, p, dtau, *known])]
    residual = build_residual(hr, U.shape[0], p.shape[0], False, "cg_residual_at")
    computed = ca.Function("cg_residual_computed", syms, residual(*syms[:4]))
    passed = ca.Function("cg_residual_known", syms, syms[4:])
    switch = ca.Function.if_else("cg_residual_unless", passed, computed)
    return tuple(switch(same, U, x, p, dtau, *known))


def build_update(graph: UpdateGraph, k: int, name: str) -> ca.Function:
    """The whole update as one graph; inputs :data:`UPDATE_INPUTS`, outputs :data:`UPDATE_OUTPUTS`.

    ``k`` GMRES iterations, unrolled.
    """
    sides: list[tuple[ca.MX, ca.MX]] = []
    ctx, U = graph.ctx, graph.inputs[0]

    def apply_a(v: ca.MX) -> ca.MX:
        Av, Xs, Ls = graph.product(ctx, v)
        sides.append((Xs, Ls))
        return Av

    def precond(v: ca.MX) -> ca.MX:
        return graph.precond(graph.factors, U, v)

    Udot0, Dt = graph.inputs[5], graph.inputs[10]
    udot, res, y, _ = fdgmres(apply_a, graph.b, ca.reshape(Udot0, graph.n, 1), k,
                              precond if graph.precondition != "none" else None)
    U_next, Udot, X_next, L_next = graph.finish(udot, Dt, sides, y)
    b, Xb, Lb, F_norm, Fu_norm, cost = graph.pre_values()
    return ca.Function(name, graph.inputs,
                       [U_next, Udot, X_next, L_next, Xb, Lb, F_norm, Fu_norm, res, cost],
                       UPDATE_INPUTS, UPDATE_OUTPUTS)


def build_update_parts(graph: UpdateGraph, name: str) -> tuple[ca.Function, ...]:
    """``(pre, product, precond)``: the pieces the compiled driver calls (:mod:`.native`).

    * ``pre``: :data:`UPDATE_INPUTS` → :data:`PRE_OUTPUTS`, :data:`PRODUCT_CONTEXT`
      but ``U`` (named ``ctx_*``) and the preconditioner's factors (``factor*``) —
      everything but the GMRES iterations;
    * ``product``: (context, ``v``) → ``(A v, X̂, Λ̂)``, one ``F`` evaluation (``A v``
      alone in single shooting);
    * ``precond``: (factors, ``U``, ``v``) → ``M v``.
    """
    multiple = graph.multiple
    ctx_names = ProductContext.names(multiple)
    ctx_values = graph.ctx.values(multiple)
    ctx_sym = [ca.MX.sym(nm, e.sparsity()) for nm, e in zip(ctx_names, ctx_values, strict=True)]
    zero = ca.MX.zeros(graph.hr.nx, graph.hr.N)
    ctx = ProductContext(*ctx_sym, *([] if multiple else [zero] * 4))
    v = ca.MX.sym("v", graph.n)
    fac_sym = [ca.MX.sym(f"factor{i}", f.sparsity()) for i, f in enumerate(graph.factors)]
    # U is the update's own input: the driver passes it on rather than a copy
    pre_ctx = [(nm, e) for nm, e in zip(ctx_names, ctx_values, strict=True) if nm != "U"]
    pre_names = (PRE_OUTPUTS + [f"ctx_{nm}" for nm, _ in pre_ctx]
                 + [f"factor{i}" for i in range(len(fac_sym))])
    pre = ca.Function(f"{name}_pre", graph.inputs,
                      graph.pre_values() + [e for _, e in pre_ctx] + graph.factors,
                      UPDATE_INPUTS, pre_names)
    Av, Xs, Ls = graph.product(ctx, v)
    outs, out_names = ([Av, Xs, Ls], ["Av", "X_side", "Lam_side"]) if multiple else ([Av], ["Av"])
    product = ca.Function(f"{name}_product", [*ctx_sym, v], outs, [*ctx_names, "v"], out_names)
    U = ca.MX.sym("U", graph.ctx.U.sparsity())
    precond = ca.Function(f"{name}_precond", [*fac_sym, U, v],
                          [graph.precond(fac_sym, U, v)],
                          [f"factor{i}" for i in range(len(fac_sym))] + ["U", "v"], ["z"])
    return pre, product, precond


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


def build_merit(hr: HorizonResidual, nb: int, np_: int, name: str) -> ca.Function:
    """``(U, x, p, dtau) -> J``: the augmented cost of the rollout of ``U`` (the merit of
    the corrector's line search, :meth:`.residual.HorizonResidual.merit`)."""
    U = ca.MX.sym("U", nb, hr.N)
    x = ca.MX.sym("x", hr.nx)
    p = ca.MX.sym("p", np_)
    dtau = ca.MX.sym("dtau")
    return ca.Function(name, [U, x, p, dtau], [hr.merit(U, x, p, dtau)],
                       ["U", "x", "p", "dtau"], ["J"])
