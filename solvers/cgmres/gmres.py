"""Matrix-free GMRES, unrolled into one CasADi graph (so it compiles with ``F`` to C).

``k`` Arnoldi steps (modified Gram–Schmidt), Givens rotations on the Hessenberg
matrix and the back substitution are written out as MX operations for a fixed
``k``: the generated C has no calls back into Python and the whole continuation
update is one function call (Ohtsuka 2004, Algorithm FDGMRES). Every division is
guarded, so a zero residual (a converged iterate) gives a zero correction, not NaN.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca

_TINY = 1e-300


def _safe_div(a: ca.MX, b: ca.MX) -> ca.MX:
    return ca.if_else(ca.fabs(b) > _TINY, a / b, 0)


def fdgmres(apply_a: Callable[[ca.MX], ca.MX], b: ca.MX, x0: ca.MX, k: int,
            precond: Callable[[ca.MX], ca.MX] | None = None
            ) -> tuple[ca.MX, ca.MX, list[ca.MX], list[ca.MX]]:
    """Solve ``A x = b`` approximately in the ``k``-dimensional Krylov space from ``x0``.

    Parameters
    ----------
    apply_a
        ``v ↦ A v`` (for C/GMRES a forward-difference directional derivative of F).
    b, x0
        Right-hand side and initial guess (column vectors).
    k
        Number of GMRES iterations (Krylov dimension), fixed at graph build time.
    precond
        Optional right preconditioner ``v ↦ M v`` (``A M z = b``, ``x = x0 + M z``).

    Returns
    -------
    x, residual, y, V
        The solution, the final residual norm ``‖b - A x‖`` (from the Givens
        recursion), the coefficients ``y`` and the Krylov basis ``V`` with
        ``x = x0 + M Σ_j y_j V_j``. ``apply_a`` is called on ``x0`` first, then on
        ``M V_0 .. M V_{k-1}``: a caller that records side outputs of those calls can
        combine them linearly with ``y`` (the multiple-shooting state update does).
    """
    prec = precond if precond is not None else (lambda v: v)
    r = b - apply_a(x0)
    beta = ca.norm_2(r)
    V = [_safe_div(1, beta) * r]
    H = [[None] * k for _ in range(k + 1)]
    cs: list[ca.MX] = []
    sn: list[ca.MX] = []
    g: list[ca.MX] = [beta] + [ca.MX(0)] * k
    for j in range(k):
        w = apply_a(prec(V[j]))
        for i in range(j + 1):
            H[i][j] = ca.dot(w, V[i])
            w = w - H[i][j] * V[i]
        H[j + 1][j] = ca.norm_2(w)
        V.append(_safe_div(1, H[j + 1][j]) * w)
        for i in range(j):  # previous rotations on the new column
            hij, hi1j = H[i][j], H[i + 1][j]
            H[i][j] = cs[i] * hij + sn[i] * hi1j
            H[i + 1][j] = -sn[i] * hij + cs[i] * hi1j
        den = ca.sqrt(H[j][j] ** 2 + H[j + 1][j] ** 2)
        cs.append(ca.if_else(den > _TINY, H[j][j] / den, 1))
        sn.append(_safe_div(H[j + 1][j], den))
        H[j][j] = den
        H[j + 1][j] = ca.MX(0)
        g[j + 1] = -sn[j] * g[j]
        g[j] = cs[j] * g[j]
    y: list[ca.MX] = [ca.MX(0)] * k
    for i in range(k - 1, -1, -1):
        acc = g[i]
        for m in range(i + 1, k):
            acc = acc - H[i][m] * y[m]
        y[i] = _safe_div(acc, H[i][i])
    z = ca.MX.zeros(b.shape)
    for i in range(k):
        z = z + y[i] * V[i]
    x = x0 + prec(z)
    return x, ca.fabs(g[k]), y, V
