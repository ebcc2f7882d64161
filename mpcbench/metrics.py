"""Closed-loop metrics of one run, as in the thesis' Tables 5.1/5.2.

Per output (pool) ``i``:

* violation % = 100 × share of samples whose true value exceeds its upper limit;
* MAE = mean |true value − reference|.

Per run: closed-loop cost (the realised cost ``Σ_k Δt L(x̂_k, u_k)`` of the
controller's states and the inputs applied, comparable across backends), robot
travel distance, solve-time p50/p95/max, deadline misses, failures.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from mpcbench.problem import MetricSpec


def output_columns(spec: MetricSpec, trace: pd.DataFrame) -> list[str]:
    """Trace columns holding the true outputs, in ``spec.names`` order."""
    return true_columns(spec.names, trace)


def true_columns(names: Sequence[str], trace: pd.DataFrame) -> list[str]:
    """Trace columns ``true_<kind>_<name>`` holding the true outputs, in ``names`` order."""
    cols = []
    for name in names:
        matches = [c for c in trace.columns if c.startswith("true_") and c.endswith(f"_{name}")]
        if len(matches) != 1:
            raise KeyError(f"trace has no unique true-value column for output {name!r}")
        cols.append(matches[0])
    return cols


def run_metrics(spec: MetricSpec, trace: pd.DataFrame, state_names: tuple[str, ...],
                sampling_time: float) -> dict[str, float]:
    """Summary of one run: per-output violation % and MAE, travel, timing, failures."""
    out: dict[str, float] = {}
    values = trace[output_columns(spec, trace)].to_numpy()
    viol = 100.0 * np.mean(values > spec.upper[None, :], axis=0)
    mae = np.mean(np.abs(values - spec.reference[None, :]), axis=0)
    for name, v, m in zip(spec.names, viol, mae, strict=True):
        out[f"violation_pct_{name}"] = float(v)
        out[f"mae_{name}"] = float(m)
    out["violation_pct_mean"] = float(np.mean(viol))
    out["mae_mean"] = float(np.mean(mae))
    travel = 0.0
    for group in spec.travel_groups:
        cols = [f"state_{state_names[i]}" for i in group]
        pos = trace[cols].to_numpy()
        travel += float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
    out["robot_travel"] = travel
    st = trace["solve_time"].to_numpy()
    out["solve_time_p50"] = float(np.percentile(st, 50))
    out["solve_time_p95"] = float(np.percentile(st, 95))
    out["solve_time_max"] = float(np.max(st))
    out["deadline_misses"] = int(np.sum(st > sampling_time))
    out["iterations_p50"] = float(np.median(trace["iterations"]))
    out["failures"] = int(trace["fallback"].sum())
    out["success_rate"] = float(1.0 - trace["fallback"].mean())
    out["steps"] = int(len(trace))
    out["closed_loop_cost"] = float(trace["stage_cost"].sum())
    if "opt_cost_gap" in trace:  # optimality along the closed loop (reference checks)
        checked = trace.dropna(subset=["opt_cost"])
        out["opt_checks"] = int(len(checked))
        out["opt_cost_gap_p50"] = float(np.nanmedian(checked["opt_cost_gap"]))
        out["opt_cost_gap_max"] = float(np.nanmax(checked["opt_cost_gap"]))
        out["opt_violation_max"] = float(checked["opt_violation"].max())
        kkt = checked[["opt_kkt_stationarity", "opt_kkt_complementarity"]].max(axis=1)
        out["opt_kkt_p50"] = float(kkt.median())
    return out


def pools_visited(spec: MetricSpec, trace: pd.DataFrame, state_names: tuple[str, ...],
                  points: np.ndarray, radius: float) -> list[bool]:
    """Whether some robot came within ``radius`` of each point during the run."""
    seen = np.zeros(len(points), dtype=bool)
    for group in spec.travel_groups:
        pos = trace[[f"state_{state_names[i]}" for i in group]].to_numpy()
        d = np.linalg.norm(pos[:, None, :] - points[None, :, : pos.shape[1]], axis=2)
        seen |= np.any(d <= radius, axis=0)
    return seen.tolist()
