"""The optimal control problem IR: one continuous-time OCP, stated once.

An :class:`OCP` is what a formulation hands to every backend: the controller's
internal model (thesis (4.36)/(4.37)), its stage cost (4.35), terminal cost
(zero in the thesis, (4.34)), box bounds on states and inputs and optional path
inequalities, over a horizon ``T`` split into ``N`` intervals. Everything is CasADi
SX so that the transcription can differentiate and generate code for it.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import casadi as ca
import numpy as np
from scipy import special

from mpcbench.errors import FormulationError


@dataclass(frozen=True)
class ChanceConstraint:
    """The chance constraint a formulation's barrier stands for, as data.

    ``P(x_µ,i ≤ upper_i for every i) ≥ theta`` with ``x_µ`` the states of the OCP's
    state group ``mean_group`` and their variances those of ``variance_group``
    (thesis (4.29)–(4.30)); with ``lower`` also ``x_µ,i ≥ lower_i`` inside the same
    probability. The stage cost carries it as the relaxed log barrier (4.31).
    Backends that replace the barrier by another relaxation (the convex-QP's
    tightening) and the metrics read the limits and groups from here instead of from
    a formulation's defaults. Variances are floored at ``variance_floor`` wherever a
    standard deviation is taken.
    """

    upper: tuple[float, ...]
    theta: float
    #: state group of the means ``x_µ`` and of their variances, as the OCP names them
    mean_group: str
    variance_group: str
    variance_floor: float = 0.0
    #: lower limit per output (``-inf`` where there is none); ``None``: upper limits only
    lower: tuple[float, ...] | None = None
    #: the joint probability is lifted into an input bounded by a path inequality of the
    #: OCP (the lifted form); ``False``: the barrier on it sits in the stage cost
    lifted: bool = False

    def __post_init__(self) -> None:
        upper = tuple(float(v) for v in np.asarray(self.upper, dtype=float).reshape(-1))
        if not upper or not all(np.isfinite(upper)):
            raise FormulationError("chance constraint: 'upper' must be finite, one per output")
        if not 0.0 < self.theta < 1.0:
            raise FormulationError(f"chance constraint: theta must lie in (0, 1), got {self.theta}")
        if not self.variance_floor >= 0.0:
            raise FormulationError("chance constraint: variance_floor must be >= 0")
        object.__setattr__(self, "upper", upper)
        if self.lower is not None:
            lower = tuple(float(v) for v in np.asarray(self.lower, dtype=float).reshape(-1))
            if len(lower) != len(upper) or any(np.isnan(lower)) or np.inf in lower:
                raise FormulationError("chance constraint: 'lower' needs one value per output, "
                                       "a number or -inf (no lower limit)")
            if any(lo >= hi for lo, hi in zip(lower, upper, strict=True)):
                raise FormulationError("chance constraint: every 'lower' must be below its "
                                       "'upper'")
            object.__setattr__(self, "lower", lower if np.isfinite(lower).any() else None)

    def _standardised(self, means: np.ndarray, variances: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray | None]:
        """``(upper − µ) / σ`` and, with lower limits, ``(lower − µ) / σ`` (floored σ²)."""
        v, f = np.asarray(variances, dtype=float), self.variance_floor
        sigma2 = 0.5 * (v + f + np.sqrt((v - f) ** 2 + f**2))
        means = np.asarray(means, dtype=float)

        def z(limit: tuple[float, ...]) -> np.ndarray:
            gap = np.asarray(limit)[None, :] - means
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(sigma2 > 0, gap / np.sqrt(sigma2), np.sign(gap) * np.inf)

        return z(self.upper), (None if self.lower is None else z(self.lower))

    def probabilities(self, means: np.ndarray, variances: np.ndarray) -> np.ndarray:
        """``p_i = Φ((upper_i − µ_i) / σ_i)`` of (4.29), row by row, as the barrier sees it,
        minus ``Φ((lower_i − µ_i) / σ_i)`` with lower limits.

        ``means`` and ``variances`` have one column per output; the variance is
        floored smoothly at ``variance_floor`` as in the stage cost:
        ``(v + f + sqrt((v − f)² + f²)) / 2``.
        """
        z_upper, z_lower = self._standardised(means, variances)
        if z_lower is None:
            return special.ndtr(z_upper)
        return special.ndtr(z_upper) - special.ndtr(z_lower)

    def tail_probabilities(self, means: np.ndarray, variances: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray | None]:
        """Predicted probabilities of lying above the upper and below the lower limit
        ((4.29) per side; ``None`` for the lower side without lower limits)."""
        z_upper, z_lower = self._standardised(means, variances)
        above = 1.0 - special.ndtr(z_upper)
        return above, (None if z_lower is None else special.ndtr(z_lower))


@dataclass(frozen=True)
class OCP:
    """Continuous-time optimal control problem.

    Parameters
    ----------
    x, u, p
        SX column symbols of the state, input and parameters.
    f
        Dynamics right-hand side :math:`\\dot x = f(x, u, p)`, thesis (4.37).
    l
        Stage cost :math:`L(x, u, p)`, thesis (4.35).
    l_terminal
        Terminal cost :math:`\\phi(x, p)`, zero in the thesis (4.34).
    x_lb, x_ub, u_lb, u_ub
        Box bounds (``-inf``/``inf`` where unbounded).
    horizon
        Prediction horizon ``T`` in seconds; ``N`` intervals of ``T / N``.
    g
        Optional path inequalities :math:`g(x, u, p) \\le 0` (empty SX if none).
    state_names, input_names
        One name per state and input component (used in tables and plots).
    state_groups, input_groups
        Named index groups, e.g. ``{"robot_position": (0,), "level_mean": (1, ...)}``.
    p_default
        Parameter value used when a caller gives none.
    cost_terms
        Optional named parts of ``l`` (tracking, barrier, ...) for analysis.
    chance_constraint
        Optional :class:`ChanceConstraint` behind the barrier in ``l``.
    """

    x: ca.SX
    u: ca.SX
    p: ca.SX
    f: ca.SX
    l: ca.SX
    l_terminal: ca.SX
    x_lb: np.ndarray
    x_ub: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    horizon: float
    N: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    state_groups: Mapping[str, tuple[int, ...]] = field(default_factory=dict)
    input_groups: Mapping[str, tuple[int, ...]] = field(default_factory=dict)
    g: ca.SX = field(default_factory=lambda: ca.SX(0, 1))
    p_default: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cost_terms: Mapping[str, ca.SX] = field(default_factory=dict)
    name: str = "ocp"
    chance_constraint: ChanceConstraint | None = None

    @property
    def identifier(self) -> str:
        """``name`` as a C identifier, for generated code and CasADi function names.

        A name that is one already is kept; any other (a hyphen, a space, a non-ASCII
        letter, a leading digit, as network names from users have) has each other
        character replaced by ``_`` and a digest of the name appended, so two names
        never share generated code.
        """
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.name):
            return self.name
        digest = hashlib.sha1(self.name.encode()).hexdigest()[:8]
        return f"ocp_{re.sub(r'[^A-Za-z0-9_]', '_', self.name)}_{digest}"

    def __post_init__(self) -> None:
        nx, nu = self.x.numel(), self.u.numel()
        checks = {
            "f": (self.f.numel(), nx),
            "x_lb": (np.size(self.x_lb), nx),
            "x_ub": (np.size(self.x_ub), nx),
            "u_lb": (np.size(self.u_lb), nu),
            "u_ub": (np.size(self.u_ub), nu),
            "state_names": (len(self.state_names), nx),
            "input_names": (len(self.input_names), nu),
            "p_default": (np.size(self.p_default), self.p.numel()),
        }
        for what, (got, want) in checks.items():
            if got != want:
                raise FormulationError(f"OCP {self.name!r}: {what} has size {got}, expected {want}")
        if self.l.numel() != 1 or self.l_terminal.numel() != 1:
            raise FormulationError(f"OCP {self.name!r}: stage and terminal costs must be scalar")
        if self.N < 1 or not self.horizon > 0:
            raise FormulationError(
                f"OCP {self.name!r}: need N >= 1 and horizon > 0, got N={self.N}, "
                f"horizon={self.horizon}"
            )
        if np.any(np.asarray(self.x_lb) > np.asarray(self.x_ub)) or np.any(
            np.asarray(self.u_lb) > np.asarray(self.u_ub)
        ):
            raise FormulationError(f"OCP {self.name!r}: a lower bound exceeds its upper bound")
        cc = self.chance_constraint
        if cc is not None:
            for group in (cc.mean_group, cc.variance_group):
                if len(self.state_groups.get(group, ())) != len(cc.upper):
                    raise FormulationError(
                        f"OCP {self.name!r}: the chance constraint has {len(cc.upper)} "
                        f"limits but state group {group!r} has "
                        f"{len(self.state_groups.get(group, ()))} states")
        object.__setattr__(self, "state_groups", MappingProxyType(dict(self.state_groups)))
        object.__setattr__(self, "input_groups", MappingProxyType(dict(self.input_groups)))
        object.__setattr__(self, "cost_terms", MappingProxyType(dict(self.cost_terms)))
        for name in ("x_lb", "x_ub", "u_lb", "u_ub", "p_default"):
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def nx(self) -> int:
        return int(self.x.numel())

    @property
    def nu(self) -> int:
        return int(self.u.numel())

    @property
    def np_(self) -> int:
        return int(self.p.numel())

    @property
    def ng(self) -> int:
        return int(self.g.numel())

    @property
    def dt(self) -> float:
        """Length of one shooting interval, ``T / N``."""
        return self.horizon / self.N

    def stage_hessian_nnz(self) -> int:
        """Nonzeros of the lower triangle of one stage's Hessian of ``l + λᵀg`` in ``(x, u)``."""
        lam = ca.SX.sym("lam", self.ng)
        lagrangian = self.l + (ca.dot(lam, self.g) if self.ng else 0)
        return int(ca.tril(ca.hessian(lagrangian, ca.vertcat(self.x, self.u))[0]).nnz())

    def functions(self) -> dict[str, ca.Function]:
        """The OCP's pieces as CasADi functions of ``(x, u, p)``."""
        x, u, p = self.x, self.u, self.p
        out = {
            "f": ca.Function("ocp_f", [x, u, p], [self.f], ["x", "u", "p"], ["xdot"]),
            "l": ca.Function("ocp_l", [x, u, p], [self.l], ["x", "u", "p"], ["l"]),
            "l_terminal": ca.Function(
                "ocp_lT", [x, p], [self.l_terminal], ["x", "p"], ["lT"]
            ),
        }
        if self.ng:
            out["g"] = ca.Function("ocp_g", [x, u, p], [self.g], ["x", "u", "p"], ["g"])
        return out
