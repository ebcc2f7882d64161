"""Every number of the two-tank example (thesis Figure 3.1) in one place.

The thesis draws the example (one robot on a line, two tanks, measurement accuracy
from the proximity (3.3)) but gives no numbers; these are chosen so that it behaves
like one canal pool pair: levels in the canal's units (reference 10, limit 11, the
canal's chance level θ = 0.8, so that the convex-QP backend's default relaxation,
which assumes ``x_max = 11`` and the canal's θ, is the right one), the tanks 4 units
apart (a robot at speed 1 crosses in 4 s; half-way, the potential (4.15) with
``R = 0.5`` resets neither tank's variance), and an unvisited tank's predicted variance
grows by ``σ²_w = 1e-3`` per second (0.1 after 100 s), so the robot alternates
between the tanks.

Dynamics (per unit area)::

    ḣ_1 = q_1 − d_1 − k (h_1 − h_2)
    ḣ_2 = q_2 − d_2 + k (h_1 − h_2)

``q_i`` the inflows (inputs), ``d_i`` the mean outflow demand (the disturbance mean),
``k`` a connecting pipe's conductance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from mpcbench.formulations.sensing.settings import SensingSettings


@dataclass(frozen=True)
class TanksSettings(SensingSettings):
    """:class:`~mpcbench.toolkit.SensingSettings` plus the tanks' own numbers."""

    position1: float = 0.0  # measurement point (and valve) of tank 1 on the line
    position2: float = 4.0  # measurement point (and valve) of tank 2
    robot_min: float = -0.5  # robot workspace
    robot_max: float = 4.5
    robot_start: float = 2.0  # between the tanks
    reference: float = 10.0  # level reference of both tanks (canal's x_ref)
    level_max: float = 11.0  # chance-constrained limit (canal's x_max)
    level0: float = 10.0  # initial true and estimated level
    demand1: float = 0.01  # mean outflow of tank 1, level units per s
    demand2: float = 0.02  # mean outflow of tank 2
    coupling: float = 0.005  # pipe conductance k, 1/s
    disturbance_variance: float = 1e-3  # σ²_w of both tanks, level² per s
    inflow_max: float = 0.05  # inflow bounds [0, inflow_max] (canal's gate capacity)
    duration: float = 300.0  # closed-loop length, s

    FAMILY: ClassVar[str] = "tanks"


DEFAULTS = TanksSettings()
