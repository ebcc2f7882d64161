"""Bootstrap intervals over seeds."""

from __future__ import annotations

import numpy as np

from mpcbench.stats import mean_ci


def test_interval_contains_the_mean_and_shrinks_with_more_runs():
    rng = np.random.default_rng(0)
    few = rng.normal(1.0, 0.5, 5)
    many = rng.normal(1.0, 0.5, 200)
    m, lo, hi = mean_ci(few)
    assert lo <= m <= hi
    m2, lo2, hi2 = mean_ci(many)
    assert hi2 - lo2 < hi - lo
    assert lo2 < 1.0 < hi2  # the true mean, with overwhelming probability for 200 draws


def test_degenerate_inputs():
    assert mean_ci([2.0]) == (2.0, 2.0, 2.0)
    assert mean_ci([0.0, 0.0, 0.0]) == (0.0, 0.0, 0.0)
    assert all(np.isnan(v) for v in mean_ci([]))
    assert mean_ci([1.0, np.nan, 3.0])[0] == 2.0
