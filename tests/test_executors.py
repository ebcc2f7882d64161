"""Executors give identical traces; a killed study resumes with nothing lost or duplicated."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from mpcbench.results import ResultsStore
from mpcbench.runner import execute
from mpcbench.study import expand, parse_study

STUDY = {
    "name": "exec", "formulation": "canal", "scenarios": ["1S"], "seeds": 3,
    "duration": 5.0, "formulation_options": {"network": "1d", "settings": {"N": 8}},
}
COLS = ("true_", "state_", "input_")


def _traces(root) -> dict[str, pd.DataFrame]:
    store = ResultsStore(root)
    return {rid: store.trace(rid)[[c for c in store.trace(rid).columns
                                   if c.startswith(COLS)]] for rid in store.run_ids()}


def _assert_same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b) and a
    for rid in a:
        pd.testing.assert_frame_equal(a[rid], b[rid], check_exact=True)


@pytest.mark.parametrize("other", ["process", pytest.param("dask", marks=pytest.mark.slow)])
def test_serial_and_other_executors_give_bit_identical_traces(tmp_path, other):
    if other == "dask":
        pytest.importorskip("dask.distributed")
    runs = expand(parse_study(STUDY))
    execute(runs, ResultsStore(tmp_path / "serial"), executor="serial", show_progress=False)
    execute(runs, ResultsStore(tmp_path / other), executor=other, workers=2,
            show_progress=False)
    _assert_same(_traces(tmp_path / "serial"), _traces(tmp_path / other))


def test_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path):
    study = tmp_path / "kill.toml"
    study.write_text(
        'name = "kill"\nscenarios = ["1S"]\nseeds = 4\nduration = 8.0\nexecutor = "serial"\n'
        '[formulation_options]\nnetwork = "1d"\nsettings = { N = 8 }\n'
    )
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "mpcbench.cli", "run", str(study), "-o", str(out), "-q",
           "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs_dir = out / "runs"
    deadline = time.time() + 240
    while time.time() < deadline:
        if runs_dir.is_dir() and len(list(runs_dir.glob("*.parquet"))) >= 2:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = {p.name: p.stat().st_mtime_ns for p in runs_dir.glob("*.parquet")}
    assert 2 <= len(kept) < 4, "kill the study while it runs"
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    after = sorted(p.name for p in runs_dir.glob("*.parquet"))
    assert len(after) == 4 == len(set(after))
    assert all((runs_dir / n).stat().st_mtime_ns == t for n, t in kept.items())  # not redone
    fresh = tmp_path / "fresh"
    assert subprocess.run(cmd[:-4] + ["-o", str(fresh), "-q", "--no-figures"],
                          capture_output=True).returncode == 0
    _assert_same(_traces(out), _traces(fresh))


def test_a_local_dask_cluster_that_does_not_start_is_one_line(tmp_path, monkeypatch, capsys):
    """A Dask worker killed while the local cluster starts ("Nanny failed to start")."""
    distributed = pytest.importorskip("dask.distributed")
    from mpcbench.cli import main

    def failing(*args, **kwargs):
        try:
            raise OSError("worker process killed")
        except OSError as exc:
            raise RuntimeError("Nanny failed to start.") from exc

    monkeypatch.setattr(distributed, "LocalCluster", failing)
    study = tmp_path / "s.toml"
    study.write_text('name = "d"\nformulation = "tanks"\nscenarios = ["sensing"]\nseeds = 2\n'
                     'duration = 2.0\nexecutor = "dask"\n[[solvers]]\nname = "sqp-rti:osqp"\n')
    assert main(["run", str(study), "-o", str(tmp_path / "res"), "-q", "--no-figures"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines()
           if line.startswith("mpcbench:") or "Traceback" in line]
    assert len(err) == 1 and "Dask cluster did not start" in err[0], err
    assert "Nanny failed to start" in err[0] and "worker process killed" in err[0]
