"""The run measures on hand-built traces with known answers (mpcbench.metrics)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from mpcbench.formulations.sensing import functions as fn
from mpcbench.metrics import ACTIVE_MARGIN, run_metrics
from mpcbench.ocp import ChanceConstraint
from mpcbench.problem import MetricSpec

SPEC = MetricSpec(names=("A", "B"), reference=np.array([10.0, 10.0]),
                  upper=np.array([11.0, 12.0]))
STATE_NAMES = ("level_A", "level_B", "var_A", "var_B")
#: the chance constraint's groups, named by the problem (not the canal's names)
GROUPS = {"means": (0, 1), "variances": (2, 3)}
GROUP_NAMES = {"mean_group": "means", "variance_group": "variances"}


def _trace(true_a, true_b, mean_a, mean_b, var_a, var_b, **extra) -> pd.DataFrame:
    n = len(true_a)
    data = {"true_level_A": true_a, "true_level_B": true_b,
            "state_level_A": mean_a, "state_level_B": mean_b,
            "state_var_A": var_a, "state_var_B": var_b,
            "solve_time": np.full(n, 0.01), "iterations": np.ones(n),
            "fallback": np.zeros(n, dtype=bool), "stage_cost": np.ones(n)}
    data.update(extra)
    return pd.DataFrame(data)


def test_limit_measures_known_trace():
    # A: above its limit 11 at samples 1 (by 0.5) and 3 (by 1.5); B: above 12 at sample 3 only
    trace = _trace([10.0, 11.5, 10.0, 12.5], [10.0, 11.0, 11.9, 13.0],
                   [10.0] * 4, [10.0] * 4, [0.01] * 4, [0.01] * 4)
    m = run_metrics(SPEC, trace, STATE_NAMES, 1.0)
    assert m["violation_pct_A"] == pytest.approx(50.0)
    assert m["violation_pct_B"] == pytest.approx(25.0)
    assert m["violation_pct_max"] == pytest.approx(50.0)
    assert m["exceedance_A"] == pytest.approx((0.5 + 1.5) / 4)
    assert m["exceedance_B"] == pytest.approx(1.0 / 4)
    # samples 1 and 3 have some pool above: joint 50 %, every pool within on 2 of 4
    assert m["joint_violation_pct"] == pytest.approx(50.0)
    assert m["joint_satisfaction"] == pytest.approx(0.5)
    assert m["mae_A"] == pytest.approx((0 + 1.5 + 0 + 2.5) / 4)


def test_equal_counts_different_depths_differ_in_exceedance():
    shallow = _trace([11.01, 10.0], [10.0, 10.0], [10] * 2, [10] * 2, [0.01] * 2, [0.01] * 2)
    deep = _trace([13.0, 10.0], [10.0, 10.0], [10] * 2, [10] * 2, [0.01] * 2, [0.01] * 2)
    a, b = (run_metrics(SPEC, t, STATE_NAMES, 1.0) for t in (shallow, deep))
    assert a["violation_pct_A"] == b["violation_pct_A"] == 50.0
    assert b["exceedance_A"] > 100 * a["exceedance_A"]


def test_predicted_violation_known_exceedance_probability():
    """Mean one standard deviation below the limit: p = Φ(1), 1 − p = 15.87 %."""
    chance = ChanceConstraint(upper=(11.0, 12.0), theta=0.8, **GROUP_NAMES, variance_floor=1e-8)
    sigma_a, sigma_b = 0.5, 0.25
    trace = _trace([10.0] * 3, [10.0] * 3, [11.0 - sigma_a] * 3, [12.0 - 2 * sigma_b] * 3,
                   [sigma_a**2] * 3, [sigma_b**2] * 3)
    m = run_metrics(SPEC, trace, STATE_NAMES, 1.0, chance=chance, state_groups=GROUPS)
    assert m["predicted_violation_pct_A"] == pytest.approx(100 * norm.sf(1.0), rel=1e-6)
    assert m["predicted_violation_pct_B"] == pytest.approx(100 * norm.sf(2.0), rel=1e-6)
    margin = norm.cdf(1.0) * norm.cdf(2.0) - 0.8
    assert m["chance_margin_p50"] == pytest.approx(margin, rel=1e-6)
    assert m["chance_active_share"] == (1.0 if margin < ACTIVE_MARGIN else 0.0)
    # no sample is above its limit: the count says 0, the prediction does not
    assert m["violation_pct_A"] == 0.0


def test_chance_active_share_counts_steps_below_the_margin():
    chance = ChanceConstraint(upper=(11.0, 12.0), theta=0.8, **GROUP_NAMES, variance_floor=1e-8)
    # step 0: far from the limits (Π p ≈ 1, margin 0.2); steps 1-2: mean at A's limit (p_A = 0.5)
    trace = _trace([10.0] * 3, [10.0] * 3, [10.0, 11.0, 11.0], [10.0] * 3,
                   [1e-4] * 3, [1e-4] * 3)
    m = run_metrics(SPEC, trace, STATE_NAMES, 1.0, chance=chance, state_groups=GROUPS)
    assert m["chance_active_share"] == pytest.approx(2 / 3)
    assert m["chance_margin_p50"] == pytest.approx(0.5 - 0.8)


def test_probabilities_match_the_formulation_barrier_expression():
    """The numeric (4.29) equals the CasADi expression the stage cost uses, floor included."""
    rng = np.random.default_rng(3)
    floor = 5e-4
    chance = ChanceConstraint(upper=(11.0,), theta=0.8, **GROUP_NAMES, variance_floor=floor)
    mu, v = ca.SX.sym("mu"), ca.SX.sym("v")
    f = ca.Function("p", [mu, v], [fn.satisfaction_probability(mu, v, 11.0, floor)])
    means = rng.uniform(9.0, 12.0, 200)
    variances = np.concatenate([rng.uniform(-1e-3, 1e-3, 100), rng.uniform(0, 0.5, 100)])
    ours = chance.probabilities(means[:, None], variances[:, None])[:, 0]
    theirs = np.array([float(f(a, b)) for a, b in zip(means, variances, strict=True)])
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-14)


def test_zero_floor_and_zero_variance_give_a_step():
    chance = ChanceConstraint(upper=(11.0,), theta=0.5, **GROUP_NAMES, variance_floor=0.0)
    p = chance.probabilities(np.array([[10.0], [12.0]]), np.array([[0.0], [0.0]]))
    assert p[:, 0].tolist() == [1.0, 0.0]


def test_assisted_steps_and_time_share():
    trace = _trace([10.0] * 4, [10.0] * 4, [10.0] * 4, [10.0] * 4, [0.01] * 4, [0.01] * 4,
                   extra_assisted=[1.0, np.nan, 1.0, np.nan],
                   extra_assisted_time=[0.008, np.nan, 0.002, np.nan])
    m = run_metrics(SPEC, trace, STATE_NAMES, 1.0)
    assert m["assisted_steps"] == 2
    assert m["assisted_time_share"] == pytest.approx(0.010 / 0.04)
    plain = run_metrics(SPEC, trace.drop(columns=["extra_assisted", "extra_assisted_time"]),
                        STATE_NAMES, 1.0)
    assert plain["assisted_steps"] == 0 and plain["assisted_time_share"] == 0.0


def test_the_first_solve_is_kept_apart_from_the_steady_state_timing():
    from mpcbench.metrics import timing_metrics

    times = np.array([9.0, 0.01, 0.03, 0.02, 2.5])
    m = timing_metrics(times, sampling_time=1.0)
    assert m["first_solve_time"] == 9.0 and m["solve_time_max"] == 2.5
    assert m["solve_time_p50"] == pytest.approx(0.025) and m["deadline_misses"] == 1
    one = timing_metrics(np.array([0.4]), sampling_time=1.0)
    assert one["first_solve_time"] == one["solve_time_max"] == 0.4


@pytest.mark.parametrize("flags, longest", [
    ([], 0), ([0, 0, 0], 0), ([1], 1), ([1, 1, 0, 1], 2), ([0, 1, 1, 1, 0, 1, 1], 3),
    ([1, 1, 1, 1], 4)])
def test_the_longest_fallback_stretch(flags, longest):
    from mpcbench.metrics import longest_stretch

    assert longest_stretch(np.array(flags, dtype=bool)) == longest
