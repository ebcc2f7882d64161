"""SX functions replayed instruction by instruction, and rewritten for speed.

:func:`replay` runs the algorithm of an SX function on values of the caller's choosing
(:mod:`.tape` replaces operations by symbols with it). :func:`stage_function` builds
the stage functions of the C/GMRES update the way they are compiled: common
subexpressions merged (CasADi's ``cse``), then every quotient whose denominator is
shared by several quotients written as a product with that denominator's reciprocal,
computed once (the derivatives of the canal's chance barrier and the Riccati
factorisation divide many numerators by the same few values; a division costs several
multiplications). ``x/d`` becomes ``(x/2)(2/d)``: CasADi folds ``x (1/d)`` back into a
quotient, and halving and doubling are exact, so the product is ``x`` times the rounded
reciprocal of ``d``; it may differ from the quotient by a rounding.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import TypeVar

import casadi as ca

V = TypeVar("V")


def replay(fun: ca.Function, inputs: list[ca.SX], lift: Callable[[int, ca.SX], V],
           apply: Callable[[int, int, list[V]], V]) -> list[list[V]]:
    """Run the algorithm of the SX function ``fun`` on ``inputs``.

    The input nonzero or constant of instruction ``k`` goes through ``lift(k, value)``;
    every operation ``k`` (CasADi operation code ``op``) through ``apply(k, op,
    operands)``. Returns the nonzeros of each output (an output nonzero no instruction
    writes is ``lift(-1, 0)``). An operation that is neither unary nor binary (a call of an external
    function) raises ``NotImplementedError``.
    """
    work: list[V | None] = [None] * fun.sz_w()
    outs: list[list[V | None]] = [[None] * fun.nnz_out(i) for i in range(fun.n_out())]
    for k in range(fun.n_instructions()):
        op, i, o = fun.instruction_id(k), fun.instruction_input(k), fun.instruction_output(k)
        if op == ca.OP_INPUT:
            work[o[0]] = lift(k, inputs[i[0]].nz[i[1]])
        elif op == ca.OP_OUTPUT:
            outs[o[0]][o[1]] = work[i[0]]
        elif op == ca.OP_CONST:
            work[o[0]] = lift(k, ca.SX(fun.instruction_constant(k)))
        elif len(i) in (1, 2):
            work[o[0]] = apply(k, op, [work[j] for j in i])
        else:
            raise NotImplementedError(f"operation {op} cannot be replayed")
    zero = lift(-1, ca.SX(0))
    return [[zero if v is None else v for v in out] for out in outs]


def evaluate(op: int, operands: list[ca.SX]) -> ca.SX:
    """The operation ``op`` on SX operands."""
    if len(operands) == 1:
        return ca.SX.unary(op, operands[0])
    return ca.SX.binary(op, operands[0], operands[1])


def stage_function(name: str, inputs: list[ca.SX], outputs: list[ca.SX]) -> ca.Function:
    """``ca.Function(name, inputs, outputs)`` with common subexpressions merged and shared
    denominators' reciprocals computed once (module docstring)."""
    fun = ca.Function(name, inputs, outputs, {"cse": True})
    writer: dict[int, int] = {}  # work register -> the instruction that last wrote it
    uses: Counter[int] = Counter()
    for k in range(fun.n_instructions()):
        op, i, o = fun.instruction_id(k), fun.instruction_input(k), fun.instruction_output(k)
        if op == ca.OP_DIV:
            uses[writer.get(i[1], -1)] += 1
        if op != ca.OP_OUTPUT:
            writer[o[0]] = k
    shared = {k for k, n in uses.items() if n > 1 and k >= 0}
    if not shared:
        return fun
    reciprocal: dict[int, ca.SX] = {}

    def lift(k: int, x: ca.SX) -> tuple[ca.SX, int]:
        return x, k

    def apply(k: int, op: int, operands: list[tuple[ca.SX, int]]) -> tuple[ca.SX, int]:
        if op == ca.OP_DIV and operands[1][1] in shared:
            den, key = operands[1]
            if key not in reciprocal:  # 2/d, not 1/d: CasADi would fold x (1/d) back into x/d
                reciprocal[key] = 2 / den
            return (0.5 * operands[0][0]) * reciprocal[key], k  # both scalings by 2 are exact
        return evaluate(op, [x for x, _ in operands]), k

    outs = replay(fun, inputs, lift, apply)
    rebuilt = [ca.SX(fun.sparsity_out(j), ca.vertcat(*[x for x, _ in nz]) if nz else ca.SX(0, 1))
               for j, nz in enumerate(outs)]
    return ca.Function(name, inputs, rebuilt, {"cse": True})
