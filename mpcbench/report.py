"""Reports from a results folder: Markdown tables shaped like Tables 5.1/5.2, figures.

``write_report(results_dir)`` writes ``report.md`` and ``figures/*.png`` into the
results folder and returns the Markdown text.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from mpcbench import atomic
from mpcbench.errors import ConfigError
from mpcbench.results import ResultsStore
from mpcbench.stats import mean_ci
from mpcbench.thesis import PUBLISHED


def _fmt(v: float) -> str:
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    if not np.isfinite(v):
        return "–"
    if v == 0:
        return "0"
    if abs(v) < 1e-3 or abs(v) >= 1e4:
        return f"{v:.1e}"
    return f"{v:.3f}"


def _markdown(df: pd.DataFrame) -> str:
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(v if isinstance(v, str) else _fmt(v) for v in row) + " |")
    return "\n".join(lines)


def _network_of(row: pd.Series) -> str:
    try:
        return json.loads(row["formulation_options"]).get("network", "1d")
    except (TypeError, ValueError, KeyError):
        return "?"


def _scenario_order(block: pd.DataFrame) -> list[str]:
    """Scenarios in the formulation's own order (the thesis' row order), then the rest."""
    present = list(dict.fromkeys(block["scenario"]))
    try:
        from mpcbench import registry

        cls = registry.plugins(registry.FORMULATIONS)[block["formulation"].iloc[0]].obj
        canonical = list(cls.scenarios())
    except (KeyError, AttributeError, TypeError):
        canonical = []
    return [s for s in canonical if s in present] + [s for s in present if s not in canonical]


def _with_ci(values: pd.Series) -> str:
    m, lo, hi = mean_ci(values)
    if lo == hi:
        return _fmt(m)
    return f"{_fmt(m)} ({_fmt(lo)}–{_fmt(hi)})"


def pool_table(summary: pd.DataFrame, metric: str, outputs: list[str],
               order: list[str] | None = None, ci: bool = False) -> pd.DataFrame:
    """Mean over seeds of ``metric`` per output; one row per (solver, scenario).

    With ``ci`` each cell also shows the 95% bootstrap interval over seeds
    (:mod:`mpcbench.stats`).
    """
    cols = [f"{metric}_{o}" for o in outputs]
    grouped = summary.groupby(["solver_label", "scenario"], sort=False)[cols]
    g = (grouped.agg(_with_ci) if ci else grouped.mean()).reset_index()
    if order:
        g["_o"] = g["scenario"].map({s: i for i, s in enumerate(order)})
        g = g.sort_values(["solver_label", "_o"]).drop(columns="_o")
    seeds = summary.groupby(["solver_label", "scenario"], sort=False)["seed"].nunique()
    g.insert(2, "runs", [int(seeds[(a, b)]) for a, b in zip(g["solver_label"], g["scenario"],
                                                           strict=True)])
    g.columns = ["solver", "scenario", "runs"] + [str(i + 1) for i in range(len(outputs))]
    return g


def thesis_table(network: str, metric: str, scenarios: list[str]) -> pd.DataFrame | None:
    if network not in PUBLISHED:
        return None
    _, table = PUBLISHED[network]
    rows = [[s] + list(table[metric][s]) for s in scenarios if s in table[metric]]
    if not rows:
        return None
    n = len(rows[0]) - 1
    return pd.DataFrame(rows, columns=["scenario"] + [str(i + 1) for i in range(n)])


def solver_table(summary: pd.DataFrame) -> pd.DataFrame:
    agg = summary.groupby(["solver_label", "scenario"], sort=False).agg(
        runs=("seed", "nunique"),
        success_rate=("success_rate", "mean"),
        failures=("failures", "sum"),
        solve_ms_p50=("solve_time_p50", lambda s: 1e3 * s.median()),
        solve_ms_p95=("solve_time_p95", lambda s: 1e3 * s.median()),
        solve_ms_max=("solve_time_max", lambda s: 1e3 * s.max()),
        iterations_p50=("iterations_p50", "median"),
        robot_travel=("robot_travel", "mean"),
        closed_loop_cost=("closed_loop_cost", "mean"),
    ).reset_index()
    if "opt_cost_gap_p50" in summary:
        opt = summary.groupby(["solver_label", "scenario"], sort=False).agg(
            cost_gap_p50=("opt_cost_gap_p50", "median"),
            cost_gap_max=("opt_cost_gap_max", "max"),
            kkt_p50=("opt_kkt_p50", "median"),
            violation_max=("opt_violation_max", "max"),
        ).reset_index(drop=True)
        agg = pd.concat([agg, opt], axis=1)
    return agg.rename(columns={"solver_label": "solver"})


def tables_markdown(store: ResultsStore) -> str:
    summary = store.summary()
    if summary.empty:
        return "No finished runs.\n"
    first = store.meta(summary["run_id"].iloc[0])
    outputs = first["output_names"]
    parts = []
    for network, block in summary.groupby(summary.apply(_network_of, axis=1), sort=False):
        order = _scenario_order(block)
        label = PUBLISHED.get(network, ("", None))[0]
        span = block["duration"].iloc[0]
        parts.append(f"## Network `{network}` ({span:g} s runs)\n")
        for metric, title in (("violation_pct", "Mean constraint violations [%]"),
                              ("mae", "Mean MAE")):
            parts.append(f"### {title} per pool (mean over seeds, 95% CI)\n")
            parts.append(_markdown(pool_table(block, metric, outputs, order, ci=True)) + "\n")
            pub = thesis_table(network, metric, order)
            if pub is not None:
                parts.append(f"Thesis {label} (C/GMRES, 50 runs):\n")
                parts.append(_markdown(pub) + "\n")
        parts.append("### Solvers\n")
        parts.append(_markdown(solver_table(block)) + "\n")
    return "\n".join(parts)


def _figures(store: ResultsStore, fig_dir: Path) -> str:
    """Render the figures and return the Markdown that shows them."""
    from mpcbench import figures

    fig_dir.mkdir(exist_ok=True)
    summary = store.summary()
    lines = ["## Figures\n"]
    times: dict[str, list[np.ndarray]] = {}
    for (_, scenario, solver), grp in summary.groupby(
            [summary.apply(_network_of, axis=1), "scenario", "solver_label"], sort=False):
        ids = grp.sort_values("seed")["run_id"].tolist()
        made = [figures.single_run_figure(store, ids[0], fig_dir)]
        if len(ids) > 1:
            made.append(figures.envelope_figure(store, ids, fig_dir))
        made.append(figures.robot_paths_figure(store, ids[0], fig_dir))
        lines.append(f"### {scenario} — {solver}\n")
        lines += [f"![{p.stem}](figures/{p.name})\n" for p in made if p is not None]
        times.setdefault(solver, []).extend(store.trace(r)["solve_time"].to_numpy()
                                            for r in ids)
    path = figures.solve_time_figure({k: np.concatenate(v) for k, v in times.items()}, fig_dir)
    lines.append(f"### Solve time per step\n\n![solve times](figures/{path.name})\n")
    return "\n".join(lines)


def check_consistent(store: ResultsStore) -> None:
    """Refuse to merge runs whose configurations differ beyond scenario, solver and seed.

    Runs of one formulation must share formulation options, the contents of the
    files those name (``input_files``: their SHA-256), the formulation's
    fingerprint, duration and the package versions they ran with; otherwise the
    averages would mix incomparable experiments. Raises :class:`ConfigError` naming
    what differs.
    """
    seen: dict[str, tuple[str, dict]] = {}
    for rid in store.run_ids():
        meta = store.meta(rid)
        cfg = meta.get("config", {})
        key = cfg.get("formulation", "?") + ":" + json.dumps(
            cfg.get("formulation_options", {}).get("network", ""))
        inputs = meta.get("inputs") or {}
        ident = {"formulation_options": cfg.get("formulation_options"),
                 "input_files": inputs.get("files"),
                 "formulation_fingerprint": inputs.get("fingerprint"),
                 "duration": cfg.get("duration"),
                 "reference_every": cfg.get("reference_every", 0),
                 "packages": meta.get("provenance", {}).get("packages")}
        if key not in seen:
            seen[key] = (rid, ident)
            continue
        first, ref = seen[key]
        diff = [k for k in ident if ident[k] != ref[k]]
        if diff:
            raise ConfigError(
                f"runs {first} and {rid} differ in {', '.join(diff)}: they would be "
                "averaged together; put them in separate folders or pass --allow-mixed")


def write_report(results_dir: str | Path, figures: bool = True,
                 allow_mixed: bool = False) -> str:
    store = ResultsStore(results_dir)
    if not allow_mixed:
        check_consistent(store)
    store.write_summary()
    text = "# mpcbench report\n\n" + tables_markdown(store)
    if figures and store.run_ids():
        text += "\n" + _figures(store, Path(results_dir) / "figures")
    prov = None
    if store.run_ids():
        prov = store.meta(store.run_ids()[0]).get("provenance")
    if prov:
        text += "\n## Machine and versions\n\n```\n" + json.dumps(prov, indent=1) + "\n```\n"
    atomic.write_text(Path(results_dir) / "report.md", text)
    return text
