"""matplotlib figures of closed-loop runs, in the manner of the thesis' Figs 5.1–5.4."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mpcbench.results import ResultsStore  # noqa: E402


def single_run_figure(store: ResultsStore, run_id: str, out_dir: Path) -> Path:
    """Robot positions, true and estimated levels, variances, inputs and solve time."""
    meta = store.meta(run_id)
    tr = store.trace(run_id)
    t = tr["time"].to_numpy()
    names = meta["output_names"]
    groups = meta.get("state_groups", {})
    snames = meta["state_names"]
    ref, upper = np.array(meta["reference"]), np.array(meta["upper"])
    has_F = "extra_F_norm" in tr
    panels = ["robots", "levels", "variances", "velocity", "flows", "timing"] + (
        ["F"] if has_F else [])
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 2.1 * len(panels)), sharex=True)
    ax = dict(zip(panels, axes, strict=True))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(names)))
    robot_cols = [f"state_{snames[i]}" for i in groups.get("robot_position", [])]
    if robot_cols:
        for c in robot_cols:
            ax["robots"].plot(t, tr[c], label=c.removeprefix("state_"))
        ax["robots"].legend(loc="upper right", fontsize=7, ncol=4)
    else:
        ax["robots"].text(0.5, 0.5, "no robot", ha="center", va="center",
                          transform=ax["robots"].transAxes)
    ax["robots"].set_ylabel("robot position")
    for i, n in enumerate(names):
        ax["levels"].plot(t, tr[f"true_level_{n}"], color=colors[i], lw=0.8, label=n)
        est = f"state_level_{n}"
        if est in tr:
            ax["levels"].plot(t, tr[est], color=colors[i], lw=0.6, ls=":")
        var = f"state_var_{n}"
        if var in tr:
            ax["variances"].plot(t, tr[var], color=colors[i], lw=0.8, label=n)
    ax["levels"].axhline(ref.mean(), color="green", ls="--", lw=1, label="reference")
    ax["levels"].axhline(upper.mean(), color="red", ls="--", lw=1, label="limit")
    ax["levels"].set_ylabel("level (true —,\nestimate ···)")
    ax["levels"].legend(loc="lower left", fontsize=7, ncol=5)
    ax["variances"].set_ylabel("predicted\nvariance")
    ax["variances"].set_yscale("log")
    for c in [c for c in tr.columns if c.startswith("input_robot")]:
        ax["velocity"].plot(t, tr[c], lw=0.8, label=c.removeprefix("input_"))
    ax["velocity"].set_ylabel("robot velocity")
    flow_cols = [c for c in tr.columns if c.startswith("input_flow")]
    for c in flow_cols:
        ax["flows"].plot(t, tr[c], lw=0.8, label=c.removeprefix("input_flow_"))
    ax["flows"].set_ylabel("gate flow")
    ax["flows"].legend(loc="upper right", fontsize=6, ncol=5)
    ax["timing"].semilogy(t, 1e3 * tr["solve_time"], lw=0.6)
    fails = tr["fallback"].to_numpy(dtype=bool)
    if fails.any():
        ax["timing"].plot(t[fails], 1e3 * tr["solve_time"][fails], "rx", ms=4,
                          label="failed (fallback)")
        ax["timing"].legend(loc="upper right", fontsize=7)
    ax["timing"].set_ylabel("solve time [ms]")
    if has_F:
        ax["F"].semilogy(t, tr["extra_F_norm"], lw=0.6)
        ax["F"].set_ylabel("‖F‖")
    axes[-1].set_xlabel("time [s]")
    cfg = meta["config"]
    fig.suptitle(f"{cfg['formulation']} {cfg['formulation_options'].get('network', '')} "
                 f"{cfg['scenario']} — {cfg['solver_label']}, seed {cfg['seed']}")
    fig.tight_layout()
    out = out_dir / f"run_{cfg['scenario']}_{cfg['solver_label'].replace(':', '-')}_" \
                    f"seed{cfg['seed']}.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
