"""The controller's internal model and cost for a canal network, (4.36) and (4.35).

State ``x = [x_r, x_{p,µ}, x_{p,σ²}]`` (robot positions, mean levels, level
variances), input ``u = [u_r, u_p]`` (robot velocities, gate flows)::

    ẋ_r    = u_r                                              (4.21)
    ẋ_µ    = A_p x_µ + B_p (ρ_a(x_r) ⊙ u_p) + F_p µ_w         (4.9), (3.6)
    ẋ_σ²,i = σ²_w,i + B_σ² ssgn(x_σ²,i, v_min) P(x_r, m_i)    (4.12)–(4.15)

``ρ_a ≡ 1`` unless the robots actuate the gates. With no robot (scenario
``none``, every level measured by a fixed sensor) ``P ≡ 1``: the variance stays at
its floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from formulations.canal import functions as fn
from formulations.canal.defaults import CanalSettings
from formulations.canal.network import Network
from formulations.proximity_sensing import state_input_groups
from mpcbench.errors import FormulationError
from mpcbench.ocp import OCP, ChanceConstraint


@dataclass(frozen=True)
class Scenario:
    """A row of Tables 5.1/5.2: how many robots, and whether they also actuate."""

    name: str
    robots: int
    actuating: bool
    description: str


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("none", 0, False, "no robot; every level measured exactly (baseline)"),
        Scenario("1S", 1, False, "one robot sensing"),
        Scenario("2S", 2, False, "two robots sensing"),
        Scenario("1SA", 1, True, "one robot sensing and actuating"),
        Scenario("2SA", 2, True, "two robots sensing and actuating"),
    )
}


def check_variance_step(settings: CanalSettings) -> None:
    """Require ``Δτ |B_σ²| / √ε < 1`` so that Euler keeps every variance above ``v_min``.

    At ``v > v_min`` one Euler step of (4.12) lowers ``v − v_min`` by at most
    ``Δτ |B_σ²| (v − v_min) / √ε``, so the bound keeps it positive.
    """
    ratio = settings.dt * abs(settings.b_sigma) / np.sqrt(settings.eps)
    if ratio >= 1:
        raise FormulationError(
            f"variance update (4.12) is unstable for explicit Euler: Δτ·|B_σ²|/√ε = "
            f"{ratio:.3g} ≥ 1 with Δτ = dt = {settings.dt} s and ε = eps = {settings.eps}; "
            f"use dt < {np.sqrt(settings.eps) / abs(settings.b_sigma):.3g} s or "
            f"eps > {(settings.dt * settings.b_sigma) ** 2:.3g}"
        )


class CanalModel:
    """Symbolic model of one network and scenario; the OCP and its numeric helpers."""

    def __init__(self, network: Network, scenario: Scenario, settings: CanalSettings):
        check_variance_step(settings)
        if scenario.robots > len(network.robot_starts):
            raise FormulationError(
                f"network {network.name!r} lists {len(network.robot_starts)} robot start(s); "
                f"scenario {scenario.name!r} needs {scenario.robots}: add robot_starts"
            )
        n_r = scenario.robots
        if n_r > 1 and (n_r - 1) * np.sqrt(settings.alpha) / 2 >= 0.5:
            raise FormulationError("alpha too large: the smooth minimum could make P negative")
        self.network, self.scenario, self.settings = network, scenario, settings
        d, n_p, n_g = network.dimension, network.n_pools, network.n_gates
        self.d, self.n_r, self.n_p, self.n_g = d, n_r, n_p, n_g
        self.xr = ca.SX.sym("xr", n_r * d)
        self.xm = ca.SX.sym("xm", n_p)
        self.v = ca.SX.sym("v", n_p)
        self.ur = ca.SX.sym("ur", n_r * d)
        self.up = ca.SX.sym("up", n_g)
        self.robots = [self.xr[j * d : (j + 1) * d] for j in range(n_r)]
        s = settings
        # proximities (3.3)/(3.5) and the potential (4.15)
        meas = network.measurement_points
        act = network.actuation_points
        self.rho_m = ca.SX(ca.vertcat(*[
            fn.combine_proximities([fn.proximity(fn.squared_distance(r, m), s.L)
                                    for r in self.robots]) if n_r else 1.0
            for m in meas
        ]))
        self.rho_a = ca.SX(ca.vertcat(*[
            fn.combine_proximities([fn.proximity(fn.squared_distance(r, a), s.L)
                                    for r in self.robots])
            if (scenario.actuating and n_r) else 1.0
            for a in act
        ]))
        self.P = ca.SX(ca.vertcat(*[
            fn.potential([fn.squared_distance(r, m) for r in self.robots], s.R, s.alpha,
                         s.potential_saturation) if n_r else 1.0
            for m in meas
        ]))
        self.mu_w, self.sigma2_w = network.disturbances(s.disturbance_mean,
                                                        s.disturbance_variance)
        B = ca.DM(network.B)
        flows = self.rho_a * self.up
        xm_dot = ca.mtimes(ca.DM(network.A), self.xm) + ca.mtimes(B, flows) + self.mu_w
        u_sigma = fn.smooth_sign(self.v, s.v_min, s.eps) * self.P  # (4.13)
        v_dot = self.sigma2_w + s.b_sigma * u_sigma  # (4.12)
        self.x = ca.vertcat(self.xr, self.xm, self.v)
        #: the lifted chance constraint's s = log Π p_i (an input), or None (joint form)
        self.log_joint = ca.SX.sym("log_joint") if s.chance_form == "lifted" else None
        lift = [self.log_joint] if self.log_joint is not None else []
        self.u = ca.vertcat(self.ur, self.up, *lift)
        self.f = ca.vertcat(self.ur, xm_dot, v_dot)
        self.cost_terms = self._cost()

    def _cost(self) -> dict[str, ca.SX]:
        """Stage cost (4.35), term by term."""
        s, net = self.settings, self.network
        ref = net.pool_array("reference")
        x_max = net.pool_array("max")
        meas = net.measurement_points
        tracking = 0.5 * s.q_l * ca.sumsqr(self.xm - ref)
        gate_effort = 0.5 * s.r_p * ca.sumsqr(self.up)
        return fn.stage_cost_terms(tracking, gate_effort, self.robots, meas, self.xm, self.v,
                                   self.ur, self.n_r, x_max, s, log_joint=self.log_joint)

    def path_inequalities(self) -> ca.SX:
        """``s − Σ log p_i ≤ 0`` in the lifted form, none in the joint form."""
        if self.log_joint is None:
            return ca.SX(0, 1)
        s = self.settings
        return fn.lifted_chance_constraint(self.log_joint, self.xm, self.v,
                                           self.network.pool_array("max"), s.variance_floor)

    # ------------------------------------------------------------------ OCP
    def names(self) -> tuple[list[str], list[str], dict, dict]:
        axes = "xy"[: self.d]
        robot_pos = [f"robot{j + 1}_{a}" for j in range(self.n_r) for a in axes]
        robot_vel = [f"robot{j + 1}_v{a}" for j in range(self.n_r) for a in axes]
        pools = self.network.pool_names
        x_names = robot_pos + [f"level_{p}" for p in pools] + [f"var_{p}" for p in pools]
        u_names = robot_vel + [f"flow_{g}" for g in self.network.gate_names]
        x_groups, u_groups = state_input_groups(self.n_r * self.d, self.n_p, self.n_g, "gate_flow")
        if self.log_joint is not None:
            u_names.append("log_joint_probability")
            u_groups["chance_lift"] = (len(u_names) - 1,)
        return x_names, u_names, x_groups, u_groups

    def ocp(self) -> OCP:
        s, net = self.settings, self.network
        lo, hi = net.robot_bounds
        inf = np.full(self.n_p, np.inf)
        x_lb = np.concatenate([np.tile(lo, self.n_r), -inf, -inf])
        x_ub = np.concatenate([np.tile(hi, self.n_r), inf, inf])
        f_lo, f_hi = net.flow_bounds
        speed = np.full(self.n_r * self.d, s.robot_speed)
        lift = 1 if self.log_joint is not None else 0  # s in (-inf, 0]: log of a probability
        x_names, u_names, x_groups, u_groups = self.names()
        return OCP(
            x=self.x, u=self.u, p=ca.SX(0, 1), f=self.f,
            l=sum(self.cost_terms.values(), ca.SX(0)),
            l_terminal=ca.SX(0),  # (4.34): no terminal cost
            x_lb=x_lb, x_ub=x_ub,
            u_lb=np.concatenate([-speed, f_lo, np.full(lift, -np.inf)]),
            u_ub=np.concatenate([speed, f_hi, np.zeros(lift)]),
            g=self.path_inequalities(),
            horizon=s.N * s.dt, N=s.N,
            state_names=tuple(x_names), input_names=tuple(u_names),
            state_groups=x_groups, input_groups=u_groups,
            cost_terms=self.cost_terms,
            name=f"canal_{net.name}_{self.scenario.name}",
            chance_constraint=ChanceConstraint(
                upper=tuple(net.pool_array("max")), theta=s.theta,
                variance_floor=s.variance_floor),
        )

    # ------------------------------------------------------ numeric helpers
    def numeric(self) -> dict[str, ca.Function]:
        """Functions of the real robot positions used by plant and estimator."""
        dt = self.settings.dt
        v_next = self.v + dt * (self.f[self.n_r * self.d + self.n_p :])
        return {
            "rho_m": ca.Function("rho_m", [self.xr], [self.rho_m]),
            "rho_a": ca.Function("rho_a", [self.xr], [self.rho_a]),
            "variance_step": ca.Function("variance_step", [self.v, self.xr], [v_next]),
        }

    def initial_state(self) -> np.ndarray:
        net = self.network
        xr0 = net.robot_starts[: self.n_r].reshape(-1)
        return np.concatenate([
            xr0, net.pool_array("level0"), np.full(self.n_p, self.settings.variance0)
        ])
