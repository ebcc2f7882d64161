"""Values the forward stage hands on to the backward stage instead of both computing them.

One evaluation of ``F`` (:mod:`.residual`) runs the step ``F_Δτ(x_k, u_k)`` forward
over the horizon, then differentiates the Hamiltonian ``H_k``, whose step is the same
expression at the same point, backward. The costliest operations of a step are often
elementary functions whose derivative is a function of their own value (the canal's
proximity functions are ``tanh``, and ``tanh' = 1 - tanh²``; ``exp' = exp``). The
backward stage need not evaluate them again: :func:`outsource` rebuilds an expression
with each such operation replaced by a symbol ``t_j``, the forward stage outputs the
values ``t = op(a)`` beside the step, and :meth:`Outsourced.gradient` differentiates
through them by the chain rule,

.. math::

    \\frac{dH}{dz} = \\frac{\\partial \\tilde H}{\\partial z}
        + \\Big(\\frac{\\partial a}{\\partial z}\\Big)^T
          \\Big(\\frac{\\partial \\tilde H}{\\partial t} \\odot op'(a)\\Big),

``H̃(z, t)`` the expression with the symbols, ``op'(a)`` written in ``t``. It equals the
gradient of ``H`` wherever ``t = op(a(z))``, which is what the forward stage passes.
An operation whose argument depends on another replaced one (e.g. the later stages
of a Runge–Kutta step) is kept as it is, so every ``a_j`` is a function of ``z`` alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca

from mpcbench.solvers.cgmres.replay import evaluate, replay

#: the operations handed on, each with its derivative as a function of its value
HANDED_ON: dict[int, Callable[[ca.SX], ca.SX]] = {
    ca.OP_TANH: lambda t: 1 - t * t,
    ca.OP_EXP: lambda t: t,
}


@dataclass
class Outsourced:
    """An expression with its :data:`HANDED_ON` operations replaced by symbols.

    ``value`` is the expression itself and ``handed`` the replaced operations' values,
    both in the inputs and sharing their nodes (one function computing both evaluates
    each operation once); ``expr`` is the expression in the inputs and ``t``.
    """

    expr: ca.SX
    value: ca.SX
    t: ca.SX  # one symbol per replaced operation
    handed: ca.SX  # op(a), in the inputs
    args: ca.SX  # a, in the inputs
    slope: ca.SX  # op'(a), in t

    def gradient(self, H: ca.SX, z: ca.SX) -> ca.SX:
        """``dH/dz`` of a scalar ``H(z, t)`` built on :attr:`expr`, through ``t = op(a(z))``."""
        if self.t.numel() == 0:
            return ca.gradient(H, z)
        seed = ca.gradient(H, self.t) * self.slope
        return ca.gradient(H, z) + ca.jtimes(self.args, z, seed, True)


def outsource(expr: ca.SX, inputs: list[ca.SX]) -> Outsourced:
    """Rebuild ``expr`` (a function of the symbols ``inputs``) with its operations of
    :data:`HANDED_ON` whose arguments depend on no other such operation as symbols.

    The expression is replayed instruction by instruction from its SX function
    (:func:`.replay.replay`). An operation the replay does not know (a call of an
    external function) raises ``NotImplementedError``: the caller then uses the
    expression as it is.
    """
    fun = ca.Function("outsourced", inputs, [expr])
    syms, handed, args, slopes = [], [], [], []

    def lift(k: int, x: ca.SX) -> tuple[ca.SX, ca.SX, bool]:
        return x, x, False  # (with symbols, as it was, depends on a symbol)

    def apply(k: int, op: int, operands: list[tuple[ca.SX, ca.SX, bool]]
              ) -> tuple[ca.SX, ca.SX, bool]:
        value = evaluate(op, [plain for _, plain, _ in operands])
        if op in HANDED_ON and not operands[0][2]:
            sym = ca.SX.sym(f"t{len(syms)}")
            syms.append(sym)
            handed.append(value)
            args.append(operands[0][1])
            slopes.append(HANDED_ON[op](sym))
            return sym, value, True
        return (evaluate(op, [with_t for with_t, _, _ in operands]), value,
                any(dep for _, _, dep in operands))

    (out,) = replay(fun, inputs, lift, apply)
    sp = fun.sparsity_out(0)
    expr_t = ca.SX(sp, _column([e[0] for e in out]))
    value = ca.SX(sp, _column([e[1] for e in out]))
    return Outsourced(expr_t, value, _column(syms), _column(handed), _column(args),
                      _column(slopes))


def _column(items: list[ca.SX]) -> ca.SX:
    return ca.vertcat(*items) if items else ca.SX(0, 1)
