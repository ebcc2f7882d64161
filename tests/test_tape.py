"""The values handed on from the forward to the backward stage (solvers/cgmres/tape.py).

Truth: CasADi's own gradient of the expression as written, and central differences.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpcbench import registry
from mpcbench.solvers.cgmres.problem import Augmentation
from mpcbench.solvers.cgmres.residual import stage_functions
from mpcbench.solvers.cgmres.tape import outsource
from mpcbench.transcription import Transcription


def _example():
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    shared = ca.tanh(x[0] * u[0])  # one node used twice: one symbol
    expr = ca.vertcat(shared + x[1] * shared,
                      ca.exp(ca.tanh(x[2])) * u[1],  # exp of a handed-on tanh: kept
                      x[0] ** 2 + ca.erf(u[1]),
                      ca.exp(-x[1] * x[2]))
    return x, u, expr


def test_value_and_symbols():
    x, u, expr = _example()
    tape = outsource(expr, [x, u])
    assert tape.t.numel() == 3  # tanh(x0 u0) once (shared), tanh(x2), exp(-x1 x2)
    rng = np.random.default_rng(0)
    f = ca.Function("f", [x, u], [expr, tape.value, tape.handed])
    with_t = ca.Function("g", [x, u, tape.t], [tape.expr])
    for _ in range(5):
        xv, uv = rng.normal(size=3), rng.normal(size=2)
        e, v, t = (np.asarray(a).ravel() for a in f(xv, uv))
        np.testing.assert_array_equal(v, e)
        np.testing.assert_allclose(np.asarray(with_t(xv, uv, t)).ravel(), e, rtol=1e-15)


def test_gradient_through_handed_values():
    x, u, expr = _example()
    tape = outsource(expr, [x, u])
    lam = ca.SX.sym("lam", 4)
    z = ca.vertcat(x, u)
    H_t = ca.dot(lam, tape.expr) + ca.sumsqr(x)
    H = ca.dot(lam, expr) + ca.sumsqr(x)
    g_tape = ca.Function("gt", [x, u, lam, tape.t], [tape.gradient(H_t, z)])
    g_ad = ca.Function("ga", [x, u, lam], [ca.gradient(H, z)])
    h_fun = ca.Function("h", [z, lam], [H])
    handed = ca.Function("t", [x, u], [tape.handed])
    rng = np.random.default_rng(1)
    for _ in range(5):
        xv, uv, lv = rng.normal(size=3), rng.normal(size=2), rng.normal(size=4)
        got = np.asarray(g_tape(xv, uv, lv, handed(xv, uv))).ravel()
        np.testing.assert_allclose(got, np.asarray(g_ad(xv, uv, lv)).ravel(), rtol=1e-13,
                                   atol=1e-14)
        z0, eps = np.concatenate([xv, uv]), 1e-6
        fd = [(float(h_fun(z0 + eps * e, lv)) - float(h_fun(z0 - eps * e, lv))) / (2 * eps)
              for e in np.eye(5)]
        np.testing.assert_allclose(got, fd, rtol=1e-6, atol=1e-8)


def test_nothing_to_hand_on():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    expr = ca.vertcat(x[0] * u, ca.sin(x[1]))
    tape = outsource(expr, [x, u])
    assert tape.t.numel() == 0 and tape.handed.shape == (0, 1)
    H = ca.dot(ca.DM([1.0, 2.0]), tape.expr)
    z = ca.vertcat(x, u)
    g = ca.Function("g", [x, u], [tape.gradient(H, z) - ca.gradient(H, z)])
    np.testing.assert_array_equal(np.asarray(g([0.3, -0.2], 0.7)).ravel(), 0)


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_canal_backward_stage_equals_the_hamiltonian_gradient(integrator):
    """The taped backward stage against the untaped ``stage`` function (CasADi's AD of
    ``H_k`` as written), at random points of the 1D canal's augmented problem."""
    problem = registry.formulation("canal", network="1d",
                                   settings={"N": 5, "regime": "calm"}).build("1S")
    ocp = Transcription(problem.solver_ocp).ocp
    aug = Augmentation.of(ocp, 1e-3, 1.0, 0.1, 1e-2)
    sf = stage_functions(ocp, aug, integrator)
    nb = ocp.nu + 2 * aug.n_dummy
    rng = np.random.default_rng(2)
    assert sf.fwd.size1_out(1) > 0  # the canal's proximity functions are handed on
    for _ in range(5):
        x = rng.uniform(0.1, 1.0, size=ocp.nx)
        ub = rng.uniform(0.1, 0.9, size=nb)
        lam = rng.normal(size=ocp.nx)
        x_next, t = sf.fwd(x, ub, np.zeros(ocp.nx), [], 0.5)
        hx, hu = sf.bwd(lam, x, ub, np.zeros(ocp.nx), t, [], 0.5)
        hx0, hu0 = sf.stage(x, ub, lam, [], 0.5)
        np.testing.assert_allclose(np.asarray(hx), np.asarray(hx0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(hu), np.asarray(hu0), rtol=1e-12, atol=1e-12)
