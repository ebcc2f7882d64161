"""Statistics over seeds: means with bootstrap confidence intervals.

The intervals are percentile bootstrap intervals of the mean over runs (seeds), by
:func:`scipy.stats.bootstrap` with a fixed seed so that reports are reproducible.
Runs, not samples, are resampled: the samples of one run are correlated in time, so
a Wilson interval over all samples would be far too narrow.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

LEVEL = 0.95
RESAMPLES = 2000


def mean_ci(values, level: float = LEVEL) -> tuple[float, float, float]:
    """``(mean, low, high)`` of ``values``; the interval collapses for fewer than 2 values."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (float("nan"),) * 3
    m = float(x.mean())
    if x.size < 2 or np.ptp(x) == 0:
        return m, m, m
    res = stats.bootstrap((x,), np.mean, confidence_level=level, n_resamples=RESAMPLES,
                          method="percentile", random_state=np.random.default_rng(0))
    return m, float(res.confidence_interval.low), float(res.confidence_interval.high)
