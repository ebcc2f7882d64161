"""Formatting of report cells."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mpcbench.markdown import difference, fmt, interval, markdown_table, signed


def test_numbers_and_intervals():
    assert [fmt(v) for v in (3, 0.0, 1.23456, 2e-12, 12345.0, np.nan)] == [
        "3", "0", "1.235", "2.0e-12", "1.2e+04", "–"]
    assert interval(1.0, 0.5, 1.5) == "1.000 (0.500–1.500)" and interval(2.0, 2.0, 2.0) == "2.000"
    assert signed(0.25) == "+0.250" and signed(-0.25) == "-0.250" and signed(0.0) == "0"
    assert difference(-0.5, -1.0, 0.25) == "-0.500 [-1.000, +0.250]"
    assert difference(1.0, 1.0, 1.0) == "+1.000"


def test_table_keeps_strings_and_formats_numbers():
    text = markdown_table(pd.DataFrame({"a": ["x"], "b": [0.5]}))
    assert text.splitlines() == ["| a | b |", "|---|---|", "| x | 0.500 |"]
