"""A process whose outputs are measured by mobile robots: the controller's model and OCP.

The chapter-3 template (thesis §3, §3.1) for any process. A family (canal, tanks,
field) describes its process in a :class:`ProcessSpec` — output names and
measurement points, mean dynamics ``f_µ``, disturbance variances, input bounds,
references and limits — and :class:`SensingModel` builds the controller's model::

    ẋ_r    = u_r                                                 (3.2), (4.21)
    ẋ_µ    = f_µ(x_µ, ρ_a(x_r) ⊙ u_p)                             (3.7), (3.6)
    ẋ_σ²,i = σ²_w,i + B_σ² ssgn(x_σ²,i, v_min) P(x_r, m_i)       (3.8) as (4.12)–(4.15)

with the stage cost (4.35) — tracking, distance times variance, quartic robot
effort, process-input effort, and the relaxed barrier (4.31) on the joint
satisfaction probability (4.29)–(4.30) of ``x_µ,i ≤ x_max,i``, or the same
constraint lifted (:func:`~mpcbench.formulations.sensing.functions.lifted_chance_barrier`).
``ρ_a ≡ 1`` unless the robots actuate; with no robot (perfect information) ``P ≡ 1``.

State ``x = (x_r, x_µ, x_σ²)``, input ``u = (u_r, u_p[, s])`` ((4.36)); their groups
are :data:`ROBOT_POSITION`, the means and variances (``<kind>_mean``,
``<kind>_variance``: :func:`mean_group`, :func:`variance_group`), :data:`ROBOT_VELOCITY`,
the spec's input group and :data:`CHANCE_LIFT`, so that every backend (also the convex-QP
relaxation, which tightens the means by the variances) applies to every family. A
process may append states it knows exactly, ``x = (x_r, x_µ, x_σ², z)``
(:class:`KnownStates`: a clock, inputs in transit); without them the layout is the above.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcbench.errors import FormulationError
from mpcbench.formulations.sensing import functions as fn
from mpcbench.formulations.sensing.settings import SensingSettings
from mpcbench.ocp import OCP, ChanceConstraint
from mpcbench.problem import MetricSpec
from mpcbench.scaling import Scaling, box_scale

#: mean dynamics ``f_µ(x_µ, applied_flows) -> ẋ_µ`` (CasADi SX in, SX out)
MeanDynamics = Callable[[ca.SX, ca.SX], ca.SX]
#: the same on numbers: ``(x_µ, applied_flows) -> ẋ_µ`` (numpy in, numpy out)
Drift = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: state and input groups of the layout (4.36)
ROBOT_POSITION = "robot_position"
ROBOT_VELOCITY, CHANCE_LIFT = "robot_velocity", "chance_lift"


@dataclass(frozen=True)
class KnownStates:
    """States the controller knows exactly beside ``(x_r, x_µ, x_σ²)``: a clock, inputs in transit.

    They extend the layout (4.36) after the variances, ``x = (x_r, x_µ, x_σ², z)``,
    with ``ż = rate(z, ρ_a ⊙ u_p)`` and the means following ``mean_dynamics(x_µ,
    ρ_a ⊙ u_p, z)`` in place of the spec's ``dynamics`` (e.g. the connection states
    of (4.3) feeding (4.4)). The estimator advances them by the controller's own Euler
    step; the plant is the family's (a process with known states brings its own).
    Unbounded; no cost; they may enter path inequalities ``inequalities(z, ρ_a ⊙ u_p) ≤ 0``
    (e.g. a rate limit on the applied inputs against the previous ones).
    """

    #: one state name each (the OCP's state names)
    names: tuple[str, ...]
    #: state groups, as indices into ``names``
    groups: dict[str, tuple[int, ...]]
    #: their value at the start of a closed loop
    initial: np.ndarray
    #: ``ż(z, applied inputs)`` (CasADi SX in, SX out)
    rate: Callable[[ca.SX, ca.SX], ca.SX]
    #: ``ẋ_µ(x_µ, applied inputs, z)``, replacing the spec's ``dynamics`` in the model
    mean_dynamics: Callable[[ca.SX, ca.SX, ca.SX], ca.SX]
    #: typical magnitude of each, for problem scaling (:meth:`SensingModel.scaling`);
    #: ``None``: 1
    scale: np.ndarray | None = None
    #: path inequalities ``g(z, applied inputs) ≤ 0`` of every stage (CasADi SX in, SX
    #: column out); ``None``: none
    inequalities: Callable[[ca.SX, ca.SX], ca.SX] | None = None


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
        One name per uncertain process state (pool, tank, cell).
    points
        Measurement point of each output, shape ``(n_p, d)``; ``d`` is the robots' dimension.
    reference, upper
        Per output: tracking reference (also the metrics' MAE reference) and the
        chance-constrained upper limit ``x_max``.
    lower
        Per output lower limit ``x_min`` (``−inf`` where there is none), or ``None``
        for none at all: the chance constraint (4.29)–(4.30) then asks every output to
        lie within ``[x_min, x_max]`` and the metrics measure both sides.
    tracking
        Per-output multiplier of ``q_l`` in the tracking term (0 = not tracked).
    initial
        Initial true and estimated mean of every output.
    disturbance_variance
        ``σ²_w`` per output (Wiener increment variance per second).
    dynamics
        ``f_µ(x_µ, applied_flows)`` including the disturbance mean.
    inputs, input_lb, input_ub, input_nominal, input_group
        Names (the OCP's input names), bounds and nominal value of the process inputs
        ``u_p`` (the process-input effort of (4.35) is taken on ``u_p − input_nominal``),
        and the name of their input group.
    robot_lo, robot_hi
        Workspace box of each robot, shape ``(d,)``.
    robot_starts
        Start of each robot the family offers, shape ``(n_max, d)``.
    actuation_points
        Where each process input is operated, ``(n_flows, d)``; used only when robots actuate.
    drift
        ``dynamics`` on numbers, for plant and estimator; ``None``: ``dynamics``
        evaluated as a CasADi function.
    variance_grouping
        How (4.12) groups its product (:func:`~mpcbench.toolkit.variance_rate`):
        ``"input"`` as written, ``"gain"`` for the same up to rounding. A closed loop
        amplifies rounding, so a family keeps the grouping its results were made with.
    known
        States the controller knows exactly (:class:`KnownStates`), appended to the
        state; ``None``: the layout (4.36) alone.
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
    inputs: tuple[str, ...]
    input_lb: np.ndarray
    input_ub: np.ndarray
    input_nominal: np.ndarray
    input_group: str
    robot_lo: np.ndarray
    robot_hi: np.ndarray
    robot_starts: np.ndarray
    actuation_points: np.ndarray | None = None
    drift: Drift | None = None
    variance_grouping: str = "input"
    lower: np.ndarray | None = None
    known: KnownStates | None = None

    @property
    def dimension(self) -> int:
        return int(np.atleast_2d(self.points).shape[1])

    @property
    def lower_limits(self) -> np.ndarray | None:
        """The lower limits as floats if at least one is finite, else ``None``."""
        if self.lower is None:
            return None
        lower = np.asarray(self.lower, dtype=float).reshape(-1)
        return lower if np.isfinite(lower).any() else None


def check_settings(settings: SensingSettings, robots: int) -> None:
    """Euler-stable variance step and a positive potential, or a :class:`FormulationError`.

    At ``v > v_min`` one Euler step of (4.12) lowers ``v − v_min`` by at most
    ``Δτ |B_σ²| (v − v_min) / √ε``, so ``Δτ |B_σ²| / √ε < 1`` keeps every variance
    above ``v_min``. The smooth minimum (4.16)–(4.20) of ``n`` robots lies at most
    ``(n − 1) √α / 2`` below the true one, which must keep ``P`` of (4.15) positive.
    """
    s = settings
    ratio = s.dt * abs(s.b_sigma) / math.sqrt(s.eps)
    if ratio >= 1:
        raise FormulationError(
            f"variance update (4.12) is unstable for explicit Euler: Δτ·|B_σ²|/√ε = "
            f"{ratio:.3g} ≥ 1 with Δτ = dt = {s.dt} s and ε = eps = {s.eps}; "
            f"use dt < {math.sqrt(s.eps) / abs(s.b_sigma):.3g} s or "
            f"eps > {(s.dt * s.b_sigma) ** 2:.3g}"
        )
    if robots > 1 and (robots - 1) * math.sqrt(s.alpha) / 2 >= 0.5:
        raise FormulationError("alpha too large: the smooth minimum could make P negative")


def mean_group(kind: str) -> str:
    """The state group of the estimated means ``x_µ`` of outputs of ``kind``."""
    return f"{kind}_mean"


def variance_group(kind: str) -> str:
    """The state group of the predicted variances ``x_σ²`` of outputs of ``kind``."""
    return f"{kind}_variance"


def state_input_groups(n_robot: int, n_out: int, n_in: int, input_group: str, kind: str
                       ) -> tuple[dict[str, tuple[int, ...]], dict[str, tuple[int, ...]]]:
    """Groups of the layout ``x = (x_r, x_µ, x_σ²)``, ``u = (u_r, u_p)`` ((4.36)).

    ``n_robot`` robot coordinates, ``n_out`` outputs of ``kind`` (means and
    variances), ``n_in`` process inputs in the group ``input_group``.
    """
    x_groups = {
        ROBOT_POSITION: tuple(range(n_robot)),
        mean_group(kind): tuple(range(n_robot, n_robot + n_out)),
        variance_group(kind): tuple(range(n_robot + n_out, n_robot + 2 * n_out)),
    }
    u_groups = {
        ROBOT_VELOCITY: tuple(range(n_robot)),
        input_group: tuple(range(n_robot, n_robot + n_in)),
    }
    return x_groups, u_groups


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
    lifted
        The chance constraint in the lifted form: ``s = log Π p_i`` as an extra
        input with the path inequality ``s ≤ Σ log p_i`` and the barrier on ``s``;
        otherwise the joint barrier (4.30)–(4.31) in the stage cost.
    """

    def __init__(self, spec: ProcessSpec, settings: SensingSettings, robots: int,
                 actuating: bool = False, lifted: bool = False):
        check_settings(settings, robots)
        if robots > len(spec.robot_starts):
            raise FormulationError(
                f"{spec.name}: {robots} robots asked, only {len(spec.robot_starts)} start "
                "positions are defined; add robot starts"
            )
        if actuating and (robots == 0 or spec.actuation_points is None):
            raise FormulationError(f"{spec.name}: actuation needs robots and actuation points")
        self.spec, self.settings = spec, settings
        self.n_r, self.d, self.actuating = robots, spec.dimension, actuating
        self.n_p, self.n_u = len(spec.outputs), len(spec.inputs)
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
        known = spec.known
        #: the known states z (:class:`KnownStates`), empty without
        self.z = ca.SX.sym("z", len(known.names)) if known else ca.SX(0, 1)
        if known is None:
            xm_dot = spec.dynamics(self.xm, self.flows_applied)
        else:
            xm_dot = known.mean_dynamics(self.xm, self.flows_applied, self.z)
        v_dot = fn.variance_rate(spec.disturbance_variance, s.b_sigma, self.v, s.v_min, s.eps,
                                 self.P, spec.variance_grouping)
        #: the lifted chance constraint's s = log Π p_i (an input), or None (joint form)
        self.log_joint = ca.SX.sym("log_joint") if lifted else None
        lift = [self.log_joint] if lifted else []
        extra = [] if known is None else [self.z]
        self.x = ca.vertcat(self.xr, self.xm, self.v, *extra)
        self.u = ca.vertcat(self.ur, self.up, *lift)
        z_dot = [] if known is None else [known.rate(self.z, self.flows_applied)]
        self.f = ca.vertcat(self.ur, xm_dot, v_dot, *z_dot)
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
        """Stage cost (4.35), term by term."""
        s, spec = self.settings, self.spec
        w = np.asarray(spec.tracking, dtype=float)
        tracking = 0.5 * s.q_l * ca.sum1(ca.DM(w) * (self.xm - spec.reference) ** 2)
        process_effort = 0.5 * s.r_p * ca.sumsqr(self.up - spec.input_nominal)
        return fn.stage_cost_terms(tracking, process_effort, self.robots, points, self.xm,
                                   self.v, self.ur, self.n_r, spec.upper, s,
                                   log_joint=self.log_joint, x_min=spec.lower_limits)

    def path_inequalities(self) -> ca.SX:
        """``s − Σ log p_i ≤ 0`` in the lifted form (none in the joint form), then the
        known states' inequalities (:attr:`KnownStates.inequalities`), if any."""
        rows = []
        if self.log_joint is not None:
            rows.append(fn.lifted_chance_constraint(
                self.log_joint, self.xm, self.v, self.spec.upper,
                self.settings.variance_floor, self.spec.lower_limits))
        known = self.spec.known
        if known is not None and known.inequalities is not None:
            rows.append(known.inequalities(self.z, self.flows_applied))
        return ca.vertcat(*rows) if rows else ca.SX(0, 1)

    # ------------------------------------------------------------------ OCP
    def names(self) -> tuple[list[str], list[str], dict, dict]:
        axes = "xyz"[: self.d]
        spec = self.spec
        pos = [f"robot{j + 1}_{a}" for j in range(self.n_r) for a in axes]
        vel = [f"robot{j + 1}_v{a}" for j in range(self.n_r) for a in axes]
        x_names = (pos + [f"{spec.kind}_{o}" for o in spec.outputs]
                   + [f"var_{o}" for o in spec.outputs])
        u_names = vel + list(spec.inputs)
        x_groups, u_groups = state_input_groups(self.n_r * self.d, self.n_p, self.n_u,
                                                spec.input_group, spec.kind)
        if self.log_joint is not None:
            u_names.append("log_joint_probability")
            u_groups[CHANCE_LIFT] = (len(u_names) - 1,)
        if spec.known is not None:
            start = len(x_names)
            x_names += list(spec.known.names)
            x_groups.update({g: tuple(start + i for i in idx)
                             for g, idx in spec.known.groups.items()})
        return x_names, u_names, x_groups, u_groups

    def ocp(self) -> OCP:
        s, spec = self.settings, self.spec
        inf = np.full(self.n_p, np.inf)
        free = np.full(self.z.numel(), np.inf)  # the known states: unbounded
        x_lb = np.concatenate([np.tile(spec.robot_lo, self.n_r), -inf, -inf, -free])
        x_ub = np.concatenate([np.tile(spec.robot_hi, self.n_r), inf, inf, free])
        speed = np.full(self.n_r * self.d, s.robot_speed)
        lift = 0 if self.log_joint is None else 1  # s in (-inf, 0]: log of a probability
        x_names, u_names, x_groups, u_groups = self.names()
        return OCP(
            x=self.x, u=self.u, p=ca.SX(0, 1), f=self.f,
            l=sum(self.cost_terms.values(), ca.SX(0)),
            l_terminal=ca.SX(0),  # (4.34): no terminal cost
            x_lb=x_lb, x_ub=x_ub,
            u_lb=np.concatenate([-speed, spec.input_lb, np.full(lift, -np.inf)]),
            u_ub=np.concatenate([speed, spec.input_ub, np.zeros(lift)]),
            g=self.path_inequalities(),
            horizon=s.N * s.dt, N=s.N,
            state_names=tuple(x_names), input_names=tuple(u_names),
            state_groups=x_groups, input_groups=u_groups,
            cost_terms=self.cost_terms, name=spec.name,
            chance_constraint=ChanceConstraint(
                upper=tuple(np.asarray(spec.upper, dtype=float)), theta=s.theta,
                mean_group=mean_group(spec.kind), variance_group=variance_group(spec.kind),
                variance_floor=s.variance_floor,
                lower=None if spec.lower_limits is None else tuple(spec.lower_limits),
                lifted=self.log_joint is not None),
        )

    def metrics(self) -> MetricSpec:
        travel = tuple(tuple(range(j * self.d, (j + 1) * self.d)) for j in range(self.n_r))
        return MetricSpec(names=tuple(self.spec.outputs),
                          reference=np.asarray(self.spec.reference, dtype=float),
                          upper=np.asarray(self.spec.upper, dtype=float),
                          travel_groups=travel, lower=self.spec.lower_limits)

    def scaling(self, ocp: OCP) -> Scaling:
        """Problem scaling of ``ocp`` (this model's OCP) from the process' own scales.

        Every state and input with a finite box (robot positions, robot velocities,
        process inputs) is mapped onto ``[−1, 1]``; the means are measured from their
        references in units of the largest margin ``d = max_i (x_max,i − x_ref,i)`` and
        the variances in ``d²`` (one ``d``, so that the chance constraint's variance floor
        stays one number, :mod:`mpcbench.scaling`); known states by their declared
        ``scale``; other states keep their units.
        """
        spec = self.spec
        x_scale, x_offset = box_scale(ocp.x_lb, ocp.x_ub)
        u_scale, u_offset = box_scale(ocp.u_lb, ocp.u_ub)
        margin = float(np.max(np.asarray(spec.upper, dtype=float)
                              - np.asarray(spec.reference, dtype=float)))
        means = list(ocp.state_groups[mean_group(spec.kind)])
        variances = list(ocp.state_groups[variance_group(spec.kind)])
        x_scale[means], x_offset[means] = margin, np.asarray(spec.reference, dtype=float)
        x_scale[variances], x_offset[variances] = margin**2, 0.0
        known = spec.known
        if known is not None and known.scale is not None:  # after the variances
            start = self.x.numel() - len(known.names)
            x_scale[start:] = np.asarray(known.scale, dtype=float)
        return Scaling(x_scale, x_offset, u_scale, u_offset)

    # ------------------------------------------------------ numeric helpers
    def numeric(self) -> dict[str, ca.Function]:
        """Functions of the real robot positions used by plant and estimator.

        ``variance_step(v, x_r, dt)`` is one explicit Euler step of (4.12) over ``dt``,
        the controller's own discretisation. With known states, ``known_step(x_µ,
        applied inputs, z, dt)`` is the same step of the means and ``z`` together,
        ``(x_µ⁺, z⁺)`` stacked.
        """
        n = self.n_r * self.d
        dt = ca.SX.sym("dt")
        v_next = self.v + dt * self.f[n + self.n_p:n + 2 * self.n_p]
        out = {
            "rho_m": ca.Function("rho_m", [self.xr], [self.rho_m]),
            "rho_a": ca.Function("rho_a", [self.xr], [self.rho_a]),
            "mean_rhs": ca.Function("mean_rhs", [self.xm, self.up],
                                    [self.spec.dynamics(self.xm, self.up)]),
            "variance_step": ca.Function("variance_step", [self.v, self.xr, dt], [v_next]),
        }
        known = self.spec.known
        if known is not None:
            step = ca.vertcat(self.xm + dt * known.mean_dynamics(self.xm, self.up, self.z),
                              self.z + dt * known.rate(self.z, self.up))
            out["known_step"] = ca.Function("known_step", [self.xm, self.up, self.z, dt],
                                            [step])
        return out

    def initial_state(self) -> np.ndarray:
        xr0 = np.asarray(self.spec.robot_starts, dtype=float)[: self.n_r].reshape(-1)
        known = [] if self.spec.known is None else [np.asarray(self.spec.known.initial,
                                                               dtype=float)]
        return np.concatenate([xr0, np.asarray(self.spec.initial, dtype=float),
                               np.full(self.n_p, self.settings.variance0), *known])
