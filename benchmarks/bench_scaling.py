"""Per-step solve time of every backend as the canal network grows.

    python benchmarks/bench_scaling.py [--pools 7 15 30 60] [--robots 1 2 4] [--steps 15]
                                       [--forms joint lifted]

Chain networks (`mpcbench.formulations.canal.network.chain_network`) with the default settings
(N = 30); each backend runs a short closed loop from the same state and seed; the
median per-step time (first step excluded) is reported, and the growth exponent
``b`` of ``time ≈ a · n_pools^b`` is fitted by least squares on log-log axes. Each
backend runs both statements of the chance constraint (``--forms``): the thesis'
``joint`` barrier, whose stage Hessian is dense in all level and variance states,
and the ``lifted`` one (sparse; not for C/GMRES, which takes no path
inequalities — that row says so). A first table gives the stage Hessian's
nonzeros per form. The setup time (transcription, code generation and gcc, on a
network's first use) is a column. Large networks compile faster with
``MPCBENCH_CFLAGS="-O1 -fPIC -shared"`` (the flags are part of the cache key).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import MpcbenchError
from mpcbench.formulations.canal import CanalFormulation
from mpcbench.formulations.canal.network import Network, chain_network
from mpcbench.transcription import Transcription

#: every backend, with the options the studies use for it
SOLVERS: dict[str, dict] = {
    "casadi:ipopt": {}, "casadi:fatrop": {}, "sqp:osqp": {"preset": "mpc"},
    "sqp-rti:osqp": {"preset": "mpc"}, "cgmres:single": {},
    "convex-qp:clarabel": {"mode": "rti"},
}


def _problem(pools: int, robots: int, form: str):
    net = Network.from_dict(chain_network(pools, robots))
    return CanalFormulation(net, settings={"chance_form": form}).build(f"{robots}S")


def step_time(name: str, pools: int, robots: int, steps: int,
              form: str = "joint") -> tuple[float, float]:
    """Median per-step solve time and the setup time (transcription, codegen, compile)."""
    problem = _problem(pools, robots, form)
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
    parser.add_argument("--forms", nargs="+", default=["joint", "lifted"],
                        choices=["joint", "lifted"])
    args = parser.parse_args()
    print("| form | " + " | ".join(f"{p} pools" for p in args.pools) + " | exponent |")
    print("|---|" + "---|" * (len(args.pools) + 1))
    for form in args.forms:
        nnz = [_problem(p, 1, form).ocp.stage_hessian_nnz() for p in args.pools]
        b = np.polyfit(np.log(args.pools), np.log(nnz), 1)[0]
        print(f"| {form} | " + " | ".join(map(str, nnz)) + f" | {b:.2f} |", flush=True)
    print()
    print("| solver | form | robots | " + " | ".join(f"{p} pools [ms]" for p in args.pools)
          + " | exponent | setup [s] |")
    print("|---|---|---|" + "---|" * (len(args.pools) + 2))
    for name in args.solvers:
        for form in args.forms:
            for robots in args.robots:
                try:
                    times, setups = zip(*(step_time(name, p, robots, args.steps, form)
                                          for p in args.pools), strict=True)
                except MpcbenchError as exc:  # a form or size the backend cannot take
                    reason = str(exc).split(";")[0]
                    print(f"| {name} | {form} | {robots} | not applicable: {reason} |", flush=True)
                    break
                b = np.polyfit(np.log(args.pools), np.log(times), 1)[0]
                cells = " | ".join(f"{1e3 * t:.2f}" for t in times)
                setup = " / ".join(f"{s_:.1f}" for s_ in setups)
                print(f"| {name} | {form} | {robots} | {cells} | {b:.2f} | {setup} |",
                      flush=True)


if __name__ == "__main__":
    main()
