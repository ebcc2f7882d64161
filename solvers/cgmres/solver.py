"""The C/GMRES backend ``cgmres:single`` / ``cgmres:multiple`` (Ohtsuka 2004), and pure.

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
    ``U(t_{k+1}) = U(t_k) + Δt U̇`` with ``dF/dt = -ζF`` and ``ẋ = f(x, u_0)`` (or
    ``substeps`` updates over ``Δt / substeps`` each, the state predicted between
    them).

**Initialisation** (first call, after :meth:`reset` and after a divergence) and the
**re-solve when the corrector stalls** (where the tracked local optimum folds, a robot
turning round at a pool, and the corrected ``‖F‖`` stays above ``reinit_tol``): see
:mod:`.initialise` (``extras["reinit"]``; these steps take Ipopt's time).

**Pure C/GMRES** (``preset = "pure"``, the variants ``*-pure``): Newton–GMRES
initialisation and no re-solve, the corrector a descent method (condensed
saturation, cost merit, Levenberg–Marquardt shift, clipped steps): no other solver
after (or at) the first step; ``docs/cgmres.md`` explains why the plain method
diverges on the canal and measures each knob.

**Divergence guard.** If ``‖F‖`` is not finite or exceeds ``f_max``, or an updated
unknown is not finite, the call returns ``Status.DIVERGED`` (the closed loop applies
its fallback) and the next call re-initialises from the guess it is given.

**Horizon.** Fixed (``alpha = 0``, default) or growing ``T(t) = T_f (1 - e^{-αt})``
(Ohtsuka's choice for starting from rest), ``t`` counted from the initialisation.

Options: :class:`mpcbench.solvers.cgmres.options.CgmresOptions`, a docstring per field.

Extras per call: ``F_norm``, ``F_norm_before`` (corrector), ``Fu_norm``,
``gmres_residual``, ``update_time`` (mean time of one compiled update),
``updates``, ``step``, ``lm_shift`` (corrector: the last ``ρ``),
``reinit``/``reinit_time``/``F_norm_newton`` when Ipopt
re-solved, ``init_time``/``init_iterations`` on initialisation, ``assisted`` and
``assisted_time`` when Ipopt made the plan (initialisation or re-solve).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mpcbench.backend import Backend, Capabilities, SolveClock
from mpcbench.solution import Solution, Status
from mpcbench.solvers.cgmres.continuation import Continuation
from mpcbench.solvers.cgmres.corrector import Corrector
from mpcbench.solvers.cgmres.initialise import Initialiser
from mpcbench.solvers.cgmres.options import CgmresOptions
from mpcbench.transcription import Transcription


class CgmresSolver(Backend):
    """Continuation/GMRES NMPC on the common problem (single or multiple shooting).

    Phases: the compiled kernel (:class:`~mpcbench.solvers.cgmres.continuation.Continuation`),
    initialisation and re-solve (:class:`~mpcbench.solvers.cgmres.initialise.Initialiser`), the
    corrector (:class:`~mpcbench.solvers.cgmres.corrector.Corrector`); this class runs a call.
    """

    family = "cgmres"
    #: ``*-pure``: the ``pure`` preset (:class:`~mpcbench.solvers.cgmres.options.CgmresOptions`)
    variants = ("single", "multiple", "single-pure", "multiple-pure")
    description = "C/GMRES continuation (Ohtsuka 2004), whole update compiled to C"
    Options = CgmresOptions
    capabilities = Capabilities(
        path_inequalities=False, one_sided_input_bounds=False, chance_forms=("joint",),
        time_limit=False,
        note="use a form of the problem without them (the canal's default "
             "chance_form='joint' keeps the chance constraint in the cost)",
        approximates="one continuation update per step of the NLP's optimality conditions "
                     "(tracked, not solved to a tolerance)")
    suite = {"single": {}}

    def __init__(self, variant: str = "single"):
        super().__init__(variant)
        self.shooting = self.variant.removesuffix("-pure")
        self.multiple = self.shooting == "multiple"
        self._state: dict[str, Any] | None = None

    @classmethod
    def parse_options(cls, options: Any, name: str | None = None) -> CgmresOptions:
        """The options, with ``preset = "pure"`` under them for a ``*-pure`` variant."""
        options = dict(options or {})
        if name is not None and name.endswith("-pure"):
            options.setdefault("preset", "pure")
        return super().parse_options(options, name)

    # ------------------------------------------------------------------ setup
    def prepare(self, transcription: Transcription, opts: CgmresOptions) -> None:
        self.kernel = Continuation(transcription, opts, self.shooting)
        self.corrector = Corrector(self.kernel, transcription, opts)
        self.initialiser = Initialiser(self.kernel, transcription, opts, self.corrector)
        self._state = None

    def reset(self) -> None:
        self._state = None

    @property
    def state(self) -> dict[str, Any] | None:
        """The continuation's unknowns after the last call (``None``: it re-initialises)."""
        return self._state

    # ------------------------------------------------------------------ solve
    def solve_from(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None,
                   clock: SolveClock) -> Solution:
        k = self.kernel
        p = k.ocp.p_default if p is None else np.asarray(p, dtype=float).reshape(-1)
        extras: dict[str, float] = {}
        if self._state is None:
            t_init = time.perf_counter()
            self._state, extras["init_iterations"] = self.initialiser.initialise(x0, p, guess)
            extras["init_time"] = time.perf_counter() - t_init
        st = dict(self._state, U=k.keep_branch(self._state["U"]))
        if self.opts.mode == "corrector":
            out, plan, n_upd, t_upd = self.corrector.correct(st, x0, p, extras)
            if (self.opts.reinit_tol is not None and self.opts.init == "ipopt"
                    and not extras["F_norm"] <= self.opts.reinit_tol):
                out, plan = self.initialiser.reinit(out, plan, x0, p, extras)
        else:
            t0 = time.perf_counter()
            out = self._predict(st, x0, p)
            t_upd, n_upd, plan = time.perf_counter() - t0, self.opts.substeps, st
            extras["F_norm"] = out["F_norm"]
        extras.update(update_time=t_upd / n_upd, updates=float(n_upd),
                      Fu_norm=float(out["Fu_norm"]), gmres_residual=float(out["res"]))
        extras.update(self.initialiser.assistance(extras))
        F_norm = extras["F_norm"]
        finite = all(np.all(np.isfinite(out[key])) for key in ("U", "X", "Lam", "Xb"))
        if not (np.isfinite(F_norm) and F_norm <= self.opts.f_max and finite):
            self._state = None  # re-initialise at the next call
            return self._failed(x0, guess, Status.DIVERGED, extras, st)
        self._state = {"U": out["U"], "X": out["X"], "Lam": out["Lam"], "Udot": out["Udot"],
                       "t": st["t"] + k.Dt}
        status = Status.SUCCESS if F_norm <= self.opts.f_tol else Status.ACCEPTABLE
        Ub = plan["U"]
        X = np.vstack([x0, out["Xb"].T])
        return Solution(
            X=X, U=Ub[: k.nu].T.copy(), status=status, iterations=n_upd,
            solve_time=clock.elapsed(), cost=float(out["cost"]),
            multipliers={"costate": out["Lb"].T.copy(),
                         "dummy": Ub[k.nu : k.nu + k.nd].T.copy(),
                         "dummy_multiplier": Ub[k.nu + k.nd :].T.copy()},
            extras=extras,
        )


    def _predict(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray) -> dict[str, Any]:
        """Predictor mode: ``substeps`` continuation updates over ``Δt`` from ``(st, x0)``.

        Each integrates ``dF/dt = -ζF`` over ``Δt / substeps``; between them the state
        is predicted along ``ẋ = f(x, u_0)`` (explicit Euler). The result carries the
        plan's own outputs (``‖F‖``, trajectories, cost of ``st`` at ``x0``) and the
        unknowns after the last update.
        """
        k, m = self.kernel, self.opts.substeps
        dt = k.Dt / m
        cur, x, t = st, x0, st["t"]
        first: dict[str, Any] | None = None
        for j in range(m):
            res = k.update(cur, x, p, k.zeta, dt, 1.0, t)
            first = res if first is None else first
            if j + 1 < m:
                x = x + dt * k.dynamics(x, cur["U"][: k.nu, 0], p)
                t += dt
                cur = {"U": res["U"], "X": res["X"], "Lam": res["Lam"], "Udot": res["Udot"],
                       "t": t}
        return dict(first, U=res["U"], X=res["X"], Lam=res["Lam"], Udot=res["Udot"])

    def _failed(self, x0: np.ndarray, guess: Solution | None, status: Status,
                extras: dict[str, Any], st: dict[str, Any] | None = None) -> Solution:
        """The plan of a diverged call: the unknowns it reached (or the guess), ``x0`` held."""
        k = self.kernel
        if st is not None:
            U = np.nan_to_num(st["U"][: k.nu].T)
        elif guess is not None:
            U = guess.U
        else:
            U = np.zeros((k.N, k.nu))
        X = np.tile(np.nan_to_num(x0), (k.N + 1, 1))
        return Solution(X=X, U=U, status=status,
                        extras=extras)

