"""How long a study takes to recover from each interruption, per executor.

Every case starts ``mpcbench run`` as a child process on a small study whose backend
sleeps in each solve (the test-only ``fault`` backend, registered through
``MPCBENCH_PLUGINS``), interrupts it, and measures wall-clock seconds:

* ``SIGINT``/``SIGTERM`` to the main process: until it has exited, and until every
  process it started is gone;
* ``SIGKILL`` of the main process: until every process it started is gone (no handler
  runs: the workers notice by themselves);
* ``SIGKILL`` of a worker: until a fresh worker runs again, and the whole study's
  extra time over an uninterrupted run;
* a solve that hangs in Python (``fault:hang``) under ``solve_time_limit``: how far
  past the limit the step was abandoned (from the trace);
* a solve stuck in native code (``fault:stuck``): until its worker is killed and the
  run fails, against the limit plus the grace margin.

Usage: ``python benchmarks/bench_recovery.py [--executors serial process dask]``.
Wall-clock on a possibly loaded machine: read the numbers as orders of magnitude.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import psutil

from mpcbench.markdown import markdown_table

ROOT = Path(__file__).resolve().parents[1]
FAULT = "solvers:fault=mpcbench.faults:FaultSolver"
STUDY = """
name = "recovery"
formulation = "tanks"
scenarios = ["sensing"]
seeds = {seeds}
duration = {duration}
executor = "{executor}"
workers = 2
{limit}
[[solvers]]
name = "fault:{variant}"
options = {{ seconds = {seconds} }}
"""


def _env() -> dict[str, str]:
    plugins = ";".join(filter(None, [os.environ.get("MPCBENCH_PLUGINS"), FAULT]))
    return {**os.environ, "PYTHONPATH": str(ROOT), "MPCBENCH_PLUGINS": plugins,
            "MPCBENCH_HANG_GRACE": "2"}


def _start(folder: Path, executor: str, seeds: int = 4, duration: float = 3.0,
           variant: str = "hang", seconds: float = 0.5, limit: str = ""
           ) -> tuple[subprocess.Popen, Path]:
    study = folder / "study.toml"
    study.write_text(STUDY.format(seeds=seeds, duration=duration, executor=executor,
                                  variant=variant, seconds=seconds, limit=limit))
    out = folder / "res"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", "run", str(study), "-o", str(out), "-q",
         "--no-figures"], env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True, start_new_session=True)
    return proc, out


def _wait(condition: Callable[[], object], limit: float = 300.0) -> object:
    deadline = time.monotonic() + limit
    while not (value := condition()):
        if time.monotonic() > deadline:
            raise TimeoutError("the awaited state never came")
        time.sleep(0.02)
    return value


def _spawned(procs: list[psutil.Process]) -> list[psutil.Process]:
    """The processes among ``procs`` that multiprocessing started."""
    def started_by_multiprocessing(proc: psutil.Process) -> bool:
        with contextlib.suppress(psutil.Error):
            return "spawn_main" in " ".join(proc.cmdline())
        return False
    return [p for p in procs if started_by_multiprocessing(p)]


def _workers(main: psutil.Process, executor: str) -> list[psutil.Process]:
    """The supervised workers that run closed loops (under Dask: below its workers)."""
    children = _spawned(main.children())
    if executor != "dask":
        return children
    return [w for dask_worker in children for w in _spawned(dask_worker.children())]


def signal_main(executor: str, sig: signal.Signals) -> dict[str, float]:
    """Seconds from ``sig`` to the main process's exit and to the last process gone."""
    with tempfile.TemporaryDirectory() as tmp:
        proc, _ = _start(Path(tmp), executor)
        main = psutil.Process(proc.pid)
        _wait(lambda: _workers(main, executor))
        time.sleep(1.0)
        everyone = main.children(recursive=True)
        sent = time.monotonic()
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)  # as a terminal's Ctrl-C does
        else:
            proc.send_signal(sig)
        proc.communicate(timeout=300)  # after SIGKILL: until the workers close stderr
        exited = time.monotonic() - sent if sig != signal.SIGKILL else float("nan")
        _, alive = psutil.wait_procs(everyone, timeout=300)
        if alive:
            raise TimeoutError(f"{len(alive)} process(es) outlived the main process")
        return {"main exited s": exited, "all gone s": time.monotonic() - sent,
                "exit code": proc.returncode}


def kill_worker(executor: str, plain_seconds: float) -> dict[str, float]:
    """Seconds from a worker's SIGKILL to a fresh worker, and the study's extra time."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.monotonic()
        proc, _ = _start(Path(tmp), executor, seeds=3)
        main = psutil.Process(proc.pid)
        victim = _wait(lambda: _workers(main, executor))[0]
        time.sleep(1.0)
        victim.kill()
        killed = time.monotonic()
        fresh = _wait(lambda: [w for w in _workers(main, executor) if w.pid != victim.pid
                               and w.create_time() > victim.create_time()])
        respawn = time.monotonic() - killed if fresh else float("nan")
        proc.communicate(timeout=600)
        total = time.monotonic() - start
        return {"fresh worker s": respawn, "extra study s": total - plain_seconds,
                "exit code": proc.returncode}


def plain_study(executor: str) -> float:
    """Wall seconds of the uninterrupted three-run study."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.monotonic()
        proc, _ = _start(Path(tmp), executor, seeds=3)
        proc.communicate(timeout=600)
        return time.monotonic() - start


def hang_past_limit(executor: str) -> dict[str, float]:
    """How far past a 1 s ``solve_time_limit`` hanging solves were abandoned."""
    with tempfile.TemporaryDirectory() as tmp:
        proc, out = _start(Path(tmp), executor, seeds=1, duration=5.0, seconds=30.0,
                           limit="solve_time_limit = 1.0")
        proc.communicate(timeout=600)
        traces = [pd.read_parquet(p) for p in (out / "runs").glob("*.parquet")]
        late = pd.concat(traces)["solve_time"] - 1.0 if traces else pd.Series([float("nan")])
        return {"past limit median s": float(late.median()),
                "past limit max s": float(late.max()), "exit code": proc.returncode}


def stuck_until_failed(executor: str) -> dict[str, float]:
    """Seconds until a run stuck in native code fails (limit 1 s, grace 2 s)."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.monotonic()
        proc, _ = _start(Path(tmp), executor, seeds=1, duration=5.0, variant="stuck",
                         seconds=600.0, limit="solve_time_limit = 1.0")
        proc.communicate(timeout=900)
        return {"study ended s": time.monotonic() - start, "exit code": proc.returncode}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--executors", nargs="+", default=["serial", "process", "dask"])
    args = parser.parse_args()
    rows = []
    for executor in args.executors:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            rows.append({"executor": executor, "case": f"{sig.name} main",
                         **signal_main(executor, sig)})
        plain = plain_study(executor)
        rows.append({"executor": executor, "case": "SIGKILL worker",
                     **kill_worker(executor, plain), "plain study s": plain})
        rows.append({"executor": executor, "case": "hanging solve",
                     **hang_past_limit(executor)})
        rows.append({"executor": executor, "case": "stuck native solve",
                     **stuck_until_failed(executor)})
        print(pd.DataFrame(rows[-6:]).to_string(index=False), flush=True)
    print()
    print(markdown_table(pd.DataFrame(rows).round(2)))


if __name__ == "__main__":
    main()
