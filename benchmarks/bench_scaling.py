"""Per-step solve time of every backend as the canal network grows.

    python benchmarks/bench_scaling.py [--pools 7 15 30 60] [--robots 1 2 4] [--steps 15]

Chain networks (`formulations.canal.network.chain_network`) with the default settings
(N = 30); each backend runs a short closed loop from the same state and seed; the
median per-step time (first step excluded) is reported, and the growth exponent
``b`` of ``time ≈ a · n_pools^b`` is fitted by least squares on log-log axes. The
setup time (transcription, code generation and gcc, on a network's first use) is
printed per row on stderr. Large networks compile faster with
``MPCBENCH_CFLAGS="-O1 -fPIC -shared"`` (the flags are part of the cache key).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from formulations.canal import CanalFormulation
from formulations.canal.network import Network, chain_network
from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.transcription import Transcription

#: every backend, with the options the studies use for it
SOLVERS: dict[str, dict] = {
    "casadi:ipopt": {}, "casadi:fatrop": {}, "sqp:osqp": {"preset": "mpc"},
    "sqp-rti:osqp": {"preset": "mpc"}, "cgmres:single": {},
    "convex-qp:clarabel": {"mode": "rti"},
}


def step_time(name: str, pools: int, robots: int, steps: int) -> tuple[float, float]:
    """Median per-step solve time and the setup time (transcription, codegen, compile)."""
    net = Network.from_dict(chain_network(pools, robots))
    problem = CanalFormulation(net).build(f"{robots}S")
    t0 = time.perf_counter()
    tr = Transcription(problem.ocp)
    solver = registry.solver(name)
    solver.setup(tr, dict(SOLVERS.get(name, {})))
    setup = time.perf_counter() - t0
    trace = run_closed_loop(problem, solver, tr, seed=0, steps=steps)
    return float(np.median(trace["solve_time"].to_numpy()[1:])), setup


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pools", type=int, nargs="+", default=[7, 15, 30, 60])
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--solvers", nargs="+", default=list(SOLVERS))
    args = parser.parse_args()
    print("| solver | robots | " + " | ".join(f"{p} pools [ms]" for p in args.pools)
          + " | exponent |")
    print("|---|---|" + "---|" * (len(args.pools) + 1))
    for name in args.solvers:
        for robots in args.robots:
            times, setups = zip(*(step_time(name, p, robots, args.steps)
                                  for p in args.pools), strict=True)
            b = np.polyfit(np.log(args.pools), np.log(times), 1)[0]
            cells = " | ".join(f"{1e3 * t:.2f}" for t in times)
            print(f"| {name} | {robots} | {cells} | {b:.2f} |", flush=True)
            print("  setup [s] (build + compile, first use of a network): "
                  + ", ".join(f"{s_:.1f}" for s_ in setups), file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
