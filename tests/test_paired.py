"""Paired differences between backends and rankings with ties, against direct computations."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from mpcbench.errors import ConfigError
from mpcbench.paired import (
    choose_reference,
    paired_difference,
    paired_differences,
    ranking,
)

SEEDS = [0, 1, 2, 3, 4]
BASE = np.array([3.0, 7.5, 1.25, 9.0, 4.0])  # per seed: the disturbance sets the level


def summary(offsets: dict[str, list[float] | float], scenario: str = "1S",
            seeds: dict[str, list[int]] | None = None) -> pd.DataFrame:
    """One row per (solver, seed): ``cost = BASE[seed] + offset``."""
    rows = []
    for solver, off in offsets.items():
        for i, seed in enumerate((seeds or {}).get(solver, SEEDS)):
            o = off[i] if isinstance(off, list) else off
            rows.append({"scenario": scenario, "solver_label": solver, "seed": seed,
                         "cost": BASE[seed % len(BASE)] + o})
    return pd.DataFrame(rows)


def test_a_constant_shift_is_its_mean_and_significant():
    df = paired_differences(summary({"A": 0.0, "B": 1.0}), ["cost"], reference="A")
    (row,) = df.itertuples()
    assert row.solver == "B" and row.pairs == 5
    assert row.mean == pytest.approx(1.0) and row.low > 0 and row.significant


def test_identical_backends_differ_by_zero_and_not_significantly():
    df = paired_differences(summary({"A": 0.0, "B": 0.0}), ["cost"], reference="A")
    assert df["mean"].iloc[0] == 0 and not df["significant"].iloc[0]


def test_mean_and_interval_match_scipys_paired_t_test():
    noise = [0.3, -0.1, 0.8, 0.2, 0.5]
    d = paired_difference(summary({"B": noise}).set_index("seed")["cost"],
                          pd.Series(BASE, index=SEEDS))
    b = np.asarray(BASE, dtype=float) + np.asarray(noise)
    direct = stats.ttest_rel(b, np.asarray(BASE, dtype=float)).confidence_interval(0.95)
    assert d.pairs == 5 and d.mean == pytest.approx(np.mean(noise))
    assert (d.low, d.high) == pytest.approx((direct.low, direct.high))


def test_differences_of_either_sign_are_not_significant():
    df = paired_differences(summary({"A": 0.0, "B": [1.0, -1.0, 2.0, -2.0, 0.0]}), ["cost"],
                            reference="A")
    row = df.iloc[0]
    assert row["mean"] == pytest.approx(0.0) and row["low"] < 0 < row["high"]
    assert not row["significant"]


def test_seeds_of_one_backend_only_are_left_out():
    df = summary({"A": 0.0, "B": 1.0}, seeds={"A": [0, 1, 2], "B": [1, 2, 3, 4]})
    df.loc[df["solver_label"] == "B", "cost"] += [0.0, 0.0, 50.0, 50.0]  # seeds A lacks
    d = paired_differences(df, ["cost"], reference="A").iloc[0]
    assert d["pairs"] == 2 and d["mean"] == pytest.approx(1.0)


def test_fewer_than_two_pairs_give_no_interval_and_no_significance():
    df = summary({"A": 0.0, "B": 5.0}, seeds={"A": [0, 1], "B": [1, 2]})
    d = paired_differences(df, ["cost"], reference="A").iloc[0]
    assert d["pairs"] == 1 and d["mean"] == pytest.approx(5.0)
    assert np.isnan(d["low"]) and not d["significant"]


def test_scenarios_without_the_reference_are_skipped_and_the_reference_is_not_listed():
    df = pd.concat([summary({"A": 0.0, "B": 1.0, "C": 2.0}), summary({"B": 0.0}, "2SA")])
    out = paired_differences(df, ["cost"], reference="A")
    assert list(out["solver"]) == ["B", "C"] and set(out["scenario"]) == {"1S"}
    assert list(out["mean"]) == pytest.approx([1.0, 2.0])


def test_reference_choice():
    assert choose_reference(["sqp:osqp", "casadi:ipopt"]) == "casadi:ipopt"
    assert choose_reference(["sqp:osqp", "cgmres:single"]) == "sqp:osqp"
    assert choose_reference(["sqp:osqp", "casadi:ipopt"], "sqp:osqp") == "sqp:osqp"
    with pytest.raises(ConfigError, match="warp:drive"):
        choose_reference(["sqp:osqp"], "warp:drive")


def test_ranking_ties_backends_not_significantly_different():
    df = summary({"C": 5.0, "A": 0.0, "B": 0.0, "D": 5.0})
    r = ranking(df, "cost")
    assert list(r["solver"]) == ["A", "B", "C", "D"]
    assert list(r["rank"]) == [1, 1, 3, 3]
    assert list(r["mean"]) == pytest.approx([BASE.mean()] * 2 + [BASE.mean() + 5] * 2)


def test_ranking_ties_chain_through_neighbours():
    # B − A and C − B change sign over seeds (not significant); C − A is 0.8 on every seed
    up_down = [1.0, -0.2, 1.0, -0.2]
    df = summary({"A": 0.0, "B": up_down, "C": 0.8}, seeds={s: SEEDS[:4] for s in "ABC"})
    r = ranking(df, "cost")
    assert list(r["solver"]) == ["A", "B", "C"] and list(r["rank"]) == [1, 1, 1]
    assert paired_difference(df[df.solver_label == "C"].set_index("seed")["cost"],
                             df[df.solver_label == "A"].set_index("seed")["cost"]).significant


def test_ranking_leaves_out_backends_without_the_measure():
    df = summary({"A": 0.0, "B": 1.0})
    df.loc[df["solver_label"] == "B", "cost"] = np.nan
    r = ranking(df, "cost")
    assert list(r["solver"]) == ["A"] and list(r["runs"]) == [5]


def test_differences_that_cancel_up_to_rounding_print_as_zero():
    d = paired_difference(pd.Series([0.95, 0.25, 0.7]), pd.Series([1.05, 0.15, 0.7]))
    assert d.mean == 0.0 and d.low < 0 < d.high
