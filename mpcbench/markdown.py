"""Markdown rendering of report tables: number formatting, tables, means with intervals."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mpcbench.stats import mean_ci


def fmt(v: float) -> str:
    """A number in a table cell: integers as such, 3 decimals, scientific when tiny or huge."""
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    if not np.isfinite(v):
        return "–"
    if v == 0:
        return "0"
    if abs(v) < 1e-3 or abs(v) >= 1e4:
        return f"{v:.1e}"
    return f"{v:.3f}"


def markdown_table(df: pd.DataFrame) -> str:
    """A Markdown table of ``df``; string cells as they are, numbers by :func:`fmt`."""
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(v if isinstance(v, str) else fmt(v) for v in row) + " |")
    return "\n".join(lines)


def interval(m: float, lo: float, hi: float) -> str:
    """``m (lo–hi)``, or just ``m`` when the interval collapses."""
    if lo == hi:
        return fmt(m)
    return f"{fmt(m)} ({fmt(lo)}–{fmt(hi)})"


def signed(v: float) -> str:
    """:func:`fmt` with a leading ``+`` on positive values (differences)."""
    return ("+" if np.isfinite(v) and v > 0 else "") + fmt(v)


def difference(m: float, lo: float, hi: float) -> str:
    """A difference with its interval: ``+m [lo, hi]``, or ``+m`` when it collapses."""
    if lo == hi:
        return signed(m)
    return f"{signed(m)} [{signed(lo)}, {signed(hi)}]"


def with_ci(values: pd.Series) -> str:
    """Mean over seeds with its 95% bootstrap interval (:func:`mpcbench.stats.mean_ci`)."""
    return interval(*mean_ci(values))
