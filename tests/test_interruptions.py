"""Signals to the main process and to a worker, in every executor: no orphans, finished
runs kept, a dead worker's run retried once; Ctrl-C stops a study in one line even
while a native solver with its own SIGINT handler is solving."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from mpcbench.results import ResultsStore

psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parents[1]

#: runs of three half-second steps (a backend that sleeps per solve, then fails)
SLOW = """
name = "slow"
formulation = "tanks"
scenarios = ["sensing"]
seeds = {seeds}
duration = 3.0
executor = "{executor}"
workers = 2
[[solvers]]
name = "fault:hang"
options = {{ seconds = 0.5 }}
"""

EXECUTORS = ["serial", "process",
             pytest.param("dask", marks=pytest.mark.slow)]


def _start(tmp_path: Path, executor: str, seeds: int, *more: str) -> tuple[subprocess.Popen,
                                                                         Path]:
    study = tmp_path / "slow.toml"
    study.write_text(SLOW.format(executor=executor, seeds=seeds))
    out = tmp_path / "res"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", "run", str(study), "-o", str(out), "-q",
         "--no-figures", *more], env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    return proc, out


def _wait_for(condition: Callable[[], object], what: str, limit: float = 180.0) -> object:
    deadline = time.monotonic() + limit
    while not (value := condition()):
        assert time.monotonic() < deadline, f"never happened: {what}"
        time.sleep(0.05)
    return value


def _workers(main: psutil.Process, executor: str) -> list[psutil.Process]:
    """The processes that run closed loops: the supervised workers."""
    def spawned(procs):
        out = []
        for p in procs:
            try:
                if "spawn_main" in " ".join(p.cmdline()):
                    out.append(p)
            except psutil.Error:
                pass
        return out

    children = spawned(main.children())
    if executor != "dask":
        return children
    return [w for dask_worker in children for w in spawned(dask_worker.children())]


def _gone(procs: list[psutil.Process]) -> bool:
    def alive(p: psutil.Process) -> bool:
        try:
            return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False
    return not any(alive(p) for p in procs)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["term", "kill"])
@pytest.mark.parametrize("executor", EXECUTORS)
def test_every_process_ends_with_the_main_process(tmp_path, executor, sig):
    """SIGTERM: the main process ends its workers and exits 143 in one line; SIGKILL: no
    handler runs, and the workers (and a local Dask cluster) notice by themselves."""
    proc, out = _start(tmp_path, executor, seeds=4)
    main = psutil.Process(proc.pid)
    _wait_for(lambda: _workers(main, executor), "a worker")
    time.sleep(1.0)
    everyone = main.children(recursive=True)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    _wait_for(lambda: _gone(everyone), "every child process ending", limit=60)
    assert "Traceback" not in err
    if sig == signal.SIGTERM:
        assert proc.returncode == 143
        assert [line for line in err.splitlines() if line.startswith("mpcbench:")] == [
            "mpcbench: terminated; finished runs are saved, re-run to resume"]
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not list((out / "runs").glob(".*.tmp")), "no half-written run file"
    ResultsStore(out).run_ids()  # whatever finished is a valid run file


@pytest.mark.parametrize("sig", [signal.SIGKILL,
                                 pytest.param(signal.SIGTERM, marks=pytest.mark.slow)],
                         ids=["kill", "term"])
@pytest.mark.parametrize("executor", EXECUTORS)
def test_a_killed_workers_run_is_retried_and_the_study_completes(tmp_path, executor, sig):
    proc, out = _start(tmp_path, executor, seeds=3)
    main = psutil.Process(proc.pid)
    victim = _wait_for(lambda: _workers(main, executor), "a worker")[0]
    time.sleep(1.0)  # into its set-up or its run: a death either way
    victim.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    died = [line for line in err.splitlines() if "worker died" in line]
    assert len(died) == 1 and f"killed by {signal.Signals(sig).name}" in died[0]
    assert "retrying it on a fresh worker" in died[0]
    assert len(ResultsStore(out).run_ids()) == 3


def test_ctrl_c_stops_a_study_during_native_osqp_solves(tmp_path):
    """The terminal sends SIGINT to the whole process group; OSQP catches it in the
    process it solves in, but that is a worker: the supervisor stops the study."""
    study = tmp_path / "osqp.toml"
    study.write_text('name = "o"\nscenarios = ["1S"]\nseeds = 2\nduration = 200.0\n'
                     'executor = "serial"\n[formulation_options]\nnetwork = "1d"\n'
                     'settings = { N = 10 }\n[[solvers]]\nname = "sqp:osqp"\n')
    out = tmp_path / "res"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", "run", str(study), "-o", str(out),
         "--no-figures"], env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = ""
    while not re.search(r"\| [1-9][0-9]*/[0-9]+ sim-s", seen):  # until steps are done
        char = proc.stderr.read(1)
        assert char, seen
        seen += char
    os.killpg(proc.pid, signal.SIGINT)
    stopped = time.monotonic()
    _, err = proc.communicate(timeout=60)
    assert time.monotonic() - stopped < 15
    assert proc.returncode == 130
    lines = [line for line in (seen + err).replace("\r", "\n").splitlines()
             if line.strip() and "sim-s" not in line]
    assert lines[-1] == "mpcbench: interrupted; finished runs are saved, re-run to resume"
    assert "Solver interrupted" not in seen + err and "Traceback" not in seen + err
