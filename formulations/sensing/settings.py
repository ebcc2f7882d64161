"""Settings shared by the sensed-process formulations (tanks, field): cost, variance, time.

Every number a sensed-process formulation uses lives in a frozen dataclass derived
from :class:`SensingSettings`; the family's ``defaults.py`` documents its own values.
Values marked *thesis* are those of the canal study (§5.1); the variance-model
constants are the canal's, for the same numerical reasons (see
:mod:`formulations.canal.defaults`): ``dt·|B_σ²|/√ε < 1`` keeps explicit Euler of
(4.12) above ``v_min``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, TypeVar

from mpcbench.errors import ConfigError
from mpcbench.settings import with_strict_overrides

S = TypeVar("S", bound="SensingSettings")


@dataclass(frozen=True)
class SensingSettings:
    """Weights, model constants and numerical settings common to sensed processes."""

    # --- cost, shaped like (4.35)
    q_l: float = 0.1  # thesis: tracking weight
    q_v: float = 1e-7  # thesis: distance-times-variance weight. Larger values (1e-2 tried)
    # make the robots seek the variance-weighted centroid, and make the convex-qp
    # backend's SCP cycle (the term's Hessian is indefinite and gets projected)
    r_r: float = 0.1  # thesis: robot velocity (quartic) weight
    r_p: float = 0.1  # thesis: process-input weight (on the deviation from nominal)
    gamma: float = 0.1  # thesis: barrier weight
    # --- variance model (4.12)-(4.20), as the canal
    b_sigma: float = -0.1  # thesis: B_σ² = −0.1 I
    eps: float = 0.04  # ε of the smooth sign (4.14)
    v_min: float = 1e-3  # variance a visit resets to (4.13)
    alpha: float = 0.01  # α of the smoothed norm (4.19)
    R: float = 0.5  # potential radius (4.15); P ≈ (R/d)⁴ far away, so with points ≥ 3 R
    # apart a robot half-way resets neither variance (0.1 P < σ²_w)
    potential_saturation: float = 1e3  # cap of (d/R)² inside the quartic
    variance_floor: float = 5e-4  # smooth floor of σ² in (4.29)
    # --- chance constraint (4.29)-(4.31)
    theta: float = 0.8  # joint satisfaction probability (= canal, see defaults.py)
    barrier_delta: float = 0.01  # relaxed-barrier threshold
    # --- measurement (3.3)-(3.4)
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

    #: settings that must be strictly positive
    POSITIVE = ("eps", "v_min", "R", "L", "T_obs", "robot_speed", "dt", "barrier_delta",
                "variance_floor", "potential_saturation", "duration")

    def __post_init__(self) -> None:
        family = type(self).__name__
        for name in self.POSITIVE:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{family} setting {name!r} must be > 0, "
                                  f"got {getattr(self, name)}")
        if not 0 < self.theta < 1:
            raise ConfigError(f"{family} setting 'theta' must be in (0, 1), got {self.theta}")
        if not (isinstance(self.N, int) and self.N >= 1):
            raise ConfigError(f"{family} setting 'N' must be an integer >= 1, got {self.N!r}")
        if not 0 < self.alpha < 1:
            raise ConfigError(f"{family} setting 'alpha' must be in (0, 1), got {self.alpha}")

    def with_overrides(self: S, overrides: dict[str, Any] | None) -> S:
        """A copy with ``overrides`` applied, strictly typed (:mod:`mpcbench.settings`)."""
        return with_strict_overrides(self, overrides, type(self).__name__)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
