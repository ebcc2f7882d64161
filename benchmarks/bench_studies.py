"""Study-runner benchmarks: peak memory as runs grow, and process-pool speed-up.

    python benchmarks/bench_studies.py memory --runs 500
    python benchmarks/bench_studies.py speedup --runs 8 --duration 100

*memory*: tiny runs (N = 4, a few steps) executed serially in this process; the peak
resident set size is read after 10 %, 50 % and 100 % of the runs. Traces stream to
disk, so it should stay flat.
*speedup*: the same runs serially and on a process pool; wall times and their ratio.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from mpcbench.results import ResultsStore
from mpcbench.runner import execute
from mpcbench.study import expand, parse_study


def _study(seeds: int, duration: float, n: int) -> dict:
    return {"name": "bench", "formulation": "canal", "scenarios": ["1S"], "seeds": seeds,
            "duration": duration,
            "formulation_options": {"network": "1d", "settings": {"N": n}}}


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory(runs: int) -> None:
    all_runs = expand(parse_study(_study(runs, 3.0, 4)))
    with tempfile.TemporaryDirectory() as tmp:
        store = ResultsStore(Path(tmp))
        done = 0
        print("| runs finished | peak RSS [MB] |\n|---|---|")
        for frac in (0.1, 0.5, 1.0):
            upto = int(runs * frac)
            execute(all_runs[done:upto], store, executor="serial", show_progress=False)
            done = upto
            print(f"| {done} | {_peak_mb():.0f} |")
        assert len(store.run_ids()) == runs


def speedup(runs: int, duration: float) -> None:
    all_runs = expand(parse_study(_study(runs, duration, 30)))
    walls = {}
    for executor, workers in (("serial", 1), ("process", 2)):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            execute(all_runs, ResultsStore(Path(tmp)), executor=executor, workers=workers,
                    show_progress=False)
            walls[executor] = time.perf_counter() - t0
    print(f"serial {walls['serial']:.1f} s, process pool (2 workers) {walls['process']:.1f} s, "
          f"speed-up {walls['serial'] / walls['process']:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["memory", "speedup"])
    parser.add_argument("--runs", type=int, default=500)
    parser.add_argument("--duration", type=float, default=100.0)
    args = parser.parse_args()
    if args.what == "memory":
        memory(args.runs)
    else:
        speedup(args.runs, args.duration)


if __name__ == "__main__":
    main()
