"""Convex-relaxed QP backend through cvxpy: real-time iteration or sequential convex programming.

Names: ``convex-qp:clarabel``, ``convex-qp:osqp``. At each control step the
stochastic NMPC (thesis (4.34)–(4.37)) is replaced by a convex QP in the step
``(Δx, Δu)`` from a linearisation trajectory ``(x̄, ū)`` (the shifted previous
plan). The QP is modelled **once** in :meth:`ConvexQpSolver.setup` as a cvxpy
problem with :class:`cvxpy.Parameter` s that satisfies DPP, so cvxpy canonicalises
it on the first solve only; every later solve refills parameter values.

The QP at a linearisation point
-------------------------------
With ``z_k = (x_k, u_k)``, ``Δz_k = z_k − z̄_k`` and the common transcription's
step ``F`` (explicit Euler of (4.36)/(4.37) by default)::

    min   Σ_k Δτ (q_kᵀ Δz_k + ½ ‖R_k Δz_k‖²) + q_Nᵀ Δx_N + ½ ‖R_N Δx_N‖²
          + ½ µ Σ_k ‖Δu_k‖² + ρ Σ s
    s.t.  Δx_0 = x̂_0 − x̄_0
          Δx_{k+1} = A_k Δx_k + B_k Δu_k + (F(z̄_k) − x̄_{k+1})          linearised dynamics
          max(u_lb − ū_k, −δ) ≤ Δu_k ≤ min(u_ub − ū_k, δ)            bounds + trust region
          x_lb ≤ x̄_k + Δx_k ≤ x_ub  (finite bounds, k ≥ 1)
          g(z̄_k) + G_k Δz_k ≤ 0     (the OCP's own path inequalities, if any)
          x̄_µ,k + Δx_µ,k + z (σ̄_k + Δv_k / (2 σ̄_k)) ≤ x_max + s_k,  s_k ≥ 0   tightening

**Cost convexification.** ``q_k`` and ``H_k`` are the exact gradient and Hessian
of the *model* stage cost ``Δτ·L`` (4.35) at ``z̄_k``, where the model is ``L``
without the terms in ``drop_cost_terms`` (default: the barrier (4.31), which the
tightening replaces). ``H_k`` is projected onto the positive semi-definite cone
by clipping its eigenvalues at zero, ``H_k⁺ = V max(Λ, 0) Vᵀ``, and enters the
QP through its factor ``R_k = max(Λ, 0)^{1/2} Vᵀ`` (``½ ‖R_k Δz‖² = ½ Δzᵀ H_k⁺ Δz``;
a parameter matrix times a variable is DPP, a parametrised ``quad_form`` is not).
For the canal, tracking, gate effort and the quartic robot effort have PSD
Hessians; only the distance-times-variance term (bilinear in robot position and
variance) is changed by the projection. The proximal term ``½ µ ‖Δu‖²`` and the
trust region ``δ`` (a fraction ``trust_region`` of each input's range) vanish at
a fixed point ``Δz = 0``, so they change convergence, not the converged plan.

**Chance constraint.** The barrier on the joint probability (4.30)–(4.31) is
replaced by the classical deterministic tightening of each pool's mean level,
``x_µ,i ≤ x_max,i − z σ_i`` with ``σ_i = √(x_σ²,i)``: by (4.29),
``p_i ≥ Φ(z)`` exactly when that holds. The joint level ``θ`` is split across the
``n_p`` pools either by Bonferroni (``risk_split="bonferroni"``, default:
``P(some pool violates) ≤ Σ (1 − p_i) ≤ 1 − θ`` with ``z = Φ⁻¹(1 − (1 − θ)/n_p)``,
valid without independence) or as in the thesis' product (4.30) of independent
pools (``"independent"``: ``p_i ≥ θ^{1/n_p}``, ``z = Φ⁻¹(θ^{1/n_p})``). ``σ`` is
concave in the variance, so its tangent at ``v̄ = max(x̄_σ², variance_floor)``
bounds it from above: the linear constraint is conservative and exact at ``v̄``.
It is imposed at stages ``1..N`` (``x_0`` is given; ``terminal_tightening=False``
leaves out stage ``N``), softened by an ℓ1-penalised slack (weight
``slack_weight``, exact for large weights; ``None`` makes it hard).

**Modes.** ``mode="rti"`` solves one QP per control step around the shifted
previous plan (real-time iteration); ``mode="scp"`` (default) re-linearises
around each QP solution until ``‖Δz‖_∞ ≤ tol`` or ``max_iter`` QPs.

**Re-evaluation.** Because the relaxation differs from the barrier NLP, every
returned plan is measured on the common NLP by mpcbench
(:meth:`~mpcbench.transcription.Transcription.evaluate`): ``Solution.cost`` is that
cost (with the barrier), ``extras["nlp_cost"]``/``extras["nlp_violation"]`` hold
the cost and largest constraint violation (the plan's dynamics gaps are those of
the linearised model), next to the QP's own ``qp_objective``.

Options
-------
``mode`` ("scp" | "rti"), ``max_iter`` (QPs per SCP solve, 20), ``tol`` (step
``‖Δz‖_∞``, 1e-6), ``tol_objective`` (SCP also stops when the dynamics gaps are
below ``tol`` and the QP predicts no merit decrease larger than
``tol_objective·max(1, |L|)``; default 1e-8 for Clarabel, 1e-5 for OSQP, whose
QP solutions are only that accurate. Newton on the quartic robot effort converges
only linearly in the robot velocity, with negligible cost change), ``trust_region``
(fraction of each input's range, 1.0), ``proximal`` (µ ≥ 0, 1e-6), ``x_max``
(float or one value per pool), ``theta`` and ``variance_floor`` (default for all
three: the OCP's :class:`~mpcbench.ocp.ChanceConstraint`, i.e. the formulation's
limits, joint level and variance floor; an OCP with level groups but no chance
constraint needs them as options), ``risk_split`` ("bonferroni" |
"independent"), ``terminal_tightening`` (True), ``slack_weight``
(1e2, or None for hard constraints; the canal's tightening multipliers are far
below it, and larger weights slow OSQP down by orders of magnitude),
``drop_cost_terms`` (("barrier",)), ``compiled`` (True), ``time_limit`` (s per
QP), ``solver_options`` (dict of QP solver settings passed through
``cvxpy.Problem.solve``, over :data:`SOLVER_DEFAULTS`). OCPs without
``level_mean``/``level_variance`` state groups get no tightening.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import casadi as ca
import numpy as np

from mpcbench.codegen import compile_functions
from mpcbench.errors import ConfigError, SolverUnavailableError
from mpcbench.solution import Solution, Status
from mpcbench.transcription import Transcription

try:  # cvxpy is an optional dependency (extra "qp")
    import cvxpy as cp
except ImportError:  # pragma: no cover - exercised only without the extra
    cp = None

#: cvxpy solver name per variant
CVXPY_SOLVERS = {"clarabel": "CLARABEL", "osqp": "OSQP"}

#: settings per variant. OSQP relies on polishing for accuracy: with eps below ~1e-6 its
#: ADMM often stops at max_iter on these degenerate QPs (no curvature in the variances)
#: default SCP objective tolerance per variant: no finer than the QP solver's accuracy
TOL_OBJECTIVE = {"clarabel": 1e-8, "osqp": 1e-5}

#: floor of the linearisation variance when the OCP states none (the canal's value)
DEFAULT_VARIANCE_FLOOR = 5e-4

SOLVER_DEFAULTS: dict[str, dict[str, Any]] = {
    "clarabel": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9},
    "osqp": {"eps_abs": 1e-5, "eps_rel": 1e-5, "max_iter": 10000, "polishing": True},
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


def tightening_z(theta: float, n_pools: int, split: str) -> float:
    """Back-off factor ``z`` of each pool for the joint level ``θ`` (see module docs)."""
    if split == "bonferroni":
        level = 1.0 - (1.0 - theta) / n_pools
    elif split == "independent":
        level = theta ** (1.0 / n_pools)
    else:
        raise ConfigError(
            f"convex-qp option 'risk_split' must be 'bonferroni' or 'independent', got {split!r}"
        )
    return NormalDist().inv_cdf(level)


def psd_factor(H: np.ndarray) -> np.ndarray:
    """Factors ``R`` with ``RᵀR = V max(Λ, 0) Vᵀ`` for a stack of symmetric ``H (…, n, n)``."""
    H = 0.5 * (H + np.swapaxes(H, -1, -2))
    lam, V = np.linalg.eigh(H)
    return np.sqrt(np.maximum(lam, 0.0))[..., :, None] * np.swapaxes(V, -1, -2)


@dataclass
class QpOptions:
    """Validated options of :class:`ConvexQpSolver` (names as in the module docs)."""

    mode: str = "scp"
    max_iter: int = 20
    tol: float = 1e-6
    tol_objective: float | None = None  # variant default, see TOL_OBJECTIVE
    trust_region: float = 1.0
    proximal: float = 1e-6
    #: ``None``: the OCP's :class:`~mpcbench.ocp.ChanceConstraint` (the formulation's)
    x_max: float | Sequence[float] | None = None
    theta: float | None = None
    risk_split: str = "bonferroni"
    variance_floor: float | None = None
    terminal_tightening: bool = True
    slack_weight: float | None = 1e2
    drop_cost_terms: tuple[str, ...] = ("barrier",)
    compiled: bool = True
    time_limit: float | None = None
    solver_options: dict[str, Any] | None = None

    @classmethod
    def parse(cls, options: dict[str, Any] | None) -> QpOptions:
        options = dict(options or {})
        known = cls.__dataclass_fields__
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ConfigError(
                f"convex-qp: unknown option(s) {', '.join(unknown)}; allowed: "
                + ", ".join(known)
            )
        out = cls(**options)
        out._check()
        return out

    def _check(self) -> None:
        def bad(name: str, allowed: str) -> ConfigError:
            return ConfigError(
                f"convex-qp option {name!r} must be {allowed}, got {getattr(self, name)!r}"
            )

        if self.mode not in ("scp", "rti"):
            raise bad("mode", "'scp' or 'rti'")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise bad("max_iter", "an integer >= 1")
        if not self.tol > 0:
            raise bad("tol", "> 0")
        if self.tol_objective is not None and not self.tol_objective >= 0:
            raise bad("tol_objective", ">= 0 or None (the variant's default)")
        if not (0 < self.trust_region < np.inf):
            raise bad("trust_region", "a finite number > 0 (fraction of each input's range)")
        if not self.proximal >= 0:
            raise bad("proximal", ">= 0")
        if self.theta is not None and not 0 < self.theta < 1:
            raise bad("theta", "in (0, 1) or None (the formulation's)")
        if self.risk_split not in ("bonferroni", "independent"):
            raise bad("risk_split", "'bonferroni' or 'independent'")
        if self.variance_floor is not None and not self.variance_floor > 0:
            raise bad("variance_floor", "> 0 or None (the formulation's)")
        if self.slack_weight is not None and not self.slack_weight > 0:
            raise bad("slack_weight", "> 0 or None (hard constraints)")
        if self.time_limit is not None and not self.time_limit > 0:
            raise bad("time_limit", "> 0 seconds or None")
        if self.solver_options is not None and not isinstance(self.solver_options, dict):
            raise bad("solver_options", "a dict of QP solver settings")
        if self.x_max is not None:
            xm = np.asarray(self.x_max, dtype=float)
            if xm.ndim > 1 or not np.all(np.isfinite(xm)):
                raise bad("x_max", "a finite number, one finite number per pool, or None")
        self.drop_cost_terms = tuple(self.drop_cost_terms)


class ConvexQpSolver:
    """Convex-relaxed QP per control step, modelled once in cvxpy (DPP), Clarabel or OSQP.

    See the module documentation for the QP, the convexification, the chance
    constraint tightening and the options.
    """

    family = "convex-qp"
    variants = ("clarabel", "osqp")
    description = "convex-relaxed QP (linearised dynamics, tightened levels) via cvxpy, RTI/SCP"

    def __init__(self, variant: str = "clarabel"):
        if cp is None:
            raise SolverUnavailableError("convex-qp needs cvxpy: pip install 'mpcbench[qp]'")
        if variant not in self.variants:
            raise ConfigError(
                f"unknown convex-qp variant {variant!r}; choose from {', '.join(self.variants)}"
            )
        if CVXPY_SOLVERS[variant] not in cp.installed_solvers():
            raise SolverUnavailableError(
                f"cvxpy has no {CVXPY_SOLVERS[variant]} on this machine; available here: "
                + ", ".join(self.available_variants())
            )
        self.variant = variant
        self.name = f"{self.family}:{variant}"
        self.problem: Any = None

    @classmethod
    def available_variants(cls) -> list[str]:
        if cp is None:
            return []
        have = set(cp.installed_solvers())
        return [v for v in cls.variants if CVXPY_SOLVERS[v] in have]

    # ----------------------------------------------------------------- setup
    def setup(self, transcription: Transcription, options: dict[str, Any] | None = None) -> None:
        """Compile the linearisation functions and model the parametric QP once."""
        self.opts = QpOptions.parse(options)
        self.nlp = transcription
        ocp = transcription.ocp
        self._solve_kwargs = dict(SOLVER_DEFAULTS[self.variant])
        if self.opts.time_limit is not None:
            self._solve_kwargs["time_limit"] = float(self.opts.time_limit)
        self._solve_kwargs.update(self.opts.solver_options or {})
        unknown_terms = sorted(set(self.opts.drop_cost_terms) - set(ocp.cost_terms))
        if unknown_terms:
            raise ConfigError(
                f"convex-qp option 'drop_cost_terms': {', '.join(unknown_terms)} not among the "
                f"OCP's cost terms ({', '.join(ocp.cost_terms) or 'none'})"
            )
        if self.opts.tol_objective is None:
            self.opts.tol_objective = TOL_OBJECTIVE[self.variant]
        self._build_functions()
        self._build_tightening()
        self._build_problem()
        self._canonicalise()
        self.reset()

    def _canonicalise(self) -> None:
        """Let cvxpy canonicalise the DPP problem now, once, rather than in the first solve.

        Every solve then takes the same path (refill the parameters into the cached
        parametric program), so a run's result does not depend on whether it was the
        first one on this solver object. A failure here resurfaces in ``solve``.
        """
        try:
            self.problem.get_problem_data(CVXPY_SOLVERS[self.variant])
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

    def _build_functions(self) -> None:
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
            funs = compile_functions(funs, f"cqp_{ocp.name}_{nlp.integrator}")
        self._stage, self._terminal = funs
        self._names = names
        self._diag_idx, self._blocks = hessian_blocks(H.sparsity())
        self._terminal_curved = ca.hessian(lT, x)[0].nnz() > 0

    def _build_tightening(self) -> None:
        """Limits, level and floor of the tightening: options over the OCP's chance constraint."""
        ocp, o = self.nlp.ocp, self.opts
        cc = ocp.chance_constraint
        groups = (cc.mean_group, cc.variance_group) if cc else ("level_mean", "level_variance")
        mu, var = (tuple(ocp.state_groups.get(g, ())) for g in groups)
        self._mu_idx, self._var_idx = np.array(mu, dtype=int), np.array(var, dtype=int)
        self._n_pools = len(mu)
        self.theta = o.theta if o.theta is not None else (cc.theta if cc else None)
        floor = o.variance_floor if o.variance_floor is not None else (
            cc.variance_floor if cc else None)
        self.variance_floor = floor if floor else DEFAULT_VARIANCE_FLOOR
        x_max = o.x_max if o.x_max is not None else (cc.upper if cc else None)
        if self._n_pools == 0 or len(var) != len(mu):
            self._n_pools = 0
            self.z = float("nan")
            return
        if self.theta is None or x_max is None:
            raise ConfigError(
                f"convex-qp: OCP {ocp.name!r} states no chance constraint; give the "
                "options 'x_max' and 'theta' (and 'variance_floor') for its tightening")
        self.z = tightening_z(self.theta, self._n_pools, o.risk_split)
        xm = np.asarray(x_max, dtype=float).reshape(-1)
        if xm.size not in (1, self._n_pools):
            raise ConfigError(
                f"convex-qp option 'x_max' has {xm.size} values; give one or {self._n_pools}"
            )
        self.x_max = np.broadcast_to(xm, (self._n_pools,)).copy()
        last = self.nlp.N if self.opts.terminal_tightening else self.nlp.N - 1
        self._tight_stages = np.arange(1, last + 1)

    def _build_problem(self) -> None:
        """The DPP cvxpy problem in the step ``(ΔX, ΔU)``; parameters hold the linearisation."""
        nlp, ocp, o = self.nlp, self.nlp.ocp, self.opts
        N, nx, nu = nlp.N, nlp.nx, nlp.nu
        dX = cp.Variable((N + 1, nx), name="dX")
        dU = cp.Variable((N, nu), name="dU")
        par: dict[str, Any] = {
            "dx0": cp.Parameter(nx, name="dx0"),
            "A": [cp.Parameter((nx, nx), name=f"A{k}") for k in range(N)],
            "B": [cp.Parameter((nx, nu), name=f"B{k}") for k in range(N)],
            "gap": cp.Parameter((N, nx), name="gap"),
            "Rd": cp.Parameter((N, self._diag_idx.size), name="Rd", nonneg=True),
            "Rb": [[cp.Parameter((b.size, b.size), name=f"Rb{j}_{k}") for k in range(N)]
                   for j, b in enumerate(self._blocks)],
            "q": cp.Parameter((N, nx + nu), name="q"),
            "RN": cp.Parameter((nx, nx), name="RN"),  # used only with a curved terminal cost
            "qN": cp.Parameter(nx, name="qN"),
            "du_lo": cp.Parameter((N, nu), name="du_lo"),
            "du_hi": cp.Parameter((N, nu), name="du_hi"),
        }
        cons = [dX[0] == par["dx0"]]
        cost = 0
        dZ = cp.hstack([dX[:N], dU])  # row k = Δz_k
        for k in range(N):
            cons.append(dX[k + 1] == par["A"][k] @ dX[k] + par["B"][k] @ dU[k] + par["gap"][k])
            for j, b in enumerate(self._blocks):
                cost += 0.5 * cp.sum_squares(par["Rb"][j][k] @ dZ[k, b])
        if self._diag_idx.size:
            cost += 0.5 * cp.sum_squares(cp.multiply(par["Rd"], dZ[:, self._diag_idx]))
        cost += cp.sum(cp.multiply(par["q"], dZ))
        cost += par["qN"] @ dX[N]
        if self._terminal_curved:
            cost += 0.5 * cp.sum_squares(par["RN"] @ dX[N])
        if o.proximal > 0:
            cost += 0.5 * o.proximal * cp.sum_squares(dU)
        cons += [dU >= par["du_lo"], dU <= par["du_hi"]]
        # finite state bounds on x_1..x_N
        self._xlo_idx = np.flatnonzero(np.isfinite(ocp.x_lb))
        self._xhi_idx = np.flatnonzero(np.isfinite(ocp.x_ub))
        if self._xlo_idx.size:
            par["dx_lo"] = cp.Parameter((N, self._xlo_idx.size), name="dx_lo")
            cons.append(dX[1:] @ _selector(self._xlo_idx, nx) >= par["dx_lo"])
        if self._xhi_idx.size:
            par["dx_hi"] = cp.Parameter((N, self._xhi_idx.size), name="dx_hi")
            cons.append(dX[1:] @ _selector(self._xhi_idx, nx) <= par["dx_hi"])
        if ocp.ng:  # linearised path inequalities g(z̄) + G Δz <= 0
            par["G"] = [cp.Parameter((ocp.ng, nx + nu), name=f"G{k}") for k in range(N)]
            par["g"] = cp.Parameter((N, ocp.ng), name="g")
            for k in range(N):
                cons.append(par["G"][k] @ cp.hstack([dX[k], dU[k]]) + par["g"][k] <= 0)
        self._slack = None
        if self._n_pools:
            S = self._tight_stages
            n_s = S.size
            par["slope"] = cp.Parameter((n_s, self._n_pools), name="slope", nonneg=True)
            par["room"] = cp.Parameter((n_s, self._n_pools), name="room")
            rows = dX[int(S[0]) : int(S[-1]) + 1]
            lhs = rows @ _selector(self._mu_idx, nx) + cp.multiply(
                par["slope"], rows @ _selector(self._var_idx, nx)
            )
            if o.slack_weight is None:
                cons.append(lhs <= par["room"])
            else:
                self._slack = cp.Variable((n_s, self._n_pools), name="slack", nonneg=True)
                cons.append(lhs <= par["room"] + self._slack)
                cost += o.slack_weight * cp.sum(self._slack)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self.params, self.dX, self.dU = par, dX, dU
        if not self.problem.is_dpp():  # a bug here, not a user error
            raise RuntimeError("convex-qp: the parametric QP is not DPP")
        self._u_range = np.where(np.isfinite(ocp.u_ub - ocp.u_lb), ocp.u_ub - ocp.u_lb, 1.0)

    def reset(self) -> None:
        """Forget the previous run: cvxpy's cached solver object holds OSQP's warm start."""
        self._qp_solves = 0
        cache = getattr(getattr(self, "problem", None), "_solver_cache", None)
        if isinstance(cache, dict):
            cache.clear()

    # ------------------------------------------------------- linearisation
    def _linearise(self, x0: np.ndarray, p: np.ndarray, X: np.ndarray, U: np.ndarray) -> None:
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
        par["Rd"].value = np.sqrt(np.maximum(H[:, self._diag_idx, self._diag_idx], 0.0))
        for j, b in enumerate(self._blocks):
            Rb = psd_factor(H[:, b[:, None], b[None, :]])
            for k in range(N):
                par["Rb"][j][k].value = Rb[k]
        par["dx0"].value = x0 - X[0]
        par["gap"].value = x_next - X[1:]
        par["q"].value = np.asarray(out["q"]).T
        for k in range(N):
            par["A"][k].value = A[k]
            par["B"][k].value = B[k]
        lN, qN, HN = self._terminal(X[-1], p)
        par["qN"].value = np.asarray(qN).reshape(-1)
        if self._terminal_curved:
            par["RN"].value = psd_factor(np.asarray(HN))
        self._model_cost = float(np.sum(np.asarray(out["l"]))) + float(lN)
        self._max_gap = float(np.max(np.abs(par["gap"].value), initial=0.0))
        delta = o.trust_region * self._u_range
        par["du_lo"].value = np.maximum(ocp.u_lb - U, -delta)
        par["du_hi"].value = np.minimum(ocp.u_ub - U, delta)
        if "dx_lo" in par:
            par["dx_lo"].value = ocp.x_lb[self._xlo_idx] - X[1:, self._xlo_idx]
        if "dx_hi" in par:
            par["dx_hi"].value = ocp.x_ub[self._xhi_idx] - X[1:, self._xhi_idx]
        if ocp.ng:
            G = np.asarray(out["G"]).reshape(ocp.ng, N, nx + nu).transpose(1, 0, 2)
            par["g"].value = np.asarray(out["g"]).T
            for k in range(N):
                par["G"][k].value = G[k]
        if self._n_pools:
            S = self._tight_stages
            v_bar = X[S][:, self._var_idx]
            v_t = np.maximum(v_bar, self.variance_floor)
            sig = np.sqrt(v_t)
            sigma_lin = sig + (v_bar - v_t) / (2 * sig)  # tangent at v_t evaluated at v̄
            par["slope"].value = self.z / (2 * sig)
            par["room"].value = self.x_max - X[S][:, self._mu_idx] - self.z * sigma_lin

    def _predicted_change(self) -> float:
        """Change of the model merit ``L_model + ρ Σ max(0, violation)`` the QP predicts."""
        value = float(self.problem.value)
        if self._slack is not None:
            now = np.maximum(-self.params["room"].value, 0.0)
            value -= self.opts.slack_weight * float(np.sum(now))
        return value

    def _qp(self) -> tuple[Status, float, str]:
        """Solve the QP with the current parameters; never raises."""
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():  # inaccuracy is reported through the status
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=CVXPY_SOLVERS[self.variant], warm_start=True,
                                   **self._solve_kwargs)
            status = cvxpy_status(self.problem.status)
            msg = str(self.problem.status)
        except cp.error.SolverError as exc:
            status, msg = Status.NUMERICAL_ERROR, f"SolverError: {exc}"[:200]
        except (ValueError, ArithmeticError) as exc:  # e.g. NaN parameter values
            status, msg = Status.NUMERICAL_ERROR, f"{type(exc).__name__}: {exc}"[:200]
        self._qp_solves += 1
        if status.ok and (self.dX.value is None or self.dU.value is None
                          or not np.all(np.isfinite(self.dU.value))):
            status = Status.NUMERICAL_ERROR
        return status, time.perf_counter() - t0, msg

    # ----------------------------------------------------------------- solve
    def solve(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None) -> Solution:
        nlp = self.nlp
        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        p_vec = nlp.ocp.p_default if p is None else np.asarray(p, dtype=float).reshape(-1)
        if x0.size != nlp.nx or not np.all(np.isfinite(x0)):
            X = np.tile(np.nan_to_num(np.resize(x0, nlp.nx)), (nlp.N + 1, 1))
            return Solution(X=X, U=np.zeros((nlp.N, nlp.nu)), status=Status.INVALID_INPUT,
                            solve_time=time.perf_counter() - t0,
                            extras={"message": "initial state not finite or of wrong size"})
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
        max_iter = 1 if self.opts.mode == "rti" else self.opts.max_iter
        for _ in range(max_iter):
            t1 = time.perf_counter()
            self._linearise(x0, p_vec, X, U)
            t_lin += time.perf_counter() - t1
            qp_status, dt_qp, msg = self._qp()
            t_qp += dt_qp
            iters += 1
            status = qp_status
            if not qp_status.ok:
                break
            dX, dU = self.dX.value, self.dU.value
            X, U = X + dX, U + dU
            step = float(max(np.max(np.abs(dX)), np.max(np.abs(dU))))
            decrease = self._predicted_change()
            if step <= self.opts.tol or (
                self._max_gap <= self.opts.tol
                and decrease >= -self.opts.tol_objective * max(1.0, abs(self._model_cost))
            ):
                break
            if self.opts.mode == "scp" and iters == max_iter:
                status = Status.MAX_ITER
        elapsed = time.perf_counter() - t0
        extras: dict[str, Any] = {"qp_iterations": float(iters), "t_linearise": t_lin,
                                  "predicted_change": decrease,
                                  "t_qp": t_qp, "step_norm": step, "message": msg}
        if status.ok or status is Status.MAX_ITER:
            U = np.clip(U, nlp.ocp.u_lb, nlp.ocp.u_ub)  # solver tolerance only
            ev = nlp.evaluate(X, U, x0, p_vec)
            extras.update(nlp_cost=ev.cost, nlp_violation=ev.max_violation,
                          qp_objective=float(self.problem.value))
            if self._slack is not None and self._slack.value is not None:
                extras["slack_max"] = float(np.max(self._slack.value, initial=0.0))
            return Solution(X=X, U=U, status=status, iterations=iters, solve_time=elapsed,
                            cost=ev.cost, extras=extras)
        return Solution(X=np.array(guess.X), U=np.array(guess.U), status=status,
                        iterations=iters, solve_time=elapsed, extras=extras)


def hessian_blocks(pattern: ca.Sparsity) -> tuple[np.ndarray, list[np.ndarray]]:
    """Split a symmetric sparsity pattern into diagonal entries and dense coupled blocks.

    Returns the indices of 1×1 components with a structural diagonal entry and the
    index arrays of the larger connected components (variables absent from the
    pattern have no curvature and appear in neither).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = pattern.size1()
    rows, cols = (np.asarray(v, dtype=int) for v in pattern.get_triplet())
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    diag, blocks = [], []
    has_entry = np.zeros(n, dtype=bool)
    has_entry[rows] = True
    for c in np.unique(labels):
        idx = np.flatnonzero((labels == c) & has_entry)
        if idx.size == 1:
            diag.append(int(idx[0]))
        elif idx.size > 1:
            blocks.append(idx)
    return np.array(sorted(diag), dtype=int), blocks


def _selector(idx: np.ndarray, n: int) -> np.ndarray:
    """Constant ``(n, len(idx))`` matrix ``S`` with ``(M S)[:, j] = M[:, idx[j]]``."""
    S = np.zeros((n, idx.size))
    S[idx, np.arange(idx.size)] = 1.0
    return S
