"""Every number of the solar-field formulation in one place.

The thesis' introduction motivates robots in the loop with a thermosolar plant in
which drones map the irradiance so that the heat-transfer-fluid (HTF) flow can be
adjusted (Martin et al., 2021); it gives no model. This one is the smallest that
keeps the structure: a grid of ``rows × cols`` collector cells, the fluid of each
row (loop) passing its cells in series, one flow per row as the process input::

    Ṫ_{r,j} = u_r (T_{r,j−1} − T_{r,j}) − λ T_{r,j} + g I_{r,j},     T_{r,0} = 0

``T`` is the fluid temperature rise above the inlet in units of 10 K (so the outlet
reference 10 is 100 K above the inlet and the limit 11 is the canal's ``x_max``,
which the convex-QP backend's default relaxation assumes), ``u_r`` the row's flow
in cell volumes per second (bilinear in ``T``: the model is nonlinear), ``λ`` the
thermal-loss rate and ``g I`` the heating by the nominal irradiance ``I`` (1 on clear
cells, ``shade`` on the middle cell of the last row, a passing cloud). Irradiance
fluctuations enter every cell as a Wiener increment of variance rate ``σ²_w``;
the controller's variance (4.12) ignores the contraction by ``−(u_r + λ)``, so it
is conservative.

References: each row's nominal flow ``u_r*`` brings its outlet cell to
``outlet_reference`` at steady state; every cell's reference (the metrics' MAE
reference) is its steady temperature at ``u_r*``. Only outlets are tracked; every
cell is chance-constrained below ``cell_max`` (fluid degradation).

Cells lie on a grid of pitch ``spacing = 3`` with the potential radius ``R = 1``:
a drone hovering at the field's centre no longer holds the corner cells' variances
(0.1 P ≈ 8e-4 < σ²_w = 2e-3). The barrier weight is ``gamma = 1``, ten times the
canal's, so the chance constraint rather than back-off of the outlet temperatures
decides where the drones fly. Measured with Ipopt over 300 s: one drone settles
between the two outlet cells (the only cells near their limit; upstream cells have
a margin of 4–7 units, so their growing variance costs nothing), two drones share them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from mpcbench.formulations.sensing.settings import SensingSettings


@dataclass(frozen=True)
class FieldSettings(SensingSettings):
    """:class:`~mpcbench.toolkit.SensingSettings` plus the field's own numbers."""

    rows: int = 2  # collector loops (one flow each)
    cols: int = 3  # cells per loop, in series
    spacing: float = 3.0  # grid pitch of the cell centres (measurement points)
    R: float = 1.0  # potential radius (4.15), see the module docs
    gamma: float = 1.0  # barrier weight (4.31), see the module docs
    heat_gain: float = 0.1025  # g: heating at irradiance 1, (10 K)/s; outlet 10 at u = 0.02
    loss: float = 0.005  # λ: thermal-loss rate, 1/s
    shade: float = 0.8  # irradiance of the shaded cell (middle of the last row)
    outlet_reference: float = 10.0  # outlet temperature reference (100 K above inlet)
    cell_max: float = 11.0  # chance-constrained limit of every cell (canal's x_max)
    flow_min: float = 0.002  # HTF flow bounds per row, cell volumes per s
    flow_max: float = 0.06
    disturbance_variance: float = 2e-3  # σ²_w per cell, (10 K)² per s
    margin: float = 0.5  # drone workspace beyond the outer cell centres
    duration: float = 300.0  # closed-loop length, s

    FAMILY: ClassVar[str] = "field"


DEFAULTS = FieldSettings()
