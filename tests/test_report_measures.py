"""Derived comparison measures and the calibration table, against direct computations."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from mpcbench.calibration import calibration_table, run_settings, thetas, with_settings
from mpcbench.measures import present, with_derived

POOLS = ["a", "b", "c"]


def test_worst_violation_and_mean_exceedance_per_run():
    viol = np.array([[0.1, 0.7, 0.2], [0.0, 0.0, 0.3]])
    exc = np.array([[0.01, 0.02, 0.06], [0.0, 0.0, 0.0]])
    df = pd.DataFrame({**{f"violation_pct_{p}": viol[:, i] for i, p in enumerate(POOLS)},
                       **{f"exceedance_{p}": exc[:, i] for i, p in enumerate(POOLS)}})
    out = with_derived(df, POOLS)
    assert out["worst_violation_pct"].tolist() == [0.7, 0.3]
    assert out["exceedance_mean"].tolist() == pytest.approx([0.03, 0.0])
    assert "worst_violation_pct" not in df  # the input is not changed


def test_derived_measures_need_every_pool_column():
    df = pd.DataFrame({"violation_pct_a": [1.0], "violation_pct_b": [2.0], "mae_mean": [0.4],
                       "joint_violation_pct": [np.nan]})
    out = with_derived(df, POOLS)
    assert "worst_violation_pct" not in out and "exceedance_mean" not in out
    assert present(out, ["worst_violation_pct", "mae_mean", "joint_violation_pct"]) == [
        "mae_mean"]


def _runs(rows):
    return pd.DataFrame([{"run_id": f"r{i}", "solver_label": s, "scenario": sc, "seed": seed,
                          "formulation_options": json.dumps({"settings": {"theta": t}}),
                          "joint_satisfaction": v}
                         for i, (s, sc, t, seed, v) in enumerate(rows)])


def test_calibration_table_means_and_gaps():
    rows = [("A", "1S", 0.9, 0, 0.95), ("A", "1S", 0.9, 1, 0.99), ("A", "1S", 0.9, 2, 0.97),
            ("A", "1S", 0.5, 0, 0.40), ("A", "1S", 0.5, 1, 0.40), ("B", "2SA", 0.5, 0, 0.7)]
    table = calibration_table(with_settings(_runs(rows)))
    assert table[["solver", "scenario", "theta", "runs"]].values.tolist() == [
        ["A", "1S", 0.5, 2], ["A", "1S", 0.9, 3], ["B", "2SA", 0.5, 1]]
    assert table["delivered"].tolist() == pytest.approx([0.40, 0.97, 0.7])
    assert table["gap"].tolist() == pytest.approx([-0.10, 0.07, 0.2])
    a9 = table.iloc[1]
    # within the range of the three seeds, around their mean
    assert a9["low"] < 0.97 < a9["high"]
    assert a9["low"] > 0.95 - 1e-9 and a9["high"] < 0.99 + 1e-9
    assert table.iloc[0][["low", "high"]].tolist() == [0.40, 0.40]  # equal values


def test_run_settings_prefer_the_options_over_the_stored_settings():
    class Store:  # the part of ResultsStore that run_settings reads
        def meta(self, run_id):
            return {"problem": {"settings": {"theta": 0.8, "regime": "binding"}}}

    row = pd.Series({"run_id": "r", "formulation_options": json.dumps(
        {"network": "1d", "settings": {"theta": 0.95}})})
    assert run_settings(row, Store()) == {"theta": 0.95, "regime": "binding"}
    assert run_settings(row) == {"theta": 0.95}
    bare = pd.Series({"run_id": "r", "formulation_options": json.dumps({"network": "1d"})})
    assert run_settings(bare, Store())["theta"] == 0.8
    out = with_settings(pd.DataFrame([bare, row]), Store())
    assert out["theta"].tolist() == [0.8, 0.95] and thetas(out) == [0.8, 0.95]
    unknown = with_settings(pd.DataFrame([bare]))
    assert np.isnan(unknown["theta"].iloc[0]) and unknown["regime"].iloc[0] is None
    assert thetas(unknown) == []
