"""Execute a study's runs, serially, on local worker processes or on Dask, into a store.

Every executor runs the closed loops in supervised worker processes
(:mod:`mpcbench.pool`: hard time limits, a dead worker's run retried, workers that
end with their parent): the serial executor and one-run studies in one worker, the
process executor in one per core, Dask in one beside each Dask task. Each worker
builds the problem and solver of a run itself (CasADi objects do not cross
processes; compiled code comes from the on-disk cache) and keeps them for the next
run of the same scenario and solver. Finished runs are skipped, so an interrupted
study resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import sys
import time
from collections.abc import Callable, MutableSequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from tqdm import tqdm

from mpcbench import atomic, registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.diskspace import DiskFullError, disk_full, on_full_disk
from mpcbench.errors import ConfigError, MpcbenchError, one_line
from mpcbench.experiment import set_up
from mpcbench.metrics import run_metrics
from mpcbench.ocp import OCP
from mpcbench.pool import WorkerDiedError, run_in_worker, run_process_pool
from mpcbench.preflight import describe, prepare
from mpcbench.results import ResultsStore
from mpcbench.study import RunSpec
from mpcbench.transcription import Transcription

#: seconds to wait for a dask scheduler given by its address
DASK_CONNECT_TIMEOUT = 10
#: how often a local Dask cluster retries a run whose Dask worker died
DASK_RETRIES = 1

_WORKER_CACHE: dict[tuple[str, str], tuple[Any, Any, Transcription]] = {}


def package_versions(names: tuple[str, ...]) -> dict[str, str]:
    """The installed version of each of ``names`` (those not installed left out)."""
    pkgs = {}
    for name in names:
        with contextlib.suppress(PackageNotFoundError):
            pkgs[name] = version(name)
    return pkgs


def provenance() -> dict[str, Any]:
    """Machine and package versions stored with every run."""
    pkgs = package_versions(("mpcbench", "casadi", "numpy", "scipy", "osqp", "clarabel",
                             "qpsolvers", "cvxpy"))
    return {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor(), "cpus": os.cpu_count(),
            "system": platform.platform(), "packages": pkgs}


def _chance_groups(ocp: OCP) -> list[str]:
    """The state groups of the means and variances the OCP's chance constraint is on
    (``["", ""]`` without one), for figures that draw them."""
    cc = ocp.chance_constraint
    return [cc.mean_group, cc.variance_group] if cc is not None else ["", ""]


def _prepared(run: RunSpec):
    key = run.group_key
    if key not in _WORKER_CACHE:
        loop = set_up(run.formulation, run.scenario, run.solver, run.solver_options,
                      run.formulation_options)
        loop.problem.info["setup_time"] = loop.setup_time
        reference = None
        if run.reference_every and run.reference:
            reference = registry.solver(run.reference[0])
            reference.setup(loop.transcription, dict(run.reference[1]))
        _WORKER_CACHE.clear()  # keep one prepared problem per worker
        _WORKER_CACHE[key] = (loop.problem, loop.solver, loop.transcription, reference)
    return _WORKER_CACHE[key]


def execute_run(run: RunSpec, store_root: str,
                progress: Callable[[float], None] | None = None,
                slots: MutableSequence[float] | None = None) -> tuple[str, int]:
    """Run one closed loop and write its trace; returns ``(run_id, steps)``.

    ``progress`` is called with the simulated seconds of every finished step;
    ``slots`` receive the run's deadlines for a supervisor (:mod:`mpcbench.deadline`).
    The per-solve limit is the run's, or :data:`~mpcbench.study.DEFAULT_SOLVE_TIME_LIMIT`.
    """
    problem, solver, transcription, reference = _prepared(run)
    steps = problem.steps if run.duration is None else int(round(run.duration /
                                                                 problem.sampling_time))
    t0 = time.perf_counter()
    dt = problem.sampling_time
    trace = run_closed_loop(problem, solver, transcription, seed=run.seed, steps=steps,
                            progress=None if progress is None else (lambda k: progress(dt)),
                            reference=reference, reference_every=run.reference_every,
                            solve_time_limit=run.solve_limit,
                            run_time_limit=run.run_time_limit, slots=slots)
    wall = time.perf_counter() - t0
    metrics = run_metrics(problem.metrics, trace, problem.ocp.state_names,
                          problem.sampling_time, chance=problem.ocp.chance_constraint,
                          state_groups=problem.ocp.state_groups)
    metrics["wall_time"] = wall
    metrics["setup_time"] = float(problem.info.get("setup_time", float("nan")))
    metrics["truncated"] = bool(trace.attrs.get("truncated", False))
    meta = {"config": run.config, "inputs": run.inputs, "metrics": metrics,
            "provenance": provenance(),
            "problem": {k: v for k, v in problem.info.items()},
            "state_names": list(problem.ocp.state_names),
            "input_names": list(problem.ocp.input_names),
            "state_groups": {k: list(v) for k, v in problem.ocp.state_groups.items()},
            "input_groups": {k: list(v) for k, v in problem.ocp.input_groups.items()},
            "chance_groups": _chance_groups(problem.ocp),
            "output_names": list(problem.metrics.names),
            "reference": problem.metrics.reference.tolist(),
            "upper": problem.metrics.upper.tolist(),
            "lower": (None if problem.metrics.lower is None
                      else [float(v) for v in problem.metrics.lower]),
            "sampling_time": problem.sampling_time}
    ResultsStore(store_root).write(run.run_id, trace, meta)
    return run.run_id, len(trace)


@dataclass
class Outcome:
    """What :func:`execute` did with the runs it was given."""

    #: runs finished by this call
    done: list[str] = field(default_factory=list)
    #: runs finished before (found in the store, not run again)
    skipped: list[str] = field(default_factory=list)
    #: runs that raised: run id -> ``"ExceptionType: message"`` (one line)
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def requested(self) -> int:
        return len(self.done) + len(self.skipped) + len(self.failed)

    @property
    def finished(self) -> int:
        return len(self.done) + len(self.skipped)


def failure_line(run_id: str, message: str) -> str:
    """The one stderr line that reports a failed run."""
    return f"mpcbench: run {run_id} failed: {message}"


def execute(runs: list[RunSpec], store: ResultsStore, executor: str = "process",
            workers: int | None = None, show_progress: bool = True,
            address: str | None = None) -> Outcome:
    """Run every unfinished run of ``runs``; returns what was done, skipped and failed.

    ``executor``: ``"serial"``, ``"process"`` (a local pool, one worker per core by
    default) or ``"dask"`` (a ``dask.distributed`` scheduler at ``address``, or a
    ``LocalCluster`` of ``workers`` processes without one). Every run seeds its own
    generator, so traces do not depend on the executor or the number of workers.
    ``runs`` go through :func:`mpcbench.preflight.prepare` first (without its size
    limits). A run that raises is reported on stderr (:func:`failure_line`) and recorded in
    ``failed_runs.json``; the others go on, except after a write that failed for want of
    space: then :class:`~mpcbench.diskspace.DiskFullError` (one line naming the folder
    and its mount point) stops the study, every finished run kept. A
    :class:`MpcbenchError` raised inside a run aborts the study only when every run to
    do uses the same solver configuration (it would fail them all alike).
    """
    runs = prepare(runs, force=True)
    outcome = Outcome()
    todo = []
    for run in runs:
        (outcome.skipped if store.has(run.run_id) else todo).append(run)
    outcome.skipped = [r.run_id for r in outcome.skipped]
    if not todo:
        _record_failures(store, {}, set())
        return outcome
    total = sum(r.duration for r in todo)  # progress unit: simulated seconds
    desc = f"{len(todo)} run(s)" + (f", {len(outcome.skipped)} already done"
                                    if outcome.skipped else "")
    bar = tqdm(total=total, desc=desc, unit=" sim-s", disable=not show_progress,
               dynamic_ncols=True, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim-s "
               "[{elapsed}<{remaining}]")
    attempted: set[str] = set()

    def finished(run: RunSpec, error: BaseException | None) -> None:
        attempted.add(run.run_id)
        if error is None:
            outcome.done.append(run.run_id)
            return
        full = disk_full(error, store.root)
        if full is not None:
            raise full  # every further run would fail alike: stop, keep what finished
        if isinstance(error, MpcbenchError) and all(
                r.group_key[1] == run.group_key[1] for r in todo):
            raise error  # a configuration problem every further run would hit alike
        outcome.failed[run.run_id] = one_line(f"{type(error).__name__}: {error}")
        tqdm.write(failure_line(run.run_id, outcome.failed[run.run_id]), file=sys.stderr)

    todo.sort(key=lambda r: r.group_key)  # runs of one group share a prepared solver
    stopped = False
    try:
        if executor == "dask":
            _run_dask(todo, store, workers, address, bar, finished)
        else:
            size = 1 if executor == "serial" else workers or os.cpu_count() or 1
            run_process_pool(execute_run, todo, str(store.root), size, bar, finished)
    except BaseException:
        stopped = True
        raise
    finally:
        bar.close()
        try:
            with on_full_disk(store.root):
                _record_failures(store, outcome.failed,
                                 {r.run_id for r in todo} - attempted)
        except DiskFullError:
            if not stopped:  # else the error that stopped the study is the one to tell
                raise
    return outcome


def _record_failures(store: ResultsStore, failures: dict[str, str],
                     not_attempted: set[str]) -> None:
    """``failed_runs.json``: the failures of the latest attempt, deleted when there are none.

    Entries of runs this attempt did not reach (it was interrupted) are kept.
    """
    path = store.root / "failed_runs.json"
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        old = {}
    if not isinstance(old, dict):
        old = {}
    latest = {k: v for k, v in old.items() if k in not_attempted} | failures
    if latest:
        atomic.write_text(path, json.dumps(latest, indent=1))
    else:
        path.unlink(missing_ok=True)


def _dask_task(run: RunSpec, store_root: str) -> str:
    """A Dask task: ``run`` in a supervised worker process beside the Dask worker."""
    run_in_worker(execute_run, run, store_root)
    return run.run_id


def _run_dask(todo, store, workers, address, bar, finished) -> None:
    """The runs as Dask tasks, each in a supervised worker process (:mod:`mpcbench.pool`).

    A local cluster is made with ``allowed-failures`` :data:`DASK_RETRIES`: a run whose
    Dask worker dies is retried once on another, then fails as a dead worker's run; its
    worker processes end with this one (Dask's own parent watch, and ours below them).
    """
    try:
        import dask
        from dask.distributed import Client, LocalCluster, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError:
        raise ConfigError("executor 'dask' needs dask.distributed: "
                          "pip install 'mpcbench[dask]'") from None
    if address:
        try:
            client = Client(address, timeout=DASK_CONNECT_TIMEOUT)
        except (OSError, ValueError, TypeError) as exc:
            raise ConfigError(f"dask scheduler {address!r}: {describe(exc)}") from None
        cluster = None
    else:
        try:
            with dask.config.set({"distributed.scheduler.allowed-failures": DASK_RETRIES}):
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                       threads_per_worker=1, processes=True,
                                       dashboard_address=None)
        except (RuntimeError, OSError, TimeoutError) as exc:  # e.g. a worker killed at start
            cause = exc.__cause__ or exc.__context__
            raise MpcbenchError(
                f"the local Dask cluster did not start ({describe(exc)}"
                + (f": {describe(cause)}" if cause else "") + "); no run was started, "
                "run the study again or use --executor process") from None
        client = Client(cluster)
    try:
        root = str(store.root.resolve())
        futures = {client.submit(_dask_task, r, root, pure=False): r for r in todo}
        for fut in as_completed(list(futures)):
            run = futures[fut]
            bar.update(run.duration)
            error = fut.exception()
            if isinstance(error, KilledWorker):
                error = WorkerDiedError("its Dask worker died, on the first try and on a "
                                        "retry on another worker")
            finished(run, error)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
