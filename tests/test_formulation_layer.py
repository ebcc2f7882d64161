"""The formulation families stand on one shared chapter-3 layer, with one time step."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from mpcbench import registry
from mpcbench.errors import ConfigError, FormulationError
from mpcbench.formulations.sensing import Scenario, SensingEstimator, SensingPlant, SensingSettings

ROOT = Path(__file__).resolve().parents[1] / "formulations"
FAMILIES = ("canal", "tanks", "field")
SHARED = "sensing"
#: one scenario with robots per family
SCENARIO = {"canal": "1S", "tanks": "sensing", "field": "1drone"}


def _imported_packages(folder: Path) -> set[str]:
    """The ``formulations.<package>`` names that the modules under ``folder`` import."""
    found: set[str] = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            found |= {n.split(".")[1] for n in names if n.startswith("formulations.")}
    return found


def test_the_shared_layer_imports_no_family_and_no_family_a_sibling():
    assert _imported_packages(ROOT / SHARED) <= {SHARED}
    for family in FAMILIES:
        assert _imported_packages(ROOT / family) <= {SHARED, family}, family
    assert {p.name for p in ROOT.iterdir() if p.suffix == ".py"} == {"__init__.py"}


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_is_built_by_the_shared_layer(family):
    form = registry.formulation(family, settings={"N": 5})
    assert isinstance(form.settings, SensingSettings)
    assert all(isinstance(s, Scenario) for s in form.SCENARIOS.values())
    problem = form.build(SCENARIO[family])
    assert isinstance(problem.plant, SensingPlant)
    assert isinstance(problem.estimator, SensingEstimator)
    cc = problem.ocp.chance_constraint
    # the chance constraint names groups the OCP has, one state per limit
    for group in (cc.mean_group, cc.variance_group):
        assert len(problem.ocp.state_groups[group]) == len(cc.upper)


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("settings, word", [
    ({"b_sigma": 0.1}, "b_sigma"), ({"gamma": -1.0}, "gamma"), ({"variance0": 0.0}, "variance0"),
    ({"disturbance_variance": -1e-3}, "disturbance_variance"), ({"alpha": 1.5}, "alpha"),
])
def test_every_family_checks_the_shared_settings_alike(family, settings, word):
    with pytest.raises(ConfigError) as err:
        registry.formulation(family, settings=settings)
    message = str(err.value)
    assert message.startswith(f"{family} setting '{word}'") and "\n" not in message


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_refuses_an_unstable_variance_step_alike(family):
    with pytest.raises(FormulationError, match=r"unstable for explicit Euler.*dt = 3.0 s"):
        registry.formulation(family, settings={"dt": 3.0}).build(SCENARIO[family])


def test_sampling_time_must_be_the_shooting_interval():
    problem = registry.formulation("tanks", settings={"N": 5}).build("sensing")
    assert problem.sampling_time == problem.ocp.dt == 1.0
    with pytest.raises(FormulationError) as err:
        dataclasses.replace(problem, sampling_time=0.5)
    message = str(err.value)
    assert "sampling time 0.5 s" in message and "horizon/N = 1.0 s" in message
    assert "\n" not in message


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_the_estimator_steps_mean_and_variance_over_the_one_dt_it_is_given(dt):
    """One update over ``dt``: the variance by the Euler step (4.12) over ``dt`` by hand,
    the mean by ``dt`` times the drift and the gain (3.4) over ``dt``."""
    problem = registry.formulation("tanks", settings={"N": 5}).build("sensing")
    plant, est, s = problem.plant, problem.estimator, problem.info["settings"]
    plant.reset(np.random.default_rng(0))
    x = est.reset(plant)
    u = np.array([0.5, 0.02, 0.03])
    plant.step(u, dt, np.random.default_rng(1))
    got = est.update(u, plant, dt)
    robot, mean, var = x[0], x[1:3], x[3:5]
    want_var = []
    for v, point in zip(var, (s["position1"], s["position2"]), strict=True):
        d2 = (robot - point) ** 2
        P = 1 / (1 + (s["potential_saturation"] * math.tanh(
            d2 / s["R"] ** 2 / s["potential_saturation"])) ** 2)  # (4.15)
        ssgn = (v - s["v_min"]) / math.sqrt(s["eps"] + (v - s["v_min"]) ** 2)  # (4.14)
        want_var.append(v + dt * (s["disturbance_variance"] + s["b_sigma"] * ssgn * P))
    np.testing.assert_allclose(got[3:5], want_var, rtol=1e-12)
    drift = np.array([u[1] - s["demand1"] - s["coupling"] * (mean[0] - mean[1]),
                      u[2] - s["demand2"] + s["coupling"] * (mean[0] - mean[1])])
    predicted = mean + dt * drift
    rho = s["L"] / np.sqrt(s["L"] ** 2 + (plant.robots[0] - np.array(
        [s["position1"], s["position2"]])) ** 2)  # (3.3), at the new position
    gain = 1 - np.exp(-rho * dt / s["T_obs"])  # (3.4)
    np.testing.assert_allclose(got[1:3], predicted + gain * (plant.outputs() - predicted),
                               rtol=1e-12)
