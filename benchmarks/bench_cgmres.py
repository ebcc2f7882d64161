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

Part 2 (``--closed-loop``) runs the default backend (single shooting, corrector
mode, N = 30, k = 3) for ``--steps`` closed-loop steps on every thesis scenario
(1D: Table 5.1, 2D: Table 5.2) and prints per-update and per-step medians, the
updates per step and ‖F‖ (the target "≤ 1 ms per update" is read off this table).

Usage::

    python benchmarks/bench_cgmres.py [--N 20 30 50] [--k 5 10 20] [--reps 300]
                                      [--precondition riccati none]
    python benchmarks/bench_cgmres.py --closed-loop [--steps 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpcbench import registry
from mpcbench.bench import pin_to_cpu
from mpcbench.closed_loop import run_closed_loop
from mpcbench.transcription import Transcription
from solvers.cgmres import CgmresSolver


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


def bench(N: int, k: int, variant: str, reps: int,
          precondition: str = "riccati") -> dict[str, float]:
    problem = registry.formulation("canal", network="1d", settings={"N": N}).build("1S")
    nlp = Transcription(problem.ocp)
    s = CgmresSolver(variant)
    # no shift: at a frozen state the converged plan stays converged, so solve() is
    # one update plus the backend's Python overhead
    s.setup(nlp, {"k": k, "precondition": precondition, "shift": False})
    x0 = np.asarray(problem.estimator.reset(problem.plant), dtype=float)
    s.solve(x0, None, None)  # initialise (Ipopt + Newton-GMRES)
    st = s.state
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
    return {"N": N, "k": k, "variant": variant, "precondition": precondition,
            "F_us": 1e6 * t_f, "update_us": 1e6 * t_u, "ratio": t_u / ((k + 3) * t_f),
            "F_c_us": 1e6 * t_fc, "update_c_us": 1e6 * t_uc,
            "ratio_c": t_uc / ((k + 3) * t_fc), "solve_us": 1e6 * t_solve}


THESIS_SCENARIOS = {"1d": ["none", "1S", "2S", "1SA", "2SA"],
                    "2d": ["none", "1S", "1SA", "2SA"]}


def closed_loop_rows(steps: int, seed: int = 0) -> list[dict[str, float | str]]:
    """Per-update time of the default backend in a short closed loop per scenario."""
    rows: list[dict[str, float | str]] = []
    for network, scenarios in THESIS_SCENARIOS.items():
        for scenario in scenarios:
            problem = registry.formulation("canal", network=network).build(scenario)
            nlp = Transcription(problem.ocp)
            s = CgmresSolver("single")
            s.setup(nlp, {})
            body = run_closed_loop(problem, s, nlp, seed=seed, steps=steps).iloc[1:]
            rows.append({"network": network, "scenario": scenario,
                         "update_ms": 1e3 * float(body["extra_update_time"].median()),
                         "updates": float(body["extra_updates"].mean()),
                         "step_ms": 1e3 * float(body["solve_time"].median()),
                         "F_median": float(body["extra_F_norm"].median())})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[20, 30, 50])
    ap.add_argument("--k", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--variants", nargs="+", default=["single", "multiple"])
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--precondition", nargs="+", default=["riccati"],
                    choices=["riccati", "block", "none"])
    ap.add_argument("--closed-loop", action="store_true",
                    help="per-update time in a short closed loop on every thesis scenario")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--cpu", type=int, default=None,
                    help="CPU to pin the run to (default: the highest-numbered one)")
    args = ap.parse_args()
    print(f"pinned to CPU {pin_to_cpu(args.cpu)}")
    if args.closed_loop:
        print("| network | scenario | update ms (median) | updates per step (mean) | "
              "step ms (median) | ‖F‖ median |")
        print("|---|---|---|---|---|---|")
        for r in closed_loop_rows(args.steps):
            print(f"| {r['network']} | {r['scenario']} | {r['update_ms']:.3f} | "
                  f"{r['updates']:.2f} | {r['step_ms']:.2f} | {r['F_median']:.1e} |", flush=True)
        return
    print("| variant | preconditioner | N | k | F eval (µs) | update (µs) | update/((k+3)F) "
          "| F in C (µs) | update in C (µs) | ratio in C | solve() (µs) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for precondition in args.precondition:
        for variant in args.variants:
            for N in args.N:
                for k in args.k:
                    r = bench(N, k, variant, args.reps, precondition)
                    print(f"| {variant} | {precondition} | {N} | {k} | {r['F_us']:.1f} | "
                          f"{r['update_us']:.1f} | {r['ratio']:.2f} | {r['F_c_us']:.1f} | "
                          f"{r['update_c_us']:.1f} | {r['ratio_c']:.2f} | {r['solve_us']:.1f} |",
                          flush=True)


if __name__ == "__main__":
    main()
