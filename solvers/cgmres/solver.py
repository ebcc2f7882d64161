"""The C/GMRES backend ``cgmres:single`` / ``cgmres:multiple`` (Ohtsuka 2004).

Two ways of running the continuation (option ``mode``):

``"corrector"`` (default)
    At the measured ``x_k`` the previous plan is shifted one interval and corrected
    by up to ``newton_iter`` continuation updates with ``ẋ = 0`` and ``ζΔt = 1``,
    i.e. inexact Newton–GMRES steps on ``F(·, x_k) = 0``, each the whole compiled
    update of :mod:`.update` (``k`` forward-difference GMRES iterations,
    right-preconditioned by the exact Riccati factorisation of the Newton matrix,
    :mod:`.riccati`), each followed by one ``F`` evaluation for a step-halving
    line search on ``‖F‖`` and a fraction-to-the-boundary rule on the dummies.
    The corrected plan is returned and ``extras["F_norm"]`` is *its* residual
    (``F_norm_before`` the residual of the shifted plan at ``x_k``). This is the
    real-time-iteration reading of C/GMRES: measurement noise and the estimator's
    jumps are corrected before the input is applied.
``"predictor"``
    Ohtsuka's original scheme: the call returns the plan ``U(t_k)`` prepared at the
    previous call, reports ``‖F(U(t_k), x_k)‖``, then performs one update
    ``U(t_{k+1}) = U(t_k) + Δt U̇`` with ``dF/dt = -ζF`` and ``ẋ = f(x, u_0)``.

**Initialisation** (first call, after :meth:`reset` and after a divergence):
``init = "ipopt"`` (default) solves the C/GMRES problem itself — the common NLP
with the dummy-input and state-barrier terms eliminated, :func:`.problem.augmented_ocp`
— once with Ipopt from the closed loop's guess and then polishes with Newton–GMRES;
``init = "newton"`` runs Newton–GMRES from the guess only (``ẋ = 0``, ``ζ = 1/Δt``:
the update is then an inexact Newton step), with step halving on ``‖F‖`` growth.

**Re-initialisation when the corrector stalls.** Where the tracked local optimum
folds (a robot turning round at a pool) no Newton iteration from the shifted plan
converges; when the corrected ``‖F‖`` is still above ``reinit_tol`` the C/GMRES
problem is re-solved by Ipopt warm-started from the plan (``extras["reinit"]``;
these steps take Ipopt's time, tens of ms).

**Divergence guard.** If ``‖F‖`` is not finite or exceeds ``f_max``, or an updated
unknown is not finite, the call returns ``Status.DIVERGED`` (the closed loop applies
its fallback) and the next call re-initialises from the guess it is given.

**Horizon.** Fixed (``alpha = 0``, default) or growing ``T(t) = T_f (1 - e^{-αt})``
(Ohtsuka's choice for starting from rest), ``t`` counted from the initialisation.

Options
-------
``k`` (3)
    GMRES iterations per update (with the Riccati preconditioner 1–3 suffice).
``zeta`` (``1/Δt``)
    Stabilisation ``ζ`` of ``dF/dt = -ζF``; ``ζΔt ≤ 1`` for a stable discrete update,
    ``ζΔt = 1`` makes a corrector update a full Newton step.
``h`` (1e-6)
    Forward-difference step (in norm: directions are normalised first).
``sampling_time`` (OCP ``Δτ``)
    ``Δt`` between calls (the canal's sampling time equals its ``Δτ``).
``r_v`` (1e-3), ``gamma_x`` (1e-2), ``state_margin`` (0.5), ``barrier_delta`` (1e-3)
    Dummy penalty and state barrier (:mod:`.problem`). ``r_v = 1e-4`` is closer to
    the common NLP but makes the dummy equations so stiff near an active gate
    bound that Newton needs many damped steps after each measurement.
``mode`` ("corrector")
    See above.
``newton_iter`` (8), ``newton_tol`` (1e-7)
    Corrector: at most this many updates per call; stop below this ``‖F‖``.
``shift`` (True)
    Corrector: shift the previous plan one interval before correcting it.
``boundary_fraction`` (0.9), ``boundary_inputs`` (False)
    Corrector: a step may shrink a dummy ``v`` by at most this fraction (and, if
    ``boundary_inputs``, cover at most this fraction of a bounded input's distance
    to its bound); ``>= 1`` switches the rule off.
``reinit_tol`` (1e-3)
    Corrector: re-solve by Ipopt when the corrected ``‖F‖`` stays above it;
    ``"never"`` (or ``None``) never: C/GMRES as the thesis ran it, Ipopt only for
    the initialisation (needs ``init = "ipopt"`` to re-solve at all).
``alpha`` (0)
    Growth rate of the horizon; 0 keeps it fixed.
``init`` ("ipopt"), ``init_tol`` (1e-6), ``init_iter`` (50)
    Initialisation method, ``‖F‖`` target and Newton iteration limit.
``f_tol`` (1e-3), ``f_max`` (1.0)
    ``‖F‖`` up to ``f_tol`` is ``SUCCESS``, up to ``f_max`` ``ACCEPTABLE``, above it
    ``DIVERGED``.
``precondition`` ("riccati"), ``riccati_reg`` (1e-10)
    GMRES right preconditioner: ``"riccati"`` (exact Newton matrix inverse,
    :mod:`.riccati`, with ``riccati_reg I`` added to each ``R̄``), ``"block"``
    (stage-wise ``(u, v, μ)`` blocks of ``∂²H/∂ū²``) or ``"none"``.
``compiled`` (transcription's)
    Compile the update to C (cached; its GMRES loop is the C driver of
    :mod:`.native` around CasADi-generated pieces) or run the unrolled update graph
    of :mod:`.update` in CasADi's VM.

Extras per call: ``F_norm``, ``F_norm_before`` (corrector), ``Fu_norm``,
``gmres_residual``, ``update_time`` (mean time of one compiled update),
``updates``, ``step``, ``reinit``/``reinit_time``/``F_norm_newton`` when Ipopt
re-solved, ``init_time``/``init_iterations`` on initialisation, ``assisted`` and
``assisted_time`` when Ipopt made the plan (initialisation or re-solve).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcbench.codegen import VECTOR_FLAGS
from mpcbench.errors import ConfigError
from mpcbench.fastcall import FastCall
from mpcbench.solution import Solution, Status
from mpcbench.transcription import Transcription
from solvers.cgmres.native import compile_update
from solvers.cgmres.problem import Augmentation, augmented_ocp
from solvers.cgmres.residual import HorizonResidual, stage_functions
from solvers.cgmres.riccati import riccati_functions
from solvers.cgmres.update import UpdateGraph, build_residual, build_update


@dataclass(frozen=True)
class CgmresOptions:
    """Validated options (see the module docstring)."""

    k: int = 3
    zeta: float | None = None
    h: float = 1e-6
    sampling_time: float | None = None
    r_v: float = 1e-3
    gamma_x: float = 1e-2
    state_margin: float = 0.5
    barrier_delta: float = 1e-3
    alpha: float = 0.0
    mode: str = "corrector"
    init: str = "ipopt"
    init_tol: float = 1e-6
    init_iter: int = 50
    f_tol: float = 1e-3
    f_max: float = 1.0
    precondition: str = "riccati"
    riccati_reg: float = 1e-10
    newton_iter: int = 8
    newton_tol: float = 1e-7
    reinit_tol: float | None = 1e-3
    shift: bool = True
    boundary_fraction: float = 0.9
    boundary_inputs: bool = False
    compiled: bool | None = None

    @classmethod
    def parse(cls, options: dict[str, Any]) -> CgmresOptions:
        known = cls.__dataclass_fields__
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ConfigError(
                f"cgmres: unknown option(s) {', '.join(unknown)}; known: {', '.join(known)}"
            )
        vals: dict[str, Any] = {}
        for key, val in options.items():
            try:
                if key in ("k", "init_iter", "newton_iter"):
                    if isinstance(val, bool) or int(val) != val:
                        raise ValueError
                    vals[key] = int(val)
                elif key in ("init", "mode"):
                    vals[key] = str(val)
                elif key == "precondition":
                    if isinstance(val, bool):  # legacy: True = the default preconditioner
                        val = "riccati" if val else "none"
                    vals[key] = str(val)
                elif key in ("shift", "boundary_inputs"):
                    vals[key] = bool(val)
                elif key == "reinit_tol" and val == "never":
                    vals[key] = None
                elif key == "compiled":
                    vals[key] = None if val is None else bool(val)
                else:
                    vals[key] = None if val is None else float(val)
            except (TypeError, ValueError):
                raise ConfigError(f"cgmres: option {key!r} has invalid value {val!r}") from None
        opts = cls(**vals)
        opts._check()
        return opts

    def _check(self) -> None:
        if self.k < 1:
            raise ConfigError(f"cgmres: option 'k' must be an integer >= 1, got {self.k}")
        if self.newton_iter < 1:
            raise ConfigError("cgmres: option 'newton_iter' must be an integer >= 1")
        if self.precondition not in ("riccati", "block", "none"):
            raise ConfigError("cgmres: option 'precondition' must be 'riccati', 'block' or "
                              f"'none', got {self.precondition!r}")
        if self.init_iter < 0:
            raise ConfigError("cgmres: option 'init_iter' must be >= 0")
        if self.mode not in ("predictor", "corrector"):
            raise ConfigError(f"cgmres: option 'mode' must be 'predictor' or 'corrector', got "
                              f"{self.mode!r}")
        if self.init not in ("ipopt", "newton"):
            raise ConfigError(f"cgmres: option 'init' must be 'ipopt' or 'newton', got "
                              f"{self.init!r}")
        positive = ("h", "state_margin", "barrier_delta", "init_tol", "f_tol", "f_max",
                    "newton_tol", "boundary_fraction")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"cgmres: option {name!r} must be > 0, got "
                                  f"{getattr(self, name)}")
        for name in ("zeta", "sampling_time", "reinit_tol"):
            val = getattr(self, name)
            if val is not None and not val > 0:
                raise ConfigError(f"cgmres: option {name!r} must be > 0, got {val}")
        for name in ("r_v", "gamma_x", "alpha", "riccati_reg"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"cgmres: option {name!r} must be >= 0")
        if self.r_v == 0:
            raise ConfigError("cgmres: option 'r_v' must be > 0 (it keeps F regular at an "
                              "active input bound)")
        if not self.barrier_delta < 1:
            raise ConfigError("cgmres: option 'barrier_delta' must be < 1")


class CgmresSolver:
    """Continuation/GMRES NMPC on the common problem (single or multiple shooting)."""

    family = "cgmres"
    variants = ("single", "multiple")
    description = "C/GMRES continuation (Ohtsuka 2004), whole update compiled to C"

    def __init__(self, variant: str = "single"):
        if variant not in self.variants:
            raise ConfigError(f"cgmres: unknown variant {variant!r}; choose from "
                              + ", ".join(self.variants))
        self.variant = variant
        self.multiple = variant == "multiple"
        self.name = f"{self.family}:{variant}"
        self._state: dict[str, np.ndarray] | None = None

    @classmethod
    def available_variants(cls) -> list[str]:
        return list(cls.variants)

    # ------------------------------------------------------------------ setup
    def setup(self, transcription: Transcription, options: dict[str, Any] | None = None) -> None:
        opts = CgmresOptions.parse(dict(options or {}))
        self.nlp, self.opts = transcription, opts
        ocp = transcription.ocp
        self.ocp = ocp
        self.N, self.nx, self.nu = ocp.N, ocp.nx, ocp.nu
        self.aug = Augmentation.of(ocp, opts.r_v, opts.gamma_x, opts.state_margin,
                                   opts.barrier_delta)
        self.nd = self.aug.n_dummy
        self.nb = self.nu + 2 * self.nd
        self.Dt = opts.sampling_time or ocp.dt
        self.zeta = opts.zeta if opts.zeta is not None else 1.0 / self.Dt
        sf = stage_functions(ocp, self.aug, transcription.integrator)
        hr = HorizonResidual(sf, self.N, self.nx, self.nu)
        riccati = riccati_functions(ocp, self.aug, transcription.integrator, opts.riccati_reg)
        tag = f"cgmres_{self.variant}_{ocp.name}_N{self.N}_k{opts.k}"
        graph = UpdateGraph(hr, self.nb, ocp.np_, self.multiple, opts.precondition, riccati)
        others = [build_residual(hr, self.nb, ocp.np_, self.multiple, "cg_residual"),
                  build_residual(hr, self.nb, ocp.np_, False, "cg_rollout")]
        compiled = transcription.compiled if opts.compiled is None else opts.compiled
        funs = None
        if compiled:  # GMRES in C around the generated pieces; long vector loops
            funs = compile_update(graph, opts.k, "cg_update", others, tag, VECTOR_FLAGS,
                                  riccati)
        if funs is None:  # no compiler: the unrolled graph in CasADi's virtual machine
            funs = [build_update(graph, opts.k, "cg_update"), *others]
        self.update_fn, self.residual_fn, self.rollout_fn = funs
        # the closed loop calls these through bound buffers (no DM conversion)
        self.update_call, self.residual_call, self.rollout_call = (FastCall(f) for f in funs)
        self._ipopt = None
        self._state = None

    def reset(self) -> None:
        self._state = None

    # ------------------------------------------------------------- helpers
    def _dtau(self, t: float) -> float:
        T_f = self.ocp.horizon
        if self.opts.alpha == 0:
            return T_f / self.N
        return max(T_f * (1 - math.exp(-self.opts.alpha * t)), 1e-3 * T_f) / self.N

    def _call(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray, zeta: float, Dt: float,
              xdot_on: float, t: float) -> dict[str, np.ndarray]:
        h = self.opts.h
        out = self.update_call.arrays(st["U"], st["X"], st["Lam"], x0, p, st["Udot"],
                                      self._dtau(t), self._dtau(t + h * xdot_on), h, zeta, Dt,
                                      xdot_on)
        names = ("U", "Udot", "X", "Lam", "Xb", "Lb", "F_norm", "Fu_norm", "res", "cost")
        res = dict(zip(names, out, strict=True))
        for key in names[6:]:
            res[key] = float(res[key].item())
        return res

    def _unknowns(self, U: np.ndarray) -> np.ndarray:
        """Stage matrix ``[u; v; μ]`` (``n_ū × N``) from inputs ``U (N, n_u)``."""
        U = np.clip(U, self.ocp.u_lb, self.ocp.u_ub)
        V = self.aug.dummy_from_inputs(self.ocp, U)
        dtau = self._dtau(0.0)
        M = dtau * self.opts.r_v / (2 * V)  # ∂H/∂v = -Δτ r_v + 2 μ v = 0
        idx = list(self.aug.bounded_u)
        lo, hi = self.ocp.u_lb[idx], self.ocp.u_ub[idx]
        U = U.copy()
        U[:, idx] = np.clip(U[:, idx], lo + 1e-4 * (hi - lo), hi - 1e-4 * (hi - lo))
        return np.vstack([U.T, V.T, M.T])

    def _state_from(self, U: np.ndarray, x0: np.ndarray, p: np.ndarray) -> dict[str, Any]:
        Ub = self._unknowns(U)
        _, X, Lam = self.rollout_call.arrays(Ub, x0, p, self._dtau(0.0))
        return {"U": Ub, "X": X, "Lam": Lam, "Udot": np.zeros_like(Ub), "t": 0.0, "fresh": True}

    def _keep_branch(self, U: np.ndarray) -> np.ndarray:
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

    def _residual(self, st: dict[str, Any], x0: np.ndarray,
                  p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float]:
        """``(‖F‖, X, Λ, ‖H_ū‖)`` of the unknowns ``st`` at state ``x0``."""
        dtau = self._dtau(st["t"])
        if self.multiple:
            Fu, E, R = self.residual_call.arrays(st["U"], st["X"], st["Lam"], x0, p, dtau)
            fu = float(np.linalg.norm(Fu))
            return (float(np.sqrt(fu**2 + np.sum(E**2) + np.sum(R**2))), st["X"], st["Lam"],
                    fu)
        Fu, X, Lam = self.residual_call.arrays(st["U"], x0, p, dtau)
        fu = float(np.linalg.norm(Fu))
        return fu, X, Lam, fu

    def _ipopt_plan(self, x0: np.ndarray, p: np.ndarray, guess: Solution | None) -> np.ndarray:
        from solvers.casadi_nlp import CasadiNlpSolver  # only needed to initialise

        if self._ipopt is None:
            aug_nlp = Transcription(augmented_ocp(self.ocp, self.aug), self.nlp.integrator,
                                    compiled=self.nlp.compiled)
            solver = CasadiNlpSolver("ipopt")
            solver.setup(aug_nlp, {"compiled": self.nlp.compiled, "tol": 1e-10,
                                   "acceptable_tol": 1e-8,
                                   "max_iter": 500, "mu_init": 1e-2})
            self._ipopt = solver
        self._ipopt.reset()
        sol = self._ipopt.solve(x0, p, guess)
        if not np.all(np.isfinite(sol.U)):
            return (guess.U if guess is not None else
                    self.nlp.initial_guess(x0).U)
        return sol.U

    def _initialise(self, x0: np.ndarray, p: np.ndarray,
                    guess: Solution | None) -> tuple[dict[str, Any], int]:
        if guess is not None and guess.U.shape == (self.N, self.nu) and np.all(
                np.isfinite(guess.U)):
            U = guess.U
        else:
            U = self.nlp.initial_guess(x0).U
        if self.opts.init == "ipopt":
            U = self._ipopt_plan(x0, p, Solution(X=self.nlp.simulate(x0, U, p), U=U,
                                                 status=Status.SUCCESS))
        st = self._state_from(U, x0, p)
        iters = 0
        step = self.Dt
        res = self._call(st, x0, p, 1.0 / self.Dt, step, 0.0, 0.0)
        for _ in range(self.opts.init_iter):
            if res["F_norm"] < self.opts.init_tol:
                break
            trial = {"U": res["U"], "X": res["X"], "Lam": res["Lam"],
                     "Udot": np.zeros_like(st["U"]), "t": 0.0}
            new = self._call(trial, x0, p, 1.0 / self.Dt, self.Dt, 0.0, 0.0)
            iters += 1
            if np.isfinite(new["F_norm"]) and new["F_norm"] < res["F_norm"]:
                st, res = trial, new
            else:  # damp: retry the Newton direction with half the step
                step /= 2
                if step < 1e-3 * self.Dt:
                    break
                st2 = dict(st)
                res = self._call(st2, x0, p, 1.0 / self.Dt, step, 0.0, 0.0)
        return dict(st, fresh=True), iters

    # ------------------------------------------------------------------ solve
    def solve(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None) -> Solution:
        t_start = time.perf_counter()
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        p = self.ocp.p_default if p is None else np.asarray(p, dtype=float).reshape(-1)
        extras: dict[str, float] = {}
        if not np.all(np.isfinite(x0)):
            return self._failed(x0, guess, Status.INVALID_INPUT, t_start,
                                {"message": "non-finite initial state"})
        if self._state is None:
            t_init = time.perf_counter()
            self._state, extras["init_iterations"] = self._initialise(x0, p, guess)
            extras["init_time"] = time.perf_counter() - t_init
        st = dict(self._state, U=self._keep_branch(self._state["U"]))
        if self.opts.mode == "corrector":
            out, plan, n_upd, t_upd = self._correct(st, x0, p, extras)
            if (self.opts.reinit_tol is not None and self.opts.init == "ipopt"
                    and not extras["F_norm"] <= self.opts.reinit_tol):
                out, plan = self._reinit(out, plan, x0, p, extras)
        else:
            t0 = time.perf_counter()
            out = self._call(st, x0, p, self.zeta, self.Dt, 1.0, st["t"])
            t_upd, n_upd, plan = time.perf_counter() - t0, 1, st
            extras["F_norm"] = out["F_norm"]
        extras.update(update_time=t_upd / n_upd, updates=float(n_upd),
                      Fu_norm=float(out["Fu_norm"]), gmres_residual=float(out["res"]))
        extras.update(self._assistance(extras))
        F_norm = extras["F_norm"]
        finite = all(np.all(np.isfinite(out[key])) for key in ("U", "X", "Lam", "Xb"))
        if not (np.isfinite(F_norm) and F_norm <= self.opts.f_max and finite):
            self._state = None  # re-initialise at the next call
            return self._failed(x0, guess, Status.DIVERGED, t_start, extras, st)
        self._state = {"U": out["U"], "X": out["X"], "Lam": out["Lam"], "Udot": out["Udot"],
                       "t": st["t"] + self.Dt}
        status = Status.SUCCESS if F_norm <= self.opts.f_tol else Status.ACCEPTABLE
        Ub = plan["U"]
        X = np.vstack([x0, out["Xb"].T])
        return Solution(
            X=X, U=Ub[: self.nu].T.copy(), status=status, iterations=n_upd,
            solve_time=time.perf_counter() - t_start, cost=float(out["cost"]),
            multipliers={"costate": out["Lb"].T.copy(),
                         "dummy": Ub[self.nu : self.nu + self.nd].T.copy(),
                         "dummy_multiplier": Ub[self.nu + self.nd :].T.copy()},
            extras=extras,
        )

    def _assistance(self, extras: dict[str, float]) -> dict[str, float]:
        """``assisted``/``assisted_time``: Ipopt made or re-made this step's plan.

        The Ipopt initialisation (``init = "ipopt"``) and the re-solves when the
        corrector stalls are another solver's work; the metrics count them apart
        (:func:`mpcbench.metrics.assisted_metrics`).
        """
        by_ipopt_init = self.opts.init == "ipopt" and "init_time" in extras
        if not (by_ipopt_init or "reinit" in extras):
            return {}
        spent = extras.get("reinit_time", 0.0) + (extras["init_time"] if by_ipopt_init else 0.0)
        return {"assisted": 1.0, "assisted_time": spent}

    def _reinit(self, out: dict[str, Any], plan: dict[str, Any], x0: np.ndarray,
                p: np.ndarray, extras: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
        """Newton stalled (``‖F‖ > reinit_tol``): Ipopt warm-started from the plan, then polish.

        Near a fold of the tracked local optimum (the robot turning round) the
        Newton–GMRES corrector cannot follow; the C/GMRES problem is then re-solved
        by Ipopt from the current plan, and the better of the two plans is kept.
        """
        t0 = time.perf_counter()
        U = np.nan_to_num(plan["U"][: self.nu].T)
        guess = Solution(X=self.nlp.simulate(x0, U, p), U=U, status=Status.SUCCESS)
        st, iters = self._initialise(x0, p, guess)
        F_new, Xb, Lb, Fu = self._residual(st, x0, p)
        extras["reinit"] = 1.0
        extras["F_norm_newton"] = extras["F_norm"]
        extras["reinit_time"] = time.perf_counter() - t0
        if not F_new < extras["F_norm"]:
            return out, plan
        st = dict(st, t=plan["t"])
        extras["F_norm"] = F_new
        new = dict(out, U=st["U"], X=st["X"], Lam=st["Lam"], Xb=Xb, Lb=Lb, Fu_norm=Fu,
                   Udot=np.zeros_like(st["U"]))
        new["cost"] = self.nlp.cost(np.vstack([x0, Xb.T]), st["U"][: self.nu].T, x0, p)
        return new, st

    def _max_step(self, U: np.ndarray, U_new: np.ndarray) -> float:
        """Fraction-to-the-boundary rule: the largest ``α ≤ 1`` keeping ``v, μ > 0``, ``u`` in box.

        Dummies and their multipliers may shrink by at most ``1 - τ`` of their
        value in one step (``τ`` = option ``boundary_fraction``), and the bounded
        inputs may cover at most that fraction of their distance to a bound: near
        an active bound ``v → 0``, ``μ → ∞`` and a full Newton step would cross to
        the other branch of ``c(u, v) = 0`` (interior-point practice).
        """
        tau = self.opts.boundary_fraction
        d = U_new - U
        alpha = 1.0
        if tau >= 1:
            return 1.0
        dummies = U[self.nu:self.nu + self.nd]
        dd = d[self.nu:self.nu + self.nd]
        shrink = dd < 0
        if np.any(shrink):
            alpha = min(alpha, float(np.min(-tau * dummies[shrink] / dd[shrink])))
        idx = list(self.aug.bounded_u) if self.opts.boundary_inputs else []
        if idx:
            u, du = U[idx], d[idx]
            lo, hi = self.ocp.u_lb[idx][:, None], self.ocp.u_ub[idx][:, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(du < 0, tau * (lo - u) / du, np.where(du > 0, tau * (hi - u) / du,
                                                                     np.inf))
            alpha = min(alpha, float(np.min(lim)))
        return max(alpha, 1e-3) if np.isfinite(alpha) else 1.0

    def _correct(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray,
                 extras: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any], int, float]:
        """Corrector mode: up to ``newton_iter`` Newton–GMRES updates at the measured state.

        Each update is the compiled continuation update with ``ẋ = 0`` (one
        inexact Newton step on ``F(·, x0) = 0`` when ``ζΔt = 1``), followed by one
        ``F`` evaluation of the new plan and step halving on ``‖F‖`` growth. It stops
        at ``‖F‖ ≤ newton_tol``, at a step that does not lower ``‖F‖``, or after
        ``newton_iter`` updates. Returns ``(out, plan, updates, update time)``:
        ``out`` carries the next state (plan, trajectories, cost) as the update
        function's outputs do, ``plan`` the returned unknowns.
        """
        t_upd, n_upd = 0.0, 0
        F_cur: float | None = None
        out: dict[str, Any] = {}
        cur = dict(st, Udot=np.zeros_like(st["U"]))  # Newton: no previous direction
        if self.opts.shift and not st.get("fresh", False):
            # the plan was made for the previous sampling instant: shift it one interval
            # (tail repeated), as the predictor's continuation in time would
            cur.update({key: np.hstack([st[key][:, 1:], st[key][:, -1:]])
                        for key in ("U", "X", "Lam")})
        for _ in range(self.opts.newton_iter):
            t0 = time.perf_counter()
            new = self._call(cur, x0, p, self.zeta, self.Dt, 0.0, cur["t"])
            t_upd += time.perf_counter() - t0
            n_upd += 1
            if F_cur is None:
                F_cur = extras["F_norm_before"] = new["F_norm"]
                out = dict(new, U=cur["U"], X=cur["X"], Lam=cur["Lam"], Udot=new["Udot"])
            if not F_cur > self.opts.newton_tol or not np.all(np.isfinite(new["U"])):
                break
            alpha = self._max_step(cur["U"], new["U"])
            plan = {key: cur[key] + alpha * (new[key] - cur[key]) for key in ("U", "X", "Lam")}
            plan.update(Udot=new["Udot"], t=cur["t"])
            F_t, Xb, Lb, Fu = self._residual(plan, x0, p)
            while not F_t < F_cur and alpha > 0.1:
                alpha /= 2  # backtrack along the Newton-GMRES step on ‖F‖
                trial = dict(plan, **{key: cur[key] + alpha * (new[key] - cur[key])
                                      for key in ("U", "X", "Lam")})
                F_a, X_a, L_a, Fu_a = self._residual(trial, x0, p)
                if F_a < F_t or not np.isfinite(F_t):
                    plan, F_t, Xb, Lb, Fu = trial, F_a, X_a, L_a, Fu_a
            extras["step"] = alpha
            if not F_t < F_cur:
                break  # no progress: keep the current plan
            cur, F_cur = dict(plan, U=self._keep_branch(plan["U"])), F_t
            out = dict(new, U=cur["U"], X=cur["X"], Lam=cur["Lam"], Xb=Xb, Lb=Lb, Fu_norm=Fu)
            out["cost"] = None
            if F_cur <= self.opts.newton_tol:
                break
        if out.get("cost", 0.0) is None:  # the cost of the corrected plan, once
            out["cost"] = self.nlp.cost(np.vstack([x0, out["Xb"].T]), cur["U"][: self.nu].T,
                                        x0, p)
        extras["F_norm"] = float(F_cur)
        return out, cur, n_upd, t_upd

    def _failed(self, x0: np.ndarray, guess: Solution | None, status: Status, t_start: float,
                extras: dict[str, Any], st: dict[str, Any] | None = None) -> Solution:
        if st is not None:
            U = np.nan_to_num(st["U"][: self.nu].T)
        elif guess is not None:
            U = guess.U
        else:
            U = np.zeros((self.N, self.nu))
        X = np.tile(np.nan_to_num(x0), (self.N + 1, 1))
        return Solution(X=X, U=U, status=status, solve_time=time.perf_counter() - t_start,
                        extras=extras)
