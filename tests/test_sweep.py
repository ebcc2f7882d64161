"""A study's ``sweep`` of formulation settings: expansion and validation."""

from __future__ import annotations

import pytest
import tomllib

from mpcbench.errors import ConfigError
from mpcbench.study import expand, parse_study

BASE = {"name": "s", "scenarios": ["1S", "none"], "seeds": 2,
        "formulation_options": {"network": "1d", "settings": {"N": 8}}}


def test_one_swept_setting_gives_one_run_set_per_value():
    study = parse_study({**BASE, "sweep": {"theta": [0.5, 0.9]}})
    runs = expand(study)
    assert len(runs) == 2 * 2 * 2  # values x scenarios x seeds (one solver)
    for theta in (0.5, 0.9):
        mine = [r for r in runs if r.formulation_options["settings"]["theta"] == theta]
        assert len(mine) == 4
        assert all(r.formulation_options == {"network": "1d",
                                             "settings": {"N": 8, "theta": theta}}
                   for r in mine)
    assert len({r.run_id for r in runs}) == len(runs)
    assert BASE["formulation_options"]["settings"] == {"N": 8}  # the study is not mutated


def test_several_swept_settings_give_their_product():
    study = parse_study({**BASE, "seeds": 1,
                         "sweep": {"theta": [0.5, 0.9, 0.99], "chance_form": ["joint", "lifted"]}})
    runs = expand(study)
    combos = {(r.formulation_options["settings"]["theta"],
               r.formulation_options["settings"]["chance_form"]) for r in runs}
    assert len(runs) == 3 * 2 * 2 and len(combos) == 6


def test_no_sweep_leaves_the_options_as_they_are():
    runs = expand(parse_study(BASE))
    assert len(runs) == 4 and all(r.formulation_options == BASE["formulation_options"]
                                  for r in runs)


def test_a_sweep_creates_the_settings_table_when_the_study_has_none():
    study = parse_study({**BASE, "formulation_options": {"network": "1d"},
                         "sweep": {"theta": [0.7]}})
    assert expand(study)[0].formulation_options == {"network": "1d", "settings": {"theta": 0.7}}


@pytest.mark.parametrize(("sweep", "words"), [
    ({"theta": []}, "at least one value"),
    ({"theta": [0.5, 0.5]}, "distinct"),
    ({"theta": [0.5, float("nan")]}, "finite"),
    ({"theta": [0.5, float("inf")]}, "finite"),
    ({"theta": [True, 0.5]}, "finite number or a string"),
    ({"theta": [[0.5]]}, "finite number or a string"),
    ({"theta": 0.5}, "list"),
    ({"N": [8, 10]}, "also set in formulation_options.settings"),
])
def test_bad_sweeps_are_one_line_errors_naming_the_field(sweep, words):
    with pytest.raises(ConfigError) as info:
        parse_study({**BASE, "sweep": sweep})
    msg = str(info.value)
    assert "\n" not in msg and "sweep" in msg and words in msg


def test_a_sweep_of_any_setting_reports_one_section_per_value_and_exits_0(tmp_path):
    """Runs that differ in a swept setting share a folder; the report groups them."""
    from mpcbench.cli import main

    study = tmp_path / "s.toml"
    study.write_text(
        'name = "s"\nformulation = "canal"\nscenarios = ["1S"]\nseeds = 1\n'
        'duration = 4.0\nexecutor = "serial"\n'
        '[formulation_options]\nnetwork = "1d"\nsettings = { N = 5, regime = "calm" }\n'
        '[sweep]\nq_v = [1e-4, 1e-2]\n[[solvers]]\nname = "sqp-rti:osqp"\n')
    out = tmp_path / "out"
    assert main(["run", str(study), "-o", str(out), "-q", "--no-figures"]) == 0
    text = (out / "report.md").read_text()
    headers = [line for line in text.splitlines() if line.startswith("## Network")]
    assert len(headers) == 2, headers
    assert any("q_v = 0.0001" in h for h in headers) and any("q_v = 0.01" in h for h in headers)
    assert expand(parse_study(tomllib.loads(study.read_text())))[0].config["sweep"] == ["q_v"]


def test_runs_outside_a_sweep_keep_their_run_ids():
    """Only a study with a ``[sweep]`` records it, so existing results stay resumable."""
    run = expand(parse_study(BASE))[0]
    assert "sweep" not in run.config
