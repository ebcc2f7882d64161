"""Formulation functions against hand-computed values, and finite everywhere."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpcbench.formulations.canal import CanalFormulation
from mpcbench.formulations.sensing import functions as fn


def val(expr) -> float:
    return float(ca.DM(expr))


def test_proximity_hand_values():
    # (3.3): L / sqrt(L^2 + d^2); d = 3, L = 4 -> 4/5
    assert val(fn.proximity(9.0, 4.0)) == pytest.approx(0.8)
    assert val(fn.proximity(0.0, 1.0)) == pytest.approx(1.0)


def test_combined_proximity_of_two_robots():
    assert val(fn.combine_proximities([0.5, 0.5])) == pytest.approx(0.75)
    assert val(fn.combine_proximities([0.3])) == pytest.approx(0.3)


def test_smooth_sign_hand_values():
    # (4.14) with z - z_min = 3, eps = 16 -> 3/5
    assert val(fn.smooth_sign(4.0, 1.0, 16.0)) == pytest.approx(0.6)
    assert val(fn.smooth_sign(1.0, 1.0, 0.04)) == 0.0


def test_smooth_min_hand_values():
    # (4.18)-(4.19): psi(1, 4) = (5 - sqrt(9 + alpha)) / 2, alpha = 7 -> (5 - 4)/2
    assert val(fn.smooth_min2(1.0, 4.0, 7.0)) == pytest.approx(0.5)
    # fold (4.17): psi(psi(a, b), c)
    a = (1 + 4 - math.sqrt(9 + 0.01)) / 2
    b = (a + 2 - math.sqrt((a - 2) ** 2 + 0.01)) / 2
    assert val(fn.smooth_min([1.0, 4.0, 2.0], 0.01)) == pytest.approx(b)
    assert val(fn.smooth_min([3.0, 3.0], 1e-12)) == pytest.approx(3.0, abs=1e-5)


def test_potential_hand_values():
    # (4.15) with one robot at distance 2, R = 2: 1 / (1 + 1) = 0.5
    assert val(fn.potential([4.0], 2.0, 0.01)) == pytest.approx(0.5, rel=1e-6)
    assert val(fn.potential([0.0], 1.0, 0.01)) == pytest.approx(1.0)


def test_potential_saturation_is_harmless_near_and_bounded_far():
    exact = 1 / (1 + 3.0**2)  # d^2 / R^2 = 3
    assert val(fn.potential([3.0], 1.0, 0.01, r_max=1e3)) == pytest.approx(exact, rel=1e-4)
    far = val(fn.potential([1e300], 1.0, 0.01, r_max=1e3))
    assert far == pytest.approx(1 / (1 + 1e6), rel=1e-6)


def test_satisfaction_probability_is_the_gaussian_cdf():
    # (4.29): mean 10, variance 0.25, x_max 11 -> Phi(2)
    phi2 = 0.5 * (1 + math.erf(2 / math.sqrt(2)))
    assert val(fn.satisfaction_probability(10.0, 0.25, 11.0, 1e-6)) == pytest.approx(phi2,
                                                                                    rel=1e-9)


def test_safe_variance_floors_negative_values():
    assert val(fn.safe_variance(-5.0, 1e-3)) >= 1e-3
    assert val(fn.safe_variance(1.0, 1e-3)) == pytest.approx(1.0, rel=1e-6)


def test_relaxed_barrier_exact_above_and_C2_at_threshold():
    gamma, theta, delta = 0.1, 0.5, 0.01
    # (4.31) above the threshold
    assert val(fn.chance_barrier([0.9, 0.8], theta, gamma, delta)) == pytest.approx(
        -gamma * math.log(0.72 - 0.5))
    z = ca.SX.sym("z")
    r = fn.relaxed_log(z, delta)
    f = ca.Function("f", [z], [r, ca.gradient(r, z), ca.hessian(r, z)[0]])
    lo = [float(v) for v in f(delta - 1e-9)]
    hi = [float(v) for v in f(delta + 1e-9)]
    assert lo == pytest.approx(hi, rel=1e-5)
    assert lo[1] == pytest.approx(1 / delta, rel=1e-5)
    assert lo[2] == pytest.approx(-1 / delta**2, rel=1e-5)
    assert math.isfinite(float(f(-1e6)[0]))


@pytest.fixture(scope="module")
def model_functions():
    out = {}
    for net, scen in (("1d", "2SA"), ("2d", "2SA"), ("1d", "none")):
        ocp = CanalFormulation(net).build(scen).ocp
        expr = ca.vertcat(ocp.f, ocp.l, ca.gradient(ocp.l, ca.vertcat(ocp.x, ocp.u)),
                          ca.jacobian(ocp.f, ca.vertcat(ocp.x, ocp.u)).reshape((-1, 1)))
        out[(net, scen)] = (ocp, ca.Function("all", [ocp.x, ocp.u], [expr]))
    return out


finite = st.floats(min_value=-1e12, max_value=1e12, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_model_is_finite_at_random_and_extreme_points(model_functions, data):
    for ocp, fun in model_functions.values():
        x = np.array(data.draw(st.lists(finite, min_size=ocp.nx, max_size=ocp.nx)))
        u = np.array(data.draw(st.lists(finite, min_size=ocp.nu, max_size=ocp.nu)))
        out = np.asarray(fun(x, u))
        assert np.all(np.isfinite(out)), (x, u)


def test_model_is_finite_at_hand_picked_extremes(model_functions):
    for ocp, fun in model_functions.values():
        for scale in (0.0, 1e-300, 1e-8, 1.0, 1e6, 1e12):
            for sign in (1.0, -1.0):
                x = np.full(ocp.nx, sign * scale)
                u = np.full(ocp.nu, sign * scale)
                assert np.all(np.isfinite(np.asarray(fun(x, u)))), (scale, sign)
