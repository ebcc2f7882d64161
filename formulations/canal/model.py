"""A canal network as a :class:`~mpcbench.formulations.sensing.model.ProcessSpec`, (4.1)–(4.9).

The outputs are the pools' levels, the process inputs the gate flows; the mean
levels follow (4.9) with the gates scaled by robot proximity when the robots
actuate (3.6)::

    ẋ_µ = A_p x_µ + B_p (ρ_a(x_r) ⊙ u_p) + F_p µ_w

with ``A_p``, ``B_p`` from the network (:mod:`.network`) and the disturbance mean
``µ_w`` and variance rate ``σ²_w`` per pool from the settings' regime. The rest of
the model — variances (4.12)–(4.15), chance barrier (4.29)–(4.31), cost (4.35) —
is the shared :class:`~mpcbench.formulations.sensing.model.SensingModel`.

Scenarios: the rows of Tables 5.1/5.2 (:data:`SCENARIOS`); with no robot
(``none``, every level measured by a fixed sensor) ``P ≡ 1`` and the variance
stays at its floor.

**Known withdrawals and delays** (``docs/networks.md``). A pool's constant
``offtake`` ``q`` joins the disturbance mean: ``µ_i = µ_w,i − q_i / A_i``
(:func:`mean_rate`). A network with an offtake schedule gives the controller a
clock state ``t`` (``ṫ = 1``, group :data:`CLOCK`) and the smoothed schedule
``−q̃_i(t) / A_i`` in ``f_µ`` (:mod:`.schedule`). A pool with a delay ``τ_i > 0``
gets, with ``delay_model = "shift"``, ``m_i = round(τ_i / Δt)`` connection states
(4.3) ``z_i,1..m_i`` (group :data:`DELAYED_INFLOW`, flow units) that carry its
inflow ``q_in,i = Σ_{j into i} q_j`` down a shift register::

    ż_i,1 = (q_in,i − z_i,1) / Δt,   ż_i,k = (z_i,k−1 − z_i,k) / Δt,
    A_i ẋ_µ,i = z_i,m_i − Σ_{j out of i} q_j + A_i µ_i

Under the transcription's Euler step over ``Δt`` this is exactly ``z_i,k ← z_i,k−1``:
the pool receives the inflow of ``m_i`` intervals before, as the plant does for a
delay on the grid; with RK4 it is a chain of ``m_i`` first-order lags. The cost is
``Σ_i m_i`` states.

**Rate limits.** A gate with ``rate_max`` ``r_j`` gets a state ``y_j`` (group
:data:`PREVIOUS_FLOW`, flow units, 0 at the start: the gates were closed) with
``ẏ_j = (ρ_a,j q_j − y_j) / Δt`` — under the Euler step ``y_j ← ρ_a,j q_j``, the flow
applied over the previous interval, which the estimator carries from step to step —
and two path inequalities per stage, ``|ρ_a,j q_j − y_j| ≤ r_j Δt``: each interval's
applied flow differs from the previous one's by at most ``r_j Δt``, the first from the
flow last applied to the canal. With RK4 ``y_j`` is a first-order lag and the
limit approximate. Backends without path inequalities (C/GMRES) refuse such a
network. Networks with no schedule, modelled delay or rate limit give the OCP of
(4.9) alone, with no extra state.
"""

from __future__ import annotations

import math
import warnings

import casadi as ca
import numpy as np

from mpcbench.errors import FormulationError
from mpcbench.formulations.canal.defaults import MAX_DELAY_STATES, CanalSettings
from mpcbench.formulations.canal.network import Network
from mpcbench.formulations.sensing.formulation import Scenario, scenario_table
from mpcbench.formulations.sensing.model import Drift, KnownStates, MeanDynamics, ProcessSpec

#: state groups of the known states: the schedule's clock, the inflows in transit, the
#: rate-limited gates' flows of the previous interval
CLOCK, DELAYED_INFLOW, PREVIOUS_FLOW = "clock", "delayed_inflow", "previous_flow"

SCENARIOS: dict[str, Scenario] = scenario_table(
    Scenario("none", 0, False, "no robot; every level measured exactly (baseline)"),
    Scenario("1S", 1, False, "one robot sensing"),
    Scenario("2S", 2, False, "two robots sensing"),
    Scenario("1SA", 1, True, "one robot sensing and actuating"),
    Scenario("2SA", 2, True, "two robots sensing and actuating"),
)


def level_dynamics(network: Network, mu_w: np.ndarray) -> tuple[MeanDynamics, Drift]:
    """The mean level dynamics (4.9), symbolic and on numbers (``A_p = 0``: integrators)."""
    A, B = ca.DM(network.A), ca.DM(network.B)
    B_num = network.B

    def dynamics(levels: ca.SX, flows: ca.SX) -> ca.SX:
        return ca.mtimes(A, levels) + ca.mtimes(B, flows) + mu_w

    def drift(levels: np.ndarray, flows: np.ndarray) -> np.ndarray:
        return B_num @ flows + mu_w

    return dynamics, drift


def mean_rate(network: Network, settings: CanalSettings) -> np.ndarray:
    """The constant part of each pool's mean level rate ``F_p µ_w`` of (4.9): the
    disturbance mean less the constant offtake, ``µ_w,i − q_i / A_i`` (level units per s)."""
    mu_w, _ = network.disturbances(settings.disturbance_mean, settings.disturbance_variance)
    rates = network.offtake_rates
    return mu_w - rates if np.any(rates) else mu_w


def delay_intervals(network: Network, settings: CanalSettings) -> np.ndarray:
    """Shift-register length ``m_i`` of each pool in the controller's model: ``τ_i / Δt``
    rounded to the nearest integer (halves up) with ``delay_model = "shift"``, else 0.

    Warns (one line each) when a delay is not a multiple of ``Δt`` (the model then
    delays by ``m_i Δt``, the plant by ``τ_i``) or exceeds the horizon ``N Δt`` (a
    flow decided now reaches the pool only after the plan ends), whatever the model;
    refuses more than :data:`~.defaults.MAX_DELAY_STATES` register states in all.
    """
    s, taus = settings, network.delays
    horizon = s.N * s.dt
    for name, tau in zip(network.pool_names, taus, strict=True):
        if tau > horizon:
            warnings.warn(f"canal network {network.name!r}: pool {name!r}'s delay {tau:g} s "
                          f"exceeds the horizon N·dt = {horizon:g} s; its inflow decided now "
                          "arrives after the plan ends", stacklevel=3)
    if s.delay_model != "shift":
        return np.zeros(network.n_pools, dtype=int)
    steps = np.floor(taus / s.dt + 0.5)
    if steps.sum() > MAX_DELAY_STATES:
        raise FormulationError(
            f"canal network {network.name!r}: its pools' delays need {steps.sum():,.0f} "
            f"shift-register states at dt = {s.dt:g} s (limit {MAX_DELAY_STATES:,}); use a "
            "larger dt or delay_model = \"none\"")
    steps = steps.astype(int)
    for name, tau, m in zip(network.pool_names, taus, steps, strict=True):
        if not math.isclose(tau, m * s.dt, rel_tol=1e-9, abs_tol=1e-12):
            warnings.warn(f"canal network {network.name!r}: pool {name!r}'s delay {tau:g} s "
                          f"is not a multiple of dt = {s.dt:g} s; the controller's model "
                          f"delays its inflow by {m} interval(s), {m * s.dt:g} s",
                          stacklevel=3)
    return steps


def known_states(network: Network, settings: CanalSettings, mu: np.ndarray
                 ) -> KnownStates | None:
    """The clock, the delayed inflows and the previous flows of the module docstring,
    or ``None`` (none of them)."""
    net, dt = network, settings.dt
    schedules, m = net.schedules, delay_intervals(network, settings)
    limited = np.flatnonzero(np.isfinite(net.rate_limits))
    if not schedules and not m.any() and not limited.size:
        return None
    names, groups = (["clock"], {CLOCK: (0,)}) if schedules else ([], {})
    last = {}  # delayed pool -> index of its register's last state
    for i, pool in enumerate(net.pool_names):
        names += [f"delayed_inflow_{pool}_{k + 1}" for k in range(m[i])]
        if m[i]:
            last[i] = len(names) - 1
    if last:
        groups[DELAYED_INFLOW] = tuple(range(1 if schedules else 0, len(names)))
    previous = len(names)  # index of the first previous flow
    names += [f"previous_flow_{net.gate_names[j]}" for j in limited]
    if limited.size:
        groups[PREVIOUS_FLOW] = tuple(range(previous, len(names)))
    step_limit = ca.DM(net.rate_limits[limited] * dt)
    B = net.B.copy()
    B[list(last)] = np.minimum(B[list(last)], 0.0)  # a delayed pool's inflows wait
    A, B_now = ca.DM(net.A), ca.DM(B)
    feed = {i: ca.DM(net.inflow_incidence[i : i + 1]) for i in last}
    area = net.pool_array("area")

    def rate(z: ca.SX, flows: ca.SX) -> ca.SX:
        out = [ca.SX(1)] if schedules else []
        for i, end in last.items():
            first = end - m[i] + 1
            out.append((ca.mtimes(feed[i], flows) - z[first]) / dt)
            out += [(z[k - 1] - z[k]) / dt for k in range(first + 1, end + 1)]
        out += [(flows[j] - z[previous + n]) / dt for n, j in enumerate(limited)]
        return ca.vertcat(*out)

    def rate_rows(z: ca.SX, flows: ca.SX) -> ca.SX:
        change = flows[limited.tolist()] - z[previous:]
        return ca.vertcat(change - step_limit, -change - step_limit)

    def mean_dynamics(levels: ca.SX, flows: ca.SX, z: ca.SX) -> ca.SX:
        out = ca.mtimes(A, levels) + ca.mtimes(B_now, flows) + mu
        arrived = [z[last[i]] / area[i] if i in last else ca.SX(0) for i in range(net.n_pools)]
        out = out + ca.vertcat(*arrived)
        return out - schedules.smooth(z[0], dt) if schedules else out

    # typical magnitudes: the run's length for the clock, the largest inflow for a register
    top = np.maximum(np.abs(net.flow_bounds[1]), np.abs(net.flow_bounds[0]))
    scale = [settings.duration] if schedules else []
    for i in last:
        scale += [max(float(net.inflow_incidence[i] @ top), 1e-12)] * int(m[i])
    scale += [max(float(top[j]), 1e-12) for j in limited]
    return KnownStates(names=tuple(names), groups=groups, initial=np.zeros(len(names)),
                       rate=rate, mean_dynamics=mean_dynamics, scale=np.array(scale),
                       inequalities=rate_rows if limited.size else None)


def canal_spec(network: Network, settings: CanalSettings, scenario: Scenario) -> ProcessSpec:
    """The canal ``network`` under ``settings`` as the shared layer's process."""
    s, net = settings, network
    _, sigma2_w = net.disturbances(s.disturbance_mean, s.disturbance_variance)
    mu_w = mean_rate(net, s)
    dynamics, drift = level_dynamics(net, mu_w)
    lo, hi = net.robot_bounds
    return ProcessSpec(
        name=f"canal_{net.name}_{scenario.name}", kind="level",
        outputs=tuple(net.pool_names), points=net.measurement_points,
        reference=net.pool_array("reference"), upper=net.pool_array("max"),
        tracking=np.ones(net.n_pools), initial=net.pool_array("level0"),
        disturbance_variance=sigma2_w, dynamics=dynamics, drift=drift,
        inputs=tuple(f"flow_{g}" for g in net.gate_names), input_lb=net.flow_bounds[0],
        input_ub=net.flow_bounds[1], input_nominal=np.zeros(net.n_gates),
        input_group="gate_flow",
        robot_lo=lo, robot_hi=hi, robot_starts=net.robot_starts,
        actuation_points=net.actuation_points, lower=net.lower_limits,
        known=known_states(net, s, mu_w),
    )
