"""The settings every robot-sensed formulation shares: cost, variance model, time.

Each family's settings are a frozen dataclass derived from :class:`SensingSettings`
that adds only the family's own numbers and documents its values in its
``defaults.py``. Values marked *thesis* are those of the canal study (§5.1). The
rest the thesis leaves open; the numerical ones are chosen as follows:

* ``eps = 0.04`` and ``dt = 1 s``: the variance equation (4.12) has slope
  ``∂v̇/∂v = B_σ² P / √ε`` at its floor; explicit Euler keeps every variance above
  ``v_min`` exactly when ``Δτ |B_σ²| / √ε < 1`` (here 0.5). The model checks this
  when it is built (:func:`~mpcbench.formulations.sensing.model.check_settings`). With the
  thesis-like ``ε = 1e-4`` the slope is −10 and Euler steps drive variances negative.
* ``variance_floor``: the CDF (4.29) uses a smoothly floored variance, so a
  solver's iterate with a negative variance still gets a finite probability.
* ``barrier_delta``: the log barrier (4.31) is exact above ``Π p − θ = δ`` and
  quadratic below, so it is finite everywhere.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, ClassVar, TypeVar

from mpcbench.errors import ConfigError
from mpcbench.settings import with_strict_overrides

S = TypeVar("S", bound="SensingSettings")


@dataclass(frozen=True)
class SensingSettings:
    """Weights, model constants and numerical settings common to robot-sensed processes."""

    # --- cost (4.35)
    q_l: float = 0.1  # thesis: tracking weight
    q_v: float = 1e-7  # thesis: distance-times-variance weight. Larger values (1e-2 tried)
    # make the robots seek the variance-weighted centroid, and make the convex-qp
    # backend's SCP cycle (the term's Hessian is indefinite and gets projected)
    r_r: float = 0.1  # thesis: robot velocity (quartic) weight
    r_p: float = 0.1  # thesis: process-input weight (on the deviation from nominal)
    gamma: float = 0.1  # thesis: barrier weight
    # --- disturbance (4.1)
    disturbance_variance: float = 1e-3  # σ²_w of every output, Wiener variance per s
    # --- variance model (4.12)-(4.20)
    b_sigma: float = -0.1  # thesis: B_σ² = −0.1 I
    eps: float = 0.04  # ε of the smooth sign (4.14)
    v_min: float = 1e-3  # variance a visit resets to (4.13)
    alpha: float = 0.01  # α of the smoothed norm (4.19)
    R: float = 0.5  # potential radius (4.15); P ≈ (R/d)⁴ far away, so with points ≥ 3 R
    # apart a robot half-way resets neither variance (0.1 P < σ²_w)
    potential_saturation: float = 1e3  # cap of (d/R)² inside the quartic
    variance_floor: float = 5e-4  # smooth floor of σ² in (4.29)
    # --- chance constraint (4.29)-(4.31)
    theta: float = 0.8  # joint satisfaction probability
    barrier_delta: float = 0.01  # relaxed-barrier threshold
    # --- measurement and actuation (3.3)-(3.6)
    L: float = 0.25  # proximity length
    T_obs: float = 5.0  # measurement time constant (3.4), s
    # --- robots (4.21)
    robot_speed: float = 1.0  # |u_r| bound per axis, units/s
    # --- time
    dt: float = 1.0  # sampling time = shooting interval, s
    N: int = 30  # intervals in the horizon
    duration: float = 600.0  # closed-loop length, s
    # --- initial controller state
    variance0: float = 0.01  # initial predicted variance of every output

    #: the family's name in messages ("canal setting 'dt' must be > 0")
    FAMILY: ClassVar[str] = "sensing"
    #: settings that must be strictly positive
    POSITIVE: ClassVar[tuple[str, ...]] = (
        "eps", "v_min", "R", "L", "T_obs", "robot_speed", "dt", "barrier_delta",
        "variance_floor", "potential_saturation", "duration", "variance0")
    #: settings that must not be negative
    NONNEGATIVE: ClassVar[tuple[str, ...]] = ("q_l", "q_v", "r_r", "r_p", "gamma",
                                              "disturbance_variance")

    def __post_init__(self) -> None:
        where = f"{self.FAMILY} setting"
        for name in self.POSITIVE:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{where} {name!r} must be > 0, got {getattr(self, name)}")
        for name in self.NONNEGATIVE:
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{where} {name!r} must be >= 0, got {getattr(self, name)}")
        if not self.b_sigma < 0:
            raise ConfigError(f"{where} 'b_sigma' must be < 0 (a visit lowers the "
                              f"variance), got {self.b_sigma}")
        if not 0 < self.theta < 1:
            raise ConfigError(f"{where} 'theta' must be in (0, 1), got {self.theta}")
        if not (isinstance(self.N, int) and self.N >= 1):
            raise ConfigError(f"{where} 'N' must be an integer >= 1, got {self.N!r}")
        if not 0 < self.alpha < 1:
            raise ConfigError(f"{where} 'alpha' must be in (0, 1), got {self.alpha}")

    def with_overrides(self: S, overrides: dict[str, Any] | None) -> S:
        """A copy with ``overrides`` applied, strictly typed (:mod:`mpcbench.settings`);
        an unknown name or a wrong type is a one-line :class:`ConfigError`."""
        if not overrides:
            return self
        return with_strict_overrides(self._before(overrides), overrides, self.FAMILY)

    def _before(self: S, overrides: dict[str, Any]) -> S:
        """The settings ``overrides`` are applied to (a family may first apply a preset)."""
        return self

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
