"""Calibration of the chance constraint: promised θ against delivered joint satisfaction.

A run's θ is the ``theta`` of its formulation options' ``settings`` (where a study's
``sweep`` puts it), else the formulation's resolved settings stored with the run
(``meta["problem"]["settings"]``). The delivered satisfaction is the run's
``joint_satisfaction``: the share of samples with every output within its limit.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import pandas as pd

from mpcbench.results import ResultsStore
from mpcbench.stats import mean_ci


def run_settings(row: pd.Series, store: ResultsStore | None = None) -> dict[str, Any]:
    """Settings of the run in ``row``: its stored resolved settings (when ``store`` is
    given) updated by those of its formulation options (a JSON string)."""
    stored = {}
    if store is not None:
        stored = store.meta(row["run_id"]).get("problem", {}).get("settings") or {}
    try:
        given = json.loads(row.get("formulation_options")).get("settings") or {}
    except (TypeError, ValueError, AttributeError):
        given = {}
    return {**stored, **(given if isinstance(given, dict) else {})}


def with_settings(summary: pd.DataFrame, store: ResultsStore | None = None,
                  names: Sequence[str] = ("theta", "regime")) -> pd.DataFrame:
    """Copy of ``summary`` with a column per setting in ``names`` (``None`` where unknown);
    ``theta`` as a float (NaN where unknown)."""
    settings = [run_settings(row, store) for _, row in summary.iterrows()]
    out = summary.copy()
    for name in names:
        values = [s.get(name) for s in settings]
        if name == "theta":
            values = [math.nan if v is None else float(v) for v in values]
        out[name] = values
    return out


def thetas(summary: pd.DataFrame) -> list[float]:
    """The distinct known θ of ``summary`` (which has a ``theta`` column), ascending."""
    return sorted(summary["theta"].dropna().unique().tolist())


def calibration_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Delivered joint satisfaction per (backend, scenario, θ): mean over seeds, 95% interval.

    ``summary`` needs ``theta`` (see :func:`with_settings`) and ``joint_satisfaction``
    columns. Columns: ``solver, scenario, theta, runs, delivered, low, high, gap``
    with ``gap = delivered − θ`` (negative: the promise is broken).
    """
    rows = []
    known = summary.dropna(subset=["theta", "joint_satisfaction"])
    for (solver, scenario, theta), g in known.groupby(["solver_label", "scenario", "theta"],
                                                      sort=False):
        m, lo, hi = mean_ci(g["joint_satisfaction"])
        rows.append((solver, scenario, float(theta), int(g["seed"].nunique()), m, lo, hi,
                     m - theta))
    table = pd.DataFrame(rows, columns=["solver", "scenario", "theta", "runs", "delivered",
                                        "low", "high", "gap"])
    return table.sort_values(["solver", "scenario", "theta"], kind="stable",
                             ignore_index=True)
