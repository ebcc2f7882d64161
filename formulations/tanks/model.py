"""The two-tank process of Figure 3.1 as a :class:`~mpcbench.toolkit.ProcessSpec`.

Scenarios: ``fixed`` (no robot; both levels measured exactly, the perfect-information
baseline), ``sensing`` (one robot measuring with the accuracy (3.3)) and ``actuating``
(the robot also operates the inflow valves, (3.5)–(3.6)).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpcbench.formulations.sensing.formulation import Scenario, scenario_table
from mpcbench.formulations.sensing.model import ProcessSpec
from mpcbench.formulations.tanks.defaults import TanksSettings

SCENARIOS: dict[str, Scenario] = scenario_table(
    Scenario("fixed", 0, False, "fixed sensors: both levels measured exactly"),
    Scenario("sensing", 1, False, "one robot on the line measures the tanks (3.3)"),
    Scenario("actuating", 1, True, "the robot measures and operates the valves (3.6)"),
)

TANKS = ("T1", "T2")


def tank_dynamics(s: TanksSettings):
    """``f_µ(h, q)`` of the module :mod:`mpcbench.formulations.tanks.defaults` (linear, coupled)."""
    demand = np.array([s.demand1, s.demand2])

    def f(h: ca.SX, q: ca.SX) -> ca.SX:
        exchange = s.coupling * (h[0] - h[1])
        return ca.vertcat(q[0] - demand[0] - exchange, q[1] - demand[1] + exchange)

    return f


def tanks_spec(s: TanksSettings, scenario: str) -> ProcessSpec:
    """The two tanks with the settings ``s``."""
    points = np.array([[s.position1], [s.position2]])
    two = np.ones(2)
    return ProcessSpec(
        name=f"tanks_{scenario}", kind="level", outputs=TANKS, points=points,
        reference=s.reference * two, upper=s.level_max * two, tracking=two,
        initial=s.level0 * two, disturbance_variance=s.disturbance_variance * two,
        dynamics=tank_dynamics(s), inputs=tuple(f"flow_{t}" for t in TANKS),
        input_lb=np.zeros(2), input_ub=s.inflow_max * two,
        input_nominal=np.array([s.demand1, s.demand2]),  # steady inflows at equal levels
        input_group="gate_flow",
        robot_lo=np.array([s.robot_min]), robot_hi=np.array([s.robot_max]),
        robot_starts=np.array([[s.robot_start]]), actuation_points=points,
        variance_grouping="gain",  # (B_σ² ssgn) P: this family's traces as they were
    )
