"""Paired comparisons of backends over seeds, and rankings with ties.

Runs of different backends on the same scenario and seed see the same disturbance
sequence, so the difference ``backend − reference`` taken seed by seed removes the
variation the seeds share. Only seeds both backends ran are paired.

The interval is the 95% Student-t interval of the mean paired difference,
``d̄ ± t_{0.975, n−1} s_d / √n`` (the paired t-test's): with the handful of seeds a
closed-loop study affords, a percentile bootstrap is too narrow (with 2 pairs it
only spans the two differences) and would call differences significant far more
often than 5 % of the time. With fewer than 2 pairs there is no interval and
nothing is significant. A difference is *significant* when its interval excludes 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from mpcbench.errors import ConfigError
from mpcbench.stats import LEVEL

DEFAULT_REFERENCE = "casadi:ipopt"


@dataclass(frozen=True)
class Difference:
    """Mean paired difference over ``pairs`` seeds with its 95% interval."""

    pairs: int
    mean: float
    low: float
    high: float

    @property
    def significant(self) -> bool:
        """Whether the interval excludes 0 (never with fewer than 2 pairs)."""
        return self.pairs >= 2 and (self.low > 0 or self.high < 0)


def paired_difference(values: pd.Series, reference: pd.Series) -> Difference:
    """``values − reference`` over the seeds (the index) both have a finite value for."""
    d = (values - reference).dropna()
    if len(d) < 2:
        mean = float(d.mean()) if len(d) else math.nan
        return Difference(len(d), mean, math.nan, math.nan)
    return Difference(len(d), *paired_t_interval(d.to_numpy(dtype=float)))


def paired_t_interval(d: np.ndarray, level: float = LEVEL) -> tuple[float, float, float]:
    """``(mean, low, high)``: the Student-t interval of the mean of ``d`` (n ≥ 2)."""
    mean = float(np.mean(d))
    if abs(mean) <= 1e-12 * float(np.max(np.abs(d))):
        mean = 0.0  # differences that cancel up to rounding (0.95 − 1.05 = −0.1000…09)
    half = float(stats.t.ppf(0.5 + level / 2, d.size - 1) * np.std(d, ddof=1)
                 / np.sqrt(d.size))
    return mean, mean - half, mean + half


def choose_reference(labels: Sequence[str], requested: str | None = None) -> str:
    """``requested`` if given (it must be one of ``labels``), else :data:`DEFAULT_REFERENCE`
    when present, else the first label."""
    if requested is not None:
        if requested not in labels:
            raise ConfigError(f"reference solver {requested!r} has no runs here; "
                              f"choose from {', '.join(labels)}")
        return requested
    return DEFAULT_REFERENCE if DEFAULT_REFERENCE in labels else labels[0]


def solver_labels(summary: pd.DataFrame) -> list[str]:
    """Backends of ``summary`` in order of appearance."""
    return list(dict.fromkeys(summary["solver_label"]))


def by_seed(block: pd.DataFrame, solver: str, measure: str) -> pd.Series:
    """``measure`` of ``solver``'s runs in ``block``, indexed by seed."""
    return block.loc[block["solver_label"] == solver].groupby("seed")[measure].mean()


def paired_differences(summary: pd.DataFrame, measures: Sequence[str],
                       reference: str) -> pd.DataFrame:
    """Per scenario, every backend against ``reference`` on each of ``measures``.

    Columns: ``scenario, solver, measure, pairs, mean, low, high, significant``; scenarios
    without runs of ``reference`` are left out.
    """
    rows = []
    for scenario, block in summary.groupby("scenario", sort=False):
        labels = solver_labels(block)
        if reference not in labels:
            continue
        for solver in labels:
            if solver == reference:
                continue
            for m in measures:
                d = paired_difference(by_seed(block, solver, m), by_seed(block, reference, m))
                rows.append((scenario, solver, m, d.pairs, d.mean, d.low, d.high,
                             d.significant))
    return pd.DataFrame(rows, columns=["scenario", "solver", "measure", "pairs", "mean", "low",
                                       "high", "significant"])


def ranking(summary: pd.DataFrame, measure: str) -> pd.DataFrame:
    """Per scenario, backends ordered by their mean of ``measure`` over seeds (lower first).

    Tie rule: the first backend has rank 1; each next one shares the rank of the one
    before it when their paired difference (:func:`paired_difference`) is not
    significant — its interval contains 0, or they share fewer than 2 seeds — and
    otherwise takes its position (1-based), as in competition ranking (1, 1, 3). Ties
    chain through neighbours: when A ties B and B ties C, all three share a rank even
    if A and C differ. Backends without a value of ``measure`` are left out.

    Columns: ``scenario, rank, solver, mean, runs``.
    """
    rows = []
    for scenario, block in summary.groupby("scenario", sort=False):
        means = block.groupby("solver_label", sort=False)[measure].mean().dropna()
        order = means.sort_values(kind="stable").index.tolist()
        rank = 1
        for pos, solver in enumerate(order):
            if pos and paired_difference(by_seed(block, solver, measure),
                                         by_seed(block, order[pos - 1], measure)).significant:
                rank = pos + 1
            runs = int(block.loc[block["solver_label"] == solver, measure].notna().sum())
            rows.append((scenario, rank, solver, float(means[solver]), runs))
    return pd.DataFrame(rows, columns=["scenario", "rank", "solver", "mean", "runs"])
