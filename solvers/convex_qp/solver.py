"""The convex-QP backend ``convex-qp:clarabel`` / ``convex-qp:osqp``
(:mod:`mpcbench.solvers.convex_qp`).

Phases: the tightening (:class:`~mpcbench.solvers.convex_qp.tightening.Tightening`), the
parametric QP and its linearisation (:class:`~mpcbench.solvers.convex_qp.model.ParametricQp`);
this module holds the RTI/SCP iteration and mpcbench's re-evaluation of the plan.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mpcbench.backend import Backend, Capabilities, SolveClock
from mpcbench.errors import ConfigError
from mpcbench.solution import Solution, Status
from mpcbench.solvers.convex_qp.model import ParametricQp, cp
from mpcbench.solvers.convex_qp.options import TOL_OBJECTIVE, ConvexQpOptions
from mpcbench.solvers.convex_qp.tightening import Tightening
from mpcbench.transcription import Transcription

#: cvxpy solver name per variant
CVXPY_SOLVERS = {"clarabel": "CLARABEL", "osqp": "OSQP"}

#: settings per variant. OSQP relies on polishing for accuracy: ADMM converges slowly on
#: these degenerate QPs (no curvature in the variances), and on an si canal with actuating
#: robots it stops at its iteration limit on a twentieth of the steps at eps 1e-5 even
#: with 40000 iterations; at eps 1e-4, polished, with up to 100000 iterations for the
#: hardest steps, it solves at least 99 % of them with the same closed-loop tracking
#: (docs/benchmarks.md, "OSQP's accuracy in the convex QP")
SOLVER_DEFAULTS: dict[str, dict[str, Any]] = {
    "clarabel": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9},
    "osqp": {"eps_abs": 1e-4, "eps_rel": 1e-4, "max_iter": 100000, "polishing": True},
}


def cvxpy_status(status: str | None) -> Status:
    """The shared :class:`~mpcbench.solution.Status` of a cvxpy problem status."""
    table = {
        "optimal": Status.SUCCESS,
        "optimal_inaccurate": Status.ACCEPTABLE,
        "infeasible": Status.INFEASIBLE,
        "infeasible_inaccurate": Status.INFEASIBLE,
        "unbounded": Status.DIVERGED,
        "unbounded_inaccurate": Status.DIVERGED,
        "user_limit": Status.MAX_ITER,
        "solver_error": Status.NUMERICAL_ERROR,
    }
    return table.get(str(status), Status.NUMERICAL_ERROR)




class ConvexQpSolver(Backend):
    """Convex-relaxed QP per control step, modelled once in cvxpy (DPP), Clarabel or OSQP.

    See :mod:`mpcbench.solvers.convex_qp` for the QP, the convexification, the chance
    constraint tightening and the options.
    """

    family = "convex-qp"
    variants = ("clarabel", "osqp")
    description = "convex-relaxed QP (linearised dynamics, tightened levels) via cvxpy, RTI/SCP"
    Options = ConvexQpOptions
    capabilities = Capabilities(
        approximates="a convex QP in place of the NLP (linearised dynamics, a convexified "
                     "cost, the chance constraint as a tightening of each mean)")
    suite = {"clarabel": {"mode": "rti"}}

    def __init__(self, variant: str = "clarabel"):
        super().__init__(variant)
        self.qp: ParametricQp | None = None

    @classmethod
    def unavailable(cls, variant: str) -> str | None:
        if cp is None:
            return "needs cvxpy: pip install 'mpcbench[qp]'"
        if CVXPY_SOLVERS[variant] in cp.installed_solvers():
            return None
        return (f"cvxpy has no {CVXPY_SOLVERS[variant]} on this machine; available here: "
                + ", ".join(cls.available_variants()))

    @classmethod
    def map_status(cls, native: Any) -> Status:
        return cvxpy_status(native)

    # ----------------------------------------------------------------- setup
    def prepare(self, transcription: Transcription, opts: ConvexQpOptions) -> None:
        """Compile the linearisation functions and model the parametric QP once."""
        ocp = transcription.ocp
        kwargs = dict(SOLVER_DEFAULTS[self.variant])
        if opts.time_limit is not None:
            kwargs["time_limit"] = float(opts.time_limit)
        kwargs.update(opts.solver_options or {})
        unknown_terms = sorted(set(opts.drop_cost_terms) - set(ocp.cost_terms))
        if unknown_terms:
            raise ConfigError(
                f"{self.name}: option 'drop_cost_terms': got {', '.join(unknown_terms)}; "
                f"expected among the OCP's cost terms ({', '.join(ocp.cost_terms) or 'none'})")
        self.tol_objective = (TOL_OBJECTIVE[self.variant] if opts.tol_objective is None
                              else opts.tol_objective)
        self.tightening = Tightening(ocp, opts)
        self.qp = ParametricQp(transcription, opts, self.tightening,
                               CVXPY_SOLVERS[self.variant], kwargs, self.map_status, self.name)
        self.qp.canonicalise()
        self.reset()

    def reset(self) -> None:
        """Forget the previous run: cvxpy's cached solver object holds OSQP's warm start."""
        if self.qp is not None:
            self.qp.reset()

    # ----------------------------------------------------------------- solve
    def solve_from(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None,
                   clock: SolveClock) -> Solution:
        nlp, qp, o = self.nlp, self.qp, self.opts
        p_vec = nlp.ocp.p_default if p is None else np.asarray(p, dtype=float).reshape(-1)
        if guess is None:
            guess = nlp.initial_guess(x0)
        X = np.array(guess.X, dtype=float).reshape(nlp.N + 1, nlp.nx)
        U = np.array(guess.U, dtype=float).reshape(nlp.N, nlp.nu)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            guess = nlp.initial_guess(x0)
            X, U = np.array(guess.X), np.array(guess.U)
        X[0] = x0
        iters, t_lin, t_qp, step, decrease = 0, 0.0, 0.0, np.inf, np.nan
        status, msg = Status.MAX_ITER, ""
        max_iter = 1 if o.mode == "rti" else o.max_iter
        for _ in range(max_iter):
            t1 = time.perf_counter()
            qp.linearise(x0, p_vec, X, U)
            t_lin += time.perf_counter() - t1
            qp_status, dt_qp, msg = qp.solve()
            t_qp += dt_qp
            iters += 1
            status = qp_status
            if not qp_status.ok:
                break
            dX, dU = qp.dX_value, qp.dU_value
            X, U = X + dX, U + dU
            step = float(max(np.max(np.abs(dX)), np.max(np.abs(dU))))
            decrease = qp.predicted_change()
            if step <= o.tol or (
                qp.max_gap <= o.tol
                and decrease >= -self.tol_objective * max(1.0, abs(qp.model_cost))
            ):
                break
            if o.mode == "scp" and iters == max_iter:
                status = Status.MAX_ITER
            elif clock.expired():  # option time_limit, between the QPs of an SCP solve
                status = Status.TIME_LIMIT
                break
        elapsed = clock.elapsed()
        extras: dict[str, Any] = {"qp_iterations": float(iters), "t_linearise": t_lin,
                                  "predicted_change": decrease,
                                  "t_qp": t_qp, "step_norm": step, "message": msg}
        if status.ok or status in (Status.MAX_ITER, Status.TIME_LIMIT):
            U = np.clip(U, nlp.ocp.u_lb, nlp.ocp.u_ub)  # solver tolerance only
            ev = nlp.evaluate(X, U, x0, p_vec)
            extras.update(nlp_cost=ev.cost, nlp_violation=ev.max_violation,
                          qp_objective=qp.value)
            if qp.slack_value is not None:
                extras["slack_max"] = float(np.max(qp.slack_value, initial=0.0))
            return Solution(X=X, U=U, status=status, iterations=iters, solve_time=elapsed,
                            cost=ev.cost, extras=extras)
        return Solution(X=np.array(guess.X), U=np.array(guess.U), status=status,
                        iterations=iters, solve_time=elapsed, extras=extras)


