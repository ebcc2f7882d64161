"""Trustworthy runs: exit codes, up-front validation, content-addressed and verified
run files, one study per results folder, signals and dead workers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


def _study(tmp_path: Path, solvers: list[str], extra: str = "", name: str = "s.toml",
           executor: str = "serial") -> Path:
    """A tiny study file with ``solvers`` (the TOML lines of each, e.g. ``name = "x"``)."""
    path = tmp_path / name
    blocks = "".join(f"\n[[solvers]]\n{s}\n" for s in solvers)
    path.write_text(TINY.replace('"serial"', f'"{executor}"') + extra + blocks)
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


def test_a_setup_error_of_one_backend_stops_the_study_before_any_run(tmp_path, capsys):
    out = tmp_path / "res"
    code = _run(_study(tmp_path, [GOOD, BAD_PRESET]), out)
    err = capsys.readouterr().err
    _assert_one_line_error(code, err, "solver bad cannot be set up on scenario 'sensing'", out)
    assert "preset" in err and 'on_setup_error = "skip"' in err


SKIP = '\non_setup_error = "skip"'


def test_a_backend_marked_skip_whose_setup_fails_is_left_out_and_named(tmp_path, capsys):
    out = tmp_path / "res"
    assert _run(_study(tmp_path, [GOOD, BAD_PRESET + SKIP]), out) == 0
    err = _lines(capsys.readouterr().err)
    skipped = [line for line in err if " skipped on " in line]
    assert len(skipped) == 1
    assert skipped[0].startswith("mpcbench: solver bad skipped on sensing: ConfigError: ")
    assert "preset" in skipped[0]
    assert err[-1].startswith("mpcbench: 1 of 2 run(s) skipped (solver set-up failed")
    assert len(ResultsStore(out).run_ids()) == 1
    assert not (out / "failed_runs.json").exists()
    assert "Traceback" not in "\n".join(err)


def test_a_resumed_study_sets_up_only_the_backends_it_still_runs(tmp_path, capsys,
                                                                  monkeypatch):
    from mpcbench import setups

    calls: list[str] = []
    real = setups.set_up
    monkeypatch.setattr(setups, "set_up",
                        lambda name, *args: calls.append(name) or real(name, *args))
    study, out = _study(tmp_path, [GOOD]), tmp_path / "res"
    assert _run(study, out) == 0 and calls == ["sqp-rti:osqp"]
    assert _run(study, out) == 0 and calls == ["sqp-rti:osqp"]  # nothing left to run
    study.write_text(study.read_text().replace("seeds = 1", "seeds = 2"))
    assert _run(study, out) == 0 and calls == ["sqp-rti:osqp"] * 2  # seed 1 is new


def test_marking_a_backend_skip_keeps_its_finished_runs():
    from mpcbench.study import expand, parse_study

    def ids(policy: str) -> list[str]:
        return [r.run_id for r in expand(parse_study({
            "name": "f", "formulation": "tanks", "scenarios": ["sensing"], "seeds": 2,
            "solvers": [{"name": "sqp-rti:osqp", "on_setup_error": policy}]}))]

    assert ids("skip") == ids("fail")


def test_skipped_and_failed_runs_are_counted_apart(tmp_path, capsys):
    out = tmp_path / "res"
    study = _study(tmp_path, [GOOD, RAISE, BAD_PRESET + SKIP])
    assert _run(study, out) == EXIT_RUNS_FAILED
    last = _lines(capsys.readouterr().err)[-1]
    assert last.startswith("mpcbench: 1 of 3 run(s) failed")
    assert last.endswith(", 1 skipped (solver set-up failed)")


@pytest.mark.parametrize("policy", ["fail", "skip"])
def test_a_multi_line_setup_error_is_folded_to_one_line(tmp_path, capsys, monkeypatch,
                                                          policy):
    from mpcbench.faults import FaultSolver

    def broken(self, transcription, options=None):
        raise RuntimeError("first line\n  second line\nthird line")

    monkeypatch.setattr(FaultSolver, "setup", broken)
    out = tmp_path / "res"
    study = _study(tmp_path, [GOOD, f'{RAISE}\non_setup_error = "{policy}"'])
    code = _run(study, out)
    err = _lines(capsys.readouterr().err)
    folded = "RuntimeError: first line second line third line"
    if policy == "fail":
        assert code == 2 and len(err) == 1 and folded in err[0]
        assert not out.exists()
    else:
        assert code == 0
        assert f"mpcbench: solver fault:raise skipped on sensing: {folded}" in err


def test_casadi_blocksqp_can_be_skipped(tmp_path, capsys):
    out = tmp_path / "res"
    study = _study(tmp_path, [GOOD, 'name = "casadi:blocksqp"' + SKIP])
    assert _run(study, out) == 0
    err = _lines(capsys.readouterr().err)
    assert sum(line.startswith("mpcbench: solver casadi:blocksqp skipped on sensing: ")
               for line in err) == 1
    assert len(ResultsStore(out).run_ids()) == 1


CANAL = """
name = "c"
scenarios = ["none"]
seeds = 1
duration = 3.0
executor = "serial"
"""

#: (study text, what the one error line must name)
MALFORMED_STUDIES = [
    (TINY.replace("seeds = 1", "seeds = true"), "seeds"),
    (TINY.replace("seeds = 1", 'seeds = "1"'), "seeds"),
    (TINY.replace("seeds = 1", "seeds = 2.0"), "seeds"),
    (TINY.replace("seeds = 1", "seeds = [1.5]"), "seeds"),
    (TINY.replace("seeds = 1", "seeds = [0, true]"), "seeds"),
    (TINY.replace("duration = 3.0", 'duration = "3"'), "duration"),
    (TINY.replace("duration = 3.0", "duration = true"), "duration"),
    (TINY.replace("duration = 3.0", "duration = nan"), "duration"),
    (TINY.replace("duration = 3.0", "duration = 0.5"), "duration"),
    (TINY + "workers = 2.0\n", "workers"),
    (TINY + "workers = true\n", "workers"),
    (TINY + "reference_every = 1.5\n", "reference_every"),
    (TINY + 'run_time_limit = "10"\n', "run_time_limit"),
    (TINY + 'address = "tcp://host:port"\n', "address"),
    (TINY + "solve_time_limit = inf\n", "solve_time_limit"),
    (TINY + 'name = "again"\n', "not valid TOML"),
    (TINY.replace('["sensing"]', '["sensing", "sensing"]'), "scenarios"),
    (TINY + '[[solvers]]\nname = "sqp-rti:osqp"\n[[solvers]]\nname = "sqp-rti:osqp"\n',
     "solvers"),
    (TINY + '[[solvers]]\nname = "sqp-rti:osqp"\nsolve_time_limit = true\n',
     "solvers.0.solve_time_limit"),
    (TINY + '[[solvers]]\nname = "sqp-rti:osqp"\non_setup_error = "sometimes"\n',
     "solvers.0.on_setup_error"),
    (TINY + '[[solvers]]\nname = "sqp-rti:osqp"\non_setup_error = true\n',
     "solvers.0.on_setup_error"),
    (TINY + "[open_loop]\ninstances = 2.0\n", "open_loop.instances"),
    (TINY + "[formulation_options]\nnetwork = '1d'\n", "network"),
    (TINY + "[formulation_options]\nsettings = { theta = 'high' }\n", "theta"),
    (CANAL + "[formulation_options]\nnetwrok = '1d'\n", "netwrok"),
    (CANAL + "[formulation_options]\nnetwork = 'nowhere.toml'\n", "nowhere.toml"),
    (CANAL + "[formulation_options]\nsettings = { N = 20000 }\n", "horizon N"),
    (TINY.replace("seeds = 1", "seeds = 20000"), "20,000 runs"),
    (TINY.replace("seeds = 1", "seeds = 4000") + "[sweep]\ntheta = [0.5, 0.8, 0.9]\n",
     "12,000 runs"),
    (TINY + "[formulation_options]\nsettings = { theta = [0.5] }\n", "theta"),
    (TINY + "[formulation_options]\nsettings = { q_l = nan }\n", "q_l"),
    (CANAL + "[formulation_options]\nsettings = { N = true }\n", "'N'"),
    (CANAL + "[formulation_options]\nsettings = { N = 2.5 }\n", "'N'"),
    (CANAL + "[formulation_options]\nsettings = { N = 'abc' }\n", "'N'"),
    (CANAL.replace("duration = 3.0", "duration = 0.5"), "sampling time"),
    (TINY.replace("duration = 3.0", "duration = 2e6"), "steps per run"),
]


def _assert_one_line_error(code: int, err: str, field: str, out: Path) -> None:
    lines = _lines(err)
    assert code == 2
    assert len(lines) == 1, lines
    assert lines[0].startswith("mpcbench: error:") and field in lines[0]
    assert not out.exists(), "nothing is written for invalid input"


@pytest.mark.parametrize(("text", "field"), MALFORMED_STUDIES)
def test_malformed_study_is_refused_up_front_in_one_line(tmp_path, capsys, text, field):
    study = tmp_path / "bad.toml"
    study.write_text(text)
    out = tmp_path / "res"
    code = _run(study, out)
    _assert_one_line_error(code, capsys.readouterr().err, field, out)


@pytest.mark.parametrize(("args", "field"), [
    (["--duration", "nan"], "duration"),
    (["--duration", "inf"], "duration"),
    (["--duration", "-5"], "duration"),
    (["--duration", "0"], "duration"),
    (["--duration", "0.2"], "duration"),
    (["--duration", "abc"], "--duration"),
    (["--workers", "-1"], "workers"),
    (["--workers", "0"], "workers"),
    (["--seeds", "0"], "seeds"),
    (["--seeds", "1.5"], "--seeds"),
    (["--solver", "sqp-rti:osqp", "--solver", "sqp-rti:osqp"], "solvers"),
    (["--solver", "warp:drive"], "warp"),
    (["--network", "1d"], "network"),
    (["--executor", "gpu"], "--executor"),
    (["--executor", "dask", "--address", "not an address"], "address"),
    (["--executor", "dask", "--address", "tcp://host"], "address"),
    (["--option", "nobody.tol=1"], "--option"),
])
def test_malformed_overrides_are_validated_like_the_study(tmp_path, capsys, args, field):
    out = tmp_path / "res"
    code = _run(_study(tmp_path, [GOOD]), out, *args)
    _assert_one_line_error(code, capsys.readouterr().err, field, out)


def test_non_utf8_network_file_is_refused_naming_it(tmp_path, capsys):
    net = tmp_path / "latin.toml"
    net.write_bytes(b'name = "caf\xe9"\n')
    study = tmp_path / "c.toml"
    study.write_text(CANAL + f"[formulation_options]\nnetwork = '{net}'\n")
    out = tmp_path / "res"
    code = _run(study, out)
    _assert_one_line_error(code, capsys.readouterr().err, "latin.toml", out)


def test_size_limits_are_module_constants_and_force_passes_them(tmp_path, capsys,
                                                                monkeypatch):
    from mpcbench import preflight

    monkeypatch.setattr(preflight, "MAX_STEPS_PER_RUN", 2)
    study, out = _study(tmp_path, [GOOD]), tmp_path / "res"
    code = _run(study, out)
    _assert_one_line_error(code, capsys.readouterr().err, "up to 3 steps per run", out)
    assert _run(study, out, "--force") == 0


def test_an_edited_network_file_means_new_runs_and_report_refuses_the_mix(
        tmp_path, capsys, two_pool_network):
    net = two_pool_network
    study = tmp_path / "c.toml"
    study.write_text(CANAL + f"[formulation_options]\nnetwork = '{net}'\nsettings = {{ N = 6 }}\n"
                     '[[solvers]]\nname = "sqp-rti:osqp"\n')
    out = tmp_path / "res"
    assert _run(study, out) == 0
    first = ResultsStore(out).run_ids()
    assert _run(study, out) == 0 and ResultsStore(out).run_ids() == first  # unchanged: kept
    net.write_text(net.read_text().replace("[3.0, 0.0]", "[4.0, 0.0]"))
    capsys.readouterr()
    assert _run(study, out) == 2  # the new run is made, then the report refuses the mix
    ids = ResultsStore(out).run_ids()
    assert len(ids) == 2 and set(first) < set(ids)
    err = _lines(capsys.readouterr().err)[-1]
    assert "differ in input_files" in err and "--allow-mixed" in err
    assert main(["report", str(out), "--no-figures"]) == 2
    assert main(["report", str(out), "--no-figures", "--allow-mixed"]) == 0
    meta = ResultsStore(out).meta(ids[0])
    assert meta["config"]["formulation_options"]["network"] == str(net)  # path for display
    assert set(meta["inputs"]["files"]) == {"formulation_options.network"}


def test_the_formulation_fingerprint_enters_the_run_id(monkeypatch):
    from mpcbench.errors import ConfigError
    from mpcbench.formulations.tanks import TanksFormulation
    from mpcbench.preflight import prepare
    from mpcbench.study import expand, parse_study

    study = parse_study({"name": "f", "formulation": "tanks", "scenarios": ["sensing"],
                         "seeds": 1, "duration": 3.0})
    plain = prepare(expand(study))[0]
    assert plain.inputs["mpcbench"] and plain.inputs["files"] == {}
    monkeypatch.setattr(TanksFormulation, "fingerprint", lambda self: {"theta": 0.1},
                        raising=False)
    printed = prepare(expand(study))[0]
    assert printed.inputs["fingerprint"] == {"theta": 0.1}
    assert printed.run_id != plain.run_id
    monkeypatch.setattr(TanksFormulation, "fingerprint", lambda self: {"x": object()})
    with pytest.raises(ConfigError, match="fingerprint"):
        prepare(expand(study))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _garbage(path: Path) -> None:
    path.write_bytes(b"PAR1" + bytes(range(256)) * 8 + b"PAR1")


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _flip_a_data_byte(path: Path) -> None:
    import pyarrow.parquet as pq

    chunk = pq.ParquetFile(path).metadata.row_group(0).column(0)
    offset = chunk.data_page_offset + chunk.total_compressed_size - 3
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


def _foreign(path: Path) -> None:
    import pandas as pd

    pd.DataFrame({"x": [1.0, 2.0]}).to_parquet(path)


def _edited_metrics(path: Path) -> None:
    """A run file rewritten by hand with a better cost: valid Parquet, wrong checksum."""
    import pyarrow.parquet as pq

    from mpcbench.results import META_KEY

    table = pq.read_table(path)
    md = dict(table.schema.metadata)
    meta = json.loads(md[META_KEY])
    meta["metrics"]["closed_loop_cost"] = 0.0
    md[META_KEY] = json.dumps(meta).encode()
    pq.write_table(table.replace_schema_metadata(md), path)


CORRUPTIONS = [_truncate, _garbage, _empty, _flip_a_data_byte, _foreign, _edited_metrics]


@pytest.fixture(scope="module")
def finished_study(tmp_path_factory):
    """A finished tiny study of three runs: (study file, results folder)."""
    root = tmp_path_factory.mktemp("finished")
    study = _study(root, [GOOD]).rename(root / "three.toml")
    study.write_text(study.read_text().replace("seeds = 1", "seeds = 3"))
    out = root / "res"
    assert _run(study, out) == 0
    return study, out


def _copy(finished_study: tuple[Path, Path], tmp_path: Path,
          corrupt: Callable[[Path], None], which: int) -> tuple[Path, Path, Path]:
    """A copy of the finished study's results with run file ``which`` corrupted."""
    import shutil

    study, done = finished_study
    out = tmp_path / "res"
    shutil.copytree(done, out)
    victim = sorted((out / "runs").glob("*.parquet"))[which]
    corrupt(victim)
    return study, out, victim


@pytest.mark.parametrize("corrupt", CORRUPTIONS, ids=lambda f: f.__name__.strip("_"))
def test_a_corrupt_run_file_is_named_moved_aside_and_run_again(tmp_path, capsys,
                                                                finished_study, corrupt):
    study, out, victim = _copy(finished_study, tmp_path, corrupt, 1)
    capsys.readouterr()
    assert main(["report", str(out), "--no-figures"]) == 0  # skips it, does not crash
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and victim.name in err[0] and "corrupt" in err[0]
    moved = out / "runs" / "corrupt" / victim.name
    assert moved.exists() and not victim.exists()
    assert _run(study, out) == 0  # the resumed study runs it again
    assert victim.read_bytes() != b"" and len(ResultsStore(out).run_ids()) == 3
    assert moved.exists()  # never deleted


def test_a_corrupt_file_found_on_resume_is_named_once_and_rerun(tmp_path, capsys,
                                                                finished_study):
    study, out, victim = _copy(finished_study, tmp_path, _truncate, 0)
    capsys.readouterr()
    assert _run(study, out) == 0
    notices = [line for line in _lines(capsys.readouterr().err)
               if line.startswith("mpcbench: run file")]
    assert len(notices) == 1 and victim.name in notices[0]
    assert ResultsStore(out).has(victim.stem)


ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "mpcbench.cli", *args]


def _env() -> dict[str, str]:
    """The environment of a CLI subprocess: this checkout first on the path."""
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_a_second_study_on_a_held_folder_exits_2_or_waits(tmp_path, capsys):
    from mpcbench.lock import folder_lock

    study, out = _study(tmp_path, [GOOD]), tmp_path / "res"
    out.mkdir()
    with folder_lock(out):
        assert _run(study, out) == 2
        err = _lines(capsys.readouterr().err)
        assert len(err) == 1 and "in use by another study" in err[0] and "--wait" in err[0]
        proc = subprocess.Popen(_cli("run", str(study), "-o", str(out), "-q", "--no-figures",
                                     "--wait"), env=_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait(timeout=5)  # it cannot finish while the folder is held
        assert not list((out / "runs").glob("*.parquet"))
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert len(ResultsStore(out).run_ids()) == 1


@pytest.fixture
def a_file(tmp_path) -> Path:
    path = tmp_path / "taken"
    path.write_text("not a folder")
    return path


def _cli_case(tmp_path: Path, kind: str, a_file: Path) -> list[str]:
    """The arguments of one malformed command line of kind ``kind``."""
    study = _study(tmp_path, [GOOD])
    cases = {
        "run -o file": ["run", str(study), "-o", str(a_file)],
        "run -o below a file": ["run", str(study), "-o", str(a_file / "sub")],
        "run study is a folder": ["run", str(tmp_path), "-o", str(tmp_path / "res")],
        "run study not utf-8": ["run", _bytes(tmp_path, "l.toml", b"name = '\xff'"),
                                "-o", str(tmp_path / "res")],
        "openloop -o file": ["openloop", str(study), "-o", str(a_file)],
        "bench -o file": ["bench", "-o", str(a_file)],
        "bench --save-baseline folder": ["bench", "-o", str(tmp_path / "res"),
                                         "--save-baseline", str(tmp_path)],
        "bench --compare not utf-8": ["bench", "--compare", _bytes(tmp_path, "u.json", b"\xff{")],
        "bench --compare list": ["bench", "--compare", _bytes(tmp_path, "l.json", b"[1, 2]")],
        "bench --compare not json": ["bench", "--compare", _bytes(tmp_path, "j.json", b"{")],
        "bench --compare missing": ["bench", "--compare", str(tmp_path / "nothing.json")],
        "bench unknown suite": ["bench", "nosuch"],
        "report on a file": ["report", str(a_file)],
        "report on nothing": ["report", str(tmp_path / "res")],
    }
    return cases[kind]


def _bytes(folder: Path, name: str, data: bytes) -> str:
    """The path of a new file ``name`` in ``folder`` holding ``data``."""
    (folder / name).write_bytes(data)
    return str(folder / name)


@pytest.mark.parametrize(("kind", "field"), [
    ("run -o file", "is a file"), ("run -o below a file", "is a file"),
    ("run study is a folder", "not a file"), ("run study not utf-8", "not valid TOML"),
    ("openloop -o file", "is a file"), ("bench -o file", "is a file"),
    ("bench --save-baseline folder", "baseline file"),
    ("bench --compare not utf-8", "not UTF-8"), ("bench --compare list", "not a bench result"),
    ("bench --compare not json", "not valid JSON"), ("bench --compare missing", "nothing.json"),
    ("bench unknown suite", "nosuch"), ("report on a file", "not a results folder"),
    ("report on nothing", "not a results folder"),
])
def test_every_cli_path_is_checked_in_one_line_before_work(tmp_path, capsys, monkeypatch,
                                                           a_file, kind, field):
    from mpcbench import bench, openloop

    def must_not_run(*args, **kwargs):
        raise AssertionError("the command started work before checking its paths")

    monkeypatch.setattr(bench, "run_suite", must_not_run)
    monkeypatch.setattr(openloop, "sample_instances", must_not_run)
    code = main(_cli_case(tmp_path, kind, a_file))
    _assert_one_line_error(code, capsys.readouterr().err, field, tmp_path / "res")


def test_an_unwritable_results_folder_is_one_line(tmp_path, capsys, monkeypatch):
    out = tmp_path / "ro"
    out.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == out
                        else real(p, mode))
    code = _run(_study(tmp_path, [GOOD]), out / "res")
    _assert_one_line_error(code, capsys.readouterr().err, "cannot write", out / "res")


def _unreadable(monkeypatch, method: str, path: Path) -> None:
    """Make ``Path.<method>`` refuse ``path`` as an unreadable file would (tests run as root,
    where file modes do not stop a read)."""
    real = getattr(Path, method)

    def refuse(self, *args, **kwargs):
        if self == path:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, method, refuse)


def test_an_unreadable_study_file_is_one_line(tmp_path, capsys, monkeypatch):
    study = _study(tmp_path, [GOOD])
    _unreadable(monkeypatch, "read_text", study)
    code = _run(study, tmp_path / "res")
    _assert_one_line_error(code, capsys.readouterr().err, "cannot read", tmp_path / "res")


def test_multi_line_library_messages_are_folded(tmp_path, capsys, monkeypatch):
    from mpcbench import registry
    from mpcbench.errors import SolverUnavailableError

    def broken(name):
        raise SolverUnavailableError("setup failed:\n  line two\n  line three")

    monkeypatch.setattr(registry, "solver", broken)
    code = _run(_study(tmp_path, [GOOD]), tmp_path / "res")
    _assert_one_line_error(code, capsys.readouterr().err, "setup failed: line two line three",
                           tmp_path / "res")


def _wait_for(condition: Callable[[], bool], what: str, limit: float = 240.0) -> None:
    """Poll ``condition`` until it holds; fail naming ``what`` if it never does."""
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, f"never happened: {what}"
        time.sleep(0.05)


HANG = 'name = "fault:hang"\noptions = { seconds = 1e6 }'


def test_sigterm_stops_in_one_line_exit_143_and_keeps_finished_runs(tmp_path):
    study = _study(tmp_path, ['name = "casadi:ipopt"', HANG])  # ipopt's run comes first
    out = tmp_path / "res"
    proc = subprocess.Popen(_cli("run", str(study), "-o", str(out), "-q", "--no-figures"),
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    _wait_for(lambda: len(list((out / "runs").glob("*.parquet"))) == 1, "the first run")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143
    assert [line for line in _lines(err) if "terminated" in line] == [
        "mpcbench: terminated; finished runs are saved, re-run to resume"]
    assert "Traceback" not in err
    ids = ResultsStore(out).run_ids()
    assert len(ids) == 1 and "ipopt" in ids[0]


@pytest.mark.parametrize(("executor", "dies"), [
    ("process", "once"), ("process", "always"), ("serial", "always"),
    pytest.param("dask", "once", marks=pytest.mark.slow),
    pytest.param("dask", "always", marks=pytest.mark.slow)])
def test_a_dead_workers_run_is_retried_once_and_the_others_go_on(tmp_path, capfd, executor,
                                                                  dies):
    """Under Dask the notice of the retry comes from the Dask worker's process: the
    output of every process is read."""
    marker = tmp_path / "once"
    once = f'\noptions = {{ once = "{marker}" }}' if dies == "once" else ""
    study = _study(tmp_path, [GOOD, f'name = "fault:die"\nlabel = "die"{once}'],
                   extra="workers = 2\n", executor=executor)
    out = tmp_path / "res"
    code = _run(study, out)
    err = [line for line in _lines(capfd.readouterr().err) if line.startswith("mpcbench: ")]
    assert any(line.startswith("mpcbench: a worker died running") for line in err)
    finished = ResultsStore(out).run_ids()
    assert any("osqp" in r for r in finished)  # the other run goes on
    if dies == "once":  # the retry gets past the fault
        assert code == 0 and len(finished) == 2
    else:  # the retry alone on a fresh worker dies too: that run, and only it, fails
        assert code == EXIT_RUNS_FAILED and len(finished) == 1
        failed = [line for line in err if line.startswith("mpcbench: run ")]
        assert len(failed) == 1 and "__die__" in failed[0] and "WorkerDiedError" in failed[0]
        assert err[-1].startswith("mpcbench: 1 of 2 run(s) failed")


def test_an_unreadable_network_file_is_refused_naming_it(tmp_path, capsys, monkeypatch,
                                                         two_pool_network):
    _unreadable(monkeypatch, "open", two_pool_network)
    study = tmp_path / "c.toml"
    study.write_text(CANAL + f"[formulation_options]\nnetwork = '{two_pool_network}'\n")
    out = tmp_path / "res"
    code = _run(study, out)
    err = capsys.readouterr().err
    _assert_one_line_error(code, err, "Permission denied", out)
    assert "two.toml" in err


def test_a_corrupt_file_that_cannot_be_moved_is_skipped(tmp_path, capsys, monkeypatch,
                                                        finished_study):
    import shutil

    _, out, victim = _copy(finished_study, tmp_path, _garbage, 2)

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(shutil, "move", refuse)
    capsys.readouterr()
    assert len(ResultsStore(out).run_ids()) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and victim.name in err[0] and "cannot move it aside" in err[0]
    assert victim.exists()


def test_the_exit_codes_are_in_the_help(capsys):
    assert main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "3 some runs failed" in text and "2 invalid input" in text and "143" in text


@settings(max_examples=200, deadline=None)
@given(updates=st.dictionaries(
    st.sampled_from(["seeds", "duration", "workers", "executor", "address", "scenarios"]),
    st.one_of(st.none(), st.booleans(), st.integers(-5, 20), st.floats(allow_nan=True),
              st.text(max_size=6), st.lists(st.integers(-2, 3), max_size=3)),
    max_size=3))
def test_fuzzed_overrides_validate_strictly_or_fail_in_one_line(updates):
    from mpcbench.errors import ConfigError
    from mpcbench.study import parse_study, with_overrides

    base = parse_study({"name": "f", "formulation": "tanks", "scenarios": ["sensing"]})
    try:
        study = with_overrides(base, updates)
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("command line: field '")
    else:  # what passed is of the declared type, not a lax cast of something else
        for key, value in updates.items():
            got = getattr(study, key)
            assert type(got) is type(value) or (key == "duration" and type(value) is int)
            assert got == value


def test_a_run_id_follows_the_network_files_content_not_its_path(tmp_path,
                                                                  two_pool_network):
    from mpcbench.preflight import prepare
    from mpcbench.study import expand, parse_study

    def run_id(network: Path) -> str:
        study = parse_study({"name": "n", "scenarios": ["none"], "seeds": 1, "duration": 3.0,
                             "formulation_options": {"network": str(network)}})
        return prepare(expand(study))[0].run_id

    moved = tmp_path / "elsewhere" / "same.toml"
    moved.parent.mkdir()
    moved.write_bytes(two_pool_network.read_bytes())
    edited = tmp_path / "edited.toml"
    edited.write_text(two_pool_network.read_text().replace("[3.0, 0.0]", "[4.0, 0.0]"))
    assert run_id(moved) == run_id(two_pool_network) != run_id(edited)


def test_the_cli_puts_the_callers_signal_handlers_back(tmp_path, capsys):
    def mine(signum, frame):
        raise AssertionError("not called")

    before = {sig: signal.signal(sig, mine) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert main(["report", str(tmp_path / "nothing")]) == 2
        assert signal.getsignal(signal.SIGINT) is mine
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
