"""The CLI end to end on a tiny study, and malformed study files."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from mpcbench.cli import main
from mpcbench.results import ResultsStore

TINY = """
name = "tiny"
formulation = "canal"
scenarios = ["1S", "none"]
seeds = 2
duration = 4.0
executor = "serial"
[formulation_options]
network = "1d"
settings = { N = 8 }
[[solvers]]
name = "casadi:ipopt"
"""


def test_run_writes_results_report_and_prints_table(tmp_path, capsys):
    study = tmp_path / "tiny.toml"
    study.write_text(TINY)
    out = tmp_path / "res"
    assert main(["run", str(study), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Mean constraint violations [%] per pool" in printed
    assert "| casadi:ipopt | none | 2 |" in printed
    assert all(col in printed for col in ("fallback_longest", "setup_s", "first_solve_ms"))
    store = ResultsStore(out)
    assert len(store.run_ids()) == 4
    trace = store.trace(store.run_ids()[0])
    assert len(trace) == 4 and "solve_time" in trace
    assert (out / "report.md").read_text().startswith("# mpcbench report")
    assert list((out / "figures").glob("*.png"))
    # re-running skips the finished runs: files are untouched
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    assert main(["run", str(study), "-o", str(out), "-q", "--no-figures"]) == 0
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == mtimes
    quiet = capsys.readouterr()  # -q: nothing but the paths of what was written
    assert quiet.out == "" and quiet.err.strip().splitlines() == [
        f"results: {out / 'runs'}  report: {out / 'report.md'}"]
    assert main(["report", str(out), "--no-figures", "-q"]) == 0
    quiet = capsys.readouterr()
    assert quiet.out == "" and quiet.err.strip() == f"report: {out / 'report.md'}"


@pytest.mark.parametrize("formulation, scenario", [("tanks", "sensing"), ("field", "1drone")])
def test_report_figures_for_the_sensed_process_families(tmp_path, formulation, scenario):
    """The figures find true outputs and estimates by column kind and state group,
    not by the canal's column names (the field report used to stop with a KeyError)."""
    study = tmp_path / "s.toml"
    study.write_text(textwrap.dedent(f"""
        name = "s"
        formulation = "{formulation}"
        scenarios = ["{scenario}"]
        seeds = 2
        duration = 3.0
        executor = "serial"
        [[solvers]]
        name = "sqp-rti:osqp"
    """))
    out = tmp_path / "res"
    assert main(["run", str(study), "-o", str(out), "-q"]) == 0
    report = (out / "report.md").read_text()
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert any(n.startswith("run_") for n in pngs) and any(n.startswith("envelope_") for n in pngs)
    assert all(f"figures/{n}" in report for n in pngs)
    # the drones fly in 2D over the field's cells: their paths are drawn on its map
    assert any(n.startswith("paths_") for n in pngs) == (formulation == "field")


def test_report_command(tmp_path, capsys):
    study = tmp_path / "tiny.toml"
    study.write_text(TINY.replace('["1S", "none"]', '["none"]').replace("seeds = 2",
                                                                         "seeds = 1"))
    out = tmp_path / "res"
    assert main(["run", str(study), "-o", str(out), "-q", "--no-figures"]) == 0
    capsys.readouterr()
    assert main(["report", str(out), "--no-figures"]) == 0
    assert "Thesis Table 5.1" in capsys.readouterr().out
    assert main(["report", str(tmp_path / "nothing")]) == 2


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("name = 'x'\nscenarios = []", "scenarios"),
        ("name = 'x'\nscenarios = ['1S']\nseeds = 0", "seeds"),
        ("name = 'x'\nscenarios = ['1S']\nexecutor = 'gpu'", "executor"),
        ("name = 'x'\nscenarios = ['1S']\nduration = -5", "duration"),
        ("name = 'x'\nscenarios = ['1S']\nsolverz = []", "solverz"),
        ("name = 'x'\nscenarios = ['1S']\n[[solvers]]\noptions = {}", "solvers.0.name"),
        ("scenarios = ['1S']", "name"),
        ("name = 'x\n", "not valid TOML"),
        ("name = 'x'\nscenarios = ['1S']\n[[solvers]]\nname = 'warp:drive'", "warp"),
        ("name = 'x'\nscenarios = ['9Z']\nduration = 2.0", "9Z"),
        ("name = 'x'\nscenarios = ['1S']\n[formulation_options]\nnetwork = 'mars'", "mars"),
    ],
)
def test_malformed_study_files_give_one_line_and_exit_2(tmp_path, capsys, text, field):
    study = tmp_path / "bad.toml"
    study.write_text(text)
    code = main(["run", str(study), "-o", str(tmp_path / "o"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1].startswith("mpcbench: error:") and field in err[-1]
    assert not any("Traceback" in line for line in err)


def test_missing_study_file_and_no_traceback_from_the_console_script(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mpcbench.cli", "run",
                           str(tmp_path / "nope.toml")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "does not exist" in proc.stderr and "Traceback" not in proc.stderr


def test_list_shows_scenarios_and_solvers(capsys, monkeypatch, tmp_path):
    from mpcbench import smoke

    # the smoke checks themselves are tested in test_smoke.py; here every backend passes
    monkeypatch.setattr(smoke, "check", lambda name: smoke.Verdict(True))
    monkeypatch.setattr(smoke, "cache_path", lambda: tmp_path / "smoke.json")
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "scenario 1SA" in out and "casadi:ipopt" in out and "available" in out
    assert textwrap.dedent(out).count("networks") >= 1


def test_report_refuses_to_merge_different_configurations(tmp_path, capsys):
    study = tmp_path / "tiny.toml"
    study.write_text(TINY.replace('["1S", "none"]', '["none"]').replace("seeds = 2",
                                                                         "seeds = 1"))
    out = tmp_path / "res"
    assert main(["run", str(study), "-o", str(out), "-q", "--no-figures"]) == 0
    assert main(["run", str(study), "-o", str(out), "-q", "--no-figures",
                 "--duration", "3"]) == 2  # the report after the run refuses
    err = capsys.readouterr().err
    assert "differ in duration" in err and "--allow-mixed" in err
    assert main(["report", str(out), "--no-figures", "--allow-mixed"]) == 0


def test_user_network_file_from_the_command_line(tmp_path, capsys, two_pool_network):
    net = two_pool_network
    study = tmp_path / "tiny.toml"
    study.write_text(TINY.replace('["1S", "none"]', '["1S"]').replace("seeds = 2", "seeds = 1"))
    out = tmp_path / "res"
    assert main(["run", str(study), "--network", str(net), "-o", str(out), "-q",
                 "--no-figures"]) == 0
    trace = ResultsStore(out).trace(ResultsStore(out).run_ids()[0])
    assert {"true_level_A", "true_level_B"} <= set(trace.columns)
    bad = tmp_path / "bad.toml"
    bad.write_text(net.read_text().replace('to = "B"', 'to = "C"'))
    assert main(["run", str(study), "--network", str(bad), "-o", str(out), "-q"]) == 2
    assert "unknown pool 'C'" in capsys.readouterr().err


def test_solver_and_option_overrides_replace_the_studys_backends(tmp_path, capsys):
    study = tmp_path / "tiny.toml"
    study.write_text(TINY)
    out = tmp_path / "res"
    assert main(["run", str(study), "-o", str(out), "-q", "--no-figures", "--seeds", "1",
                 "--solver", "casadi:fatrop", "--option", "casadi:fatrop.max_iter=40"]) == 0
    store = ResultsStore(out)
    metas = [store.meta(r)["config"] for r in store.run_ids()]
    assert len(metas) == 2
    assert {m["solver"] for m in metas} == {"casadi:fatrop"}
    assert all(m["solver_options"] == {"max_iter": 40} for m in metas)
    # an option for a backend that is not in the run is refused before any work
    assert main(["run", str(study), "-o", str(tmp_path / "r2"), "-q",
                 "--option", "casadi:fatrop.max_iter=40"]) == 2
    assert "SOLVER one of casadi:ipopt" in capsys.readouterr().err
    assert not (tmp_path / "r2").exists()
