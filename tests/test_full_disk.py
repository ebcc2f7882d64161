"""A full disk under the results folder: the study stops with one line naming the disk,
keeps every finished run, and resumes once there is space."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from mpcbench.cli import main
from mpcbench.diskspace import disk_full, mount_point
from mpcbench.errors import one_line
from mpcbench.results import ResultsStore

#: six tiny runs; a run file is about 27 kB, so two fit on the 64 kB disk
STUDY = """
name = "disk"
formulation = "tanks"
scenarios = ["sensing"]
seeds = 6
duration = 3.0
executor = "{executor}"
workers = 2
[[solvers]]
name = "sqp-rti:osqp"
"""


def _mount(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["mount", *args], capture_output=True, text=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 64 kB tmpfs mounted at ``tmp_path / "disk"`` (the test is skipped where it cannot be)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs the mount command and root")
    proc = _mount("-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk))
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {one_line(proc.stderr) or proc.returncode}")
    yield disk
    subprocess.run(["umount", str(disk)], capture_output=True)


@pytest.mark.parametrize("executor", ["serial", pytest.param("process", marks=pytest.mark.slow)])
def test_a_full_disk_stops_the_study_in_one_line_and_loses_no_finished_run(
        tmp_path, capsys, small_disk, executor):
    study = tmp_path / "disk.toml"
    study.write_text(STUDY.format(executor=executor))
    out = small_disk / "res"
    args = ["run", str(study), "-o", str(out), "-q", "--no-figures"]
    assert main(args) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    errors = [line for line in err if line.startswith("mpcbench: error:")]
    assert errors == [err[-1]]
    assert err[-1].startswith(f"mpcbench: error: no space left on the disk holding {out} "
                              f"(mounted at {small_disk})")
    assert not any(" failed: " in line or "Traceback" in line for line in err)
    store = ResultsStore(out)
    kept = {rid: store.path(rid).read_bytes() for rid in store.run_ids()}
    assert kept, "at least one run finished before the disk was full"
    assert not list(store.runs_dir.glob(".*.tmp")), "no half-written file is left"

    assert _mount("-o", "remount,size=4m", str(small_disk)).returncode == 0
    assert main(args) == 0
    store = ResultsStore(out)
    assert len(store.run_ids()) == 6
    assert {rid: store.path(rid).read_bytes() for rid in kept} == kept  # kept, not redone


def test_only_a_want_of_space_counts_as_a_full_disk(tmp_path):
    assert disk_full(OSError(errno.ENOSPC, "No space left on device"), tmp_path) is not None
    assert disk_full(OSError(errno.EDQUOT, "Disk quota exceeded"), tmp_path) is not None
    assert disk_full(OSError(errno.EACCES, "Permission denied"), tmp_path) is None
    assert disk_full(RuntimeError("No space left on device"), tmp_path) is None


def test_the_mount_point_of_a_folder_not_yet_made_is_its_parents(tmp_path):
    assert mount_point(tmp_path / "not" / "yet") == mount_point(tmp_path)
    assert os.path.ismount(mount_point(tmp_path))
    assert mount_point(Path("/")) == Path("/")
