"""Every shipped study file is valid and names installed solvers and known scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mpcbench import registry
from mpcbench.study import builtin_study, expand, load_study

STUDIES = sorted((Path(__file__).resolve().parents[1] / "studies").glob("*.toml"))


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_shipped_study_is_valid(path):
    study = load_study(path)
    runs = expand(study)
    points = study.sweep_points()
    assert len(runs) == len(points) * len(study.scenarios) * len(study.solvers) * len(
        study.seed_list)
    distinct = {json.dumps(r.formulation_options, sort_keys=True): r.formulation_options
                for r in runs}
    assert len(distinct) == len(points)
    for options in distinct.values():  # every swept value is a valid setting
        form = registry.formulation(study.formulation, **options)
        for scenario in study.scenarios:
            assert scenario in form.scenarios()
    for solver in study.solvers:
        assert registry.solver(solver.name).name == solver.name


def test_tables_studies_match_the_thesis():
    t51 = load_study(STUDIES[0].parent / "table_5_1.toml")
    t52 = load_study(STUDIES[0].parent / "table_5_2.toml")
    assert t51.scenarios == ["none", "1S", "2S", "1SA", "2SA"] and t51.seed_list == list(range(50))
    assert t52.scenarios == ["none", "1S", "1SA", "2SA"] and t52.duration == 2000.0


def test_builtin_quick_study():
    quick = builtin_study("quick")
    assert quick.formulation_options["network"] == "1d" and len(expand(quick)) == 10


def test_calibration_study_sweeps_theta_for_the_chance_constraint_backends():
    study = load_study(STUDIES[0].parent / "calibration.toml")
    assert study.sweep == {"theta": [0.5, 0.7, 0.8, 0.9, 0.95, 0.99]}
    thetas = {r.formulation_options["settings"]["theta"] for r in expand(study)}
    assert thetas == {0.5, 0.7, 0.8, 0.9, 0.95, 0.99}
    assert study.scenarios == ["1S"] and len(study.seed_list) >= 5
    names = {s.name for s in study.solvers}
    assert names == {"casadi:ipopt", "casadi:fatrop", "sqp:osqp", "sqp-rti:osqp",
                     "sqp-rti:clarabel", "sqp-rti:hpipm", "cgmres:single-pure"}
    assert len(expand(study)) == 6 * len(study.seed_list) * len(names)


def test_the_solver_comparison_configuration_runs_and_reports_on_a_tiny_case(tmp_path):
    """The shipped comparison (optimality checks along the loop, open-loop section) with
    one seed of a few steps, a short horizon and two of its backends: the study and its
    report finish, and the report carries the optimality columns."""
    import tomli_w
    import tomllib

    from mpcbench.cli import main

    config = tomllib.loads((STUDIES[0].parent / "solver_comparison.toml").read_text())
    config.update(seeds=1, duration=4.0, reference_every=2, executor="serial",
                  scenarios=config["scenarios"][:1],
                  solvers=[s for s in config["solvers"]
                           if s["name"] in ("casadi:ipopt", "sqp-rti:osqp")])
    config["formulation_options"]["settings"]["N"] = 6
    path = tmp_path / "comparison.toml"
    path.write_text(tomli_w.dumps(config))
    out = tmp_path / "res"
    assert main(["run", str(path), "-o", str(out), "-q", "--no-figures"]) == 0
    assert main(["report", str(out), "--no-figures"]) == 0
    report = (out / "report.md").read_text()
    assert "sqp-rti:osqp" in report and "gap" in report.lower()



def test_a_relative_file_in_a_study_is_found_beside_the_study(tmp_path, monkeypatch):
    import tomli_w

    folder = tmp_path / "project"
    folder.mkdir()
    network = {"name": "n", "dimension": 1, "robot_starts": [[0.0, 0.0]],
               "pools": [{"name": "A", "position": [0.0, 0.0]}],
               "gates": [{"name": "in", "from": "outside", "to": "A"}]}
    (folder / "net.toml").write_text(tomli_w.dumps(network))
    (folder / "s.toml").write_text(
        'name = "s"\nformulation = "canal"\nscenarios = ["1S"]\n'
        '[formulation_options]\nnetwork = "net.toml"\nsettings = { N = 6 }\n'
        '[[solvers]]\nname = "casadi:ipopt"\n')
    (folder / "p.toml").write_text(
        'name = "p"\nformulation = "canal"\nscenarios = ["1S"]\n'
        '[formulation_options]\nnetwork = "1d"\n[[solvers]]\nname = "casadi:ipopt"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    study = load_study(Path("..") / "project" / "s.toml")
    beside = str((folder / "net.toml").resolve())
    assert study.formulation_options["network"] == beside
    assert {r.formulation_options["network"] for r in expand(study)} == {beside}
    assert load_study(folder / "p.toml").formulation_options["network"] == "1d"  # a preset


def test_a_study_run_from_another_directory_uses_the_network_beside_it(tmp_path, monkeypatch):
    """``mpcbench run ../project/s.toml`` from elsewhere runs on ``project/nets/net.toml``,
    though the current directory holds a (broken) file of that relative name, and a
    relative ``.toml`` that is not beside the study is reported by its path there."""
    import tomli_w

    from mpcbench.cli import main
    from mpcbench.errors import ConfigError
    from mpcbench.results import ResultsStore

    folder = tmp_path / "project"
    (folder / "nets").mkdir(parents=True)
    network = {"name": "n", "units": "si", "dimension": 1, "robot_starts": [[0.0, 0.0]],
               "pools": [{"name": "A", "position": [0.0, 0.0], "offtake": 0.001}],
               "gates": [{"name": "in", "from": "outside", "to": "A"}]}
    (folder / "nets" / "net.toml").write_text(tomli_w.dumps(network))
    study = ('name = "s"\nformulation = "canal"\nscenarios = ["1S"]\nseeds = 1\n'
             'duration = 3.0\nexecutor = "serial"\n[formulation_options]\n'
             'network = "{}"\nsettings = {{ N = 6 }}\n[[solvers]]\nname = "sqp-rti:osqp"\n')
    (folder / "s.toml").write_text(study.format("nets/net.toml"))
    (folder / "missing.toml").write_text(study.format("nets/other.toml"))
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "nets").mkdir(parents=True)
    (elsewhere / "nets" / "net.toml").write_text("this is not a network")
    (elsewhere / "nets" / "other.toml").write_text(tomli_w.dumps(network))
    monkeypatch.chdir(elsewhere)
    out = tmp_path / "res"
    assert main(["run", str(Path("..") / "project" / "s.toml"), "-o", str(out), "-q",
                 "--no-figures"]) == 0
    store = ResultsStore(out)
    (run_id,) = store.run_ids()
    meta = store.meta(run_id)
    assert meta["config"]["formulation_options"]["network"] == str(
        (folder / "nets" / "net.toml").resolve())
    assert meta["problem"]["units"] == "si"
    assert load_study(Path("..") / "project" / "missing.toml").formulation_options[
        "network"] == str((folder / "nets" / "other.toml").resolve())
    with pytest.raises(ConfigError, match="other.toml"):
        registry.formulation("canal", network=str(folder / "nets" / "other.toml"))
