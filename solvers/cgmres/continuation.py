"""The continuation kernel of C/GMRES: the compiled update and residual on the unknowns.

The unknowns of a plan are the stage matrix ``ū = [u; v; μ]`` (inputs, dummy inputs
and their multipliers, :mod:`.problem`), with the state and costate trajectories
(:mod:`.residual`) beside them in the multiple-shooting variant. :class:`Continuation`
builds the compiled continuation update (:mod:`.update`, :mod:`.native`), the
residual ``F`` and the single-shooting rollout once, and offers the operations the
initialisation (:mod:`.initialise`) and the corrector (:mod:`.corrector`) share.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from mpcbench.codegen import VECTOR_FLAGS
from mpcbench.fastcall import FastCall
from mpcbench.solvers.cgmres.native import compile_update
from mpcbench.solvers.cgmres.options import CgmresOptions
from mpcbench.solvers.cgmres.problem import Augmentation
from mpcbench.solvers.cgmres.residual import HorizonResidual, stage_functions
from mpcbench.solvers.cgmres.riccati import riccati_functions
from mpcbench.solvers.cgmres.update import UpdateGraph, build_merit, build_residual, build_update
from mpcbench.transcription import Transcription

#: relative distance to its bounds below which :meth:`Continuation.condense` does not let
#: a bounded input come (about a hundred units in the last place of a bound of order 1)
INSIDE = 1e-14
#: relative distance to its nearer bound below which :meth:`Continuation.condense` sets a
#: bounded input from its dummy instead of the dummy from the input: there ``u_max - u``
#: keeps too few digits for ``v`` and ``μ``, and so ``F``, to be resolved (at ``1e-12``
#: of a gate's range, one unit in the last place of ``u`` moves ``v`` by 3e-4 of itself)
NEAR = 1e-8


class Continuation:
    """The compiled C/GMRES functions of one transcription and the operations on them."""

    def __init__(self, transcription: Transcription, opts: CgmresOptions, variant: str):
        self.opts = opts
        self.multiple = variant == "multiple"
        ocp = transcription.ocp
        self.ocp = ocp
        self.N, self.nx, self.nu = ocp.N, ocp.nx, ocp.nu
        self.aug = Augmentation.of(ocp, opts.r_v, opts.gamma_x, opts.state_margin,
                                   opts.barrier_delta)
        self.nd = self.aug.n_dummy
        # the bounded inputs' rows and boxes, as condense needs them on every trial step
        self._bounded = list(self.aug.bounded_u)
        self._lo = ocp.u_lb[self._bounded][:, None]
        self._hi = ocp.u_ub[self._bounded][:, None]
        self._width = self._hi - self._lo
        self.nb = self.nu + 2 * self.nd
        self.Dt = opts.sampling_time or ocp.dt
        self.zeta = opts.zeta if opts.zeta is not None else 1.0 / self.Dt
        sf = stage_functions(ocp, self.aug, transcription.integrator)
        hr = HorizonResidual(sf, self.N, self.nx, self.nu)
        riccati = riccati_functions(ocp, self.aug, transcription.integrator, opts.riccati_reg)
        tag = f"cgmres_{variant}_{ocp.identifier}_N{self.N}_k{opts.k}"
        graph = UpdateGraph(hr, self.nb, ocp.np_, self.multiple, opts.precondition, riccati,
                            opts.products)
        others = [build_residual(hr, self.nb, ocp.np_, self.multiple, "cg_residual"),
                  build_residual(hr, self.nb, ocp.np_, False, "cg_rollout"),
                  build_merit(hr, self.nb, ocp.np_, "cg_merit")]
        compiled = transcription.compiled if opts.compiled is None else opts.compiled
        funs = None
        if compiled:  # GMRES in C around the generated pieces; long vector loops
            funs = compile_update(graph, opts.k, "cg_update", others, tag, VECTOR_FLAGS,
                                  riccati)
        if funs is None:  # no compiler: the unrolled graph in CasADi's virtual machine
            funs = [build_update(graph, opts.k, "cg_update"), *others]
        self._dyn = ca.Function("cg_dynamics", [ocp.x, ocp.u, ocp.p], [ocp.f])
        self.update_fn, self.residual_fn, self.rollout_fn, self.merit_fn = funs
        # the closed loop calls these through bound buffers (no DM conversion)
        self.update_call, self.residual_call, self.rollout_call, self.merit_call = (
            FastCall(f) for f in funs)

    def dynamics(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``f(x, u, p)`` of the OCP (the predictor's state prediction)."""
        return np.asarray(self._dyn(x, u, p), dtype=float).reshape(-1)

    def dtau(self, t: float) -> float:
        """Interval length ``T(t) / N`` of the (fixed or growing) horizon at time ``t``."""
        T_f = self.ocp.horizon
        if self.opts.alpha == 0:
            return T_f / self.N
        return max(T_f * (1 - math.exp(-self.opts.alpha * t)), 1e-3 * T_f) / self.N

    def update(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray, zeta: float, Dt: float,
               xdot_on: float, t: float, rho: float = 0.0) -> dict[str, np.ndarray]:
        """One compiled continuation update of the unknowns ``st`` (:mod:`.update`).

        ``rho`` is the Levenberg–Marquardt shift of the linear system (0: Ohtsuka's).
        """
        h = self.opts.h
        out = self.update_call.arrays(st["U"], st["X"], st["Lam"], x0, p, st["Udot"],
                                      self.dtau(t), self.dtau(t + h * xdot_on), h, zeta, Dt,
                                      xdot_on, rho)
        names = ("U", "Udot", "X", "Lam", "Xb", "Lb", "F_norm", "Fu_norm", "res", "cost")
        res = dict(zip(names, out, strict=True))
        for key in names[6:]:
            res[key] = float(res[key].item())
        return res

    def unknowns(self, U: np.ndarray) -> np.ndarray:
        """Stage matrix ``[u; v; μ]`` (``n_ū × N``) from inputs ``U (N, n_u)``."""
        U = np.clip(U, self.ocp.u_lb, self.ocp.u_ub)
        V = self.aug.dummy_from_inputs(self.ocp, U)
        dtau = self.dtau(0.0)
        M = dtau * self.opts.r_v / (2 * V)  # ∂H/∂v = -Δτ r_v + 2 μ v = 0
        idx = list(self.aug.bounded_u)
        lo, hi = self.ocp.u_lb[idx], self.ocp.u_ub[idx]
        U = U.copy()
        U[:, idx] = np.clip(U[:, idx], lo + 1e-4 * (hi - lo), hi - 1e-4 * (hi - lo))
        return np.vstack([U.T, V.T, M.T])

    def condense(self, U: np.ndarray, t: float) -> np.ndarray:
        """``[u; v(u); μ(u)]``: the dummies put back on their manifold (input saturation
        condensed, :mod:`.problem`).

        ``v = sqrt((u - u_min)(u_max - u))`` solves ``c(u, v) = 0`` and
        ``μ = Δτ r_v / (2 v)`` solves ``∂H/∂v = 0``, so the ``v`` and ``μ`` rows of ``F``
        vanish and its ``u`` rows are the gradient of the augmented problem's reduced
        cost (:func:`.problem.augmented_ocp`): the dummy problem restricted to
        ``u`` alone. Bounded inputs are kept a relative :data:`INSIDE` inside their box:
        under a strong push the optimum of the ``-r_v sqrt`` term lies within
        ``(Δτ r_v)² (u_max - u_min) / (4 g²)`` of the bound (``g`` the rest of the
        gradient), 3e-11 for a gate pushed with ``g = 20``, so the floor must be
        close to the rounding level. Within :data:`NEAR` of a bound the given dummy
        (the Newton step's) is kept and the input put on ``c(u, v) = 0`` from it:
        there ``u_max - u`` has lost the digits ``v`` needs, and a hard-pushed gate's
        ``‖F‖`` would stall at its rounding level, 0.1–2 for a push of several hundred
        (the dummy form's ``F`` rows keep theirs).
        """
        idx = self._bounded
        if not idx:
            return U
        lo, hi, width = self._lo, self._hi, self._width
        U = U.copy()
        u = np.clip(U[idx], lo + INSIDE * width, hi - INSIDE * width)
        v = np.sqrt((u - lo) * (hi - u))
        given = U[self.nu:self.nu + self.nd]
        with np.errstate(invalid="ignore"):
            near = ((np.minimum(u - lo, hi - u) < NEAR * width) & (given > 0)
                    & (given < math.sqrt(NEAR) * width))
        if np.any(near):  # the input from its dummy: (u - lo)(hi - u) = v², gap = hi - u
            gap = given**2 / width  # (or u - lo) to first order, then one fixed-point step
            gap = given**2 / (width - gap)
            from_dummy = np.where(hi - u < u - lo, hi - gap, lo + gap)
            u = np.where(near, from_dummy, u)
            v = np.where(near, given, v)
        U[idx] = u
        U[self.nu:self.nu + self.nd] = v
        U[self.nu + self.nd:] = self.dtau(t) * self.opts.r_v / (2 * v)
        return U

    def on_rollout(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray) -> dict[str, Any]:
        """``st`` with its states and costates replaced by the rollout of its ``U``.

        In multiple shooting the defects ``E`` and ``R`` then vanish and ``F`` is the
        single-shooting residual of ``U``; single shooting ignores ``X, Λ`` anyway.
        """
        _, X, Lam = self.rollout_call.arrays(st["U"], x0, p, self.dtau(st["t"]))
        return dict(st, X=X, Lam=Lam)

    def state_from(self, U: np.ndarray, x0: np.ndarray, p: np.ndarray) -> dict[str, Any]:
        Ub = self.unknowns(U)
        _, X, Lam = self.rollout_call.arrays(Ub, x0, p, self.dtau(0.0))
        return {"U": Ub, "X": X, "Lam": Lam, "Udot": np.zeros_like(Ub), "t": 0.0, "fresh": True}

    def keep_branch(self, U: np.ndarray) -> np.ndarray:
        """Reflect negative dummies: ``v > 0`` is the branch of the box-constrained optimum.

        ``c(u, v) = 0`` is symmetric in ``v``, but with the penalty ``-r_v v`` the
        ``v < 0`` solutions are saddle points (``μ < 0``) that Newton can land on.
        """
        v = U[self.nu : self.nu + self.nd]
        if np.all(v > 0):
            return U
        U = U.copy()
        U[self.nu : self.nu + self.nd] = np.maximum(np.abs(v), 1e-8)
        mu = U[self.nu + self.nd :]
        U[self.nu + self.nd :] = np.abs(mu)
        return U

    def residual(self, st: dict[str, Any], x0: np.ndarray,
                 p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float]:
        """``(‖F‖, X, Λ, ‖H_ū‖)`` of the unknowns ``st`` at state ``x0``."""
        return self.residual_parts(st, x0, p)[:4]

    def residual_parts(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray
                       ) -> tuple[float, np.ndarray, np.ndarray, float, np.ndarray]:
        """:meth:`residual` and the stage matrix ``H_ū`` itself (its last item)."""
        dtau = self.dtau(st["t"])
        if self.multiple:
            Fu, E, R = self.residual_call.arrays(st["U"], st["X"], st["Lam"], x0, p, dtau)
            fu = float(np.linalg.norm(Fu))
            return (float(np.sqrt(fu**2 + np.sum(E**2) + np.sum(R**2))), st["X"], st["Lam"],
                    fu, Fu)
        Fu, X, Lam = self.residual_call.arrays(st["U"], x0, p, dtau)
        fu = float(np.linalg.norm(Fu))
        return fu, X, Lam, fu, Fu

    def merit(self, U: np.ndarray, x0: np.ndarray, p: np.ndarray, t: float) -> float:
        """The augmented cost of the rollout of the unknowns ``U`` (:func:`.update.build_merit`)."""
        return float(self.merit_call(U, x0, p, self.dtau(t))[0][0])
