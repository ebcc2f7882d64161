"""Gate rate limits (a network's ``rate_max``, docs/networks.md "Rate limits").

Checked here: the field's validation, the previous-flow state and the two rows per
limited gate against a direct computation (also where robots actuate), the estimator
carrying the applied flow, the fingerprint of networks without the field, backends
keeping each step's change within ``rate_max · dt`` in closed loop (where the same loop
without the limit exceeds it), and C/GMRES refusing such a network in one line.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpcbench import registry
from mpcbench.backend import chance_form
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import ConfigError
from mpcbench.formulations.canal import CanalFormulation
from mpcbench.formulations.canal.network import Network
from mpcbench.transcription import Transcription

#: the limit of the tests' limited gates (flow units per s); dt = 1 s
RATE = 0.004


def _data(rates: dict[str, float] | None = None) -> dict:
    """Two abstract pools in series (inflow, A-B, outflow), with ``rate_max`` per gate name."""
    gates = [{"name": "in", "from": "outside", "to": "A"},
             {"name": "A-B", "from": "A", "to": "B"},
             {"name": "out", "from": "B", "to": "outside"}]
    for gate in gates:
        if rates and gate["name"] in rates:
            gate["rate_max"] = rates[gate["name"]]
    return {"name": "rl", "dimension": 1, "robot_starts": [[0.0, 0.0]],
            "pools": [{"name": "A", "position": [-2.0, 0.0]},
                      {"name": "B", "position": [2.0, 0.0]}],
            "gates": gates}


def _problem(rates: dict[str, float] | None, scenario: str = "1S", **settings):
    form = CanalFormulation(Network.from_dict(_data(rates)),
                            settings={"N": 6, "regime": "binding", **settings})
    return form.build(scenario)


@pytest.mark.parametrize(("value", "needle"), [
    (0.0, "greater than 0"), (-1.0, "greater than 0"), (float("nan"), "finite number"),
    (float("inf"), "finite number"), ("fast", "valid number"),
    (True, "valid number"), ("0.01", "valid number")])  # no bool or text taken as a number
def test_a_rate_limit_must_be_a_positive_finite_number(value, needle):
    with pytest.raises(ConfigError, match=rf"gates\.1\.rate_max.*{needle}") as err:
        Network.from_dict(_data({"A-B": value}))
    assert "\n" not in str(err.value)


def test_a_network_without_rate_limits_keeps_its_fingerprint_and_its_ocp():
    plain = Network.from_dict(_data())
    assert all("rate_max" not in g for g in plain.fingerprint()["gates"])
    assert Network.from_dict(_data({"in": 0.01})).fingerprint()["gates"][0]["rate_max"] == 0.01
    ocp = _problem(None).ocp
    assert ocp.ng == 0 and "previous_flow" not in ocp.state_groups


def _rows(ocp) -> ca.Function:
    return ca.Function("g", [ocp.x, ocp.u, ocp.p], [ocp.g])


@pytest.mark.parametrize("scenario", ["1S", "1SA"])
def test_each_limited_gate_adds_its_previous_flow_and_two_rows(scenario):
    problem = _problem({"in": RATE, "out": 2 * RATE}, scenario)
    ocp = problem.ocp
    assert ocp.state_names[-2:] == ("previous_flow_in", "previous_flow_out")
    assert ocp.state_groups["previous_flow"] == (ocp.nx - 2, ocp.nx - 1)
    assert ocp.ng == 4 and chance_form(ocp) == "joint"
    model = problem.estimator.model
    rng = np.random.default_rng(4)
    x = model.initial_state() + rng.normal(0.0, 0.3, ocp.nx)
    u = rng.uniform(0.0, 0.05, ocp.nu)
    rho = model.numeric()["rho_a"](x[:1]).full().ravel()  # 1 robot: x[0]
    applied = rho * u[1:]  # u = (robot velocity, flows in, A-B, out)
    change = applied[[0, 2]] - x[-2:]
    limit = np.array([RATE, 2 * RATE])
    expected = np.concatenate([change - limit, -change - limit])
    np.testing.assert_allclose(_rows(ocp)(x, u, ocp.p_default).full().ravel(), expected,
                               rtol=0, atol=1e-15)
    if scenario == "1S":
        np.testing.assert_array_equal(rho, 1.0)
    else:
        assert np.all(rho < 1.0)  # actuating: the rows see the flow that reaches the pools


def test_the_lifted_form_stays_lifted_beside_rate_rows():
    ocp = _problem({"A-B": RATE}, chance_form="lifted").ocp
    assert ocp.ng == 3 and chance_form(ocp) == "lifted"


@pytest.mark.parametrize("scenario", ["1S", "1SA"])
def test_the_estimator_carries_the_flow_last_applied(scenario):
    problem = _problem({"in": RATE, "A-B": RATE, "out": RATE}, scenario)
    plant, est, ocp = problem.plant, problem.estimator, problem.ocp
    previous = list(ocp.state_groups["previous_flow"])
    rng = np.random.default_rng(0)
    plant.reset(rng)
    x = est.reset(plant)
    np.testing.assert_array_equal(x[previous], 0.0)  # gates closed before the start
    for k in range(5):
        u = np.zeros(ocp.nu)
        u[0], u[1:4] = 0.2, [0.01 * k, 0.02, 0.03 - 0.005 * k]
        plant.step(u, 1.0, rng)
        x = est.update(u, plant, 1.0)
        np.testing.assert_allclose(x[previous], plant.last_flows, rtol=0, atol=1e-15)


def _largest_change(trace, columns: list[str]) -> float:
    flows = trace[columns].to_numpy()
    return float(np.abs(np.diff(np.vstack([np.zeros(len(columns)), flows]), axis=0)).max())


@pytest.mark.parametrize(("backend", "tolerance", "scaling"), [
    ("casadi:ipopt", 1e-8, "none"), ("sqp-rti:osqp", 1e-8, "none"),
    ("convex-qp:osqp", 1e-5, "none"),  # the convex QP's OSQP: eps 1e-4, polished
    ("casadi:ipopt", 1e-8, "bounds"), ("sqp-rti:osqp", 1e-8, "bounds")])
def test_a_closed_loop_keeps_every_step_within_the_limit(backend, tolerance, scaling):
    """The loop without limits changes a flow by more than ``rate_max · dt`` in one step;
    with them no step of the applied flows does, to the solver's feasibility tolerance,
    also when the solvers see the problem scaled (the previous flows among its states)."""
    columns = ["input_flow_in", "input_flow_A-B", "input_flow_out"]
    changes = {}
    for rates in (None, {"in": RATE, "A-B": RATE, "out": RATE}):
        problem = _problem(rates, disturbance_mean=-0.02, problem_scaling=scaling)
        assert (problem.scaling is not None) == (scaling == "bounds")
        tr = Transcription(problem.solver_ocp, compiled=False)
        solver = registry.solver(backend)
        solver.setup(tr, {})
        trace = run_closed_loop(problem, solver, tr, seed=2, steps=8)
        assert set(trace["status"]) <= {"success", "acceptable"}
        changes[rates is None] = _largest_change(trace, columns)
    assert changes[True] > 2 * RATE
    assert changes[False] <= RATE + tolerance


def test_cgmres_refuses_a_rate_limited_network_in_one_line():
    problem = _problem({"A-B": RATE})
    tr = Transcription(problem.solver_ocp, compiled=False)
    with pytest.raises(ConfigError, match=r"cgmres:single cannot take .*2 path inequalities") \
            as err:
        registry.solver("cgmres:single").setup(tr, {})
    assert "\n" not in str(err.value) and "lifted" not in str(err.value)
