"""Initialisation and re-solve of C/GMRES: where the continuation gets its plan.

**Initialisation** (first call, after ``reset`` and after a divergence):
``init = "ipopt"`` solves the C/GMRES problem itself — the common NLP with the
dummy-input and state-barrier terms eliminated, :func:`.problem.augmented_ocp` —
once with Ipopt from the closed loop's guess and then polishes with Newton–GMRES;
``init = "newton"`` runs Newton–GMRES from the guess only. Either way the
Newton–GMRES iterations are the corrector's (:mod:`.corrector`: its shift, line
search and saturation treatment), from the unshifted plan, up to ``init_iter`` of
them or ``‖F‖ ≤ init_tol``.

**Re-solve** when the corrector stalls (``‖F‖ > reinit_tol``): Ipopt warm-started
from the plan, then the same polish; the better of the two plans is kept.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mpcbench.solution import Solution, Status
from mpcbench.solvers.cgmres.continuation import Continuation
from mpcbench.solvers.cgmres.corrector import Corrector
from mpcbench.solvers.cgmres.options import CgmresOptions
from mpcbench.solvers.cgmres.problem import augmented_ocp
from mpcbench.transcription import Transcription


class Initialiser:
    """Plans for the continuation: from a guess (Ipopt or Newton–GMRES) and re-solves."""

    def __init__(self, kernel: Continuation, nlp: Transcription, opts: CgmresOptions,
                 corrector: Corrector):
        self.k, self.nlp, self.opts, self.corrector = kernel, nlp, opts, corrector
        self._ipopt: Any = None

    def ipopt_plan(self, x0: np.ndarray, p: np.ndarray, guess: Solution | None) -> np.ndarray:
        from mpcbench.solvers.casadi_nlp import CasadiNlpSolver  # only needed to initialise

        if self._ipopt is None:
            aug_nlp = Transcription(augmented_ocp(self.k.ocp, self.k.aug), self.nlp.integrator,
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

    def initialise(self, x0: np.ndarray, p: np.ndarray,
                    guess: Solution | None) -> tuple[dict[str, Any], int]:
        if guess is not None and guess.U.shape == (self.k.N, self.k.nu) and np.all(
                np.isfinite(guess.U)):
            U = guess.U
        else:
            U = self.nlp.initial_guess(x0).U
        if self.opts.init == "ipopt":
            U = self.ipopt_plan(x0, p, Solution(X=self.nlp.simulate(x0, U, p), U=U,
                                                 status=Status.SUCCESS))
        st = self.k.state_from(U, x0, p)
        _, plan, iters, _ = self.corrector.correct(st, x0, p, {}, self.opts.init_iter,
                                                   self.opts.init_tol)
        return dict(plan, fresh=True), iters

    # ------------------------------------------------------------------ solve

    def assistance(self, extras: dict[str, float]) -> dict[str, float]:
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


    def reinit(self, out: dict[str, Any], plan: dict[str, Any], x0: np.ndarray,
                p: np.ndarray, extras: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
        """Newton stalled (``‖F‖ > reinit_tol``): Ipopt warm-started from the plan, then polish.

        Near a fold of the tracked local optimum (the robot turning round) the
        Newton–GMRES corrector cannot follow; the C/GMRES problem is then re-solved
        by Ipopt from the current plan, and the better of the two plans is kept.
        """
        t0 = time.perf_counter()
        U = np.nan_to_num(plan["U"][: self.k.nu].T)
        guess = Solution(X=self.nlp.simulate(x0, U, p), U=U, status=Status.SUCCESS)
        st, iters = self.initialise(x0, p, guess)
        F_new, Xb, Lb, Fu = self.k.residual(st, x0, p)
        extras["reinit"] = 1.0
        extras["F_norm_newton"] = extras["F_norm"]
        extras["reinit_time"] = time.perf_counter() - t0
        if not F_new < extras["F_norm"]:
            return out, plan
        st = dict(st, t=plan["t"])
        extras["F_norm"] = F_new
        new = dict(out, U=st["U"], X=st["X"], Lam=st["Lam"], Xb=Xb, Lb=Lb, Fu_norm=Fu,
                   Udot=np.zeros_like(st["U"]))
        new["cost"] = self.nlp.cost(np.vstack([x0, Xb.T]), st["U"][: self.k.nu].T, x0, p)
        return new, st

