"""True process and estimator of a robot-sensed process, shared by every formulation family.

A process with outputs ``x`` (levels, irradiance, ...) is observed by mobile robots
and, when they actuate, driven through inputs scaled by their proximity. What a
family supplies is its mean dynamics ``drift(x, flows)``; the rest is the same for
canals, tanks and fields:

**Plant** — Euler–Maruyama on the true system, gates scaled by proximity (3.6)::

    x_{k+1}   = x_k + Δt drift(x_k, ρ_a(x_r) ⊙ u_p) + sqrt(Δt) σ_w ⊙ ξ_k,   ξ_k ~ N(0, I)
    x_r,k+1   = x_r,k + Δt u_r                    (4.8)/(4.21), clipped to the workspace

**Estimator** — the mean is predicted with the same drift and pulled toward the
true value by the proximity-weighted update (3.4), integrated exactly over the
interval with ρ frozen (it never overshoots, whatever ``Δt/T_obs``)::

    x̂ ← x̂ + Δt drift(x̂, ρ_a ⊙ u_p)
    x̂ ← x̂ + (1 − exp(−ρ_m(x_r) Δt / T_obs)) (x − x̂)

Variances follow (4.12) by the controller's own Euler step, with the robot
positions at the interval's start (as the prediction uses them); the measurement
uses the new positions. With no robot every output is measured exactly: ``x̂ = x``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import casadi as ca
import numpy as np

Drift = Callable[[np.ndarray, np.ndarray], np.ndarray]


def as_vector(value) -> np.ndarray:
    """A CasADi or array value as a flat float array."""
    return np.asarray(value, dtype=float).reshape(-1)


def state_input_groups(n_robot: int, n_out: int, n_in: int, flow_group: str
                       ) -> tuple[dict[str, tuple[int, ...]], dict[str, tuple[int, ...]]]:
    """Groups of the shared layout ``x = (x_r, x_µ, x_σ²)``, ``u = (u_r, u_p)`` ((4.36)).

    ``n_robot`` robot coordinates, ``n_out`` outputs (means and variances), ``n_in``
    process inputs in the group ``flow_group``.
    """
    x_groups = {
        "robot_position": tuple(range(n_robot)),
        "level_mean": tuple(range(n_robot, n_robot + n_out)),
        "level_variance": tuple(range(n_robot + n_out, n_robot + 2 * n_out)),
    }
    u_groups = {
        "robot_velocity": tuple(range(n_robot)),
        flow_group: tuple(range(n_robot, n_robot + n_in)),
    }
    return x_groups, u_groups


class ProximityPlant:
    """The true process: outputs ``values`` and robot positions ``robots``."""

    def __init__(self, *, drift: Drift, sigma: np.ndarray, x0: np.ndarray,
                 robot0: np.ndarray, robot_lo: np.ndarray, robot_hi: np.ndarray,
                 rho_a: ca.Function, n_inputs: int, columns: Sequence[str]):
        self.drift, self.rho_a = drift, rho_a
        self.sigma = np.asarray(sigma, dtype=float)
        self.x0, self.robot0 = np.asarray(x0, dtype=float), np.asarray(robot0, dtype=float)
        self.robot_lo, self.robot_hi = robot_lo, robot_hi
        self.n_robot = self.robot0.size
        self.n_inputs = n_inputs
        self.columns = list(columns)
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.values = self.x0.copy()
        self.robots = self.robot0.copy()
        self.previous_robots = self.robots
        self.last_flows = np.zeros(self.n_inputs)

    def applied_flows(self, u: np.ndarray) -> np.ndarray:
        """Process inputs that take effect under ``u`` (3.6): ``ρ_a(x_r) ⊙ u_p``."""
        rho = as_vector(self.rho_a(self.robots))
        return rho * u[self.n_robot : self.n_robot + rho.size]

    def step(self, u: np.ndarray, dt: float, rng: np.random.Generator) -> None:
        flows = self.applied_flows(u)
        noise = rng.standard_normal(self.values.size)
        drift = dt * self.drift(self.values, flows)
        self.values = self.values + drift + np.sqrt(dt) * self.sigma * noise
        self.previous_robots = self.robots
        self.robots = np.clip(self.robots + dt * u[: self.n_robot], self.robot_lo,
                              self.robot_hi)
        self.last_flows = flows

    def outputs(self) -> np.ndarray:
        return self.values.copy()

    def record(self) -> dict[str, float]:
        return {c: float(v) for c, v in zip(self.columns, self.values, strict=True)}


class ProximityEstimator:
    """Means by the drift and (3.4), variances by (4.12); yields the controller state."""

    def __init__(self, *, drift: Drift, x0: np.ndarray, n_robot: int, rho_m: ca.Function,
                 rho_a: ca.Function, variance_step: ca.Function, T_obs: float,
                 perfect: bool):
        self.drift = drift
        self.rho_m, self.rho_a, self.variance_step = rho_m, rho_a, variance_step
        self.T_obs, self.perfect = T_obs, perfect
        self.x0 = np.asarray(x0, dtype=float)
        self.n_robot = n_robot
        self.n_out = (self.x0.size - n_robot) // 2
        self.mean = np.zeros(self.n_out)
        self.var = np.zeros(self.n_out)

    def state(self, plant: ProximityPlant) -> np.ndarray:
        return np.concatenate([plant.robots, self.mean, self.var])

    def reset(self, plant: ProximityPlant) -> np.ndarray:
        n, n_out = self.n_robot, self.n_out
        self.mean = self.x0[n : n + n_out].copy()
        self.var = self.x0[n + n_out :].copy()
        if self.perfect:
            self.mean = plant.outputs()
        return self.state(plant)

    def update(self, u: np.ndarray, plant: ProximityPlant, dt: float) -> np.ndarray:
        """Advance the estimate over the interval in which ``u`` was just applied."""
        before = plant.previous_robots
        self.var = as_vector(self.variance_step(self.var, before))
        if self.perfect:
            self.mean = plant.outputs()
        else:
            rho = as_vector(self.rho_a(before))
            flows = rho * u[self.n_robot : self.n_robot + rho.size]
            self.mean = self.mean + dt * self.drift(self.mean, flows)
            gain = 1.0 - np.exp(-as_vector(self.rho_m(plant.robots)) * dt / self.T_obs)
            self.mean = self.mean + gain * (plant.outputs() - self.mean)
        return self.state(plant)
