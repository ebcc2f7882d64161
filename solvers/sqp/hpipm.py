"""HPIPM QP backend through CasADi's ``conic`` interface (HPIPM ships in CasADi's wheel).

HPIPM (Frison & Diehl, "HPIPM: a high-performance quadratic programming framework
for model predictive control", IFAC 2020) solves the OCP-structured QP::

    min  Σ_k ½ [x_k; u_k]ᵀ [[Q_k, S_kᵀ], [S_k, R_k]] [x_k; u_k] + q_kᵀ x_k + r_kᵀ u_k
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,
         lg_k <= C_k x_k + D_k u_k <= ug_k,   lb_k <= [x_k; u_k] <= ub_k

by an interior-point method whose Newton systems are solved by a backward Riccati
recursion, so one iteration costs ``O(N (n_x + n_u)³)`` instead of a sparse
factorisation of the whole KKT matrix. qpsolvers has no HPIPM; this backend goes
through ``casadi.conic(..., "hpipm", ...)`` with the stage structure given
explicitly (options ``N``, ``nx``, ``nu``, ``ng``).

The SQP's QP (:mod:`mpcbench.solvers.sqp.qp`) is stage-wise already: variables
``[x_0, u_0, ..., x_N]``, a block-diagonal Hessian (either convexification keeps
the stage blocks), constraint rows ``x_0 − x̂_0``, then per stage the gap and the
path inequalities. CasADi's HPIPM interface wants, per stage ``k``, the gap rows
(``A_k B_k −I`` or any nonzero diagonal on ``x_{k+1}``) followed by the stage's
other rows, so the initial-value rows are moved behind the first gap and become
general (equality) rows of stage 0: a fixed row permutation, undone on the
multipliers. The ``conic`` is created once at setup on the fixed patterns and
called through bound NumPy buffers (:class:`mpcbench.fastcall.FastCall` on an MX
function that wraps it; its statistics are read from the same buffer).

HPIPM is an interior-point method: a primal-dual warm start from the previous
QP made it take *more* iterations on the canal (11 -> 14-15 on a sample QP), so
it starts from its default point (``x0``/``lam`` inputs are left at zero).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from mpcbench.errors import ConfigError, SolverUnavailableError
from mpcbench.fastcall import FastCall
from mpcbench.solvers.sqp.qp import QpData, QpResult, QpStatus, QpStructure, _failed

#: HPIPM settings of the ``accurate`` preset (native names of CasADi's ``hpipm``
#: option dict, plus ``tol`` for all four residual tolerances ``res_*_max``)
HPIPM_DEFAULTS: dict[str, Any] = {"mode": "robust", "tol": 1e-10, "iter_max": 200}

#: HPIPM return flags (``hpipm_common.h``)
_HPIPM_STATUS = {0: QpStatus.SOLVED, 1: QpStatus.MAX_ITER, 2: QpStatus.FAILED,
                 3: QpStatus.FAILED}
_HPIPM_TEXT = {0: "success", 1: "maximum iterations", 2: "minimum step length",
               3: "NaN in computations"}


def hpipm_available() -> bool:
    """Whether this CasADi build has the HPIPM ``conic`` plugin."""
    try:
        import casadi as ca
    except ImportError:  # pragma: no cover - CasADi is a core dependency
        return False
    return bool(ca.has_conic("hpipm"))


def stage_row_order(N: int, nx: int, n_path: int) -> np.ndarray:
    """Row permutation into HPIPM's stage order: ``[gap_0, x_0 − x̂_0, g_0, gap_1, g_1, ...]``.

    ``order[i]`` is the transcription's row that goes to HPIPM's row ``i``.
    """
    blk = nx + n_path
    parts = []
    for k in range(N):
        base = nx + k * blk
        parts.append(base + np.arange(nx))
        if k == 0:
            parts.append(np.arange(nx))
        parts.append(base + nx + np.arange(n_path))
    return np.concatenate(parts).astype(np.int64)


class _BufferedCall(FastCall):
    """:class:`FastCall` that also returns the solver statistics of the buffered call."""

    def stats(self) -> dict[str, Any]:
        return dict(self._buf.stats()) if self._buf is not None else dict(self.fn.stats())


def _hpipm_options(settings: dict[str, Any]) -> dict[str, Any]:
    opts = dict(settings)
    tol = opts.pop("tol", None)
    if tol is not None:
        for key in ("res_g_max", "res_b_max", "res_d_max", "res_m_max"):
            opts.setdefault(key, float(tol))
    return opts


class HpipmBackend:
    """HPIPM on the SQP's fixed QP patterns (see module docstring).

    Parameters
    ----------
    structure
        Fixed patterns of ``P`` (upper triangle) and ``J_g``.
    settings
        HPIPM settings: ``mode`` (``speed_abs``, ``speed``, ``balance``, ``robust``),
        ``tol`` (all residual tolerances), ``iter_max`` and any other native option
        of CasADi's ``hpipm`` dict (``mu0``, ``res_g_max``, ...); ``inf`` (the
        magnitude that replaces infinite bounds, default 1e8) is passed to the
        ``conic`` itself.
    N, nx, nu, n_path
        Stage structure of the transcription.

    Raises
    ------
    SolverUnavailableError
        If this CasADi has no HPIPM plugin.
    ConfigError
        If HPIPM rejects a setting or the QP is not stage-wise.
    """

    def __init__(self, structure: QpStructure, settings: dict[str, Any], N: int, nx: int,
                 nu: int, n_path: int):
        if not hpipm_available():
            raise SolverUnavailableError("this CasADi build has no HPIPM conic plugin "
                                         "(casadi.has_conic('hpipm') is False)")
        import casadi as ca

        s = self.s = structure
        self.settings = {**HPIPM_DEFAULTS, **settings}
        self.order = stage_row_order(N, nx, n_path)
        if self.order.size != s.m or (N * (nx + nu) + nx) != s.n:
            raise ConfigError(f"HPIPM: the QP ({s.n} variables, {s.m} rows) is not the "
                              f"stage-wise layout N={N}, nx={nx}, nu={nu}, {n_path} path rows")
        # constraint matrix in HPIPM's row order: where each of its nonzeros comes from
        J_lab = sp.csc_matrix((np.arange(1, s.J_indices.size + 1, dtype=float), s.J_indices,
                               s.J_indptr), shape=(s.m, s.n))
        A_lab = sp.csc_matrix(J_lab.tocsr()[self.order])
        A_lab.sort_indices()
        self._a_src = (A_lab.data - 1).astype(np.int64)
        # full symmetric Hessian from the upper triangle
        U_lab = sp.csc_matrix((np.arange(1, s.P_indices.size + 1, dtype=float), s.P_indices,
                               s.P_indptr), shape=(s.n, s.n))
        H_lab = sp.csc_matrix(U_lab + sp.triu(U_lab, k=1).T)
        H_lab.sort_indices()
        self._h_src = (H_lab.data - 1).astype(np.int64)

        def sparsity(M: sp.csc_matrix) -> ca.Sparsity:
            return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())

        conic_opts: dict[str, Any] = {
            "N": N, "nx": [nx] * (N + 1), "nu": [nu] * N + [0],
            "ng": [nx + n_path] + [n_path] * (N - 1) + [0],
            "error_on_fail": False, "print_problem": False, "print_time": False,
        }
        native = _hpipm_options(self.settings)
        if "inf" in native:
            conic_opts["inf"] = float(native.pop("inf"))
        conic_opts["hpipm"] = native
        try:
            self.conic = ca.conic("sqp_qp_hpipm", "hpipm",
                                  {"h": sparsity(H_lab), "a": sparsity(A_lab)}, conic_opts)
        except RuntimeError as exc:
            raise ConfigError(f"HPIPM rejected the QP or its settings {self.settings}: "
                              f"{str(exc).splitlines()[-1][:300]}") from None
        # called inside an MX function: a buffer bound to the conic itself writes its
        # outputs on the first call only (CasADi 3.8), one bound to a wrapper on every call
        ins = self.conic.mx_in()
        self._call = _BufferedCall(ca.Function("sqp_qp_hpipm_call", ins, self.conic.call(ins)))
        self._zeros_n, self._zeros_m = np.zeros(s.n), np.zeros(s.m)
        self._empty = np.zeros(0)
        #: return HPIPM's last iterate at its iteration limit as INACCURATE (full SQP)
        self.accept_max_iter = False
        self._bound: Any = None

    def bind(self, prep: Any, n_feedback: int) -> None:
        """Let the compiled preparation write ``H``, ``A`` and the row bounds in HPIPM's
        stage order (module docstring).

        Needs the convexified ``Px`` of the preparation (block convexification);
        only the initial-value rows (the first ``n_feedback`` of the transcription)
        are then copied from the QP data at a solve.
        """
        if prep.Px is None:
            return
        o = self.order
        self._h_b, self._a_b = np.zeros(self._h_src.size), np.zeros(self._a_src.size)
        self._lg_b, self._ug_b = np.zeros(o.size), np.zeros(o.size)
        prep.gather(prep.Px, self._h_b, src=self._h_src)
        prep.gather(prep.jac_nz, self._a_b, src=self._a_src)
        prep.gather(prep.lg, self._lg_b, src=o)
        prep.gather(prep.ug, self._ug_b, src=o)
        self._fb_pos = np.flatnonzero(o < n_feedback)
        self._fb_rows = o[self._fb_pos]
        self._bound = prep

    def reset(self) -> None:
        """Nothing to forget: HPIPM starts every QP from its default point."""

    def solve(self, qp: QpData, d0: np.ndarray | None, lam_g0: np.ndarray | None,
              lam_w0: np.ndarray | None) -> QpResult:
        s, o = self.s, self.order
        t0 = time.perf_counter()
        if self._bound is not None and qp.lg is self._bound.lg and qp.Px is self._bound.Px:
            h, a, lg, ug = self._h_b, self._a_b, self._lg_b, self._ug_b
            lg[self._fb_pos] = qp.lg[self._fb_rows]
            ug[self._fb_pos] = qp.ug[self._fb_rows]
        else:
            h, a, lg, ug = qp.Px[self._h_src], qp.Ax[self._a_src], qp.lg[o], qp.ug[o]
        t1 = time.perf_counter()
        try:
            x, _, lam_a, lam_x = self._call(h, qp.q, a, lg, ug, qp.lb, qp.ub,
                                            self._zeros_n, self._zeros_n, self._zeros_m,
                                            self._empty, self._empty)
            stats = self._call.stats()
        except RuntimeError as exc:  # numerical failure inside the conic
            return _failed(s.n, s.m, QpStatus.FAILED, f"HPIPM: {exc}", t_build=t1 - t0,
                           t_solve=time.perf_counter() - t1)
        t2 = time.perf_counter()
        flag = int(stats.get("return_status", -1))
        iters = int(stats.get("iter_count", 0))
        status = _HPIPM_STATUS.get(flag, QpStatus.FAILED)
        if status == QpStatus.MAX_ITER and self.accept_max_iter:
            status = QpStatus.INACCURATE  # the last IPM iterate; the line search judges it
        finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(lam_a))
                      and np.all(np.isfinite(lam_x)))
        if not status.usable or not finite:
            text = _HPIPM_TEXT.get(flag, f"return flag {flag}")
            return _failed(s.n, s.m, status if not status.usable else QpStatus.FAILED,
                           f"HPIPM: {text}" + ("" if finite else " (non-finite solution)"),
                           t_build=t1 - t0, t_solve=t2 - t1, iterations=iters)
        lam_g = np.empty(s.m)
        lam_g[o] = lam_a
        return QpResult(x.copy(), lam_g, lam_x.copy(), status, iters, t_build=t1 - t0,
                        t_solve=t2 - t1)
