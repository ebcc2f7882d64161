"""The true canal and the controller's estimator, stepped in closed loop (§5).

**Plant.** Euler–Maruyama on the true system (4.1) with gates scaled by robot
proximity when robots actuate (3.6)::

    x_{k+1} = x_k + Δt (B_p (ρ_a(x_r) ⊙ u_p) + µ_w) + sqrt(Δt) σ_w ⊙ ξ_k,   ξ_k ~ N(0, I)
    x_r,k+1 = x_r,k + Δt u_r                     (4.8), clipped to the workspace

**Estimator.** The controller's mean levels are predicted with the same model
(4.9) and pulled toward the true level by the proximity-weighted update (3.4),
integrated exactly over the interval with ρ frozen (so the update never
overshoots, whatever Δt/T_obs)::

    x̂ ← x̂ + Δt (B_p (ρ_a ⊙ u_p) + µ_w)
    x̂ ← x̂ + (1 − exp(−ρ_m(x_r) Δt / T_obs)) (x − x̂)

Variances follow (4.12) with the real robot positions, by the same Euler step the
controller predicts with. In scenario ``none`` every level is measured exactly:
``x̂ = x``. The stepping itself is :mod:`formulations.proximity_sensing`'s; the canal
supplies its drift ``B_p q + µ_w`` (4.9).
"""

from __future__ import annotations

import numpy as np

from formulations.canal.model import CanalModel
from formulations.proximity_sensing import ProximityEstimator, ProximityPlant


def _canal_drift(model: CanalModel):
    """Mean level drift (4.9) of the canal, ``B_p q + µ_w``, as a numpy function."""
    B, mu = model.network.B, model.mu_w
    return lambda levels, flows: B @ flows + mu


class CanalPlant(ProximityPlant):
    """The true canal: levels (``values``) and robot positions."""

    def __init__(self, model: CanalModel):
        self.model = model
        net = model.network
        lo, hi = net.robot_bounds
        super().__init__(
            drift=_canal_drift(model), sigma=np.sqrt(model.sigma2_w),
            x0=net.pool_array("level0"), robot0=net.robot_starts[: model.n_r].reshape(-1),
            robot_lo=np.tile(lo, model.n_r), robot_hi=np.tile(hi, model.n_r),
            rho_a=model.numeric()["rho_a"], n_inputs=net.n_gates,
            columns=[f"true_level_{p}" for p in net.pool_names])


class CanalEstimator(ProximityEstimator):
    """Mean levels by (4.9)+(3.4), variances by (4.12); yields the controller state."""

    def __init__(self, model: CanalModel):
        self.model = model
        num = model.numeric()
        super().__init__(
            drift=_canal_drift(model), x0=model.initial_state(), n_robot=model.n_r * model.d,
            rho_m=num["rho_m"], rho_a=num["rho_a"], variance_step=num["variance_step"],
            T_obs=model.settings.T_obs, perfect=model.n_r == 0)
