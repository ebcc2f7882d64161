"""Probe disturbance regimes of the canal: does the chance constraint bind, do robots patrol?

For each disturbance variance rate given (and the mean), runs the closed loop of
every scenario asked for and prints, per run, the criteria a regime is chosen by
(:mod:`mpcbench.formulations.canal.defaults`): the share of steps with ``Π p − θ < 0.05``
(``chance_active_share``), the median margin, the worst pool's violation share,
the mean predicted violation (4.29), the mean MAE and how many pools a robot came
within ``R`` of. Results go to ``<output>/<variance>/`` as a normal results folder
(re-running skips finished runs).

    python benchmarks/regime_probe.py --variance 3e-3 4e-3 1e-2 --scenarios 1S 1SA
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from mpcbench.formulations.canal import TABLE_SCENARIOS, CanalFormulation
from mpcbench.markdown import markdown_table
from mpcbench.metrics import pools_visited
from mpcbench.results import ResultsStore
from mpcbench.runner import execute
from mpcbench.study import expand, parse_study


def probe(network: str, mean: float, variance: float, scenarios: list[str], seeds: int,
          duration: float, solver: str, output: Path, workers: int) -> pd.DataFrame:
    """Run one regime and return one row of criteria per run."""
    settings = {"disturbance_mean": mean, "disturbance_variance": variance}
    study = parse_study({
        "name": f"probe_{variance:g}", "formulation": "canal", "scenarios": scenarios,
        "seeds": seeds, "duration": duration, "output": str(output),
        "formulation_options": {"network": network, "settings": settings},
        "solvers": [{"name": solver}]})
    store = ResultsStore(output)
    execute(expand(study), store, executor="process", workers=workers, show_progress=False)
    form = CanalFormulation(network, settings)
    rows = []
    for rid in store.run_ids():
        meta = store.meta(rid)
        m, cfg = meta["metrics"], meta["config"]
        problem = form.build(cfg["scenario"])
        seen = (pools_visited(problem.metrics, store.trace(rid), problem.ocp.state_names,
                              form.network.measurement_points, form.settings.R)
                if problem.metrics.travel_groups else [])
        rows.append({"variance": variance, "scenario": cfg["scenario"], "seed": cfg["seed"],
                     "active_share": m["chance_active_share"],
                     "margin_p50": m["chance_margin_p50"],
                     "worst_violation_pct": m["violation_pct_max"],
                     "predicted_pct": m["predicted_violation_pct_mean"],
                     "mae": m["mae_mean"],
                     "visited": f"{sum(seen)}/{len(seen)}" if seen else "-"})
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--network", default="1d")
    ap.add_argument("--mean", type=float, default=-5e-3, help="disturbance mean, level/s")
    ap.add_argument("--variance", type=float, nargs="+", required=True,
                    help="disturbance variance rates to probe, level²/s")
    ap.add_argument("--scenarios", nargs="+", help="default: the thesis table's")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--duration", type=float, default=2000.0)
    ap.add_argument("--solver", default="casadi:ipopt")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--output", "-o", default="results/regime_probe")
    args = ap.parse_args()
    scenarios = args.scenarios or list(TABLE_SCENARIOS[args.network])
    frames = [probe(args.network, args.mean, v, scenarios, args.seeds, args.duration,
                    args.solver, Path(args.output) / args.network / f"{v:g}", args.workers)
              for v in args.variance]
    table = pd.concat(frames).sort_values(["variance", "scenario", "seed"])
    print(markdown_table(table))


if __name__ == "__main__":
    main()
