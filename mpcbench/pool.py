"""Runs on a local process pool: hung runs killed, dead workers' runs retried, no orphans.

* **Hangs.** The closed loop checks ``run_time_limit`` between steps; a solver that
  never returns cannot be stopped from inside, so the parent watches each running
  closed loop (from the end of its set-up, which may compile code) and, past
  :func:`hang_limit`, kills the pool, records the run as failed and restarts the
  runs that were still in flight on a fresh pool.
* **Dead workers.** A worker that dies (killed, out of memory, a crash in native
  code) breaks the whole pool. The runs that were in flight are retried once each,
  alone on a fresh one-worker pool, so a run that kills its worker again is known
  for certain and fails; the other runs go on.
* **No orphans.** Every worker exits as soon as the parent is gone (SIGKILL
  included): ``PR_SET_PDEATHSIG`` on Linux, and everywhere a watchdog thread that
  notices the parent's pid change.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from tqdm import tqdm

from mpcbench.study import RunSpec

#: how often a worker's watchdog looks for its parent (s)
WATCHDOG_PERIOD = 0.5
_PR_SET_PDEATHSIG = 1

_QUEUE: Any = None  # the worker's channel to the parent, set by _worker_init


class HungRunError(RuntimeError):
    """A run exceeded its wall-time budget inside a solver call and was killed."""


class WorkerDiedError(RuntimeError):
    """The worker process running a run died, on its first try and on its retry."""


def hang_limit(run: RunSpec) -> float | None:
    """Wall time after which a run counts as hung: 1.5 × its run limit + a grace.

    The grace is 60 s (environment ``MPCBENCH_HANG_GRACE`` to change it).
    """
    if run.run_time_limit is None:
        return None
    return 1.5 * run.run_time_limit + float(os.environ.get("MPCBENCH_HANG_GRACE", "60"))


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(WATCHDOG_PERIOD)


def _die_with_parent(parent: int, deathsig: bool) -> None:
    """End this process when ``parent`` ends."""
    if deathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # it died before the above took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="mpcbench-parent-watch").start()


def _worker_init(queue: Any, parent: int, deathsig: bool) -> None:
    global _QUEUE
    _QUEUE = queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C for all
    _die_with_parent(parent, deathsig)


class _QueueProgress:
    """Progress reporting from a worker process: simulated seconds, sent in batches."""

    def __init__(self, queue: Any, every: int = 25):
        self.queue, self.every, self.pending, self.count = queue, every, 0.0, 0

    def __call__(self, seconds: float) -> None:
        self.pending += seconds
        self.count += 1
        if self.count % self.every == 0:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.queue.put(("progress", self.pending))
            self.pending = 0.0


def _in_worker(target: Callable[..., Any], run: RunSpec, store_root: str) -> Any:
    _QUEUE.put(("start", run.run_id))  # in flight: a suspect if the worker dies
    progress = _QueueProgress(_QUEUE)
    try:  # the parent's hang watch starts once the solver is set up (compiled)
        return target(run, store_root, progress=progress,
                      ready=lambda: _QUEUE.put(("loop", run.run_id)))
    finally:
        progress.flush()


def run_process_pool(target: Callable[..., Any], todo: list[RunSpec], store_root: str,
                     workers: int, bar: tqdm,
                     finished: Callable[[RunSpec, BaseException | None], None]) -> None:
    """``target(run, store_root, progress=..., ready=...)`` for every run of ``todo`` on a pool.

    ``finished(run, error)`` is called once per run, with ``None`` on success.
    """
    remaining = list(todo)
    while remaining:
        remaining, suspects = _pool_round(target, remaining, store_root, workers, bar,
                                          finished)
        if suspects:
            tqdm.write(f"mpcbench: a worker died running {', '.join(r.run_id for r in suspects)}"
                       "; retrying on a fresh worker", file=sys.stderr)
        for run in suspects:
            _, again = _pool_round(target, [run], store_root, 1, bar, finished)
            if again:
                finished(run, WorkerDiedError("its worker process died, on the first try "
                                              "and on a retry alone on a fresh worker"))


def _kill(pool: ProcessPoolExecutor) -> None:
    for proc in list(getattr(pool, "_processes", {}).values()):
        proc.kill()
    pool.shutdown(wait=False, cancel_futures=True)


def _pool_round(target, todo, store_root, workers, bar, finished
                ) -> tuple[list[RunSpec], list[RunSpec]]:
    """One pool's life: ``(runs to start again, runs in flight when a worker died)``."""
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    deathsig = threading.current_thread() is threading.main_thread()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                               initargs=(queue, os.getpid(), deathsig))
    pending = {pool.submit(_in_worker, target, r, store_root): r for r in todo}
    started: set[str] = set()  # runs a worker has taken
    looping: dict[str, float] = {}  # run id -> when its closed loop began

    def drain() -> None:
        while True:
            try:
                kind, value = queue.get_nowait()
            except Exception:  # noqa: BLE001 - queue.Empty, or a closed queue
                return
            if kind == "start":
                started.add(value)
            elif kind == "loop":
                looping[value] = time.monotonic()
            else:
                bar.update(value)

    try:
        while pending:
            ready, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            drain()
            broken = False
            for fut in ready:
                if isinstance(fut.exception(), BrokenProcessPool):
                    broken = True
                else:
                    finished(pending.pop(fut), fut.exception())
            if broken:
                _kill(pool)
                runs = list(pending.values())
                suspects = [r for r in runs if r.run_id in started] or runs
                return [r for r in runs if r not in suspects], suspects
            now = time.monotonic()
            for fut, run in pending.items():
                limit = hang_limit(run)
                began = looping.get(run.run_id)
                if limit is not None and began is not None and now - began > limit:
                    _kill(pool)
                    finished(run, HungRunError(
                        f"no result after {now - began:.0f} s (run_time_limit "
                        f"{run.run_time_limit:g} s): killed"))
                    return [r for f, r in pending.items() if f is not fut], []
    except BaseException:
        # Ctrl-C, SIGTERM or a configuration error: stop now; runs in flight are lost,
        # finished ones are on disk already
        _kill(pool)
        raise
    pool.shutdown(wait=True)
    drain()
    return [], []
