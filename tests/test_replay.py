"""Stage functions replayed and rewritten (solvers/cgmres/replay.py).

Truth: the function as CasADi builds it from the same expressions, evaluated at the
same points.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpcbench import registry
from mpcbench.solvers.cgmres.problem import Augmentation
from mpcbench.solvers.cgmres.replay import replay, stage_function
from mpcbench.solvers.cgmres.riccati import riccati_functions
from mpcbench.transcription import Transcription


def _divisions(fun: ca.Function) -> int:
    return sum(fun.instruction_id(k) == ca.OP_DIV for k in range(fun.n_instructions()))


def test_shared_denominator_is_inverted_once():
    a, b, c, d = (ca.SX.sym(n) for n in "abcd")
    outs = [a / d, ca.sin(b) / d, c / (d + 1), (a * b) / d]
    plain = ca.Function("plain", [a, b, c, d], outs)
    fast = stage_function("fast", [a, b, c, d], outs)
    assert _divisions(plain) == 4
    assert _divisions(fast) == 2  # 2/d once, and c/(d + 1) left as it is
    rng = np.random.default_rng(0)
    for _ in range(20):
        args = rng.uniform(-3, 3, size=4)
        args[3] = rng.choice([-1, 1]) * rng.uniform(1e-3, 1e3)
        want = np.array([float(v) for v in plain(*args)])
        got = np.array([float(v) for v in fast(*args)])
        np.testing.assert_allclose(got, want, rtol=1e-15, atol=0)  # a few roundings


def test_division_by_zero_and_infinity_keep_their_meaning():
    a, d = ca.SX.sym("a"), ca.SX.sym("d")
    outs = [a / d, (a + 1) / d]
    fast = stage_function("fast", [a, d], outs)
    r = [float(v) for v in fast(2.0, 0.0)]
    assert r == [np.inf, np.inf]
    r = [float(v) for v in fast(2.0, np.inf)]
    assert r == [0.0, 0.0]
    assert all(np.isnan(float(v)) for v in fast(0.0, 0.0)[:1])


def test_replay_reproduces_a_function():
    x = ca.SX.sym("x", 3)
    expr = ca.vertcat(ca.exp(x[0]) * x[1], ca.fmax(x[2], 0.5) - ca.erf(x[0] * x[2]), 3.0)
    fun = ca.Function("f", [x], [expr])
    outs = replay(fun, [x], lambda k, v: v, lambda k, op, xs: (
        ca.SX.unary(op, xs[0]) if len(xs) == 1 else ca.SX.binary(op, xs[0], xs[1])))
    again = ca.Function("g", [x], [ca.vertcat(*outs[0])])
    for p in ([0.1, -2.0, 0.3], [1.5, 0.2, 0.9]):
        np.testing.assert_array_equal(np.asarray(again(p)), np.asarray(fun(p)))


@pytest.fixture(scope="module")
def canal():
    problem = registry.formulation("canal", network="1d",
                                   settings={"N": 5, "regime": "calm"}).build("1S")
    ocp = Transcription(problem.solver_ocp).ocp
    return ocp, Augmentation.of(ocp, 1e-3, 1.0, 0.1, 1e-2)


def test_canal_factorisation_fewer_divisions_same_values(canal):
    """The Riccati stage factorisation as compiled against the same expressions built
    by CasADi alone, at random points: equal to rounding, with far fewer divisions."""
    ocp, aug = canal
    rf = riccati_functions(ocp, aug, "euler", 1e-10)
    fac = rf.factor
    reference = _unrewritten(ocp, aug)
    assert _divisions(fac) < 0.25 * _divisions(reference)
    rng = np.random.default_rng(3)
    nb = ocp.nu + 2 * aug.n_dummy
    for _ in range(5):
        args = [rng.normal(size=fac.nnz_in(0)) * 0.1, rng.uniform(0.1, 1.0, size=ocp.nx),
                rng.uniform(0.1, 0.9, size=nb), rng.normal(size=ocp.nx), [], 0.5, 0.0]
        for got, want in zip(fac(*args), reference(*args), strict=True):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-13, atol=0)


def _unrewritten(ocp, aug) -> ca.Function:
    """The factorisation built with plain ``ca.Function`` (no rewriting)."""
    import mpcbench.solvers.cgmres.riccati as ric

    saved = ric.stage_function
    ric.stage_function = lambda name, i, o: ca.Function(name, i, o)
    try:
        return ric.riccati_functions(ocp, aug, "euler", 1e-10).factor
    finally:
        ric.stage_function = saved
