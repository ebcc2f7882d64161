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
``x̂ = x``.
"""

from __future__ import annotations

import numpy as np

from formulations.canal.model import CanalModel


def _vec(value) -> np.ndarray:
    return np.asarray(value, dtype=float).reshape(-1)


class CanalPlant:
    """The true canal: levels and robot positions."""

    def __init__(self, model: CanalModel):
        self.model = model
        net = model.network
        self.B = net.B
        self.mu = model.mu_w
        self.sigma = np.sqrt(model.sigma2_w)
        self.ref = net.pool_array("reference")
        self.level0 = net.pool_array("level0")
        self.robot0 = net.robot_starts[: model.n_r].reshape(-1)
        lo, hi = net.robot_bounds
        self.robot_lo, self.robot_hi = np.tile(lo, model.n_r), np.tile(hi, model.n_r)
        self.rho_a = model.numeric()["rho_a"]
        self.pool_names = net.pool_names
        self.levels = self.level0.copy()
        self.robots = self.robot0.copy()
        self.previous_robots = self.robots
        self.last_flows = np.zeros(net.n_gates)

    def reset(self, rng: np.random.Generator) -> None:
        self.levels = self.level0.copy()
        self.robots = self.robot0.copy()
        self.previous_robots = self.robots
        self.last_flows = np.zeros(self.model.n_g)

    def applied_flows(self, u: np.ndarray) -> np.ndarray:
        """Flows that actually pass the gates under input ``u`` (3.6)."""
        n = self.model.n_r * self.model.d
        return _vec(self.rho_a(self.robots)) * u[n:]

    def step(self, u: np.ndarray, dt: float, rng: np.random.Generator) -> None:
        n = self.model.n_r * self.model.d
        flows = self.applied_flows(u)
        noise = rng.standard_normal(self.levels.size)
        drift = dt * (self.B @ flows + self.mu)
        self.levels = self.levels + drift + np.sqrt(dt) * self.sigma * noise
        self.previous_robots = self.robots
        self.robots = np.clip(self.robots + dt * u[:n], self.robot_lo, self.robot_hi)
        self.last_flows = flows

    def outputs(self) -> np.ndarray:
        return self.levels.copy()

    def record(self) -> dict[str, float]:
        return {f"true_level_{p}": float(v) for p, v in zip(self.pool_names, self.levels,
                                                            strict=True)}


class CanalEstimator:
    """Mean levels by (4.9)+(3.4), variances by (4.12); yields the controller state."""

    def __init__(self, model: CanalModel):
        self.model = model
        num = model.numeric()
        self.rho_m = num["rho_m"]
        self.rho_a = num["rho_a"]
        self.variance_step = num["variance_step"]
        self.B = model.network.B
        self.mu = model.mu_w
        self.T_obs = model.settings.T_obs
        self.perfect = model.n_r == 0
        self.x0 = model.initial_state()
        self.mean = np.zeros(model.n_p)
        self.var = np.zeros(model.n_p)

    def state(self, plant: CanalPlant) -> np.ndarray:
        return np.concatenate([plant.robots, self.mean, self.var])

    def reset(self, plant: CanalPlant) -> np.ndarray:
        n = self.model.n_r * self.model.d
        self.mean = self.x0[n : n + self.model.n_p].copy()
        self.var = self.x0[n + self.model.n_p :].copy()
        if self.perfect:
            self.mean = plant.outputs()
        return self.state(plant)

    def update(self, u: np.ndarray, plant: CanalPlant, dt: float) -> np.ndarray:
        """Advance the estimate over the interval in which ``u`` was just applied.

        Actuation and variance use the robots' positions at the interval's start,
        as the controller's Euler prediction does; the measurement uses the new ones.
        """
        n = self.model.n_r * self.model.d
        before = plant.previous_robots
        self.var = _vec(self.variance_step(self.var, before))
        if self.perfect:
            self.mean = plant.outputs()
        else:
            flows = _vec(self.rho_a(before)) * u[n:]
            self.mean = self.mean + dt * (self.B @ flows + self.mu)
            gain = 1.0 - np.exp(-_vec(self.rho_m(plant.robots)) * dt / self.T_obs)
            self.mean = self.mean + gain * (plant.outputs() - self.mean)
        return self.state(plant)
