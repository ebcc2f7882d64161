"""Every number of the canal SMPC in one place: the thesis' values and our defaults.

Values the thesis gives (§4.3–§5.2) are marked *thesis*. The rest the thesis
leaves open; they are chosen so that uncertainty matters: an unvisited pool's
predicted variance reaches the chance constraint's margin in about 200 s, a robot
crosses the 1D network in 20 s, so in scenario ``1S`` the robot has to patrol.

Numerical choices are explained where they are made:

* ``eps = 0.04`` and ``dt = 1 s``: the variance equation (4.12) has slope
  ``∂v̇/∂v = B_σ² P / √ε`` at its floor; explicit Euler keeps every variance above
  ``v_min`` exactly when ``Δτ |B_σ²| / √ε < 1`` (here 0.5). The model checks this
  when it is built. With the thesis-like ``ε = 1e-4`` the slope is −10 and Euler
  steps drive variances negative.
* ``variance_floor``: the CDF (4.29) uses a smoothly floored variance, so a
  solver's iterate with a negative variance still gets a finite probability.
* ``barrier_delta``: the log barrier (4.31) is exact above ``Π p − θ = δ`` and
  quadratic below, so it is finite everywhere.

**Disturbance regimes** (:data:`REGIMES`). ``calm`` keeps the earlier values
(withdrawal 1e-3, variance rate 1e-3 per s): the joint probability stays far above
θ, levels never reach their limits, and every competent backend scores 0 %
violations, so violation columns cannot tell backends apart. ``binding`` is chosen
by ``benchmarks/regime_probe.py`` (Ipopt, 2000 s runs; the measured table is in
``docs/regimes.md``) against these criteria: in ``1S`` the margin ``Π p − θ`` below
0.05 on at least 30 % of steps; in every robot scenario the worst pool's violation
share between 0.05 % and 3 %; ``none`` at 0 % with the lowest MAE; robots visiting
every pool. With θ = 0.8 the last criterion and the first exclude each other: up to
a variance rate of about 4e-3 the robots patrol every pool and ``Π p − θ`` stays
above 0.1 (the barrier never comes close); from about 4.5e-3 on, the 30 s plans
give up the farthest pool (its mean is held low instead, its predicted variance
grows without bound) and the margin falls below 0.05 on most steps, with no value
in between where both hold. ``binding`` takes the side of the chance constraint:
variance rate 1e-2 per s, where the margin criterion and the violation band hold
in the sensing scenarios, at the price of one or two end pools left unvisited by
some backends (which the report's robot maps show). The withdrawal of 5e-3 per s
makes the sensing-and-actuating robots serve the inflow gate: an unattended canal
drains, so their scenarios trade tracking for violations as the thesis' do.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

from mpcbench.errors import ConfigError
from mpcbench.settings import with_strict_overrides

#: ``binding``'s withdrawal (level units per s) and variance rate (level² per s)
BINDING_MEAN = -5e-3
BINDING_VARIANCE = 1e-2


@dataclass(frozen=True)
class Regime:
    """A named set of disturbance values: how hard the weather pushes the levels (4.1).

    ``disturbance_mean`` is the net withdrawal per pool (level units per s, the
    mean of ``w`` in (4.1)), ``disturbance_variance`` the Wiener increment variance
    rate ``σ²_w`` (level² per s) of (4.1) and (4.12). A network file's per-pool
    ``disturbance_scale`` / ``disturbance_variance_scale`` multiply them.
    """

    name: str
    disturbance_mean: float
    disturbance_variance: float
    description: str


#: the documented regimes; ``settings = { regime = "calm" }`` selects one
REGIMES: dict[str, Regime] = {r.name: r for r in (
    Regime("calm", -1e-3, 1e-3,
           "mild withdrawal and noise: the chance constraint never binds (joint "
           "probability above 0.99 throughout), every competent backend scores 0 % "
           "violations; useful to compare tracking and timing alone"),
    Regime("binding", BINDING_MEAN, BINDING_VARIANCE,
           "withdrawal and noise strong enough that the chance constraint (4.29)-(4.31) "
           "binds on a large share of steps and levels do cross their limits now and "
           "then, so violation measures separate backends"),
)}
DEFAULT_REGIME = "binding"


@dataclass(frozen=True)
class CanalSettings:
    """Weights, model constants and numerical settings of the canal SMPC."""

    # --- cost (4.35), thesis §5.1
    q_l: float = 0.1  # thesis: level tracking weight
    q_v: float = 1e-7  # thesis: distance-times-variance weight
    r_r: float = 0.1  # thesis: robot velocity (quartic) weight
    r_p: float = 0.1  # thesis: gate flow weight
    gamma: float = 0.1  # thesis: barrier weight
    # --- disturbance (4.1): a named regime, each value overridable
    #: which entry of REGIMES set the disturbance values below
    regime: str = DEFAULT_REGIME
    #: mean of w per pool, level units per s (negative: net withdrawal)
    disturbance_mean: float = REGIMES[DEFAULT_REGIME].disturbance_mean
    #: variance rate σ²_w of w per pool, level² per s
    disturbance_variance: float = REGIMES[DEFAULT_REGIME].disturbance_variance
    # --- variance model (4.12)-(4.20)
    b_sigma: float = -0.1  # thesis: B_σ² = −0.1 I
    eps: float = 0.04  # ε of the smooth sign (4.14)
    v_min: float = 1e-3  # variance the robot resets a pool to (4.13)
    alpha: float = 0.01  # α of the smoothed norm (4.19)
    R: float = 1.0  # potential radius (4.15)
    potential_saturation: float = 1e3  # cap of (d/R)² inside the quartic
    variance_floor: float = 5e-4  # smooth floor of σ² in (4.29)
    # --- chance constraint (4.29)-(4.31)
    theta: float = 0.8  # joint satisfaction probability
    barrier_delta: float = 0.01  # relaxed-barrier threshold
    #: "joint": the barrier on Π p_i in the stage cost (4.30)-(4.31), as in the
    #: thesis; "lifted": the same constraint with s = log Π p_i as an extra input
    #: and the path inequality s <= Σ log p_i (sparse Hessian; not for cgmres)
    chance_form: str = "joint"
    # --- measurement and actuation (3.3)-(3.6)
    L: float = 0.25  # proximity length: rho = 0.1 at 2.5 (a neighbour pool)
    T_obs: float = 5.0  # measurement time constant (3.4), s
    # --- robots (4.21)
    robot_speed: float = 1.0  # |u_r| bound per axis, units/s
    # --- time
    dt: float = 1.0  # sampling time = shooting interval, s
    N: int = 30  # intervals in the horizon (T = N dt = 30 s)
    duration: float = 2000.0  # closed-loop length, s (thesis §5)
    # --- initial controller state
    variance0: float = 0.01  # initial predicted variance of every pool

    def __post_init__(self) -> None:
        positive = ("eps", "v_min", "R", "L", "T_obs", "robot_speed", "dt", "barrier_delta",
                    "variance_floor", "potential_saturation", "duration", "variance0")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"canal setting {name!r} must be > 0, got {getattr(self, name)}")
        for name in ("q_l", "q_v", "r_r", "r_p", "gamma", "disturbance_variance"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"canal setting {name!r} must be >= 0, got "
                                  f"{getattr(self, name)}")
        if not self.b_sigma < 0:
            raise ConfigError(f"canal setting 'b_sigma' must be < 0 (a visit lowers the "
                              f"variance), got {self.b_sigma}")
        if not 0 < self.theta < 1:
            raise ConfigError(f"canal setting 'theta' must be in (0, 1), got {self.theta}")
        if not (isinstance(self.N, int) and self.N >= 1):
            raise ConfigError(f"canal setting 'N' must be an integer >= 1, got {self.N!r}")
        if self.chance_form not in ("joint", "lifted"):
            raise ConfigError(f"canal setting 'chance_form' must be 'joint' or 'lifted', "
                              f"got {self.chance_form!r}")
        if self.alpha <= 0 or self.alpha >= 1:
            raise ConfigError(f"canal setting 'alpha' must be in (0, 1), got {self.alpha}")
        if self.regime not in REGIMES:
            raise ConfigError(f"canal setting 'regime' must be one of {', '.join(REGIMES)}, "
                              f"got {self.regime!r}")

    def with_overrides(self, overrides: dict[str, Any] | None) -> CanalSettings:
        """A copy with ``overrides`` applied, strictly typed; unknown keys are a ConfigError.

        A ``regime`` sets the disturbance values first; ``disturbance_mean`` and
        ``disturbance_variance`` given beside it override the regime's.
        """
        if not overrides:
            return self
        base = self
        name = overrides.get("regime") if isinstance(overrides, dict) else None
        regime = REGIMES.get(name) if isinstance(name, str) else None
        if regime is not None:  # an unknown name fails in the checks below
            base = replace(self, disturbance_mean=regime.disturbance_mean,
                           disturbance_variance=regime.disturbance_variance)
        return with_strict_overrides(base, overrides, "canal")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


DEFAULTS = CanalSettings()

# Per-pool defaults for network files that leave them out.
POOL_DEFAULTS: dict[str, float] = {
    "area": 1.0,  # m² per level unit: flows are in level units per second
    "reference": 10.0,  # thesis: x_ref
    "max": 11.0,  # thesis: x_max
    "level0": 10.0,  # initial true level
    "disturbance_scale": 1.0,  # multiplies the regime's disturbance mean in this pool
    "disturbance_variance_scale": 1.0,  # multiplies the regime's variance rate
}
GATE_DEFAULTS: dict[str, float] = {"flow_min": 0.0, "flow_max": 0.05}
