"""The C/GMRES backend ``cgmres:single`` / ``cgmres:multiple`` (Ohtsuka 2004).

Each :meth:`CgmresSolver.solve` call at state ``x_k``

* returns the plan ``U(t_k)`` prepared at the previous call and reports its
  optimality residual ``‖F(U(t_k), x_k)‖`` in ``extras["F_norm"]`` (what the
  thesis' Figs 5.1–5.4 plot), then
* performs one continuation update ``U(t_{k+1}) = U(t_k) + Δt U̇`` with
  ``dF/dt = -ζF`` solved for ``U̇`` by ``k`` forward-difference GMRES iterations —
  the whole update one compiled C function (:mod:`.update`).

**Initialisation** (first call, after :meth:`reset` and after a divergence):
``init = "ipopt"`` (default) solves the C/GMRES problem itself — the common NLP
with the dummy-input and state-barrier terms eliminated, :func:`.problem.augmented_ocp`
— once with Ipopt from the closed loop's guess and then polishes with Newton–GMRES;
``init = "newton"`` runs Newton–GMRES from the guess only (``ẋ = 0``, ``ζ = 1/Δt``:
the update is then an inexact Newton step), with step halving on ``‖F‖`` growth.

**Divergence guard.** If ``‖F‖`` is not finite or exceeds ``f_max``, or an updated
unknown is not finite, the call returns ``Status.DIVERGED`` (the closed loop applies
its fallback) and the next call re-initialises from the guess it is given.

**Horizon.** Fixed (``alpha = 0``, default) or growing ``T(t) = T_f (1 - e^{-αt})``
(Ohtsuka's choice for starting from rest), ``t`` counted from the initialisation.

Options
-------
``k`` (10)
    GMRES iterations per update.
``zeta`` (``1/Δt``)
    Stabilisation ``ζ`` of ``dF/dt = -ζF``; ``ζΔt ≤ 1`` for a stable discrete update.
``h`` (1e-6)
    Forward-difference step.
``sampling_time`` (OCP ``Δτ``)
    ``Δt`` between calls (the canal's sampling time equals its ``Δτ``).
``r_v`` (1e-4), ``gamma_x`` (1e-2), ``state_margin`` (0.5), ``barrier_delta`` (1e-3)
    Dummy penalty and state barrier (:mod:`.problem`).
``mode`` ("predictor")
    ``"predictor"``: Ohtsuka's scheme above — the plan applied at ``x_k`` was
    predicted at the previous call with ``ẋ = f(x, u_0)``. ``"corrector"``: the
    update is done at the measured ``x_k`` with ``ẋ = 0`` (one Newton–GMRES step
    when ``ζΔt = 1``) and the *updated* plan is returned, so measurement noise is
    corrected before the input is applied; ``F_norm`` is then evaluated for the
    returned plan (one more ``F`` evaluation, outside ``update_time``).
``alpha`` (0)
    Growth rate of the horizon; 0 keeps it fixed.
``init`` ("ipopt"), ``init_tol`` (1e-6), ``init_iter`` (50)
    Initialisation method, ``‖F‖`` target and Newton iteration limit.
``f_tol`` (1e-3), ``f_max`` (1.0)
    ``‖F‖`` up to ``f_tol`` is ``SUCCESS``, up to ``f_max`` ``ACCEPTABLE``, above it
    ``DIVERGED``.
``precondition`` (True)
    Right-precondition GMRES with the stage-wise ``(u, v, μ)`` blocks of ``∂²H/∂ū²``.
``compiled`` (transcription's)
    Compile the update to C (cached) or run it in CasADi's VM.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcbench.codegen import compile_functions
from mpcbench.errors import ConfigError
from mpcbench.solution import Solution, Status
from mpcbench.transcription import Transcription
from solvers.cgmres.problem import Augmentation, augmented_ocp
from solvers.cgmres.residual import HorizonResidual, stage_functions
from solvers.cgmres.update import build_residual, build_update


@dataclass(frozen=True)
class CgmresOptions:
    """Validated options (see the module docstring)."""

    k: int = 10
    zeta: float | None = None
    h: float = 1e-6
    sampling_time: float | None = None
    r_v: float = 1e-4
    gamma_x: float = 1e-2
    state_margin: float = 0.5
    barrier_delta: float = 1e-3
    alpha: float = 0.0
    mode: str = "predictor"
    init: str = "ipopt"
    init_tol: float = 1e-6
    init_iter: int = 50
    f_tol: float = 1e-3
    f_max: float = 1.0
    precondition: bool = True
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
                if key in ("k", "init_iter"):
                    if isinstance(val, bool) or int(val) != val:
                        raise ValueError
                    vals[key] = int(val)
                elif key in ("init", "mode"):
                    vals[key] = str(val)
                elif key == "precondition":
                    vals[key] = bool(val)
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
        if self.init_iter < 0:
            raise ConfigError("cgmres: option 'init_iter' must be >= 0")
        if self.mode not in ("predictor", "corrector"):
            raise ConfigError(f"cgmres: option 'mode' must be 'predictor' or 'corrector', got "
                              f"{self.mode!r}")
        if self.init not in ("ipopt", "newton"):
            raise ConfigError(f"cgmres: option 'init' must be 'ipopt' or 'newton', got "
                              f"{self.init!r}")
        positive = ("h", "state_margin", "barrier_delta", "init_tol", "f_tol", "f_max")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"cgmres: option {name!r} must be > 0, got "
                                  f"{getattr(self, name)}")
        for name in ("zeta", "sampling_time"):
            val = getattr(self, name)
            if val is not None and not val > 0:
                raise ConfigError(f"cgmres: option {name!r} must be > 0, got {val}")
        for name in ("r_v", "gamma_x", "alpha"):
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
        tag = f"cgmres_{self.variant}_{ocp.name}_N{self.N}_k{opts.k}"
        funs = [
            build_update(hr, self.nb, ocp.np_, opts.k, self.multiple, "cg_update",
                         opts.precondition),
            build_residual(hr, self.nb, ocp.np_, self.multiple, "cg_residual"),
            build_residual(hr, self.nb, ocp.np_, False, "cg_rollout"),
        ]
        compiled = transcription.compiled if opts.compiled is None else opts.compiled
        if compiled:
            funs = compile_functions(funs, tag)
        self.update_fn, self.residual_fn, self.rollout_fn = funs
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
        out = self.update_fn(st["U"], st["X"], st["Lam"], x0, p, st["Udot"], self._dtau(t),
                             self._dtau(t + h * xdot_on), h, zeta, Dt, xdot_on)
        names = ("U", "Udot", "X", "Lam", "Xb", "Lb", "F_norm", "Fu_norm", "res", "cost")
        res = dict(zip(names, (np.asarray(o) for o in out), strict=True))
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
        _, X, Lam = (np.asarray(o) for o in self.rollout_fn(Ub, x0, p, self._dtau(0.0)))
        return {"U": Ub, "X": X, "Lam": Lam, "Udot": np.zeros_like(Ub), "t": 0.0}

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
            Fu, E, R = (np.asarray(o) for o in self.residual_fn(st["U"], st["X"], st["Lam"],
                                                                 x0, p, dtau))
            fu = float(np.linalg.norm(Fu))
            return (float(np.sqrt(fu**2 + np.sum(E**2) + np.sum(R**2))), st["X"], st["Lam"],
                    fu)
        Fu, X, Lam = (np.asarray(o) for o in self.residual_fn(st["U"], x0, p, dtau))
        fu = float(np.linalg.norm(Fu))
        return fu, X, Lam, fu

    def _ipopt_plan(self, x0: np.ndarray, p: np.ndarray, guess: Solution | None) -> np.ndarray:
        from solvers.casadi_nlp import CasadiNlpSolver  # only needed to initialise

        if self._ipopt is None:
            aug_nlp = Transcription(augmented_ocp(self.ocp, self.aug), self.nlp.integrator,
                                    compiled=False)
            solver = CasadiNlpSolver("ipopt")
            solver.setup(aug_nlp, {"compiled": False, "tol": 1e-10, "acceptable_tol": 1e-8,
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
        return st, iters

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
        st = self._state
        t_upd = time.perf_counter()
        corrector = self.opts.mode == "corrector"
        st = dict(st, U=self._keep_branch(st["U"]))
        if corrector:  # a Newton direction: the previous one is no guess for it
            st = dict(st, Udot=np.zeros_like(st["U"]))
        out = self._call(st, x0, p, self.zeta, self.Dt, 0.0 if corrector else 1.0, st["t"])
        extras["update_time"] = time.perf_counter() - t_upd
        F_norm = float(out["F_norm"])
        if corrector and np.all(np.isfinite(out["U"])):
            extras["F_norm_before"] = F_norm
            plan = {"U": out["U"], "X": out["X"], "Lam": out["Lam"], "Udot": out["Udot"],
                    "t": st["t"] + self.Dt}
            F_norm, Xb, Lb, Fu_norm = self._residual(plan, x0, p)
            alpha = 1.0
            while not F_norm < extras["F_norm_before"] and alpha > 0.1:
                alpha /= 2  # backtrack along the Newton-GMRES step on ‖F‖
                trial = dict(plan, **{key: st[key] + alpha * (out[key] - st[key])
                                      for key in ("U", "X", "Lam")})
                F_t, X_t, L_t, Fu_t = self._residual(trial, x0, p)
                if F_t < F_norm or not np.isfinite(F_norm):
                    plan, F_norm, Xb, Lb, Fu_norm = trial, F_t, X_t, L_t, Fu_t
            extras["step"] = alpha
            out["U"], out["X"], out["Lam"] = plan["U"], plan["X"], plan["Lam"]
            out["Xb"], out["Lb"], out["Fu_norm"] = Xb, Lb, Fu_norm
            out["cost"] = self.nlp.cost(np.vstack([x0, Xb.T]), out["U"][: self.nu].T, x0, p)
        else:
            plan = st
        extras.update(F_norm=F_norm, Fu_norm=float(out["Fu_norm"]),
                      gmres_residual=float(out["res"]))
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
            X=X, U=Ub[: self.nu].T.copy(), status=status, iterations=self.opts.k,
            solve_time=time.perf_counter() - t_start, cost=float(out["cost"]),
            multipliers={"costate": out["Lb"].T.copy(),
                         "dummy": Ub[self.nu : self.nu + self.nd].T.copy(),
                         "dummy_multiplier": Ub[self.nu + self.nd :].T.copy()},
            extras=extras,
        )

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
