"""Benchmark of the convex-relaxed QP backend next to Ipopt, all measured within one run.

Four parts (``--part timing``, ``--part closed-loop``, ``--part phases``,
``--part memory`` or ``--part all``, which leaves out ``memory``):

* **timing** — per-step solve time of the first solve (which includes cvxpy's
  one-time DPP canonicalisation and the QP solver's setup) against the later
  solves, median and p95, for each ``convex-qp`` variant and mode and for
  ``casadi:ipopt``, on one closed loop of the 1D canal;
* **closed-loop** — violation % and MAE of the true levels (thesis Table 5.1
  shape, :func:`mpcbench.metrics.run_metrics`) on every 1D scenario over seeds,
  each solver on the same seeds, plus the mean gap between the QP plan's
  common-NLP cost and its own relaxed objective;
* **phases** — what one RTI QP of ``convex-qp:clarabel`` costs, piece by piece, on
  the path through ``Problem.solve(warm_start=True)`` and on the canonical-data
  path (:class:`mpcbench.solvers.convex_qp.direct.DirectClarabel`), at the same
  linearisation point, the two alternating (A B A B) in one process;
* **memory** — set-up of ``convex-qp:clarabel`` on generated chain networks
  (``mpcbench.formulations.canal.network.chain_network``, ``--pools``): variables,
  parameter entries, the size of the dense variables × parameters array cvxpy's
  quadratic-term extraction allocates, set-up time and peak resident memory of the
  process and of its children (gcc, when the code is not cached yet; one child
  process per size; run it under ``ulimit -v`` to see where it stops).

Usage::

    python benchmarks/bench_convex_qp.py --part timing --steps 60
    python benchmarks/bench_convex_qp.py --part closed-loop --steps 2000 --seeds 10
    python benchmarks/bench_convex_qp.py --part phases --network 1d --scenario 1S
    python benchmarks/bench_convex_qp.py --part memory --pools 20 30 40

Only one process runs at a time; numbers are medians or ratios of this run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.metrics import run_metrics
from mpcbench.transcription import Transcription

SCENARIOS_1D = ("none", "1S", "2S", "1SA", "2SA")


def make_solver(name: str, transcription: Transcription) -> tuple[object, float]:
    """``(solver, setup seconds)`` for ``family:variant[@mode]``."""
    base, _, mode = name.partition("@")
    solver = registry.solver(base)
    options = {"mode": mode} if mode else {}
    t0 = time.perf_counter()
    solver.setup(transcription, options)
    return solver, time.perf_counter() - t0


def timing(solvers: list[str], scenario: str, steps: int, seed: int) -> pd.DataFrame:
    problem = registry.formulation("canal", network="1d").build(scenario)
    nlp = Transcription(problem.solver_ocp)
    rows = []
    for name in solvers:
        solver, setup = make_solver(name, nlp)
        trace = run_closed_loop(problem, solver, nlp, seed=seed, steps=steps)
        st = trace["solve_time"].to_numpy() * 1e3
        later = st[1:]
        row = {"solver": name, "setup_s": setup, "first_ms": st[0],
               "later_p50_ms": float(np.median(later)),
               "later_p95_ms": float(np.percentile(later, 95)),
               "iters_p50": float(np.median(trace["iterations"])),
               "failures": int(trace["fallback"].sum())}
        for key in ("t_qp", "t_linearise"):
            col = f"extra_{key}"
            if col in trace:
                row[f"{key}_p50_ms"] = float(np.median(trace[col].to_numpy()[1:]) * 1e3)
        rows.append(row)
    return pd.DataFrame(rows)


def closed_loop(solvers: list[str], scenarios: list[str], steps: int,
                seeds: list[int]) -> pd.DataFrame:
    rows = []
    for scenario in scenarios:
        problem = registry.formulation("canal", network="1d").build(scenario)
        nlp = Transcription(problem.solver_ocp)
        for name in solvers:
            solver, _ = make_solver(name, nlp)
            for seed in seeds:
                trace = run_closed_loop(problem, solver, nlp, seed=seed, steps=steps)
                m = run_metrics(problem.metrics, trace, problem.ocp.state_names,
                                problem.sampling_time)
                row = {"scenario": scenario, "solver": name, "seed": seed,
                       "violation_pct": m["violation_pct_mean"], "mae": m["mae_mean"],
                       "closed_loop_cost": m["closed_loop_cost"], "failures": m["failures"],
                       "solve_p50_ms": 1e3 * m["solve_time_p50"],
                       "robot_travel": m["robot_travel"]}
                if "extra_qp_objective" in trace:
                    row["nlp_violation_p50"] = float(trace["extra_nlp_violation"].median())
                rows.append(row)
                print(f"  {scenario:5s} {name:26s} seed {seed}: viol {row['violation_pct']:.2f}% "
                      f"MAE {row['mae']:.4f} failures {row['failures']}", flush=True)
    return pd.DataFrame(rows)


def phases(network: str, scenario: str, repeats: int) -> pd.DataFrame:
    """Per-QP CPU ms of each piece of both paths (medians over ``repeats`` A B rounds)."""
    time.perf_counter = time.process_time
    problem = registry.formulation("canal", network=network).build(scenario)
    nlp = Transcription(problem.solver_ocp)
    solver = registry.solver("convex-qp:clarabel")
    solver.setup(nlp, {"mode": "rti"})
    trace = run_closed_loop(problem, solver, nlp, seed=0, steps=5)
    x0 = trace[[c for c in trace.columns if c.startswith("state_")]].iloc[-1].to_numpy()
    qp = solver.qp
    guess = nlp.initial_guess(x0)
    p = problem.ocp.p_default
    prob, direct, kw = qp.problem, qp._direct, qp.solve_kwargs
    params = list(prob.parameters())
    times: dict[str, list[float]] = {}

    def assign(values: dict) -> None:
        for pr in params:
            pr.value = values[pr.id]

    def clock(key: str, fn, *args, **kwargs):
        c0 = time.process_time()
        out = fn(*args, **kwargs)
        times.setdefault(key, []).append(1e3 * (time.process_time() - c0))
        return out

    for _ in range(repeats):
        clock("linearise (CasADi stages, PSD factors)", qp.linearise, x0, p, guess.X, guess.U)
        vals = {pr.id: qp._vals[pr.id] for pr in params}
        # ---- A: the cvxpy path, Problem.solve's pieces, then Problem.solve itself
        for pr in params:
            pr.value = None
        clock("cvxpy: Parameter.value (validation)", assign, vals)
        data, chain, inv = clock("cvxpy: chain.apply (parameter map, formatting)",
                                 prob.get_problem_data, "CLARABEL")
        clarabel = chain.solver
        inv[-1].solver_options = dict(kw)  # as Problem.solve records them
        cache: dict = {}
        sol = clock("cvxpy: Clarabel set-up + solve", clarabel.solve_via_data, data, True,
                    False, kw, cache)
        sol = clock("cvxpy: Clarabel update + solve", clarabel.solve_via_data, data, True,
                    False, kw, cache)
        clock("cvxpy: unpack (invert, objective value)", prob.unpack_results, sol, chain, inv)
        clock("cvxpy: Problem.solve, total", prob.solve, solver="CLARABEL", warm_start=True,
              **kw)
        # ---- B: the canonical-data path
        P, q, d, A, b = clock("direct: parameter map (labelled gathers)",
                              direct.problem_data, vals)
        clock("direct: Clarabel update + solve", direct.solve, vals)
        clock("direct: total (map, update, solve, read)", qp._direct_solve)
    return pd.DataFrame([{"piece": k, "cpu_ms_median": float(np.median(v))}
                         for k, v in times.items()])


def memory_row(pools: int) -> dict:
    """Set-up of ``convex-qp:clarabel`` on a chain of ``pools`` pools (this process)."""
    import resource

    from mpcbench.errors import SolverUnavailableError
    from mpcbench.formulations.canal import CanalFormulation
    from mpcbench.formulations.canal.network import Network, chain_network

    problem = CanalFormulation(Network.from_dict(chain_network(pools, 1))).build("1S")
    nlp = Transcription(problem.solver_ocp)
    solver = registry.solver("convex-qp:clarabel")
    t0 = time.perf_counter()
    row: dict = {"pools": pools, "states": nlp.nx}
    try:
        solver.setup(nlp, {"mode": "rti"})
        row["setup_s"] = time.perf_counter() - t0
        prob = solver.qp.problem
        n_var = sum(v.size for v in prob.variables())
        n_par = sum(p.size for p in prob.parameters())
        row.update(variables=n_var, parameter_entries=n_par,
                   dense_array_gb=n_var * (n_par + 1) * 8 / 1e9)  # a lower bound
        x0 = problem.estimator.reset(problem.plant)
        row["first_solve"] = solver.solve(x0, None, None).status.value
    except SolverUnavailableError as exc:
        row["error"] = str(exc)[:120]
    row["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    #: the compiler's, when the transcription's code was generated in this set-up
    row["peak_rss_children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1e3
    return row


def memory(pools: list[int]) -> pd.DataFrame:
    """:func:`memory_row` for each size, each in a fresh child process."""
    import json
    import subprocess
    import sys

    rows = []
    for n in pools:
        code = ("import json, benchmarks.bench_convex_qp as b; "
                f"print('ROW', json.dumps(b.memory_row({n})))")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("ROW ")]
        rows.append(json.loads(line[-1][4:]) if line else
                    {"pools": n, "error": out.stderr.strip().splitlines()[-1][:120]})
        print(rows[-1], flush=True)
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame, digits: int = 4) -> str:
    """A Markdown table (pandas' ``to_markdown`` needs the optional ``tabulate``)."""
    def fmt(v: object) -> str:
        return f"{v:.{digits}g}" if isinstance(v, (float, np.floating)) else str(v)

    lines = ["| " + " | ".join(map(str, df.columns)) + " |",
             "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=("timing", "closed-loop", "phases", "memory", "all"),
                    default="all")
    ap.add_argument("--pools", type=int, nargs="+", default=[20, 30, 40],
                    help="for --part memory")
    ap.add_argument("--network", default="1d", help="for --part phases")
    ap.add_argument("--scenario", default="1S", help="for --part phases")
    ap.add_argument("--repeats", type=int, default=15, help="for --part phases")
    ap.add_argument("--solvers", nargs="+", default=[
        "convex-qp:clarabel@rti", "convex-qp:clarabel@scp", "convex-qp:osqp@rti",
        "convex-qp:osqp@scp", "casadi:ipopt"])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS_1D))
    ap.add_argument("--steps", type=int, default=None,
                    help="control steps per run (default: 60 for timing, 2000 for closed loop)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--csv", default=None, help="write the closed-loop rows to this CSV")
    args = ap.parse_args()
    pd.set_option("display.width", 200)
    if args.part in ("timing", "all"):
        tab = timing(args.solvers, "1S", args.steps or 60, seed=0)
        print("\n## Per-step solve time, 1D canal scenario 1S, N = 30 (ms)\n")
        print(markdown(tab, 3))
    if args.part in ("phases", "all"):
        from mpcbench.bench import pin_to_cpu

        pin_to_cpu(1)
        tab = phases(args.network, args.scenario, args.repeats)
        print(f"\n## One RTI QP of convex-qp:clarabel, {args.network} {args.scenario} "
              "(CPU ms, medians)\n")
        print(markdown(tab, 3))
    if args.part == "memory":
        tab = memory(args.pools)
        print("\n## convex-qp:clarabel set-up on chain networks (1S, N = 30)\n")
        print(markdown(tab, 4))
    if args.part in ("closed-loop", "all"):
        rows = closed_loop(args.solvers, args.scenarios, args.steps or 2000,
                           list(range(args.seeds)))
        if args.csv:
            rows.to_csv(args.csv, index=False)
        summary = rows.groupby(["scenario", "solver"], sort=False).agg(
            violation_pct=("violation_pct", "mean"), violation_sd=("violation_pct", "std"),
            mae=("mae", "mean"), cost=("closed_loop_cost", "mean"),
            failures=("failures", "sum"), solve_p50_ms=("solve_p50_ms", "median"),
            runs=("seed", "count"))
        steps = args.steps or 2000
        print(f"\n## Closed loop, 1D canal, {steps} steps, seeds 0..{args.seeds - 1}\n")
        print(markdown(summary.reset_index()))


if __name__ == "__main__":
    main()
