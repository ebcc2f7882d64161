"""The parametric QP of the convex-QP backend, modelled once in cvxpy (DPP).

:class:`ParametricQp` builds the stage linearisation functions of the OCP (mapped over
the horizon, compiled where the transcription is), models the QP in the step
``(ΔX, ΔU)`` with :class:`cvxpy.Parameter` s that satisfy DPP (so cvxpy canonicalises
it once) and hold only the structural nonzeros of the stage data
(:mod:`~mpcbench.solvers.convex_qp.sparse_data`), refills the parameters at a
linearisation point and solves it. The QP, its
cost convexification and the tightening are described in :mod:`mpcbench.solvers.convex_qp`.

**Per step with Clarabel**: cvxpy's canonical program is taken once from
``Problem.get_problem_data``; a step keeps the parameter values in a dict by
parameter id (no ``Parameter.value`` validation) and hands them to
:class:`~mpcbench.solvers.convex_qp.direct.DirectClarabel`, which maps them to Clarabel's
data through the program's own parameter-to-data map and updates one Clarabel
solver in place — no ``Problem.solve``. With OSQP the QP goes
through ``Problem.solve(warm_start=True)`` (cvxpy keeps OSQP's workspace and
warm start). What each part costs per step is measured in ``docs/benchmarks.md``.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import casadi as ca
import numpy as np

from mpcbench.codegen import compile_functions
from mpcbench.errors import SolverUnavailableError
from mpcbench.solution import Status
from mpcbench.solvers.convex_qp.direct import DirectClarabel
from mpcbench.solvers.convex_qp.options import ConvexQpOptions
from mpcbench.solvers.convex_qp.sparse_data import FactoredCost, SparseStageMatrix, selector
from mpcbench.solvers.convex_qp.tightening import Tightening
from mpcbench.transcription import Transcription

try:  # cvxpy is an optional dependency (extra "qp")
    import cvxpy as cp
except ImportError:  # pragma: no cover - exercised only without the extra
    cp = None


class ParametricQp:
    """The QP of one transcription: functions, cvxpy problem and its parameters.

    ``solver`` is cvxpy's name of the QP solver, ``solve_kwargs`` its settings,
    ``status_of`` maps cvxpy's status onto the shared one, ``name`` the backend's.
    """

    def __init__(self, nlp: Transcription, opts: ConvexQpOptions, tight: Tightening,
                 solver: str, solve_kwargs: dict[str, Any], status_of: Any, name: str):
        self.nlp, self.opts, self.tight = nlp, opts, tight
        self.solver, self.solve_kwargs, self.status_of, self.name = (
            solver, solve_kwargs, status_of, name)
        self.problem: Any = None
        self.qp_solves = 0
        #: parameter values by parameter id (what the canonical program reads)
        self._vals: dict[int, np.ndarray] = {}
        self._direct: DirectClarabel | None = None  # Clarabel on the canonical data
        #: the last solution: objective value, ΔX, ΔU, slack (``None`` before a solve)
        self.value: float = float("nan")
        self.dX_value: np.ndarray | None = None
        self.dU_value: np.ndarray | None = None
        self.slack_value: np.ndarray | None = None
        self._functions()
        self._problem()

    def _set(self, param: Any, value: Any) -> None:
        """A parameter's value (into the id dict; also ``.value`` off the direct path)."""
        val = np.asarray(value, dtype=float)
        self._vals[param.id] = val
        if self._direct is None:
            param.value = val

    def canonicalise(self) -> None:
        """Let cvxpy canonicalise the DPP problem now, once, rather than in the first solve.

        Every solve then takes the same path (refill the parameters into the cached
        parametric program), so a run's result does not depend on whether it was the
        first one on this solver object. A failure here resurfaces in ``solve``.
        """
        try:
            for param in self.problem.parameters():  # any values: canonicalisation only
                if param.value is None:
                    param.value = np.zeros(param.shape)
            data, chain, inverse = self.problem.get_problem_data(self.solver)
            if self.solver == "CLARABEL":
                wanted = {"dX": self.dX, "dU": self.dU, "slack": self.slack}
                self._direct = DirectClarabel(data, chain, inverse, wanted, self.solve_kwargs)
        except MemoryError:
            n_par = sum(p.size for p in self.problem.parameters())
            n_var = sum(v.size for v in self.problem.variables())
            raise SolverUnavailableError(
                f"{self.name}: cvxpy ran out of memory canonicalising the QP "
                f"({n_var} variables, {n_par} parameter entries): its quadratic-term "
                "extraction builds a dense variables × parameters array. Use a smaller "
                "network or horizon, or another backend") from None
        except Exception:  # noqa: BLE001 - reported by the first solve instead
            pass

    def _direct_solve(self) -> str:
        """One QP through :class:`~mpcbench.solvers.convex_qp.direct.DirectClarabel`; cvxpy's
        status."""
        missing = [p for p in self.problem.parameters() if p.id not in self._vals]
        if missing:
            raise ValueError(f"parameter {missing[0].name()} has no value")
        status, self.value, out = self._direct.solve(self._vals)
        self.dX_value, self.dU_value = out.get("dX"), out.get("dU")
        self.slack_value = out.get("slack")
        return status

    def _functions(self) -> None:
        """Stage linearisation ``(F, A, B, L, q, H, g, G)`` of the OCP, mapped over the horizon.

        Also splits the stage Hessian's *structural* pattern into connected
        components: singletons get a diagonal factor, larger components a dense
        factor of their own, so the QP keeps the Hessian's sparsity.
        """
        nlp, ocp = self.nlp, self.nlp.ocp
        x, u, p = ocp.x, ocp.u, ocp.p
        z = ca.vertcat(x, u)
        l_model = ocp.l - sum((ocp.cost_terms[t] for t in self.opts.drop_cost_terms), ca.SX(0))
        l_model = ocp.dt * l_model
        x_next = nlp.step(x, u, p)
        q, H = ca.gradient(l_model, z), ca.hessian(l_model, z)[0]
        outs = [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, u), l_model, q, H]
        names = ["x_next", "A", "B", "l", "q", "H"]
        if ocp.ng:
            outs += [ocp.g, ca.jacobian(ocp.g, z)]
            names += ["g", "G"]
        stage = ca.Function("cqp_stage", [x, u, p], outs, ["x", "u", "p"], names)
        lT = ocp.l_terminal
        term = ca.Function("cqp_terminal", [x, p],
                           [lT, ca.gradient(lT, x), ca.hessian(lT, x)[0]],
                           ["x", "p"], ["l", "q", "H"])
        funs = [stage.map(nlp.N), term]
        if self.opts.compiled and nlp.compiled:
            funs = compile_functions(funs, f"cqp_{ocp.identifier}_{nlp.integrator}")
        self._stage, self._terminal = funs
        self._names = names
        self._patterns = {"A": outs[1].sparsity(), "B": outs[2].sparsity(),
                          "H": H.sparsity(), "HN": ca.hessian(lT, x)[0].sparsity()}
        if ocp.ng:
            self._patterns["G"] = outs[7].sparsity()

    def _problem(self) -> None:
        """The DPP cvxpy problem in the step ``(ΔX, ΔU)``; parameters hold the linearisation."""
        nlp, ocp, o = self.nlp, self.nlp.ocp, self.opts
        N, nx, nu = nlp.N, nlp.nx, nlp.nu
        dX = cp.Variable((N + 1, nx), name="dX")
        dU = cp.Variable((N, nu), name="dU")
        pat = self._patterns
        #: the stage matrices and cost factors, parameters of their structural nonzeros
        self.A = SparseStageMatrix(cp, pat["A"], N, "A")
        self.B = SparseStageMatrix(cp, pat["B"], N, "B")
        self.stage_cost = FactoredCost(cp, pat["H"], N, "R")
        self.terminal_cost = FactoredCost(cp, pat["HN"], 1, "RN")
        par: dict[str, Any] = {
            "dx0": cp.Parameter(nx, name="dx0"),
            "gap": cp.Parameter((N, nx), name="gap"),
            "q": cp.Parameter((N, nx + nu), name="q"),
            "qN": cp.Parameter(nx, name="qN"),
            "du_lo": cp.Parameter((N, nu), name="du_lo"),
            "du_hi": cp.Parameter((N, nu), name="du_hi"),
        }
        cons = [dX[0] == par["dx0"],
                dX[1:] == self.A.times(dX[:N]) + self.B.times(dU) + par["gap"]]
        dZ = cp.hstack([dX[:N], dU])  # row k = Δz_k
        cost = self.stage_cost.expr(dZ) + self.terminal_cost.expr(dX[N:])
        cost += cp.sum(cp.multiply(par["q"], dZ))
        cost += par["qN"] @ dX[N]
        if o.proximal > 0:
            cost += 0.5 * o.proximal * cp.sum_squares(dU)
        cons += [dU >= par["du_lo"], dU <= par["du_hi"]]
        # finite state bounds on x_1..x_N
        self._xlo_idx = np.flatnonzero(np.isfinite(ocp.x_lb))
        self._xhi_idx = np.flatnonzero(np.isfinite(ocp.x_ub))
        if self._xlo_idx.size:
            par["dx_lo"] = cp.Parameter((N, self._xlo_idx.size), name="dx_lo")
            cons.append(dX[1:] @ selector(self._xlo_idx, nx) >= par["dx_lo"])
        if self._xhi_idx.size:
            par["dx_hi"] = cp.Parameter((N, self._xhi_idx.size), name="dx_hi")
            cons.append(dX[1:] @ selector(self._xhi_idx, nx) <= par["dx_hi"])
        self.G = None
        if ocp.ng:  # linearised path inequalities g(z̄) + G Δz <= 0
            self.G = SparseStageMatrix(cp, pat["G"], N, "G")
            par["g"] = cp.Parameter((N, ocp.ng), name="g")
            cons.append(self.G.times(dZ) + par["g"] <= 0)
        self.slack = None
        if self.tight.n_pools:
            S = self.tight.stages
            n_s = S.size
            par["slope"] = cp.Parameter((n_s, self.tight.n_pools), name="slope", nonneg=True)
            par["room"] = cp.Parameter((n_s, self.tight.n_pools), name="room")
            rows = dX[int(S[0]) : int(S[-1]) + 1]
            d_var = rows @ selector(self.tight.var_idx, nx)
            lhs = [rows @ selector(self.tight.mu_idx, nx) + cp.multiply(par["slope"], d_var)]
            room = [par["room"]]
            low = self.tight.low
            if low.size:  # lower limits: −Δx_µ + slope Δx_σ² ≤ room below
                par["room_low"] = cp.Parameter((n_s, low.size), name="room_low")
                lhs.append(-(rows @ selector(self.tight.mu_idx[low], nx))
                           + cp.multiply(par["slope"][:, low], d_var[:, low]))
                room.append(par["room_low"])
            lhs, room = (cp.hstack(lhs), cp.hstack(room)) if low.size else (lhs[0], room[0])
            if o.slack_weight is None:
                cons.append(lhs <= room)
            else:
                self.slack = cp.Variable((n_s, self.tight.n_pools + low.size), name="slack",
                                         nonneg=True)
                cons.append(lhs <= room + self.slack)
                cost += o.slack_weight * cp.sum(self.slack)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self.params, self.dX, self.dU = par, dX, dU
        if not self.problem.is_dpp():  # a bug here, not a user error
            raise RuntimeError("convex-qp: the parametric QP is not DPP")
        self._u_range = np.where(np.isfinite(ocp.u_ub - ocp.u_lb), ocp.u_ub - ocp.u_lb, 1.0)

    def reset(self) -> None:
        """Forget the previous run: cvxpy's cached solver object holds OSQP's warm start."""
        self.qp_solves = 0
        if self._direct is not None:
            self._direct.reset()
        cache = getattr(self.problem, "_solver_cache", None)
        if isinstance(cache, dict):
            cache.clear()

    # ------------------------------------------------------- linearisation
    def linearise(self, x0: np.ndarray, p: np.ndarray, X: np.ndarray, U: np.ndarray) -> None:
        """Refill every parameter for the linearisation point ``(X, U)``."""
        nlp, ocp, o, par = self.nlp, self.nlp.ocp, self.opts, self.params
        N = nlp.N
        res = self._stage(X[:-1].T, U.T, p)
        out = dict(zip(self._names, res, strict=True))
        nx, nu = nlp.nx, nlp.nu
        x_next = np.asarray(out["x_next"]).T
        A = np.asarray(out["A"]).reshape(nx, N, nx).transpose(1, 0, 2)
        B = np.asarray(out["B"]).reshape(nx, N, nu).transpose(1, 0, 2)
        H = np.asarray(out["H"]).reshape(nx + nu, N, nx + nu).transpose(1, 0, 2)
        self.A.fill(self._set, A)
        self.B.fill(self._set, B)
        self.stage_cost.fill(self._set, H)
        self._set(par["dx0"], x0 - X[0])
        self._set(par["gap"], x_next - X[1:])
        self._set(par["q"], np.asarray(out["q"]).T)
        lN, qN, HN = self._terminal(X[-1], p)
        self._set(par["qN"], np.asarray(qN).reshape(-1))
        self.terminal_cost.fill(self._set, np.asarray(HN).reshape(1, nx, nx))
        self.model_cost = float(np.sum(np.asarray(out["l"]))) + float(lN)
        self.max_gap = float(np.max(np.abs(self._vals[par["gap"].id]), initial=0.0))
        delta = o.trust_region * self._u_range
        self._set(par["du_lo"], np.maximum(ocp.u_lb - U, -delta))
        self._set(par["du_hi"], np.minimum(ocp.u_ub - U, delta))
        if "dx_lo" in par:
            self._set(par["dx_lo"], ocp.x_lb[self._xlo_idx] - X[1:, self._xlo_idx])
        if "dx_hi" in par:
            self._set(par["dx_hi"], ocp.x_ub[self._xhi_idx] - X[1:, self._xhi_idx])
        if ocp.ng:
            G = np.asarray(out["G"]).reshape(ocp.ng, N, nx + nu).transpose(1, 0, 2)
            self._set(par["g"], np.asarray(out["g"]).T)
            self.G.fill(self._set, G)
        if self.tight.n_pools:
            slope, room = self.tight.slope_and_room(X)
            self._set(par["slope"], slope)
            self._set(par["room"], room)
            if "room_low" in par:
                self._set(par["room_low"], self.tight.room_below(X))

    def value_of(self, param: Any) -> np.ndarray:
        """The value a parameter was last given."""
        return self._vals[param.id]

    def stage_matrices(self, name: str) -> np.ndarray:
        """The dense stack ``(N, rows, cols)`` of ``A``, ``B`` or ``G`` last filled in."""
        matrix = {"A": self.A, "B": self.B, "G": self.G}[name]
        if matrix is None:  # no path constraints
            return np.zeros((self.nlp.N, 0, 0))
        if matrix.param is None:  # no structural nonzeros
            return np.zeros((self.nlp.N, *matrix.shape))
        return matrix.dense(self.value_of(matrix.param))

    def predicted_change(self) -> float:
        """Change of the model merit ``L_model + ρ Σ max(0, violation)`` the QP predicts."""
        value = self.value
        if self.slack is not None:
            rooms = [self._vals[self.params[k].id] for k in ("room", "room_low")
                     if k in self.params]
            now = sum(float(np.sum(np.maximum(-r, 0.0))) for r in rooms)
            value -= self.opts.slack_weight * now
        return value

    def solve(self) -> tuple[Status, float, str]:
        """Solve the QP with the current parameters; never raises."""
        t0 = time.perf_counter()
        try:
            if self._direct is not None:
                name = self._direct_solve()
            else:
                with warnings.catch_warnings():  # inaccuracy is reported through the status
                    warnings.simplefilter("ignore", UserWarning)
                    self.problem.solve(solver=self.solver, warm_start=True,
                                       **self.solve_kwargs)
                name = str(self.problem.status)
                self.value = float(self.problem.value) if self.problem.value is not None \
                    else float("nan")
                self.dX_value, self.dU_value = self.dX.value, self.dU.value
                self.slack_value = None if self.slack is None else self.slack.value
            status = self.status_of(name)
            msg = name
        except cp.error.SolverError as exc:
            status, msg = Status.NUMERICAL_ERROR, f"SolverError: {exc}"[:200]
        except (ValueError, ArithmeticError) as exc:  # e.g. NaN parameter values
            status, msg = Status.NUMERICAL_ERROR, f"{type(exc).__name__}: {exc}"[:200]
        self.qp_solves += 1
        if status.ok and (self.dX_value is None or self.dU_value is None
                          or not np.all(np.isfinite(self.dU_value))):
            status = Status.NUMERICAL_ERROR
        return status, time.perf_counter() - t0, msg
