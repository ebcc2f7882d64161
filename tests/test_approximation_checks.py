"""Backends that solve an approximation are checked on the NLP by default, and the report
says which backends those are and how their plans were checked."""

from __future__ import annotations

import pandas as pd
import pytest

from mpcbench import registry
from mpcbench.cli import main
from mpcbench.sections import approximation_section
from mpcbench.study import APPROXIMATION_CHECK_EVERY, expand, parse_study

STUDY = {
    "name": "s", "formulation": "canal", "scenarios": ["1S"], "seeds": 1, "duration": 3.0,
    "executor": "serial",
    "formulation_options": {"network": "1d", "settings": {"N": 5}},
    "solvers": [{"name": "casadi:ipopt"}, {"name": "sqp-rti:osqp"},
                {"name": "convex-qp:clarabel"}, {"name": "cgmres:single"}],
}


def _every(study: dict) -> dict[str, int]:
    return {run.solver: run.reference_every for run in expand(parse_study(study))}


def test_approximating_backends_declare_what_they_solve_and_exact_ones_do_not():
    for name in ("sqp-rti:osqp", "convex-qp:clarabel", "cgmres:single"):
        assert registry.approximation(name), name
    for name in ("casadi:ipopt", "sqp:osqp"):
        assert registry.approximation(name) == "", name
    assert registry.approximation("nosuchbackend:x") == ""  # named by the study's checks


def test_by_default_only_approximating_backends_are_checked_along_the_loop():
    every = _every(STUDY)
    assert every == {"casadi:ipopt": 0, "sqp-rti:osqp": APPROXIMATION_CHECK_EVERY,
                     "convex-qp:clarabel": APPROXIMATION_CHECK_EVERY,
                     "cgmres:single": APPROXIMATION_CHECK_EVERY}
    runs = expand(parse_study(STUDY))
    assert [r.reference is None for r in runs] == [True, False, False, False]


@pytest.mark.parametrize("value", [0, 7])
def test_a_study_that_sets_reference_every_sets_it_for_every_backend(value):
    assert set(_every({**STUDY, "reference_every": value}).values()) == {value}


def test_an_exact_backends_run_id_is_unchanged_by_the_default():
    """Runs that are not checked keep the configuration (and id) they had before."""
    plain = {r.solver: r.run_id for r in expand(parse_study(STUDY))}
    never = {r.solver: r.run_id for r in expand(parse_study({**STUDY, "reference_every": 0}))}
    assert plain["casadi:ipopt"] == never["casadi:ipopt"]
    assert plain["sqp-rti:osqp"] != never["sqp-rti:osqp"]


def test_the_section_names_each_approximating_backend_and_its_checks():
    block = pd.DataFrame({
        "solver": ["casadi:ipopt", "sqp-rti:osqp", "sqp-rti:osqp", "convex-qp:clarabel"],
        "solver_label": ["casadi:ipopt", "rti", "rti", "convex-qp:clarabel"],
        "opt_checks": [float("nan"), 3, 4, float("nan")]})
    text = approximation_section(block)
    assert "`rti` solves one convexified QP per step" in text and "7 of its applied" in text
    assert "`convex-qp:clarabel` solves a convex QP" in text and "not checked" in text
    assert "casadi:ipopt" not in text
    assert approximation_section(block[block["solver"] == "casadi:ipopt"]) == ""


def test_a_study_with_an_rti_backend_reports_its_true_nlp_cost_gap(tmp_path):
    import tomli_w

    study = {**STUDY, "solvers": STUDY["solvers"][:2]}
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(study))
    out = tmp_path / "res"
    assert main(["run", str(path), "-o", str(out), "-q", "--no-figures"]) == 0
    summary = pd.read_parquet(out / "summary.parquet").set_index("solver")
    assert summary.loc["sqp-rti:osqp", "opt_checks"] == 1  # step 0 of 3
    assert pd.isna(summary.loc["casadi:ipopt"].get("opt_checks", float("nan")))
    report = (out / "report.md").read_text()
    assert "`sqp-rti:osqp` solves one convexified QP per step" in report
    assert "1 of its applied plans were checked on the NLP" in report
