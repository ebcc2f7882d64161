"""Speed benchmark of the C/GMRES update (a script, not a test).

For 1D ``1S``, each N in ``--N`` and k in ``--k`` and both variants, it times (in
the same process, medians over ``--reps`` calls) one compiled F evaluation and
one compiled continuation update at a converged point, and prints the ratio
``update / ((k + 3) F)`` (issue 4 asks for <= 1.5 at N = 30, k = 10). The update
includes the Riccati factorisation of the preconditioner (``--precondition``) and
``k + 1`` applications of it. ``solve()`` is one whole backend call in the
default corrector mode at a converged point without shift (one update, which
finds ``‖F‖`` below ``newton_tol``, plus Python overhead); closed-loop solve
times (several updates, occasional Ipopt re-solves) are in the run traces.

Usage::

    python benchmarks/bench_cgmres.py [--N 20 30 50] [--k 5 10 20] [--reps 300]
                                      [--precondition riccati]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpcbench import registry
from mpcbench.transcription import Transcription
from solvers.cgmres import CgmresSolver


def _median_time(fun, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fun()
        times.append(time.perf_counter() - t0)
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
    st = s._state
    p, dtau = problem.ocp.p_default, problem.ocp.dt
    if variant == "multiple":
        def f_eval():
            s.residual_fn(st["U"], st["X"], st["Lam"], x0, p, dtau)
    else:
        def f_eval():
            s.residual_fn(st["U"], x0, p, dtau)

    def update():
        s.update_fn(st["U"], st["X"], st["Lam"], x0, p, st["Udot"], dtau, dtau, s.opts.h,
                    s.zeta, s.Dt, 1.0)

    t_f = _median_time(f_eval, reps)
    t_u = _median_time(update, reps)
    t_solve = _median_time(lambda: s.solve(x0, None, None), reps // 3 or 1)
    return {"N": N, "k": k, "variant": variant, "F_us": 1e6 * t_f, "update_us": 1e6 * t_u,
            "ratio": t_u / ((k + 3) * t_f), "solve_us": 1e6 * t_solve}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[20, 30, 50])
    ap.add_argument("--k", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--variants", nargs="+", default=["single", "multiple"])
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--precondition", default="riccati", choices=["riccati", "block", "none"])
    args = ap.parse_args()
    print("| variant | N | k | F eval (µs) | update (µs) | update/((k+3)F) | solve() (µs) |")
    print("|---|---|---|---|---|---|---|")
    for variant in args.variants:
        for N in args.N:
            for k in args.k:
                r = bench(N, k, variant, args.reps, args.precondition)
                print(f"| {variant} | {N} | {k} | {r['F_us']:.1f} | {r['update_us']:.1f} | "
                      f"{r['ratio']:.2f} | {r['solve_us']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
