"""The solar field as a :class:`~mpcbench.toolkit.ProcessSpec` (see :mod:`.defaults`).

Scenarios: ``fixed`` (no drone; every cell measured exactly, the perfect-information
baseline), ``1drone`` and ``2drones`` (mobile sensors in the plane, accuracy (3.3)).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from mpcbench.errors import FormulationError
from mpcbench.formulations.field.defaults import FieldSettings
from mpcbench.formulations.sensing.formulation import Scenario, scenario_table
from mpcbench.formulations.sensing.model import ProcessSpec

SCENARIOS: dict[str, Scenario] = scenario_table(
    Scenario("fixed", 0, False, "fixed sensors: every cell measured exactly"),
    Scenario("1drone", 1, False, "one drone measures the cells (3.3)"),
    Scenario("2drones", 2, False, "two drones measure the cells (3.3)"),
)


def irradiance(s: FieldSettings) -> np.ndarray:
    """Nominal irradiance ``I (rows, cols)``: 1, with the shaded cell at ``shade``."""
    out = np.ones((s.rows, s.cols))
    out[-1, s.cols // 2] = s.shade
    return out


def row_profile(flow: float, gains: np.ndarray, loss: float) -> np.ndarray:
    """Steady temperatures of one row at ``flow``: ``T_j = (u T_{j−1} + g_j) / (u + λ)``."""
    temps, upstream = np.zeros(len(gains)), 0.0
    for j, g in enumerate(gains):
        upstream = (flow * upstream + g) / (flow + loss)
        temps[j] = upstream
    return temps


def nominal_flows(s: FieldSettings) -> np.ndarray:
    """Per row, the flow whose steady outlet temperature is ``outlet_reference``.

    The outlet decreases monotonically with the flow, so a bracketed root exists
    when the reference lies between the outlets at ``flow_max`` and ``flow_min``.
    """
    gains = s.heat_gain * irradiance(s)
    flows = []
    for r in range(s.rows):
        def gap(u: float, row: np.ndarray = gains[r]) -> float:
            return row_profile(u, row, s.loss)[-1] - s.outlet_reference

        if not gap(s.flow_min) > 0 > gap(s.flow_max):
            raise FormulationError(
                f"field row {r + 1}: outlet reference {s.outlet_reference} is not reachable "
                f"with flows in [{s.flow_min}, {s.flow_max}]; change heat_gain or the bounds"
            )
        flows.append(brentq(gap, s.flow_min, s.flow_max, xtol=1e-14))
    return np.array(flows)


def field_dynamics(s: FieldSettings):
    """``f_µ(T, u)`` of :mod:`.defaults`: series cells per row, bilinear in the flow."""
    gains = s.heat_gain * irradiance(s)

    def f(T: ca.SX, u: ca.SX) -> ca.SX:
        out = []
        for r in range(s.rows):
            upstream = 0.0
            for j in range(s.cols):
                t = T[r * s.cols + j]
                out.append(u[r] * (upstream - t) - s.loss * t + gains[r, j])
                upstream = t
        return ca.vertcat(*out)

    return f


def field_spec(s: FieldSettings, scenario: str) -> ProcessSpec:
    if s.rows < 1 or s.cols < 1:
        raise FormulationError(f"field needs rows, cols >= 1, got {s.rows} x {s.cols}")
    flows = nominal_flows(s)
    gains = s.heat_gain * irradiance(s)
    reference = np.concatenate([row_profile(flows[r], gains[r], s.loss)
                                for r in range(s.rows)])
    points = np.array([[s.spacing * j, s.spacing * r]
                       for r in range(s.rows) for j in range(s.cols)], dtype=float)
    tracking = np.zeros((s.rows, s.cols))
    tracking[:, -1] = 1.0  # outlets only
    n = s.rows * s.cols
    lo, hi = points.min(axis=0) - s.margin, points.max(axis=0) + s.margin
    starts = np.array([lo + s.margin, hi - s.margin])  # first and last cell
    return ProcessSpec(
        name=f"field_{s.rows}x{s.cols}_{scenario}", kind="temp",
        outputs=tuple(f"C{r + 1}{j + 1}" for r in range(s.rows) for j in range(s.cols)),
        points=points, reference=reference, upper=np.full(n, s.cell_max),
        tracking=tracking.reshape(-1), initial=reference.copy(),
        disturbance_variance=np.full(n, s.disturbance_variance),
        dynamics=field_dynamics(s),
        inputs=tuple(f"flow_row{r + 1}" for r in range(s.rows)),
        input_lb=np.full(s.rows, s.flow_min), input_ub=np.full(s.rows, s.flow_max),
        input_nominal=flows, input_group="fluid_flow",
        robot_lo=lo, robot_hi=hi, robot_starts=starts,
        variance_grouping="gain",  # (B_σ² ssgn) P: this family's traces as they were
    )
