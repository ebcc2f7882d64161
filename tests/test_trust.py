"""Trustworthy runs: exit codes, up-front validation, content-addressed and verified
run files, one study per results folder, signals and dead workers."""

from __future__ import annotations

import json
from pathlib import Path

from mpcbench.cli import EXIT_RUNS_FAILED, main
from mpcbench.results import ResultsStore

#: a study of tiny runs: the tanks formulation, 3 s of closed loop, serial
TINY = """
name = "tiny"
formulation = "tanks"
scenarios = ["sensing"]
seeds = 1
duration = 3.0
executor = "serial"
"""


def _study(tmp_path: Path, solvers: list[str], extra: str = "", name: str = "s.toml") -> Path:
    """A tiny study file with ``solvers`` (TOML inline tables, e.g. ``name = "x"``)."""
    path = tmp_path / name
    blocks = "".join(f"\n[[solvers]]\n{s}\n" for s in solvers)
    path.write_text(TINY + extra + blocks)
    return path


GOOD = 'name = "sqp-rti:osqp"'
RAISE = 'name = "fault:raise"'


def _run(study: Path, out: Path, *more: str) -> int:
    return main(["run", str(study), "-o", str(out), "-q", "--no-figures", *more])


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def test_failed_runs_exit_3_listed_one_line_each_with_a_count(tmp_path, capsys):
    study = _study(tmp_path, [GOOD, RAISE])
    out = tmp_path / "res"
    assert _run(study, out) == EXIT_RUNS_FAILED
    err = _lines(capsys.readouterr().err)
    failed = [line for line in err if " failed: " in line and line.startswith("mpcbench: run ")]
    assert len(failed) == 1
    assert failed[0].endswith("failed: RuntimeError: injected backend bug")
    assert err[-1].startswith("mpcbench: 1 of 2 run(s) failed")
    assert "Traceback" not in "\n".join(err)
    recorded = json.loads((out / "failed_runs.json").read_text())
    assert list(recorded) == [failed[0].split()[2]]
    assert len(ResultsStore(out).run_ids()) == 1


def test_a_study_where_no_run_finished_is_not_a_success(tmp_path, capsys):
    out = tmp_path / "res"
    assert _run(_study(tmp_path, [RAISE]), out) == EXIT_RUNS_FAILED
    captured = capsys.readouterr()
    assert "No finished runs" not in captured.out + captured.err
    assert _lines(captured.err)[-1].startswith("mpcbench: 1 of 1 run(s) failed")
    assert not (out / "report.md").exists()


def test_failed_runs_json_reflects_the_latest_attempt(tmp_path, capsys):
    once = tmp_path / "once"
    flaky = f'name = "fault:raise"\noptions = {{ once = "{once}" }}'
    study = _study(tmp_path, [GOOD, flaky])
    out = tmp_path / "res"
    assert _run(study, out) == EXIT_RUNS_FAILED
    assert len(json.loads((out / "failed_runs.json").read_text())) == 1
    assert _run(study, out) == 0  # the flaky backend now gets past its fault
    assert not (out / "failed_runs.json").exists()
    assert len(ResultsStore(out).run_ids()) == 2
    assert _run(study, out) == 0  # everything was done before: still a success


BAD_PRESET = 'name = "sqp-rti:osqp"\nlabel = "bad"\noptions = { preset = "nonsense" }'


def test_a_setup_error_every_run_would_hit_is_one_line_exit_2(tmp_path, capsys):
    out = tmp_path / "res"
    assert _run(_study(tmp_path, [BAD_PRESET]), out) == 2
    err = _lines(capsys.readouterr().err)
    assert err[-1].startswith("mpcbench: error:") and "preset" in err[-1]
    assert not any("Traceback" in line for line in err)


def test_a_setup_error_of_one_backend_fails_its_runs_only(tmp_path, capsys):
    out = tmp_path / "res"
    assert _run(_study(tmp_path, [GOOD, BAD_PRESET]), out) == EXIT_RUNS_FAILED
    err = _lines(capsys.readouterr().err)
    assert any("__bad__" in line and "ConfigError: " in line and "preset" in line
               for line in err)
    assert len(ResultsStore(out).run_ids()) == 1
