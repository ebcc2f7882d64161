"""Every shipped study file is valid and names installed solvers and known scenarios."""

from __future__ import annotations

from pathlib import Path

import pytest

from mpcbench import registry
from mpcbench.study import builtin_study, expand, load_study

STUDIES = sorted((Path(__file__).resolve().parents[1] / "studies").glob("*.toml"))


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_shipped_study_is_valid(path):
    study = load_study(path)
    runs = expand(study)
    assert len(runs) == len(study.scenarios) * len(study.solvers) * len(study.seed_list)
    form = registry.formulation(study.formulation, **study.formulation_options)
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


def test_studies_quick_is_the_builtin_default():
    root = Path(__file__).resolve().parents[1]
    assert (root / "studies" / "quick.toml").read_text() == (
        root / "mpcbench" / "data" / "quick.toml").read_text()
