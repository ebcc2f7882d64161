"""The report on hand-built results folders: paired differences, rankings, chance measures,
calibration over θ, and old folders whose runs lack the newer measures."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from mpcbench.cli import main
from mpcbench.errors import ConfigError
from mpcbench.figures import calibration_figure
from mpcbench.report import check_consistent, comparable_options, tables_markdown, write_report
from mpcbench.results import ResultsStore
from mpcbench.sections import calibration_section

POOLS = [f"P{i}" for i in range(1, 8)]  # as many as the thesis' Table 5.1
STEPS = 6


def _trace(seed: int) -> pd.DataFrame:
    t = np.arange(STEPS, dtype=float)
    data = {"time": t, "solve_time": np.full(STEPS, 0.01), "fallback": np.zeros(STEPS, bool),
            "iterations": np.full(STEPS, 3), "stage_cost": np.ones(STEPS),
            "state_robot_x": np.sin(t + seed), "input_flow_in": np.full(STEPS, 0.01)}
    for i, name in enumerate(POOLS):
        data[f"true_level_{name}"] = 10.0 + 0.1 * i + 0.01 * t
        data[f"state_mean_{name}"] = 10.0 + 0.1 * i
        data[f"state_var_{name}"] = np.full(STEPS, 0.01)
    return pd.DataFrame(data)


def _metrics(solver_shift: float, seed: int, theta: float, new: bool) -> dict[str, float]:
    """Hand-chosen per-run measures: cost and violation grow by ``solver_shift``."""
    out = {"success_rate": 1.0, "failures": 0, "solve_time_p50": 0.01,
           "solve_time_p95": 0.01, "solve_time_max": 0.02, "iterations_p50": 3.0,
           "robot_travel": 4.0, "closed_loop_cost": 100.0 + 10 * seed + solver_shift,
           "mae_mean": 0.5 + 0.1 * seed}
    for i, name in enumerate(POOLS):
        out[f"violation_pct_{name}"] = 0.1 * i + 0.05 * seed + solver_shift
        out[f"mae_{name}"] = 0.5 + 0.1 * seed
        if new:
            out[f"predicted_violation_pct_{name}"] = 0.01 * i + 0.002 * seed
            out[f"exceedance_{name}"] = 0.001 * i
    if new:
        out.update(joint_violation_pct=1.0 + seed + solver_shift,
                   joint_satisfaction=theta + 0.02 * seed - 0.01 * solver_shift,
                   chance_margin_p50=0.1, chance_active_share=0.3,
                   assisted_steps=2 if solver_shift else 0,
                   assisted_time_share=0.25 if solver_shift else 0.0)
    return out


def write_runs(root, thetas=(0.8, 0.95), seeds=(0, 1), new=True, theta_in_options=True,
               solvers=(("casadi:ipopt", 0.0), ("sqp:osqp", 1.0)),
               network="1d", formulation="canal") -> ResultsStore:
    """Runs of two backends on 1S, per seed and θ; ``sqp:osqp`` costs 1 more on every seed.

    ``network=None`` leaves the option out (a formulation without networks)."""
    store = ResultsStore(root)
    state_names = ["robot_x"] + [f"mean_{p}" for p in POOLS] + [f"var_{p}" for p in POOLS]
    for theta in thetas:
        for label, shift in solvers:
            for seed in seeds:
                options = {"settings": {"N": 8, **({"theta": theta} if theta_in_options else {})}}
                if network is not None:
                    options["network"] = network
                config = {"formulation": formulation, "formulation_options": options,
                          "scenario": "1S", "solver": label, "solver_label": label,
                          "solver_options": {}, "seed": seed, "duration": float(STEPS)}
                meta = {"config": config, "metrics": _metrics(shift, seed, theta, new),
                        "problem": {"settings": {"N": 8, "theta": theta, "regime": "binding"},
                                    "dimension": 1},
                        "state_names": state_names, "input_names": ["robot_x"],
                        "state_groups": {"robot_position": [0],
                                         "level_mean": list(range(1, 8)),
                                         "level_variance": list(range(8, 15))},
                        "output_names": POOLS, "reference": [10.0] * 7, "upper": [11.0] * 7,
                        "sampling_time": 1.0, "provenance": {"packages": {"x": "1"}}}
                rid = f"1S__{label.replace(':', '-')}__seed{seed}__t{theta}__{network}"
                store.write(rid, _trace(seed), meta)
    return store


def test_report_has_the_new_sections_per_theta_and_the_calibration_figure(tmp_path):
    write_runs(tmp_path)
    text = write_report(tmp_path)
    for title in ("Mean constraint violations [%] per pool",
                  "Mean predicted violation probability [%] per pool",
                  "Mean exceedance above the limit per pool",
                  "Chance constraint per scenario", "Paired differences against `casadi:ipopt`",
                  "Ranking (lower is better)", "Calibration of the chance constraint"):
        assert title in text, title
    assert "## Network `1d` (6 s runs, regime `binding`, θ = 0.8)" in text
    assert "## Network `1d` (6 s runs, regime `binding`, θ = 0.95)" in text
    # sqp:osqp costs exactly 1 more on every seed: mean 1, significant
    assert "| 1S | sqp:osqp | 2 | +1.000* | +1.000* |" in text
    assert "`sqp:osqp` in 1S: worst-pool violation [%] (+1.000)" in text
    assert "closed-loop cost (+1.000)" in text
    # the cost ranking: ipopt first, sqp second (significantly worse)
    assert "| 1S | 1. casadi:ipopt (105.000) | 1. casadi:ipopt (0.625) |" in text
    assert "| 1S | 2. sqp:osqp (106.000) | 2. sqp:osqp (1.625) |" in text
    # calibration: per (backend, scenario, θ), satisfaction θ + 0.01 ± and θ − 0.01 + 0.01
    assert "| casadi:ipopt | 1S | 0.8 | 2 | 0.810 (0.800–0.820) | +0.010 |" in text
    assert "| sqp:osqp | 1S | 0.95 | 2 | 0.950 (0.940–0.960) |" in text
    assert "No point breaks the promise" in text and "0 of 4 points deliver more" in text
    assert "Mean delivered − θ per backend (its conservatism): `casadi:ipopt` +0.010" in text
    # the thesis comparison names both measures, ours beside theirs
    assert "| 1S | casadi:ipopt | predicted |" in text and "| 1S | thesis (C/GMRES) |" in text
    assert "share of samples" in text and "evidently the mean predicted violation" in text
    # assisted steps: summed over the two seeds; the time share averaged
    assert "assisted_steps" in text and "| sqp:osqp | 1S | 2 | 1.000 | 0 | 4 | 0.250 |" in text
    assert (tmp_path / "figures" / "calibration.png").stat().st_size > 0
    assert "figures/calibration.png" in text
    assert "Runs of θ = 0.95" in text  # per-run figures show one θ


def test_identical_backends_are_declared_indistinguishable(tmp_path):
    store = write_runs(tmp_path, thetas=(0.8,), solvers=(("casadi:ipopt", 0.0), ("b", 0.0)))
    text = tables_markdown(store)
    assert "No difference is significant: at 2 pairs of seeds the backends cannot be told " \
           "apart from `casadi:ipopt`" in text
    assert "| 1S | 1. b (105.000) | 1. b (0.625) |" in text  # tied: both rank 1
    assert "| 1S | 1. casadi:ipopt (105.000) | 1. casadi:ipopt (0.625) |" in text
    assert "Calibration" not in text  # one θ only


def test_reference_option_and_unknown_reference(tmp_path, capsys):
    write_runs(tmp_path, thetas=(0.8,))
    assert main(["report", str(tmp_path), "--no-figures", "--reference", "sqp:osqp"]) == 0
    out = capsys.readouterr().out
    assert "Paired differences against `sqp:osqp`" in out
    assert "| 1S | casadi:ipopt | 2 | -1.000* |" in out
    assert main(["report", str(tmp_path), "--no-figures", "--reference", "warp:drive"]) == 2
    assert "warp:drive" in capsys.readouterr().err


def test_one_run_per_backend_gives_n_a(tmp_path):
    store = write_runs(tmp_path, thetas=(0.8,), seeds=(0,))
    text = tables_markdown(store)
    assert "| 1S | sqp:osqp | 1 | +1.000 [n/a] | +1.000 [n/a] |" in text
    assert "No interval: the backends share fewer than 2 seeds with `casadi:ipopt`" in text


def test_backends_without_common_seeds_give_n_a(tmp_path):
    store = write_runs(tmp_path, thetas=(0.8,))
    for rid in store.run_ids():  # ipopt keeps seed 1 only, sqp seed 0 only
        if ("ipopt" in rid and "seed0" in rid) or ("osqp" in rid and "seed1" in rid):
            store.path(rid).unlink()
    text = tables_markdown(store)
    assert "| 1S | sqp:osqp | 0 | n/a | n/a |" in text


def test_old_runs_without_the_new_measures_still_report(tmp_path):
    write_runs(tmp_path, thetas=(0.8,), new=False, theta_in_options=False)
    text = write_report(tmp_path)
    assert "Mean constraint violations [%] per pool" in text and "Mean MAE per pool" in text
    assert "which these runs do not record" in text
    for absent in ("Mean predicted violation probability", "exceedance above", "Chance constraint",
                   "joint violation", "assisted_steps", "Calibration", "| predicted |"):
        assert absent not in text, absent
    assert "Paired differences" in text and "worst-pool violation [%]" in text
    assert "| 1S | sqp:osqp | 2 | +1.000* | 0 | +1.000* |" in text  # worst, MAE, cost
    assert "| 1S | casadi:ipopt | share of samples |" in text
    assert not (tmp_path / "figures" / "calibration.png").exists()


def test_theta_from_the_stored_settings_when_the_options_lack_it(tmp_path):
    write_runs(tmp_path, theta_in_options=False)
    text = tables_markdown(ResultsStore(tmp_path), reference="casadi:ipopt")
    assert "θ = 0.8)" in text and "θ = 0.95)" in text
    assert "| casadi:ipopt | 1S | 0.95 | 2 | 0.960 (0.950–0.970) | +0.010 |" in text


def test_calibration_figure_reads_theta_from_the_options_and_needs_two(tmp_path):
    store = write_runs(tmp_path)
    summary = store.summary()
    assert calibration_figure(summary, tmp_path).name == "calibration.png"
    one = summary[summary["formulation_options"].map(
        lambda s: json.loads(s)["settings"]["theta"] == 0.8)]
    assert calibration_figure(one, tmp_path / "none") is None
    assert calibration_figure(summary.drop(columns="joint_satisfaction"), tmp_path) is None


def test_runs_that_differ_only_in_theta_share_a_folder(tmp_path):
    check_consistent(write_runs(tmp_path / "a"))  # no error
    store = write_runs(tmp_path / "b", thetas=(0.8,))
    meta = store.meta(store.run_ids()[0])
    meta["config"]["formulation_options"]["settings"]["N"] = 9
    store.write("other", _trace(0), meta)
    with pytest.raises(ConfigError, match="formulation_options"):
        check_consistent(store)


@pytest.mark.parametrize(("options", "expected"), [
    ({"network": "1d", "settings": {"theta": 0.9, "N": 8}}, {"network": "1d",
                                                              "settings": {"N": 8}}),
    ({"network": "1d", "settings": {"theta": 0.9}}, {"network": "1d"}),
    ({"network": "1d"}, {"network": "1d"}),
    (None, None),
])
def test_comparable_options_drop_only_theta(options, expected):
    assert comparable_options(options) == expected


def test_calibration_verdict_names_broken_promises_and_skips_single_runs():
    rows = [("A", 0.9, [0.80, 0.82, 0.81]), ("A", 0.5, [0.90, 0.95, 0.92]),
            ("B", 0.9, [0.95]), ("B", 0.5, [0.55, 0.45])]
    block = pd.DataFrame([{"solver_label": s, "scenario": "1S", "theta": t, "seed": i,
                           "joint_satisfaction": v}
                          for s, t, vals in rows for i, v in enumerate(vals)])
    text = calibration_section(block)
    assert "Points that break the promise (interval below θ): `A` 1S θ = 0.9." in text
    assert "1 of 4 points deliver more than promised" in text  # A at 0.5
    assert "(points of a single run are not judged)" in text
    assert "`A` +0.167, `B` +0.025" in text  # means of (-0.09, +0.423) and (+0.05, 0)
    assert calibration_section(block[block["theta"] == 0.9]) == ""  # one θ: no section


def test_one_calibration_figure_per_network(tmp_path):
    write_runs(tmp_path, solvers=(("casadi:ipopt", 0.0),))
    write_runs(tmp_path, solvers=(("casadi:ipopt", 0.0),), network="2d")
    text = write_report(tmp_path)
    assert "## Network `2d`: calibration" in text and "## Network `1d`: calibration" in text
    for name in ("calibration_1d.png", "calibration_2d.png"):
        assert (tmp_path / "figures" / name).exists() and f"figures/{name}" in text


def test_summary_of_runs_with_optimality_checks_keeps_the_reference_solver(tmp_path):
    """``reference_every`` stores the reference as ``[name, options]``: a JSON text cell."""
    store = write_runs(tmp_path, thetas=(0.8,), seeds=(0,))
    for rid in store.run_ids():
        meta = store.meta(rid)
        meta["config"].update(reference_every=100,
                              reference=["casadi:ipopt", {"tol": 1e-9, "max_iter": 500}])
        store.write(rid, store.trace(rid), meta)
    df = store.write_summary()
    saved = pd.read_parquet(tmp_path / "summary.parquet")
    assert json.loads(saved["reference"].iloc[0]) == ["casadi:ipopt",
                                                      {"max_iter": 500, "tol": 1e-9}]
    assert len(saved) == len(df) == 2


def test_figures_of_runs_on_two_networks_do_not_overwrite_each_other(tmp_path):
    write_runs(tmp_path, thetas=(0.8,), seeds=(0,), network="1d")
    write_runs(tmp_path, thetas=(0.8,), seeds=(0,), network="2d")
    write_report(tmp_path, allow_mixed=True)
    names = {p.name for p in (tmp_path / "figures").glob("run_*.png")}
    assert {"run_1d_1S_casadi-ipopt_seed0.png", "run_2d_1S_casadi-ipopt_seed0.png"} <= names


@pytest.mark.parametrize("network, title", [("1d", "Thesis Table 5.1"), ("2d", "Thesis Table 5.2")])
def test_published_tables_come_from_the_formulation(tmp_path, network, title):
    write_runs(tmp_path, thetas=(0.8,), network=network)
    text = tables_markdown(ResultsStore(tmp_path))
    assert f"{title} (C/GMRES, 50 runs) beside ours" in text
    assert f"{title} (C/GMRES, 50 runs):" in text  # the MAE table


def test_a_formulation_without_published_tables_gets_none(tmp_path):
    """Runs of the tanks on a scenario the thesis' tables also name: no thesis table."""
    write_runs(tmp_path, thetas=(0.8,), network=None, formulation="tanks")
    text = tables_markdown(ResultsStore(tmp_path))
    assert "Mean MAE per tank" in text and "Thesis" not in text and "thesis" not in text


class Greenhouse:
    """A formulation of this test only: its report must speak of zones and temperatures."""

    name = "greenhouse"

    def __init__(self, settings=None):
        self.settings = settings

    @classmethod
    def scenarios(cls):
        return {"1S": "one robot"}

    def presentation(self):
        from mpcbench.presentation import Presentation

        return Presentation(case_word="Greenhouse", output_word="zone",
                            quantity="temperature", unit="°C")


CANAL_WORDS = ("pool", "Pool", "level", "Network", "network", "gate", "canal", "Thesis")


def test_a_non_canal_formulation_is_reported_in_its_own_words(tmp_path, monkeypatch):
    from mpcbench import registry

    registry.register("greenhouse", Greenhouse, registry.FORMULATIONS)
    try:
        write_runs(tmp_path, network=None, formulation="greenhouse")
        text = write_report(tmp_path, figures=False)
    finally:
        registry.unregister("greenhouse", registry.FORMULATIONS)
    assert "## Greenhouse `greenhouse` (6 s runs" in text
    assert "Mean MAE per zone" in text and "true temperature" in text
    assert "max(0, temperature − limit), in °C" in text
    assert "worst-zone violation [%]" in text and "every zone within its limit" in text
    assert "| solver | scenario | runs | P1 |" in text  # columns named by the outputs
    found = [w for w in CANAL_WORDS if w in text]
    assert not found, found
