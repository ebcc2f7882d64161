"""QP subproblems of the SQP step and the backends that solve them.

The step ``d`` from an iterate ``w`` solves the sparse QP::

    min_d  ½ dᵀ P d + ∇f(w)ᵀ d
    s.t.   lbg − g(w) <= J_g(w) d <= ubg − g(w)        (linearised constraints)
           lbw − w    <=      d    <= ubw − w           (bounds)

whose multipliers ``(λ_g, λ_w)`` (CasADi convention, :mod:`mpcbench.kkt`) are the
new NLP multiplier estimates. Two kinds of backend:

* :class:`QpsolversBackend` — any solver of ``qpsolvers`` through
  ``qpsolvers.solve_problem``; the matrices are rebuilt (and the solver set up
  again) on every call, which is qpsolvers' model.
* :class:`OsqpFastBackend` — the *fast path*: OSQP set up once on the fixed
  sparsity pattern ``A = [J_g; I]`` and ``P`` (upper triangle), then only
  ``update(q, l, u, Px, Ax)``, ``warm_start(x, y)`` and ``solve`` per QP (OSQP
  refactorises numerically, no symbolic work, no Python matrix assembly).
* :class:`ClarabelFastBackend` — the same for Clarabel (``DefaultSolver.update``;
  presolve is disabled so that updates are allowed, infinite bound rows are left
  out of the fixed pattern). Clarabel is an interior-point method: no warm start.
* :class:`HpipmBackend` — HPIPM, the structure-exploiting (Riccati-based)
  interior-point OCP-QP solver, which ships inside CasADi's wheel and is reached
  through CasADi's ``conic`` interface (qpsolvers has no HPIPM). The ``conic`` is
  created once on the fixed patterns, with the stage structure given explicitly,
  and called through bound NumPy buffers (:class:`mpcbench.fastcall.FastCall`).

Every backend maps the solver's outcome to :class:`QpStatus` and never raises
for a numerical failure.
"""

from __future__ import annotations

import contextlib
import enum
import io
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from mpcbench.errors import ConfigError, SolverUnavailableError


class QpStatus(enum.Enum):
    SOLVED = "solved"
    INACCURATE = "inaccurate"  # solved to reduced accuracy: usable, flagged
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"
    FAILED = "failed"

    @property
    def usable(self) -> bool:
        return self in (QpStatus.SOLVED, QpStatus.INACCURATE)


@dataclass
class QpData:
    """One QP subproblem (see module docstring); ``P`` as upper-triangle nonzeros."""

    Px: np.ndarray
    q: np.ndarray
    Ax: np.ndarray  # nonzeros of J_g on its fixed pattern
    lg: np.ndarray
    ug: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


@dataclass
class QpResult:
    d: np.ndarray
    lam_g: np.ndarray
    lam_w: np.ndarray
    status: QpStatus
    iterations: int = 0
    t_build: float = 0.0
    t_solve: float = 0.0
    message: str = ""
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class QpStructure:
    """Fixed patterns: ``P`` upper triangle and ``J_g`` (CSC ``indices, indptr``)."""

    n: int
    m: int
    P_indices: np.ndarray
    P_indptr: np.ndarray
    J_indices: np.ndarray
    J_indptr: np.ndarray

    def P_upper(self, Px: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((Px, self.P_indices, self.P_indptr), shape=(self.n, self.n))

    def J(self, Ax: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((Ax, self.J_indices, self.J_indptr), shape=(self.m, self.n))


def _failed(n: int, m: int, status: QpStatus, message: str, **kw: Any) -> QpResult:
    return QpResult(np.zeros(n), np.zeros(m), np.zeros(n), status, message=message[:200], **kw)


#: default settings per qpsolvers solver (tight enough for SQP to reach 1e-8 KKT)
QPSOLVERS_DEFAULTS: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000, "polishing": True},
    "clarabel": {},
    "piqp": {},
    "proxqp": {"eps_abs": 1e-9},
    "daqp": {},
    "highs": {"log_to_console": False, "output_flag": False},
}

#: QP settings of the ``preset`` option, on top of the defaults above. ``accurate``
#: (default; what the tests validate: SQP reaches KKT 1e-13 with OSQP, 1e-8 with
#: Clarabel): the defaults. ``mpc``: loose QPs for closed-loop speed — for full SQP
#: accurate enough for the default KKT tolerance 1e-6 (OSQP polishes its ADMM
#: solution), for SQP-RTI loose ADMM without polishing (one inexact QP per step).
QP_PRESETS: dict[tuple[str, str], dict[str, dict[str, Any]]] = {
    ("mpc", "sqp"): {
        "osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000, "polishing": True},
        "hpipm": {"mode": "speed", "tol": 1e-8, "iter_max": 40},
        "clarabel": {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7,
                     "max_iter": 50},
        "proxqp": {"eps_abs": 1e-7},
    },
    ("mpc", "sqp-rti"): {
        "osqp": {"eps_abs": 1e-4, "eps_rel": 1e-4, "max_iter": 1000, "polishing": False},
        "hpipm": {"mode": "speed", "tol": 1e-6, "iter_max": 30},
        "clarabel": {"tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-6,
                     "max_iter": 30},
        "proxqp": {"eps_abs": 1e-5},
    },
}


def preset_settings(preset: str, family: str, solver: str) -> dict[str, Any]:
    """QP settings of a preset (``{}`` for ``accurate``); user settings go on top."""
    return dict(QP_PRESETS.get((preset, family), {}).get(solver, {}))


class QpsolversBackend:
    """A ``qpsolvers`` solver, the QP rebuilt on every call.

    Parameters
    ----------
    solver
        qpsolvers name (``osqp``, ``clarabel``, ``piqp``, ``proxqp``, ``daqp``, ``highs``).
    structure
        Fixed patterns of ``P`` and ``J_g``.
    settings
        Solver settings passed through to qpsolvers (override the defaults above).
    """

    def __init__(self, solver: str, structure: QpStructure, settings: dict[str, Any]):
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise SolverUnavailableError(
                f"QP solver {solver!r} is not installed for qpsolvers; available: "
                + ", ".join(qpsolvers.available_solvers))
        self.solver = solver
        self.s = structure
        self.settings = {**QPSOLVERS_DEFAULTS.get(solver, {}), **settings}
        self._qpsolvers = qpsolvers

    def reset(self) -> None:
        """Nothing to forget: the QP is built afresh on every call."""

    def solve(self, qp: QpData, d0: np.ndarray | None, lam_g0: np.ndarray | None,
              lam_w0: np.ndarray | None) -> QpResult:
        t0 = time.perf_counter()
        s = self.s
        U = s.P_upper(qp.Px)
        P = (U + sp.triu(U, k=1).T).tocsc()
        J = s.J(qp.Ax)
        eq = qp.lg == qp.ug
        ineq_up = ~eq & np.isfinite(qp.ug)
        ineq_lo = ~eq & np.isfinite(qp.lg)
        A_eq = J[eq] if eq.any() else None
        b_eq = qp.lg[eq] if eq.any() else None
        G = h = None
        if ineq_up.any() or ineq_lo.any():
            G = sp.vstack([J[ineq_up], -J[ineq_lo]]).tocsc()
            h = np.concatenate([qp.ug[ineq_up], -qp.lg[ineq_lo]])
        prob = self._qpsolvers.Problem(P, qp.q, G, h, A_eq, b_eq, qp.lb, qp.ub)
        t1 = time.perf_counter()
        try:
            with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
                warnings.simplefilter("ignore")
                sol = self._qpsolvers.solve_problem(prob, solver=self.solver, initvals=d0,
                                                    **self.settings)
        except Exception as exc:  # noqa: BLE001 - any solver error is a failed status
            if isinstance(exc, TypeError):
                raise ConfigError(f"QP solver {self.solver!r} rejected its settings: {exc}"
                                  ) from None
            return _failed(s.n, s.m, QpStatus.FAILED, f"{type(exc).__name__}: {exc}",
                           t_build=t1 - t0, t_solve=time.perf_counter() - t1)
        t2 = time.perf_counter()
        status, iters = self._status(sol)
        if sol.x is None or not np.all(np.isfinite(sol.x)):
            return _failed(s.n, s.m, status if not status.usable else QpStatus.FAILED,
                           "no finite solution", t_build=t1 - t0, t_solve=t2 - t1,
                           iterations=iters)
        lam_g = np.zeros(s.m)
        if eq.any():
            lam_g[eq] = sol.y
        if G is not None:
            n_up = int(ineq_up.sum())
            lam_g[ineq_up] += sol.z[:n_up]
            lam_g[ineq_lo] -= sol.z[n_up:]
        lam_w = np.asarray(sol.z_box, dtype=float) if sol.z_box is not None else np.zeros(s.n)
        return QpResult(np.asarray(sol.x, float), lam_g, lam_w, status, iters,
                        t_build=t1 - t0, t_solve=t2 - t1)

    def _status(self, sol: Any) -> tuple[QpStatus, int]:
        ex = sol.extras or {}
        iters = 0
        info = ex.get("info")
        if info is not None:
            iters = int(getattr(info, "iter", getattr(info, "iterations", 0)) or 0)
        if sol.found:
            return QpStatus.SOLVED, iters
        text = str(ex.get("status", getattr(info, "status", ""))).lower()
        if "inaccurate" in text or "almost" in text:
            return QpStatus.INACCURATE, iters
        if "infeas" in text:
            return QpStatus.INFEASIBLE, iters
        if "iter" in text:
            return QpStatus.MAX_ITER, iters
        return QpStatus.FAILED, iters


#: OSQP settings of the fast path (1.x names); tight defaults, overridable
OSQP_FAST_DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000, "polishing": True,
    "warm_starting": True, "verbose": False, "polish_refine_iter": 5,
}


class OsqpFastBackend:
    """OSQP on a fixed pattern ``A = [J_g; I]``, updated in place (the fast path)."""

    def __init__(self, structure: QpStructure, settings: dict[str, Any]):
        import osqp

        self._osqp = osqp
        self.s = structure
        self.settings = {**OSQP_FAST_DEFAULTS, **settings}
        s = structure
        n, m = s.n, s.m
        # A = [J; I] with the position of every J nonzero inside A's CSC data
        J_lab = sp.csc_matrix((np.arange(1, s.J_indices.size + 1, dtype=float), s.J_indices,
                               s.J_indptr), shape=(m, n))
        I_lab = sp.diags(-np.arange(1, n + 1, dtype=float), format="csc")
        A_lab = sp.vstack([J_lab, I_lab]).tocsc()
        A_lab.sort_indices()
        lab = A_lab.data
        self._A_from_J = np.flatnonzero(lab > 0)
        self._J_pos = (lab[lab > 0] - 1).astype(np.int64)
        self._A_id = np.flatnonzero(lab < 0)
        self._A_indices, self._A_indptr = A_lab.indices.copy(), A_lab.indptr.copy()
        self._Ax = np.ones(lab.size)
        self._solver = None
        self._prepared = False
        self._bound: Any = None  # the compiled preparation writing A, l, u (bind)
        #: return OSQP's last iterate at its iteration limit as INACCURATE (full SQP)
        self.accept_max_iter = False
        self._status_map = {
            "solved": QpStatus.SOLVED,
            "solved inaccurate": QpStatus.INACCURATE,
            "maximum iterations reached": QpStatus.MAX_ITER,
            "primal infeasible": QpStatus.INFEASIBLE,
            "primal infeasible inaccurate": QpStatus.INFEASIBLE,
        }

    def _A(self, Ax_J: np.ndarray) -> np.ndarray:
        self._Ax[self._A_from_J] = Ax_J[self._J_pos]
        return self._Ax

    def bind(self, prep: Any, n_feedback: int) -> None:
        """Let the compiled preparation write ``A``'s nonzeros and ``l, u`` (rows ``[g; w]``).

        Only the first ``n_feedback`` rows (the initial-value rows) are then copied
        from the QP data at a solve.
        """
        s = self.s
        self._Ax_b = self._Ax.copy()
        self._l, self._u = np.zeros(s.m + s.n), np.zeros(s.m + s.n)
        prep.gather(prep.jac_nz, self._Ax_b, src=self._J_pos, dst=self._A_from_J)
        for out, src_g, src_w in ((self._l, prep.lg, prep.lb), (self._u, prep.ug, prep.ub)):
            prep.gather(src_g, out, dst=np.arange(s.m))
            prep.gather(src_w, out, dst=s.m + np.arange(s.n))
        self._bound, self._nf = prep, n_feedback

    def _from_prep(self, qp: QpData) -> bool:
        return self._bound is not None and qp.lg is self._bound.lg

    def prepare(self, qp: QpData) -> float:
        """Load ``P``, ``A`` and ``q`` (OSQP refactorises here); returns the time taken.

        SQP-RTI calls this in its preparation phase, so that the feedback phase
        only updates the bounds and solves. Failures are deferred to :meth:`solve`.
        """
        t0 = time.perf_counter()
        self._prepared = False
        if self._solver is not None:
            try:
                Ax = self._Ax_b if self._from_prep(qp) else self._A(qp.Ax)
                self._solver.update(q=qp.q, Px=qp.Px, Ax=Ax)
                self._prepared = True
            except Exception:  # noqa: BLE001 - retried (and reported) by solve
                self._solver = None
        return time.perf_counter() - t0

    def reset(self) -> None:
        """Forget the previous solve (a new closed-loop run starts)."""
        self._solver = None
        self._prepared = False

    def solve(self, qp: QpData, d0: np.ndarray | None, lam_g0: np.ndarray | None,
              lam_w0: np.ndarray | None) -> QpResult:
        s = self.s
        t0 = time.perf_counter()
        prepared, self._prepared = self._prepared, False
        if self._from_prep(qp):  # only the initial-value rows can have changed since
            nf = self._nf
            Ax, lo, up = self._Ax_b, self._l, self._u
            lo[:nf] = qp.lg[:nf]
            up[:nf] = qp.ug[:nf]
        else:
            Ax = self._A(qp.Ax)
            lo = np.concatenate([qp.lg, qp.lb])
            up = np.concatenate([qp.ug, qp.ub])
        try:
            if self._solver is None:
                P = s.P_upper(qp.Px)
                A = sp.csc_matrix((Ax, self._A_indices, self._A_indptr), shape=(s.m + s.n, s.n))
                solver = self._osqp.OSQP()
                try:
                    solver.setup(P=P, q=qp.q, A=A, l=lo, u=up, **self.settings)
                except (TypeError, ValueError) as exc:
                    raise ConfigError(f"OSQP rejected its settings {self.settings}: {exc}"
                                      ) from None
                self._solver = solver
            elif prepared:
                self._solver.update(l=lo, u=up)
            else:
                self._solver.update(q=qp.q, l=lo, u=up, Px=qp.Px, Ax=Ax)
            if d0 is not None or lam_g0 is not None:
                y0 = None
                if lam_g0 is not None and lam_w0 is not None:
                    y0 = np.concatenate([lam_g0, lam_w0])
                self._solver.warm_start(x=d0 if d0 is not None else np.zeros(s.n), y=y0)
            t1 = time.perf_counter()
            res = self._solver.solve(raise_error=False)
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 - numerical failure of the solver
            self._solver = None  # set up afresh next time
            return _failed(s.n, s.m, QpStatus.FAILED, f"{type(exc).__name__}: {exc}",
                           t_build=time.perf_counter() - t0)
        t2 = time.perf_counter()
        status = self._status_map.get(str(res.info.status).lower(), QpStatus.FAILED)
        iters = int(res.info.iter)
        if status == QpStatus.MAX_ITER and self.accept_max_iter:
            status = QpStatus.INACCURATE  # the last ADMM iterate; the line search judges it
        x = np.asarray(res.x, dtype=float)
        if not status.usable or x is None or not np.all(np.isfinite(x)):
            return _failed(s.n, s.m, status if not status.usable else QpStatus.FAILED,
                           f"OSQP: {res.info.status}", t_build=t1 - t0, t_solve=t2 - t1,
                           iterations=iters)
        y = np.asarray(res.y, dtype=float)
        return QpResult(x.copy(), y[: s.m].copy(), y[s.m :].copy(), status, iters,
                        t_build=t1 - t0, t_solve=t2 - t1,
                        info={"polished": float(getattr(res.info, "status_polish", 0) == 1)})


class ClarabelFastBackend:
    """Clarabel set up once on a fixed pattern and updated in place.

    Rows: ``J_eq d = b`` (zero cone), then one-sided rows for the finite bounds of
    inequality constraints and of ``d`` (nonnegative cone). The set of finite
    bounds must not change between calls (it is fixed by the NLP's bounds).
    """

    def __init__(self, structure: QpStructure, settings: dict[str, Any],
                 lbg: np.ndarray, ubg: np.ndarray, lbw: np.ndarray, ubw: np.ndarray):
        import clarabel

        self._cl = clarabel
        s = self.s = structure
        self.settings = dict(settings)
        self.eq = lbg == ubg
        self.g_up = ~self.eq & np.isfinite(ubg)
        self.g_lo = ~self.eq & np.isfinite(lbg)
        self.w_up = np.flatnonzero(np.isfinite(ubw))
        self.w_lo = np.flatnonzero(np.isfinite(lbw))
        # label every entry of A: J nonzeros 1..nnz(J), identity entries after that;
        # the sign of a label is the sign the block puts on it
        nnz_j, n = s.J_indices.size, s.n
        J_lab = sp.csr_matrix(sp.csc_matrix((np.arange(1, nnz_j + 1, dtype=float), s.J_indices,
                                             s.J_indptr), shape=(s.m, n)))
        eye_lab = sp.diags(nnz_j + np.arange(1, n + 1, dtype=float), format="csr")
        A_lab = sp.vstack([J_lab[self.eq], J_lab[self.g_up], -J_lab[self.g_lo],
                           eye_lab[self.w_up], -eye_lab[self.w_lo]]).tocsc()
        A_lab.sort_indices()
        lab = A_lab.data
        self._A_indices, self._A_indptr = A_lab.indices.copy(), A_lab.indptr.copy()
        is_J = np.abs(lab) <= nnz_j
        self._J_slots = np.flatnonzero(is_J)
        self._J_pos = (np.abs(lab[is_J]) - 1).astype(np.int64)
        self._J_sign = np.sign(lab[is_J])
        self._Ax = np.where(is_J, 0.0, np.sign(lab))  # identity rows: +1 / −1
        n_eq, n_gu, n_gl = int(self.eq.sum()), int(self.g_up.sum()), int(self.g_lo.sum())
        self.cones = [clarabel.ZeroConeT(n_eq), clarabel.NonnegativeConeT(
            n_gu + n_gl + self.w_up.size + self.w_lo.size)]
        self.n_rows = A_lab.shape[0]
        self._solver = None
        self._bound: Any = None

    def bind(self, prep: Any, n_feedback: int) -> None:
        """Let the compiled preparation write ``A``'s nonzeros and ``b`` in this row order.

        Only the entries of ``b`` of the first ``n_feedback`` constraint rows (the
        initial-value rows, equalities) are then copied from the QP data at a solve.
        """
        self._Ax_b = self._Ax.copy()
        self._b_buf = np.zeros(self.n_rows)
        prep.gather(prep.jac_nz, self._Ax_b, src=self._J_pos, dst=self._J_slots,
                    scale=self._J_sign)
        at = 0
        for source, idx, sign in ((prep.lg, np.flatnonzero(self.eq), 1.0),
                                  (prep.ug, np.flatnonzero(self.g_up), 1.0),
                                  (prep.lg, np.flatnonzero(self.g_lo), -1.0),
                                  (prep.ub, self.w_up, 1.0), (prep.lb, self.w_lo, -1.0)):
            prep.gather(source, self._b_buf, src=idx, dst=at + np.arange(idx.size), alpha=sign)
            at += idx.size
        eq_rows = np.flatnonzero(self.eq)
        self._fb_pos = np.flatnonzero(eq_rows < n_feedback)
        self._fb_rows = eq_rows[self._fb_pos]
        self._bound = prep

    def _A(self, Ax_J: np.ndarray) -> np.ndarray:
        self._Ax[self._J_slots] = self._J_sign * Ax_J[self._J_pos]
        return self._Ax

    def _b(self, qp: QpData) -> np.ndarray:
        return np.concatenate([qp.lg[self.eq], qp.ug[self.g_up], -qp.lg[self.g_lo],
                               qp.ub[self.w_up], -qp.lb[self.w_lo]])

    def reset(self) -> None:
        """Forget the previous solve (a new closed-loop run starts)."""
        self._solver = None
        self._prepared = False

    def solve(self, qp: QpData, d0: np.ndarray | None, lam_g0: np.ndarray | None,
              lam_w0: np.ndarray | None) -> QpResult:
        s = self.s
        t0 = time.perf_counter()
        if self._bound is not None and qp.lg is self._bound.lg:
            Ax, b = self._Ax_b, self._b_buf
            b[self._fb_pos] = qp.lg[self._fb_rows]
        else:
            Ax, b = self._A(qp.Ax), self._b(qp)
        try:
            if self._solver is None:
                st = self._cl.DefaultSettings()
                st.verbose = False
                st.presolve_enable = False
                for key, val in self.settings.items():
                    if not hasattr(st, key):
                        raise ConfigError(f"Clarabel has no setting {key!r}")
                    setattr(st, key, val)
                A = sp.csc_matrix((Ax.copy(), self._A_indices, self._A_indptr),
                                  shape=(self.n_rows, s.n))
                self._solver = self._cl.DefaultSolver(s.P_upper(qp.Px.copy()), qp.q.copy(), A,
                                                      b.copy(), self.cones, st)
            else:
                self._solver.update(P=qp.Px.copy(), q=qp.q.copy(), A=Ax.copy(), b=b.copy())
            t1 = time.perf_counter()
            res = self._solver.solve()
        except ConfigError:
            raise
        except BaseException as exc:  # noqa: BLE001 - pyo3 panics derive from BaseException
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            self._solver = None
            return _failed(s.n, s.m, QpStatus.FAILED, f"Clarabel: {exc}",
                           t_build=time.perf_counter() - t0)
        t2 = time.perf_counter()
        name = str(res.status)
        status = {"Solved": QpStatus.SOLVED, "AlmostSolved": QpStatus.INACCURATE,
                  "MaxIterations": QpStatus.MAX_ITER, "PrimalInfeasible": QpStatus.INFEASIBLE,
                  "AlmostPrimalInfeasible": QpStatus.INFEASIBLE}.get(name, QpStatus.FAILED)
        x = np.asarray(res.x, dtype=float)
        if not status.usable or not np.all(np.isfinite(x)):
            return _failed(s.n, s.m, status if not status.usable else QpStatus.FAILED,
                           f"Clarabel: {name}", t_build=t1 - t0, t_solve=t2 - t1,
                           iterations=int(res.iterations))
        z = np.asarray(res.z, dtype=float)
        n_eq, n_gu = int(self.eq.sum()), int(self.g_up.sum())
        n_gl, n_wu = int(self.g_lo.sum()), self.w_up.size
        lam_g = np.zeros(s.m)
        lam_g[self.eq] = z[:n_eq]
        lam_g[self.g_up] += z[n_eq : n_eq + n_gu]
        lam_g[self.g_lo] -= z[n_eq + n_gu : n_eq + n_gu + n_gl]
        lam_w = np.zeros(s.n)
        o = n_eq + n_gu + n_gl
        lam_w[self.w_up] += z[o : o + n_wu]
        lam_w[self.w_lo] -= z[o + n_wu :]
        return QpResult(x, lam_g, lam_w, status, int(res.iterations), t_build=t1 - t0,
                        t_solve=t2 - t1)


class FallbackQpBackend:
    """A QP backend with a second one behind it for the QPs the first does not solve.

    ``prepare`` (SQP-RTI's preparation phase) goes to the first backend only; the
    second sees a QP only when the first returned an unusable status, and then
    solves it from scratch. ``info["fallback"]`` is 1.0 when it did, and
    ``info["fallback_time"]`` the second backend's own build and solve time.
    """

    def __init__(self, primary: Any, secondary: Any):
        self.primary, self.secondary = primary, secondary

    @property
    def accept_max_iter(self) -> bool:
        return bool(getattr(self.primary, "accept_max_iter", False))

    @accept_max_iter.setter
    def accept_max_iter(self, value: bool) -> None:
        if hasattr(self.primary, "accept_max_iter"):
            self.primary.accept_max_iter = value

    def prepare(self, qp: QpData) -> float:
        return self.primary.prepare(qp) if hasattr(self.primary, "prepare") else 0.0

    def bind(self, prep: Any, n_feedback: int) -> None:
        """The compiled preparation writes into the first backend's buffers (if it can)."""
        if hasattr(self.primary, "bind"):
            self.primary.bind(prep, n_feedback)

    def reset(self) -> None:
        self.primary.reset()
        self.secondary.reset()

    def solve(self, qp: QpData, d0: np.ndarray | None, lam_g0: np.ndarray | None,
              lam_w0: np.ndarray | None) -> QpResult:
        first = self.primary.solve(qp, d0, lam_g0, lam_w0)
        if first.status.usable:
            return first
        second = self.secondary.solve(qp, d0, lam_g0, lam_w0)
        own_time = second.t_build + second.t_solve
        second.t_build += first.t_build
        second.t_solve += first.t_solve
        second.iterations += first.iterations
        second.info = {**second.info, "fallback": 1.0, "fallback_time": own_time}
        if not second.status.usable:
            second.message = f"{first.message}; then {second.message}"[:200]
        return second
