"""One transcription of an :class:`~mpcbench.ocp.OCP` into the discrete NLP all backends solve.

Multiple shooting, variables ordered stage by stage (the order structure-exploiting
solvers such as fatrop need)::

    w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]

with the initial state a parameter ``x̂_0`` and the constraints, also stage-wise::

    x_0 - x̂_0 = 0
    x_{k+1} - F(x_k, u_k, p) = 0              k = 0..N-1
    g(x_k, u_k, p) <= 0                       (path inequalities, if any)

(each stage's gap before its path inequalities: fatrop's structure detection takes
a row in which an input appears for the first time to be a gap, so ``g`` must not
come first when it involves an input that no gap has used yet).

``F`` is one explicit Euler step ``x + Δτ f(x, u, p)`` (the discretisation of the
thesis and of C/GMRES) or, as an option, one classical RK4 step. The objective is
``Σ_k Δτ L(x_k, u_k, p) + φ(x_N, p)`` — the rectangle rule of (4.34).

All backends solve *this* problem, so their costs are comparable; mpcbench
re-evaluates every plan on it (cost, constraint violation, KKT residual).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import casadi as ca
import numpy as np

from mpcbench.codegen import compile_functions
from mpcbench.errors import FormulationError
from mpcbench.ocp import OCP
from mpcbench.solution import Solution, Status

Integrator = Literal["euler", "rk4"]


def integrator_step(ocp: OCP, method: Integrator) -> ca.Function:
    """Discrete dynamics ``x⁺ = F(x, u, p)`` over one interval ``Δτ = T / N``."""
    x, u, p, dt = ocp.x, ocp.u, ocp.p, ocp.dt
    f = ca.Function("f", [x, u, p], [ocp.f])
    if method == "euler":
        x_next = x + dt * ocp.f
    elif method == "rk4":
        k1 = f(x, u, p)
        k2 = f(x + dt / 2 * k1, u, p)
        k3 = f(x + dt / 2 * k2, u, p)
        k4 = f(x + dt * k3, u, p)
        x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        raise FormulationError(f"unknown integrator {method!r}; use 'euler' or 'rk4'")
    return ca.Function("F", [x, u, p], [x_next], ["x", "u", "p"], ["x_next"])


@dataclass(frozen=True)
class NlpEvaluation:
    """A plan measured on the common NLP by mpcbench itself."""

    cost: float
    max_violation: float
    kkt_stationarity: float | None = None


class Transcription:
    """The common discrete NLP of an OCP, with compiled functions.

    Parameters
    ----------
    ocp
        The problem.
    integrator
        ``"euler"`` (default, as in the thesis) or ``"rk4"``.
    compiled
        Compile the NLP functions to C (cached on disk); ``False`` uses CasADi's VM.
    """

    def __init__(self, ocp: OCP, integrator: Integrator = "euler", compiled: bool = True):
        self.ocp = ocp
        self.integrator = integrator
        self.compiled = compiled
        self.N = ocp.N
        self.nx, self.nu = ocp.nx, ocp.nu
        self.step = integrator_step(ocp, integrator)
        self._build()

    # ------------------------------------------------------------------ layout
    @property
    def n_w(self) -> int:
        return (self.N + 1) * self.nx + self.N * self.nu

    @property
    def stage_size(self) -> int:
        return self.nx + self.nu

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Stage-wise decision vector from trajectories ``X (N+1, nx)``, ``U (N, nu)``."""
        X = np.asarray(X, dtype=float).reshape(self.N + 1, self.nx)
        U = np.asarray(U, dtype=float).reshape(self.N, self.nu)
        stages = np.hstack([X[:-1], U]).reshape(-1)
        return np.concatenate([stages, X[-1]])

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Trajectories ``(X, U)`` from the decision vector."""
        w = np.asarray(w, dtype=float).reshape(-1)
        stages = w[: self.N * self.stage_size].reshape(self.N, self.stage_size)
        X = np.vstack([stages[:, : self.nx], w[self.N * self.stage_size :][None, :]])
        return X, stages[:, self.nx :].copy()

    def shift_w(self, w: np.ndarray) -> np.ndarray:
        """Decision vector shifted one stage ahead (last stage repeated)."""
        X, U = self.unpack(w)
        return self.pack(np.vstack([X[1:], X[-1:]]), np.vstack([U[1:], U[-1:]]))

    def shift_lam_g(self, lam_g: np.ndarray) -> np.ndarray:
        """Constraint multipliers shifted one stage ahead (layout of :attr:`g_expr`).

        The initial-state multiplier takes the old first gap multiplier (both are
        the costate at the new first node); stage blocks move one ahead.
        """
        lam = np.asarray(lam_g, dtype=float).reshape(-1)
        blk = self.ocp.ng + self.nx
        body = lam[self.nx :].reshape(self.N, blk)
        head = body[0, : self.nx]
        body = np.vstack([body[1:], body[-1:]])
        return np.concatenate([head, body.reshape(-1)])

    def initial_guess(self, x0: np.ndarray, U: np.ndarray | None = None) -> Solution:
        """A guess from ``x0`` simulated under ``U`` (default: zero clipped into the box)."""
        if U is None:
            U = np.tile(np.clip(0.0, self.ocp.u_lb, self.ocp.u_ub), (self.N, 1))
        U = np.asarray(U, dtype=float).reshape(self.N, self.nu)
        return Solution(X=self.simulate(x0, U), U=U, status=Status.SUCCESS)

    # ------------------------------------------------------------ the problem
    def _build(self) -> None:
        """Build the NLP in MX from *mapped* stage functions.

        Stage functions (SX, small) are evaluated over the horizon with
        ``Function.map``, so generated code and its derivatives stay the size of one
        stage: compiling is quick and the compiled code loops over stages.
        """
        ocp, N, nx = self.ocp, self.N, self.nx
        ns = self.stage_size
        w = ca.MX.sym("w", self.n_w)
        x0_hat = ca.MX.sym("x0_hat", nx)
        p = ca.MX.sym("p", ocp.np_)
        stages = ca.reshape(w[: N * ns], ns, N)  # column k = [x_k; u_k]
        Xs, Us = stages[:nx, :], stages[nx:, :]
        X_next = ca.horzcat(Xs[:, 1:], w[N * ns :])
        l_fun = ca.Function("stage_l", [ocp.x, ocp.u, ocp.p], [ocp.l])
        lT_fun = ca.Function("stage_lT", [ocp.x, ocp.p], [ocp.l_terminal])
        gaps = X_next - self.step.map(N)(Xs, Us, p)
        blocks = [gaps]
        if ocp.ng:
            g_fun = ca.Function("stage_g", [ocp.x, ocp.u, ocp.p], [ocp.g])
            blocks = [gaps, g_fun.map(N)(Xs, Us, p)]
        cost = ocp.dt * ca.sum2(l_fun.map(N)(Xs, Us, p)) + lT_fun(w[N * ns :], p)
        cons = ca.vertcat(Xs[:, 0] - x0_hat, ca.reshape(ca.vertcat(*blocks), -1, 1))
        block_lb = np.concatenate([np.zeros(nx), np.full(ocp.ng, -np.inf)])
        block_ub = np.zeros(ocp.ng + nx)
        self.w = w
        self.params = ca.vertcat(x0_hat, p)
        self.f_expr = cost
        self.g_expr = cons
        self.lbg = np.concatenate([np.zeros(nx), np.tile(block_lb, N)])
        self.ubg = np.concatenate([np.zeros(nx), np.tile(block_ub, N)])
        self.lbw = np.concatenate([np.tile(np.concatenate([ocp.x_lb, ocp.u_lb]), N), ocp.x_lb])
        self.ubw = np.concatenate([np.tile(np.concatenate([ocp.x_ub, ocp.u_ub]), N), ocp.x_ub])
        self.ng = int(cons.numel())

    def nlp_dict(self) -> dict[str, ca.MX]:
        """The NLP in CasADi's ``nlpsol`` form, parameters ``[x̂_0; p]``."""
        return {"x": self.w, "p": self.params, "f": self.f_expr, "g": self.g_expr}

    def param_vector(self, x0: np.ndarray, p: np.ndarray | None) -> np.ndarray:
        p = self.ocp.p_default if p is None else np.asarray(p, dtype=float).reshape(-1)
        return np.concatenate([np.asarray(x0, dtype=float).reshape(-1), p])

    # ------------------------------------------------------------- functions
    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        """Compiled NLP functions of ``(w, params)``.

        ``f`` (objective), ``g`` (constraints), ``grad_f``, ``jac_g`` (sparse),
        ``hess_lag`` (lower triangle of ∇²ₓₓ(σf + λᵀg), inputs w, params, sigma, lam_g),
        ``step`` (``F(x, u, p)``) and ``stage_cost`` (``L(x, u, p)``).
        """
        w, par = self.w, self.params
        sigma = ca.MX.sym("sigma")
        lam = ca.MX.sym("lam_g", self.ng)
        lag = sigma * self.f_expr + ca.dot(lam, self.g_expr)
        hess = ca.tril(ca.hessian(lag, w)[0])
        ocp = self.ocp
        funs = [
            ca.Function("nlp_f", [w, par], [self.f_expr], ["w", "p"], ["f"]),
            ca.Function("nlp_g", [w, par], [self.g_expr], ["w", "p"], ["g"]),
            ca.Function("nlp_grad_f", [w, par], [ca.gradient(self.f_expr, w)], ["w", "p"],
                        ["grad_f"]),
            ca.Function("nlp_jac_g", [w, par], [ca.jacobian(self.g_expr, w)], ["w", "p"],
                        ["jac_g"]),
            ca.Function("nlp_hess_lag", [w, par, sigma, lam], [hess],
                        ["w", "p", "sigma", "lam_g"], ["hess_lag"]),
            ca.Function("ocp_step", [ocp.x, ocp.u, ocp.p], [self.step(ocp.x, ocp.u, ocp.p)],
                        ["x", "u", "p"], ["x_next"]),
            ca.Function("ocp_stage_cost", [ocp.x, ocp.u, ocp.p], [ocp.l], ["x", "u", "p"],
                        ["l"]),
        ]
        if self.compiled:
            funs = compile_functions(funs, f"nlp_{ocp.identifier}")
        return {fn.name().removeprefix("nlp_").removeprefix("ocp_"): fn for fn in funs}

    # ---------------------------------------------------------- evaluation
    def simulate(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """Roll the discrete dynamics forward from ``x0`` under ``U``."""
        p = self.ocp.p_default if p is None else p
        step = self.functions["step"]
        X = np.empty((self.N + 1, self.nx))
        X[0] = x0
        for k in range(self.N):
            X[k + 1] = np.asarray(step(X[k], U[k], p)).reshape(-1)
        return X

    def cost(self, X: np.ndarray, U: np.ndarray, x0: np.ndarray, p=None) -> float:
        par = self.param_vector(x0, p)
        return float(self.functions["f"](self.pack(X, U), par))

    def evaluate(self, X: np.ndarray, U: np.ndarray, x0: np.ndarray, p=None) -> NlpEvaluation:
        """Cost and largest constraint or bound violation of a plan on this NLP."""
        w = self.pack(X, U)
        par = self.param_vector(x0, p)
        g = np.asarray(self.functions["g"](w, par)).reshape(-1)
        viol = max(
            float(np.max(np.maximum(self.lbg - g, 0.0), initial=0.0)),
            float(np.max(np.maximum(g - self.ubg, 0.0), initial=0.0)),
            float(np.max(np.maximum(self.lbw - w, 0.0), initial=0.0)),
            float(np.max(np.maximum(w - self.ubw, 0.0), initial=0.0)),
        )
        return NlpEvaluation(cost=float(self.functions["f"](w, par)), max_violation=viol)

