"""The canal model: variance positivity, scenarios, actuation scaling."""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench.errors import FormulationError, UnknownPluginError
from mpcbench.formulations.canal import CanalFormulation


def test_stiff_variance_settings_are_refused_with_both_values():
    with pytest.raises(FormulationError, match=r"dt = 1.0 s and ε = eps = 0.0001"):
        CanalFormulation("1d", settings={"eps": 1e-4}).build("1S")


@pytest.mark.parametrize("scenario", ["1S", "2SA"])
def test_euler_keeps_predicted_variances_above_v_min(scenario):
    form = CanalFormulation("1d")
    model = form.model(scenario)
    step = model.numeric()["variance_step"]
    rng = np.random.default_rng(0)
    v = np.full(model.n_p, 0.5)
    v_min = form.settings.v_min
    for _ in range(3000):
        robots = rng.uniform(-10, 10, model.n_r)  # robots jump anywhere, worst case
        v = np.asarray(step(v, robots, form.settings.dt)).reshape(-1)
        assert np.all(v > v_min)


@pytest.mark.parametrize("regime", ["calm", "binding"])
def test_no_robot_scenario_holds_the_variance_at_its_equilibrium(regime):
    """With P ≡ 1, (4.12) settles where σ²_w = |B_σ²| ssgn(v, v_min): closed form."""
    form = CanalFormulation("1d", {"regime": regime})
    s = form.settings
    model = form.model("none")
    step = model.numeric()["variance_step"]
    v = np.full(model.n_p, 0.2)
    for _ in range(500):
        v = np.asarray(step(v, np.zeros(0), s.dt)).reshape(-1)
    r = s.disturbance_variance / abs(s.b_sigma)
    equilibrium = s.v_min + r * np.sqrt(s.eps) / np.sqrt(1 - r**2)
    np.testing.assert_allclose(v, equilibrium, rtol=1e-9)


def test_sensing_only_robots_do_not_scale_the_gates():
    model = CanalFormulation("1d").model("1S")
    assert np.allclose(np.asarray(model.numeric()["rho_a"]([10.0])), 1.0)


def test_actuating_robot_scales_gates_by_proximity():
    form = CanalFormulation("1d")
    model = form.model("1SA")
    rho = np.asarray(model.numeric()["rho_a"]([-10.0])).reshape(-1)
    L = form.settings.L
    # inflow and P1->P2 are actuated at pool 1 (x = -10), the robot is there
    assert rho[0] == pytest.approx(1.0) and rho[1] == pytest.approx(1.0)
    # the outflow is actuated at pool 7, 20 away: (3.5)
    assert rho[7] == pytest.approx(L / np.sqrt(L**2 + 400.0))


def test_scenarios_have_the_right_dimensions():
    for net, d in (("1d", 1), ("2d", 2)):
        form = CanalFormulation(net)
        for name, robots in (("none", 0), ("1S", 1), ("2SA", 2)):
            ocp = form.build(name).ocp
            assert len(ocp.state_groups["robot_position"]) == robots * d
            assert ocp.nx == robots * d + 14
            assert ocp.nu == robots * d + form.network.n_gates


def test_unknown_scenario_and_setting():
    with pytest.raises(UnknownPluginError, match="choose from"):
        CanalFormulation("1d").build("3X")
    from mpcbench.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown canal setting"):
        CanalFormulation("1d", settings={"thetta": 0.5})


def test_any_number_of_robots_and_generated_chain_networks():
    from mpcbench.formulations.canal.network import Network, chain_network

    net = Network.from_dict(chain_network(15, robots=4))
    assert net.n_pools == 15 and net.n_gates == 16
    ocp = CanalFormulation(net).build("4SA").ocp
    assert len(ocp.state_groups["robot_position"]) == 4 and ocp.nx == 4 + 30
    with pytest.raises(UnknownPluginError, match="<n>S"):
        CanalFormulation("1d").build("0.5S")
