"""Open-loop benchmark: scores from synthetic results, and a tiny end-to-end run."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mpcbench.formulations.canal import CanalFormulation
from mpcbench.openloop import PRESETS, benchmark, sample_instances, scores, shifted_geometric_mean


def test_shifted_geometric_mean_closed_form():
    assert shifted_geometric_mean(np.array([1e-3, 1e-3])) == pytest.approx(1e-3)
    # (t + s): 2 ms and 8 ms -> geometric mean 4 ms, minus the 1 ms shift
    assert shifted_geometric_mean(np.array([1e-3, 7e-3])) == pytest.approx(3e-3)


def test_failures_are_charged_the_time_limit():
    preset = PRESETS["default"]
    df = pd.DataFrame({
        "solver": ["a", "a", "b", "b"], "start": "cold", "success": [True, True, True, False],
        "solver_ok": True, "solve_time": [0.002, 0.002, 0.001, 0.001],
        "cost_gap": 0.0, "kkt_stationarity": 0.0, "kkt_complementarity": 0.0,
    })
    s = scores(df, preset).set_index("solver")
    assert s.loc["b", "success_rate"] == 0.5
    assert s.loc["a", "runtime_rel"] == 1.0  # b's failure costs it a full second
    assert s.loc["b", "runtime_rel"] > 10


def test_tiny_open_loop_run_validates_plans_itself():
    form = CanalFormulation("1d", settings={"N": 6})
    test_set = sample_instances(form, ["1S"], count=2, every=3)
    df = benchmark(test_set, [("casadi:ipopt", "ipopt", {}),
                              ("casadi:ipopt", "ipopt-sloppy", {"max_iter": 2})],
                   PRESETS["default"])
    assert len(df) == 8
    good = df[df["solver"] == "ipopt"]
    assert good["success"].all() and (good["cost_gap"].abs() < 1e-5).all()
    # two iterations are not enough: mpcbench's own check says so
    assert not df[df["solver"] == "ipopt-sloppy"]["success"].any()
