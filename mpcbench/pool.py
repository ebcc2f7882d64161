"""Runs in supervised worker processes: hung solves stopped, dead workers' runs retried,
no orphans.

Every executor runs its closed loops in worker processes started and watched here
(the serial executor and one-run studies in one worker, the process executor in one
per core, the Dask executor in one beside each Dask worker's task). The process that
supervises them runs no solver code, so Ctrl-C and SIGTERM always reach it, whatever
a native solver does with signals, and it ends every worker before it exits.

* **Time limits.** Inside a worker the closed loop stops a solve at its deadline
  (:mod:`mpcbench.deadline`). A solve that never returns to Python cannot be stopped
  that way; the supervisor reads the deadlines each worker publishes in shared
  memory and, once one has passed by more than :func:`hang_grace`, kills that worker
  and fails its run in one line (:class:`HungRunError`). A hung run is not retried
  (from the same state it would hang again); the other workers go on, and a fresh
  worker takes the runs still to do.
* **Dead workers.** A worker that dies (killed, out of memory, a crash in native
  code) costs only the run it held: that run is retried once on a fresh worker, and
  fails (:class:`WorkerDiedError`) if its worker dies again. The others go on.
* **No orphans.** Every worker exits as soon as its parent is gone (SIGKILL
  included): ``PR_SET_PDEATHSIG`` on Linux when started from the main thread, and
  everywhere a watchdog thread that notices the parent's pid change. Workers run in
  a process group of their own, so a terminal's Ctrl-C reaches only the supervisor
  (which then ends them), not a native solver's own signal handler.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from multiprocessing.connection import wait
from typing import Any

from tqdm import tqdm

from mpcbench.deadline import INF, RUN, SOLVE
from mpcbench.errors import ConfigError, one_line
from mpcbench.study import RunSpec

#: how often a worker's watchdog looks for its parent (s)
WATCHDOG_PERIOD = 0.5
#: how often the supervisor looks at its workers' deadlines (s)
POLL_PERIOD = 0.25
#: seconds a deadline may pass before the worker is killed (``MPCBENCH_HANG_GRACE``)
HANG_GRACE = 10.0
#: progress messages: one per this many steps
PROGRESS_EVERY = 25
_PR_SET_PDEATHSIG = 1

Finished = Callable[[RunSpec, BaseException | None], None]


class HungRunError(RuntimeError):
    """A run's solve or the run itself outlived its time limit in code that could not be
    stopped from inside, and its worker was killed."""


class WorkerDiedError(RuntimeError):
    """The worker process running a run died, on its first try and on its retry."""


def hang_grace() -> float:
    """How long past a deadline a worker is given before it is killed (s).

    :data:`HANG_GRACE`, or the environment variable ``MPCBENCH_HANG_GRACE``.
    """
    text = os.environ.get("MPCBENCH_HANG_GRACE")
    if text is None:
        return HANG_GRACE
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 <= value < INF:
        raise ConfigError(f"MPCBENCH_HANG_GRACE={text!r}: must be a non-negative number of "
                          "seconds")
    return value


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(WATCHDOG_PERIOD)


def die_with_parent(parent: int, deathsig: bool) -> None:
    """End this process when ``parent`` ends."""
    if deathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # it died before the above took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="mpcbench-parent-watch").start()


def how_it_ended(exitcode: int | None) -> str:
    """How a process ended, from its exit code: ``killed by SIGKILL``, ``exit code 70``."""
    if exitcode is not None and exitcode < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-exitcode).name}"
    return f"exit code {exitcode}"


class _PipeProgress:
    """Progress reporting from a worker process: simulated seconds, sent in batches."""

    def __init__(self, conn: Any):
        self.conn, self.pending, self.count = conn, 0.0, 0

    def __call__(self, seconds: float) -> None:
        self.pending += seconds
        self.count += 1
        if self.count % PROGRESS_EVERY == 0:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.conn.send(("progress", self.pending))
            self.pending = 0.0


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a ``RuntimeError`` with its type and message."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - any pickling failure
        return RuntimeError(one_line(f"{type(exc).__name__}: {exc}"))
    return exc


def _worker_main(conn: Any, slots: Any, parent: int, deathsig: bool,
                 target: Callable[..., Any]) -> None:
    """A worker's life: ``target(run, store_root, progress=..., slots=...)`` per task."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor handles Ctrl-C for all
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    die_with_parent(parent, deathsig)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        run, store_root = task
        progress = _PipeProgress(conn)
        try:
            value = target(run, store_root, progress=progress, slots=slots)
        except BaseException as exc:  # noqa: BLE001 - every failure goes to the supervisor
            progress.flush()
            conn.send(("error", _portable(exc)))
        else:
            progress.flush()
            conn.send(("done", value))


@contextlib.contextmanager
def _children_allowed() -> Iterator[None]:
    """Let a daemonic process (a Dask worker) start a worker: ours end with it anyway."""
    config = multiprocessing.current_process()._config  # noqa: SLF001 - no public switch
    daemon = config.pop("daemon", None)
    try:
        yield
    finally:
        if daemon is not None:
            config["daemon"] = daemon


class Worker:
    """One supervised worker process; runs one run at a time."""

    def __init__(self, target: Callable[..., Any]):
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.slots = ctx.RawArray("d", [INF, INF])
        deathsig = threading.current_thread() is threading.main_thread()
        self.process = ctx.Process(target=_worker_main, name="mpcbench-worker", daemon=True,
                                   args=(child, self.slots, os.getpid(), deathsig, target))
        with _children_allowed():
            self.process.start()
        child.close()
        self.run: RunSpec | None = None
        self.group: tuple[str, str] | None = None

    def submit(self, run: RunSpec, store_root: str) -> None:
        self.conn.send((run, store_root))
        self.run, self.group = run, run.group_key

    def overdue(self, now: float, grace: float) -> str | None:
        """Why the run must be stopped from outside, if a deadline passed by ``grace``."""
        run = self.run
        if run is None:
            return None
        solve, whole = self.slots[SOLVE], self.slots[RUN]
        if now > whole + grace and whole <= solve:
            return (f"the run ran past its run_time_limit of {run.run_time_limit:g} s by more "
                    f"than {grace:g} s without stopping: its worker was killed")
        if now > solve + grace:
            return (f"a solve ran past its solve_time_limit of {run.solve_limit:g} s by more "
                    f"than {grace:g} s without returning (the backend does not stop at the "
                    "limit): its worker was killed")
        return None

    def kill(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.process.kill()
        self.process.join()
        self.conn.close()

    def stop(self) -> None:
        """End the worker: politely when idle, by force otherwise."""
        if self.run is None and self.process.is_alive():
            with contextlib.suppress(OSError, ValueError):
                self.conn.send(None)
            self.process.join(timeout=5)
        self.kill()


class Supervisor:
    """Up to ``workers`` :class:`Worker` processes running ``target`` on runs."""

    def __init__(self, target: Callable[..., Any], workers: int):
        self.target, self.size = target, max(1, workers)
        self.pool: list[Worker] = []

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for worker in self.pool:
            worker.stop()
        self.pool = []

    def run(self, todo: list[RunSpec], store_root: str, bar: tqdm | None,
            finished: Finished) -> None:
        """Every run of ``todo``; ``finished(run, error)`` once per run (``None``: success).

        An exception from ``finished``, Ctrl-C or SIGTERM kills every worker and
        propagates; the runs in flight are lost, finished ones are on disk already.
        """
        grace = hang_grace()
        pending: OrderedDict[tuple[str, str], deque[RunSpec]] = OrderedDict()
        for run in todo:
            pending.setdefault(run.group_key, deque()).append(run)
        retried: set[str] = set()
        try:
            while pending or any(w.run is not None for w in self.pool):
                self._assign(pending, store_root)
                busy = [w for w in self.pool if w.run is not None]
                wait([w.conn for w in busy] + [w.process.sentinel for w in busy],
                     timeout=POLL_PERIOD)
                now = time.monotonic()
                for worker in busy:
                    self._collect(worker, bar, finished)
                    if worker.run is None:
                        continue
                    if not worker.process.is_alive():
                        self._died(worker, pending, retried, finished)
                        continue
                    why = worker.overdue(now, grace)
                    if why is not None:
                        run = worker.run
                        self._drop(worker)
                        finished(run, HungRunError(why))
        except BaseException:
            for worker in self.pool:
                worker.kill()
            self.pool = []
            raise

    def _assign(self, pending: OrderedDict[tuple[str, str], deque[RunSpec]],
                store_root: str) -> None:
        """Give every idle worker a run (of the group it has set up, if any is left)."""
        idle = [w for w in self.pool if w.run is None]
        while pending and len(self.pool) < self.size:
            self.pool.append(Worker(self.target))
            idle.append(self.pool[-1])
        for worker in idle:
            if not pending:
                break
            group = worker.group if worker.group in pending else next(iter(pending))
            runs = pending[group]
            worker.submit(runs.popleft(), store_root)
            if not runs:
                del pending[group]

    def _collect(self, worker: Worker, bar: tqdm | None, finished: Finished) -> None:
        """Read what ``worker`` sent; a finished run is reported and the worker freed."""
        try:
            while worker.run is not None and worker.conn.poll():
                kind, value = worker.conn.recv()
                if kind == "progress":
                    if bar is not None:
                        bar.update(value)
                    continue
                run, worker.run = worker.run, None
                finished(run, value if kind == "error" else None)
        except (EOFError, OSError, pickle.UnpicklingError):
            pass  # it died mid-message: handled as a death

    def _drop(self, worker: Worker) -> None:
        worker.kill()
        self.pool.remove(worker)

    def _died(self, worker: Worker, pending: OrderedDict[tuple[str, str], deque[RunSpec]],
              retried: set[str], finished: Finished) -> None:
        run = worker.run
        assert run is not None
        how = how_it_ended(worker.process.exitcode)
        self._drop(worker)
        if run.run_id in retried:
            finished(run, WorkerDiedError(f"its worker process died ({how}), on the first "
                                          "try and on a retry on a fresh worker"))
            return
        retried.add(run.run_id)
        tqdm.write(f"mpcbench: a worker died running {run.run_id} ({how}); retrying it on a "
                   "fresh worker", file=sys.stderr)
        pending.setdefault(run.group_key, deque()).appendleft(run)
        pending.move_to_end(run.group_key, last=False)


def run_process_pool(target: Callable[..., Any], todo: list[RunSpec], store_root: str,
                     workers: int, bar: tqdm | None, finished: Finished) -> None:
    """``target(run, store_root, progress=..., slots=...)`` for every run of ``todo`` on up
    to ``workers`` supervised worker processes; ``finished(run, error)`` once per run."""
    with Supervisor(target, min(workers, len(todo))) as supervisor:
        supervisor.run(todo, store_root, bar, finished)


_LOCAL = threading.local()


def run_in_worker(target: Callable[..., Any], run: RunSpec, store_root: str) -> None:
    """``target`` on ``run`` in a supervised worker of this thread.

    For executors whose tasks run in threads of long-lived processes (Dask): the
    worker is kept for the thread's next run (its set-up reused); the run's error,
    :class:`HungRunError` or :class:`WorkerDiedError` is raised here.
    """
    supervisor = getattr(_LOCAL, "supervisor", None)
    if supervisor is None or supervisor.target is not target:
        supervisor = _LOCAL.supervisor = Supervisor(target, 1)
    outcome: list[BaseException | None] = []
    supervisor.run([run], store_root, None, lambda _, error: outcome.append(error))
    if outcome[0] is not None:
        raise outcome[0]
