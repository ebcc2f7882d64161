"""A process whose outputs are measured by mobile robots: model, plant and estimator.

The chapter-3 template (thesis §3, §3.1) for any process, not only canals. A family
(tanks, field) describes its process in a :class:`ProcessSpec` — output names and
measurement points, mean dynamics ``f_µ``, disturbance variances, input bounds,
references and limits — and :class:`SensingModel` builds the controller's model::

    ẋ_r    = u_r                                                 (3.2), (4.21)
    ẋ_µ    = f_µ(x_µ, ρ_a(x_r) ⊙ u_p)                             (3.7), (3.6)
    ẋ_σ²,i = σ²_w,i + B_σ² ssgn(x_σ²,i, v_min) P(x_r, m_i)       (3.8) as (4.12)–(4.15)

with the stage cost shaped like (4.35) — tracking, distance times variance, quartic
robot effort, process-input effort, and the relaxed barrier (4.31) on the joint
satisfaction probability (4.29)–(4.30) of ``x_µ,i ≤ x_max,i``. ``ρ_a ≡ 1`` unless
the robots actuate; with no robot (perfect information) ``P ≡ 1``.

The plant is Euler–Maruyama on ``f_µ`` plus ``σ_w ⊙ dW``; the estimator predicts
with ``f_µ`` and pulls toward the measurement by (3.4), integrated exactly over one
interval with ρ frozen (:mod:`formulations.proximity_sensing`).

State groups follow the canal (``robot_position``, ``level_mean``,
``level_variance``; inputs ``robot_velocity`` and the spec's flow group), so every
backend — also the convex-QP relaxation, which tightens ``level_mean`` by
``level_variance`` — applies unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from formulations.canal import functions as fn
from formulations.proximity_sensing import (
    ProximityEstimator,
    ProximityPlant,
    as_vector,
    state_input_groups,
)
from formulations.sensing.settings import SensingSettings
from mpcbench.errors import FormulationError
from mpcbench.ocp import OCP, ChanceConstraint
from mpcbench.problem import MetricSpec

#: mean dynamics ``f_µ(x_µ, applied_flows) -> ẋ_µ`` (CasADi SX in, SX out)
MeanDynamics = Callable[[ca.SX, ca.SX], ca.SX]


@dataclass(frozen=True)
class ProcessSpec:
    """What a family tells :class:`SensingModel` about its process.

    Parameters
    ----------
    name
        OCP name, e.g. ``"tanks_sensing"``.
    kind
        Output prefix for names: states ``<kind>_<output>``, variances ``var_<output>``,
        trace columns ``true_<kind>_<output>`` (metrics find them by suffix).
    outputs
        One name per uncertain process state (tank, cell).
    points
        Measurement point of each output, shape ``(n_p, d)``; ``d`` is the robots' dimension.
    reference, upper
        Per output: tracking reference (also the metrics' MAE reference) and the
        chance-constrained upper limit ``x_max``.
    tracking
        Per-output multiplier of ``q_l`` in the tracking term (0 = not tracked).
    initial
        Initial true and estimated mean of every output.
    disturbance_variance
        ``σ²_w`` per output (Wiener increment variance per second).
    dynamics
        ``f_µ(x_µ, applied_flows)`` including the disturbance mean.
    flows, flow_lb, flow_ub, flow_nominal, flow_group
        Names, bounds and nominal value of the process inputs, and their input group.
    robot_lo, robot_hi
        Workspace box of each robot, shape ``(d,)``.
    robot_starts
        Start of each robot the family offers, shape ``(n_max, d)``.
    actuation_points
        Where each process input is operated, ``(n_flows, d)``; used only when robots actuate.
    """

    name: str
    kind: str
    outputs: tuple[str, ...]
    points: np.ndarray
    reference: np.ndarray
    upper: np.ndarray
    tracking: np.ndarray
    initial: np.ndarray
    disturbance_variance: np.ndarray
    dynamics: MeanDynamics
    flows: tuple[str, ...]
    flow_lb: np.ndarray
    flow_ub: np.ndarray
    flow_nominal: np.ndarray
    flow_group: str
    robot_lo: np.ndarray
    robot_hi: np.ndarray
    robot_starts: np.ndarray
    actuation_points: np.ndarray | None = None

    @property
    def dimension(self) -> int:
        return int(np.atleast_2d(self.points).shape[1])


def check_settings(settings: SensingSettings, robots: int) -> None:
    """The canal's two checks: Euler-stable variance step and a positive potential."""
    ratio = settings.dt * abs(settings.b_sigma) / np.sqrt(settings.eps)
    if ratio >= 1:
        raise FormulationError(
            f"variance update (4.12) is unstable for explicit Euler: dt·|b_sigma|/√eps = "
            f"{ratio:.3g} ≥ 1; use dt < {np.sqrt(settings.eps) / abs(settings.b_sigma):.3g} s "
            f"or eps > {(settings.dt * settings.b_sigma) ** 2:.3g}"
        )
    if robots > 1 and (robots - 1) * np.sqrt(settings.alpha) / 2 >= 0.5:
        raise FormulationError("alpha too large: the smooth minimum could make P negative")


class SensingModel:
    """Symbolic model of one process, robot team and scenario; the OCP and numeric helpers.

    Parameters
    ----------
    spec
        The process.
    settings
        Weights and constants.
    robots
        Number of mobile sensors (0 = every output measured exactly).
    actuating
        Whether the process inputs act only near a robot, (3.5)–(3.6).
    """

    def __init__(self, spec: ProcessSpec, settings: SensingSettings, robots: int,
                 actuating: bool = False):
        check_settings(settings, robots)
        if robots > len(spec.robot_starts):
            raise FormulationError(
                f"{spec.name}: {robots} robots asked, only {len(spec.robot_starts)} start "
                "positions are defined"
            )
        if actuating and (robots == 0 or spec.actuation_points is None):
            raise FormulationError(f"{spec.name}: actuation needs robots and actuation points")
        self.spec, self.settings = spec, settings
        self.n_r, self.d, self.actuating = robots, spec.dimension, actuating
        self.n_p, self.n_u = len(spec.outputs), len(spec.flows)
        s, d = settings, self.d
        self.xr = ca.SX.sym("xr", robots * d)
        self.xm = ca.SX.sym("xm", self.n_p)
        self.v = ca.SX.sym("v", self.n_p)
        self.ur = ca.SX.sym("ur", robots * d)
        self.up = ca.SX.sym("up", self.n_u)
        self.robots = [self.xr[j * d:(j + 1) * d] for j in range(robots)]
        points = np.atleast_2d(spec.points)
        self.rho_m = self._team_proximity(points) if robots else ca.SX.ones(self.n_p)
        if actuating:
            self.rho_a = self._team_proximity(np.atleast_2d(spec.actuation_points))
        else:
            self.rho_a = ca.SX.ones(self.n_u)
        if robots:
            self.P = ca.vertcat(*[
                fn.potential([fn.squared_distance(r, m) for r in self.robots], s.R, s.alpha,
                             s.potential_saturation)
                for m in points
            ])
        else:
            self.P = ca.SX.ones(self.n_p)
        self.flows_applied = self.rho_a * self.up
        xm_dot = spec.dynamics(self.xm, self.flows_applied)
        v_dot = spec.disturbance_variance + s.b_sigma * fn.smooth_sign(self.v, s.v_min,
                                                                       s.eps) * self.P
        self.x = ca.vertcat(self.xr, self.xm, self.v)
        self.u = ca.vertcat(self.ur, self.up)
        self.f = ca.vertcat(self.ur, xm_dot, v_dot)
        self.cost_terms = self._cost(points)

    def _team_proximity(self, points: np.ndarray) -> ca.SX:
        """Proximity (3.3)/(3.5) of the team to each point."""
        L = self.settings.L
        return ca.vertcat(*[
            fn.combine_proximities([fn.proximity(fn.squared_distance(r, m), L)
                                    for r in self.robots])
            for m in points
        ])

    def _cost(self, points: np.ndarray) -> dict[str, ca.SX]:
        """Stage cost shaped like (4.35), term by term (names as the canal's)."""
        s, spec = self.settings, self.spec
        w = np.asarray(spec.tracking, dtype=float)
        tracking = 0.5 * s.q_l * ca.sum1(ca.DM(w) * (self.xm - spec.reference) ** 2)
        process_effort = 0.5 * s.r_p * ca.sumsqr(self.up - spec.flow_nominal)
        return fn.stage_cost_terms(tracking, process_effort, self.robots, points, self.xm,
                                   self.v, self.ur, self.n_r, spec.upper, s)

    # ------------------------------------------------------------------ OCP
    def names(self) -> tuple[list[str], list[str], dict, dict]:
        axes = "xyz"[: self.d]
        spec = self.spec
        pos = [f"robot{j + 1}_{a}" for j in range(self.n_r) for a in axes]
        vel = [f"robot{j + 1}_v{a}" for j in range(self.n_r) for a in axes]
        x_names = (pos + [f"{spec.kind}_{o}" for o in spec.outputs]
                   + [f"var_{o}" for o in spec.outputs])
        u_names = vel + [f"flow_{q}" for q in spec.flows]
        x_groups, u_groups = state_input_groups(self.n_r * self.d, self.n_p, self.n_u,
                                                spec.flow_group)
        return x_names, u_names, x_groups, u_groups

    def ocp(self) -> OCP:
        s, spec = self.settings, self.spec
        inf = np.full(self.n_p, np.inf)
        x_lb = np.concatenate([np.tile(spec.robot_lo, self.n_r), -inf, -inf])
        x_ub = np.concatenate([np.tile(spec.robot_hi, self.n_r), inf, inf])
        speed = np.full(self.n_r * self.d, s.robot_speed)
        x_names, u_names, x_groups, u_groups = self.names()
        return OCP(
            x=self.x, u=self.u, p=ca.SX(0, 1), f=self.f,
            l=sum(self.cost_terms.values(), ca.SX(0)), l_terminal=ca.SX(0),
            x_lb=x_lb, x_ub=x_ub,
            u_lb=np.concatenate([-speed, spec.flow_lb]),
            u_ub=np.concatenate([speed, spec.flow_ub]),
            horizon=s.N * s.dt, N=s.N,
            state_names=tuple(x_names), input_names=tuple(u_names),
            state_groups=x_groups, input_groups=u_groups,
            cost_terms=self.cost_terms, name=spec.name,
            chance_constraint=ChanceConstraint(
                upper=tuple(np.asarray(spec.upper, dtype=float)), theta=s.theta,
                variance_floor=s.variance_floor),
        )

    def metrics(self) -> MetricSpec:
        travel = tuple(tuple(range(j * self.d, (j + 1) * self.d)) for j in range(self.n_r))
        return MetricSpec(names=tuple(self.spec.outputs),
                          reference=np.asarray(self.spec.reference, dtype=float),
                          upper=np.asarray(self.spec.upper, dtype=float),
                          travel_groups=travel)

    # ------------------------------------------------------ numeric helpers
    def numeric(self) -> dict[str, ca.Function]:
        """Functions of the real robot positions used by plant and estimator."""
        n = self.n_r * self.d
        v_next = self.v + self.settings.dt * self.f[n + self.n_p:]
        return {
            "rho_m": ca.Function("rho_m", [self.xr], [self.rho_m]),
            "rho_a": ca.Function("rho_a", [self.xr], [self.rho_a]),
            "mean_rhs": ca.Function("mean_rhs", [self.xm, self.up],
                                    [self.spec.dynamics(self.xm, self.up)]),
            "variance_step": ca.Function("variance_step", [self.v, self.xr], [v_next]),
        }

    def initial_state(self) -> np.ndarray:
        xr0 = np.asarray(self.spec.robot_starts, dtype=float)[: self.n_r].reshape(-1)
        return np.concatenate([xr0, np.asarray(self.spec.initial, dtype=float),
                               np.full(self.n_p, self.settings.variance0)])


class SensingPlant(ProximityPlant):
    """The true process: Euler–Maruyama on ``f_µ`` with ``σ_w dW``; robots clipped to the box.

    ``x_{k+1} = x_k + Δt f_µ(x_k, ρ_a ⊙ u_p) + sqrt(Δt) σ_w ⊙ ξ_k``, ``ξ_k ~ N(0, I)``.
    """

    def __init__(self, model: SensingModel):
        self.model = model
        spec = model.spec
        num = model.numeric()
        super().__init__(
            drift=_mean_drift(num["mean_rhs"]),
            sigma=np.sqrt(np.asarray(spec.disturbance_variance, dtype=float)),
            x0=np.asarray(spec.initial, dtype=float),
            robot0=np.asarray(spec.robot_starts, dtype=float)[: model.n_r].reshape(-1),
            robot_lo=np.tile(spec.robot_lo, model.n_r),
            robot_hi=np.tile(spec.robot_hi, model.n_r),
            rho_a=num["rho_a"], n_inputs=model.n_u,
            columns=[f"true_{spec.kind}_{o}" for o in spec.outputs])


class SensingEstimator(ProximityEstimator):
    """Means by ``f_µ`` + (3.4), variances by (4.12); yields the controller state."""

    def __init__(self, model: SensingModel):
        self.model = model
        num = model.numeric()
        super().__init__(
            drift=_mean_drift(num["mean_rhs"]), x0=model.initial_state(),
            n_robot=model.n_r * model.d, rho_m=num["rho_m"], rho_a=num["rho_a"],
            variance_step=num["variance_step"], T_obs=model.settings.T_obs,
            perfect=model.n_r == 0)


def _mean_drift(rhs: ca.Function):
    """The process' compiled mean dynamics ``f_µ`` as a numpy function."""
    return lambda values, flows: as_vector(rhs(values, flows))
