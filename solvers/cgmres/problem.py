"""The problem C/GMRES solves: the common NLP plus dummy inputs and a state-bound barrier.

C/GMRES (Ohtsuka 2004) needs equality-only optimality conditions, so the two kinds
of inequality of the common NLP are rewritten:

* **Input boxes** ``u_min <= u <= u_max`` by one dummy input ``v`` per bounded input
  and the equality ``c(u, v) = (u - u_min)(u - u_max) + v² = 0`` with multiplier
  ``μ``; a small linear dummy penalty ``-r_v v`` in the stage cost selects ``v > 0``
  and keeps the KKT system regular when a bound is active (thesis ch. 5, the
  standard C/GMRES device). Eliminating ``v = sqrt((u - u_min)(u_max - u))`` shows
  the dummy problem is the common NLP with the extra stage cost
  ``-r_v Σ sqrt((u - u_min)(u_max - u))``: see :func:`augmented_ocp`, which
  Ipopt can solve for an independent check and for initialisation.
* **State boxes** (for the canal: the robot positions) by a *margin barrier*
  ``γ_x Σ β((x_max - x)/m) + β((x - x_min)/m)`` with

  .. math:: β(s) = -\\log s + 2 s - s^2 / 2 - 3/2 \\quad (s < 1), \\qquad β(s) = 0 \\quad (s ≥ 1),

  which is C² at ``s = 1`` (value, slope and curvature vanish), so the problem is
  *unchanged* while every state stays a margin ``m`` inside its box, and infinite at
  the bound. Below ``s = δ`` it is continued by its second-order Taylor polynomial
  (the relaxed barrier the formulation uses for (4.31)), so every iterate — also
  an infeasible one — has finite values and derivatives.

The chance constraint (4.29)–(4.31) is already a relaxed barrier inside the
formulation's stage cost and needs nothing here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcbench.errors import ConfigError
from mpcbench.ocp import OCP


def margin_barrier(s, delta: float):
    """``β(s)`` of the module docstring, relaxed below ``δ`` (C² everywhere, finite)."""
    ss = ca.fmax(s, delta)
    inner = -ca.log(ss) + 2 * ss - ss**2 / 2 - 1.5
    # Taylor continuation below δ: β(δ) + β'(δ)(s-δ) + β''(δ)(s-δ)²/2
    b0 = -math.log(delta) + 2 * delta - delta**2 / 2 - 1.5
    b1 = -1 / delta + 2 - delta
    b2 = 1 / delta**2 - 1
    taylor = b0 + b1 * (s - delta) + b2 * (s - delta) ** 2 / 2
    return ca.if_else(s >= 1, 0, ca.if_else(s >= delta, inner, taylor))


def margin_barrier_np(s: np.ndarray, delta: float) -> np.ndarray:
    """NumPy twin of :func:`margin_barrier` (used by tests as independent truth)."""
    s = np.asarray(s, dtype=float)
    out = np.zeros_like(s)
    mid = (s < 1) & (s >= delta)
    out[mid] = -np.log(s[mid]) + 2 * s[mid] - s[mid] ** 2 / 2 - 1.5
    low = s < delta
    b0 = -math.log(delta) + 2 * delta - delta**2 / 2 - 1.5
    b1 = -1 / delta + 2 - delta
    b2 = 1 / delta**2 - 1
    out[low] = b0 + b1 * (s[low] - delta) + b2 * (s[low] - delta) ** 2 / 2
    return out


@dataclass(frozen=True)
class Augmentation:
    """Which inputs get dummies and which states get the barrier, with the weights.

    Attributes
    ----------
    bounded_u
        Indices of inputs with a finite two-sided box (one dummy and one ``μ`` each).
    bounded_x_lo, bounded_x_hi
        Indices of states with a finite lower / upper bound.
    r_v
        Linear dummy penalty weight.
    gamma_x, margin, delta
        State barrier weight, margin ``m`` and relaxation threshold ``δ``.
    """

    bounded_u: tuple[int, ...]
    bounded_x_lo: tuple[int, ...]
    bounded_x_hi: tuple[int, ...]
    r_v: float
    gamma_x: float
    margin: float
    delta: float

    @classmethod
    def of(cls, ocp: OCP, r_v: float, gamma_x: float, margin: float,
           delta: float) -> Augmentation:
        if ocp.ng:
            raise ConfigError(
                f"cgmres: OCP {ocp.name!r} has path inequalities g(x, u, p) <= 0, which "
                "C/GMRES does not support; use a form of the problem without them (the "
                "canal's default chance_form='joint' keeps the chance constraint in the cost)")
        lo, hi = np.asarray(ocp.u_lb), np.asarray(ocp.u_ub)
        one_sided = [ocp.input_names[i] for i in range(ocp.nu)
                     if np.isfinite(lo[i]) != np.isfinite(hi[i])]
        if one_sided:
            raise ConfigError(
                "cgmres: dummy inputs need two-sided input bounds; one-sided bound on "
                + ", ".join(one_sided)
            )
        bounded = tuple(int(i) for i in np.flatnonzero(np.isfinite(lo) & np.isfinite(hi)))
        xl = tuple(int(i) for i in np.flatnonzero(np.isfinite(ocp.x_lb)))
        xh = tuple(int(i) for i in np.flatnonzero(np.isfinite(ocp.x_ub)))
        return cls(bounded, xl, xh, float(r_v), float(gamma_x), float(margin), float(delta))

    @property
    def n_dummy(self) -> int:
        return len(self.bounded_u)

    def state_barrier(self, ocp: OCP, x: ca.SX) -> ca.SX:
        """``γ_x Σ β(distance to bound / m)`` over the bounded states."""
        out = ca.SX(0)
        for i in self.bounded_x_lo:
            out += margin_barrier((x[i] - ocp.x_lb[i]) / self.margin, self.delta)
        for i in self.bounded_x_hi:
            out += margin_barrier((ocp.x_ub[i] - x[i]) / self.margin, self.delta)
        return self.gamma_x * out

    def dummy_constraint(self, ocp: OCP, u: ca.SX, v: ca.SX) -> ca.SX:
        """``c(u, v) = (u - u_min)(u - u_max) + v²`` per bounded input."""
        rows = [(u[i] - ocp.u_lb[i]) * (u[i] - ocp.u_ub[i]) + v[j] ** 2
                for j, i in enumerate(self.bounded_u)]
        return ca.vertcat(*rows) if rows else ca.SX(0, 1)

    def dummy_from_inputs(self, ocp: OCP, U: np.ndarray, floor: float = 1e-4) -> np.ndarray:
        """``v = sqrt((u - u_min)(u_max - u))`` (floored), shape ``(N, n_dummy)``."""
        idx = list(self.bounded_u)
        lo, hi = ocp.u_lb[idx], ocp.u_ub[idx]
        prod = (U[:, idx] - lo) * (hi - U[:, idx])
        return np.sqrt(np.maximum(prod, (floor * (hi - lo)) ** 2))


def augmented_ocp(ocp: OCP, aug: Augmentation) -> OCP:
    """The common OCP with the dummies eliminated: Ipopt solves the C/GMRES problem.

    Stage cost ``L + barrier(x) - r_v Σ sqrt((u - u_min)(u_max - u))``, terminal cost
    ``φ + Δτ barrier(x_N)``; bounds unchanged (the sqrt term keeps inputs interior).
    """
    x, u = ocp.x, ocp.u
    prods = [(u[i] - ocp.u_lb[i]) * (ocp.u_ub[i] - u[i]) for i in aug.bounded_u]
    dummy = sum((ca.sqrt(ca.fmax(q, 1e-30)) for q in prods), ca.SX(0))
    bar = aug.state_barrier(ocp, x)
    return OCP(
        x=x, u=u, p=ocp.p, f=ocp.f,
        l=ocp.l + bar - aug.r_v * dummy,
        l_terminal=ocp.l_terminal + ocp.dt * bar,
        x_lb=ocp.x_lb, x_ub=ocp.x_ub, u_lb=ocp.u_lb, u_ub=ocp.u_ub,
        horizon=ocp.horizon, N=ocp.N, state_names=ocp.state_names,
        input_names=ocp.input_names, state_groups=dict(ocp.state_groups),
        input_groups=dict(ocp.input_groups), p_default=ocp.p_default,
        name=f"{ocp.identifier}_cgmres",
    )
