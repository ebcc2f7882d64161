"""Speed benchmark of the C/GMRES update (a script, not a test).

For 1D ``1S``, each N in ``--N``, k in ``--k``, preconditioner in
``--precondition`` and both variants, it times (in the same process, CPU-time
medians over ``--reps`` batches of 10 calls) one compiled F evaluation and one
compiled continuation update at a converged point, and prints the ratio
``update / ((k + 3) F)`` (the target is <= 1.5 at N = 30, k = 10). Both are
called from Python through :class:`~mpcbench.fastcall.FastCall`, as the backend calls
them, so both times include copying the inputs; the columns "in C" time the same
calls again on inputs already in place (``FastCall.again``), the compiled code
alone, and give the same ratio of those. With
``riccati`` the update includes the factorisation of the preconditioner and
``k`` applications of it (``k + 1`` in CasADi's VM, where the update is the
unrolled graph). ``solve()`` is one whole backend call in the
default corrector mode at a converged point without shift (one update, which
finds ``‖F‖`` below ``newton_tol``, plus Python overhead); closed-loop solve
times (several updates, occasional Ipopt re-solves) are in the run traces.

With ``--pools`` part 1 runs on generated ``series`` canals of that many pools (one
robot, :mod:`mpcbench.formulations.canal.generator`, seed 0) instead of the 1D canal,
and prints the growth exponent of F and of the update in the number of pools (least
squares on log-log axes): how C/GMRES's cost grows with the network.

Part 2 (``--held``) calls each backend of ``--solvers`` (default: Ipopt-assisted and
pure, single and multiple shooting, N = 30) ``--steps`` times at the held initial
state of 1D ``1S``; part 3 (``--closed-loop``) runs them for ``--steps`` closed-loop
steps on every thesis scenario (1D: Table 5.1, 2D: Table 5.2). Both print the
median CPU time per update (each call's process CPU time over its updates, so an
Ipopt re-solve counts in the call it helped) and per step, the updates per step,
‖F‖ median and maximum and the assisted steps (the target "≤ 1 ms per update" is read
off these tables); the initialisation call is left out.

Usage::

    python benchmarks/bench_cgmres.py [--N 20 30 50] [--k 5 10 20] [--reps 300]
                                      [--precondition riccati none] [--pools 5 10 20 40]
    python benchmarks/bench_cgmres.py --held [--closed-loop] [--steps 60]
                                      [--solvers cgmres:single cgmres:single-pure ...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpcbench import registry
from mpcbench.bench import pin_to_cpu
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import MpcbenchError
from mpcbench.formulations.canal import CanalFormulation
from mpcbench.formulations.canal.generator import generate, generated_network
from mpcbench.metrics import assisted_metrics
from mpcbench.solvers.cgmres import CgmresSolver
from mpcbench.transcription import Transcription


def _median_time(fun, reps: int, batch: int = 10) -> float:
    """Median over ``reps`` samples of the CPU time of one call, each sample a batch.

    CPU time of this process (``time.process_time``), not wall time: on a shared
    machine a preempted call does not count. Batches of ``batch`` calls keep the
    clock's own cost (a system call) out of the per-call figure.
    """
    times = []
    for _ in range(reps):
        t0 = time.process_time()
        for _ in range(batch):
            fun()
        times.append((time.process_time() - t0) / batch)
    return float(np.median(times))


def canal(N: int, pools: int | None = None):
    """``1S`` on the 1D canal, or on a generated series canal of ``pools`` pools."""
    if pools is None:
        return registry.formulation("canal", network="1d", settings={"N": N}).build("1S")
    network = generated_network("series", pools, seed=0, robots=1)
    return CanalFormulation(network, settings={"N": N}).build("1S")


def bench(N: int, k: int, variant: str, reps: int,
          precondition: str = "riccati", pools: int | None = None) -> dict[str, float]:
    problem = canal(N, pools)
    nlp = Transcription(problem.solver_ocp)
    s = CgmresSolver(variant)
    # no shift: at a frozen state the converged plan stays converged, so solve() is
    # one update plus the backend's Python overhead
    s.setup(nlp, {"k": k, "precondition": precondition, "shift": False})
    x0 = np.asarray(problem.estimator.reset(problem.plant), dtype=float)
    first = s.solve(x0, None, None)  # initialise (Ipopt + Newton-GMRES)
    st = s.state
    if st is None:  # the initialisation diverged: nothing converged to time
        print(f"  {variant}, {precondition}, pools {pools or '1d'}: the initialisation "
              f"ended {first.status.value}; no row", flush=True)
        nan = float("nan")
        return {"N": N, "k": k, "variant": variant, "precondition": precondition,
                "pools": pools, **dict.fromkeys(("F_us", "update_us", "ratio", "F_c_us",
                                                 "update_c_us", "ratio_c", "solve_us"), nan)}
    p, dtau = problem.ocp.p_default, problem.ocp.dt
    if variant == "multiple":
        def f_eval():
            s.kernel.residual_call(st["U"], st["X"], st["Lam"], x0, p, dtau)
    else:
        def f_eval():
            s.kernel.residual_call(st["U"], x0, p, dtau)

    def update():
        s.kernel.update_call(st["U"], st["X"], st["Lam"], x0, p, st["Udot"], dtau, dtau, s.opts.h,
                    s.kernel.zeta, s.kernel.Dt, 1.0, 0.0)

    t_f = _median_time(f_eval, reps)
    t_u = _median_time(update, reps)
    f_eval()
    t_fc = _median_time(s.kernel.residual_call.again, reps)
    update()
    t_uc = _median_time(s.kernel.update_call.again, reps)
    t_solve = _median_time(lambda: s.solve(x0, None, None), reps // 3 or 1)
    return {"N": N, "k": k, "variant": variant, "precondition": precondition, "pools": pools,
            "F_us": 1e6 * t_f, "update_us": 1e6 * t_u, "ratio": t_u / ((k + 3) * t_f),
            "F_c_us": 1e6 * t_fc, "update_c_us": 1e6 * t_uc,
            "ratio_c": t_uc / ((k + 3) * t_fc), "solve_us": 1e6 * t_solve}


THESIS_SCENARIOS = {"1d": ["none", "1S", "2S", "1SA", "2SA"],
                    "2d": ["none", "1S", "1SA", "2SA"]}
#: the C/GMRES backends parts 2 and 3 compare: Ipopt-assisted and pure, both variants
SOLVERS = ["cgmres:single", "cgmres:single-pure", "cgmres:multiple", "cgmres:multiple-pure"]


class CpuClock:
    """Wraps a backend's ``solve`` to record the process CPU time of every call."""

    def __init__(self, solver: CgmresSolver):
        self.times: list[float] = []
        self._solve = solver.solve
        solver.solve = self  # type: ignore[method-assign]

    def __call__(self, *args, **kwargs):
        t0 = time.process_time()
        sol = self._solve(*args, **kwargs)
        self.times.append(time.process_time() - t0)
        return sol


def _backend(name: str, problem) -> tuple[CgmresSolver, Transcription, CpuClock]:
    nlp = Transcription(problem.solver_ocp)
    s = registry.solver(name)
    s.setup(nlp, {})
    return s, nlp, CpuClock(s)


def _row(name: str, where: str, cpu: list[float], updates: np.ndarray, F: np.ndarray,
         assisted: int) -> dict[str, float | str]:
    """Per-update CPU time (each call's CPU time over its updates) and ‖F‖ statistics."""
    per_update = np.asarray(cpu) / np.maximum(updates, 1)
    return {"solver": name, "where": where, "update_cpu_ms": 1e3 * float(np.median(per_update)),
            "step_cpu_ms": 1e3 * float(np.median(cpu)), "updates": float(np.mean(updates)),
            "F_median": float(np.median(F)), "F_max": float(np.max(F)), "assisted": assisted}


def held_rows(steps: int, solvers: list[str]) -> list[dict[str, float | str]]:
    """State held: ``steps`` calls at the initial state of 1D ``1S`` (the first call, the
    initialisation, left out of the statistics)."""
    rows = []
    problem = registry.formulation("canal", network="1d").build("1S")
    x0 = np.asarray(problem.estimator.reset(problem.plant), dtype=float)
    for name in solvers:
        s, _, clock = _backend(name, problem)
        sols = [s.solve(x0, None, None) for _ in range(steps + 1)][1:]
        rows.append(_row(name, "1d 1S held", clock.times[1:],
                         np.array([sol.extras["updates"] for sol in sols]),
                         np.array([sol.extras["F_norm"] for sol in sols]),
                         sum(int(sol.extras.get("assisted", 0)) for sol in sols)))
    return rows


def closed_loop_rows(steps: int, solvers: list[str], runs: list[str] | None = None,
                     seed: int = 0) -> list[dict[str, float | str]]:
    """Per-update CPU time and ‖F‖ of each backend in a short closed loop per scenario
    (``runs``: ``"network:scenario"`` names, default every thesis scenario; the first
    step, the initialisation, left out)."""
    rows: list[dict[str, float | str]] = []
    runs = runs or [f"{net}:{sc}" for net, scs in THESIS_SCENARIOS.items() for sc in scs]
    for run in runs:
        network, _, scenario = run.partition(":")
        problem = registry.formulation("canal", network=network).build(scenario)
        for name in solvers:
            s, nlp, clock = _backend(name, problem)
            trace = run_closed_loop(problem, s, nlp, seed=seed, steps=steps)
            body = trace.iloc[1:]
            assisted = assisted_metrics(trace)["assisted_steps"]
            rows.append(_row(name, f"{network} {scenario}", clock.times[1:],
                             body["extra_updates"].to_numpy(),
                             body["extra_F_norm"].to_numpy(), assisted))
    return rows


def _print_rows(rows: list[dict[str, float | str]]) -> None:
    print("| backend | run | CPU per update (ms, median) | CPU per step (ms, median) | "
          "updates per step (mean) | ‖F‖ median | ‖F‖ max | assisted steps |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['where']} | {r['update_cpu_ms']:.3f} | "
              f"{r['step_cpu_ms']:.2f} | {r['updates']:.1f} | {r['F_median']:.1e} | "
              f"{r['F_max']:.1e} | {r['assisted']} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[20, 30, 50])
    ap.add_argument("--k", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--variants", nargs="+", default=["single", "multiple"])
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--precondition", nargs="+", default=["riccati"],
                    choices=["riccati", "block", "none"])
    ap.add_argument("--closed-loop", action="store_true",
                    help="per-update CPU time and ‖F‖ in a short closed loop on every thesis "
                         "scenario")
    ap.add_argument("--held", action="store_true",
                    help="per-update CPU time and ‖F‖ with the state held (1D 1S)")
    ap.add_argument("--solvers", nargs="+", default=SOLVERS,
                    help="backends of --closed-loop and --held")
    ap.add_argument("--scenarios", nargs="+", default=None, metavar="NETWORK:SCENARIO",
                    help="runs of --closed-loop, e.g. 1d:1S 2d:2SA (default: every thesis "
                         "scenario)")
    ap.add_argument("--pools", type=int, nargs="+", default=None,
                    help="part 1 on generated series canals of these sizes (default: the 1D "
                         "canal)")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--cpu", type=int, default=None,
                    help="CPU to pin the run to (default: the highest-numbered one)")
    args = ap.parse_args()
    try:  # every network builds: one-line errors before any timing
        for pools in args.pools or []:
            generate("series", pools, seed=0, robots=1)
    except MpcbenchError as exc:
        ap.error(str(exc))
    print(f"pinned to CPU {pin_to_cpu(args.cpu)}")
    if args.held or args.closed_loop:
        rows = held_rows(args.steps, args.solvers) if args.held else []
        if args.closed_loop:
            rows += closed_loop_rows(args.steps, args.solvers, args.scenarios)
        _print_rows(rows)
        return
    print("| variant | preconditioner | pools | N | k | F eval (µs) | update (µs) | "
          "update/((k+3)F) | F in C (µs) | update in C (µs) | ratio in C | solve() (µs) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for precondition in args.precondition:
        for variant in args.variants:
            for pools in args.pools or [None]:
                for N in args.N:
                    for k in args.k:
                        r = bench(N, k, variant, args.reps, precondition, pools)
                        rows.append(r)
                        print(f"| {variant} | {precondition} | {pools or '1d (7)'} | {N} | "
                              f"{k} | {r['F_us']:.1f} | {r['update_us']:.1f} | "
                              f"{r['ratio']:.2f} | {r['F_c_us']:.1f} | {r['update_c_us']:.1f} "
                              f"| {r['ratio_c']:.2f} | {r['solve_us']:.1f} |", flush=True)
    if args.pools and len(args.pools) > 1:
        _print_growth(rows)


def _print_growth(rows: list[dict[str, float]]) -> None:
    """Exponent ``b`` of ``time ≈ a · pools^b`` of F and of the update, per configuration."""
    print("\n| variant | preconditioner | N | k | exponent of F | exponent of the update |")
    print("|---|---|---|---|---|---|")
    keys = sorted({(r["variant"], r["precondition"], r["N"], r["k"]) for r in rows})
    for key in keys:
        same = [r for r in rows if (r["variant"], r["precondition"], r["N"], r["k"]) == key
                and np.isfinite(r["update_c_us"])]
        if len(same) < 2:
            continue
        pools = np.log([r["pools"] for r in same])
        slope = [np.polyfit(pools, np.log([r[c] for r in same]), 1)[0]
                 for c in ("F_c_us", "update_c_us")]
        print(f"| {key[0]} | {key[1]} | {key[2]} | {key[3]} | {slope[0]:.2f} | "
              f"{slope[1]:.2f} |")


if __name__ == "__main__":
    main()
