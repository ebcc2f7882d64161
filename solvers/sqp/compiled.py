"""The SQP preparation in one compiled call (linearisation, Hessian, convexification, QP data).

One C function (CasADi-generated code through :mod:`mpcbench.codegen`, with the
kernel ``prep_kernel.c`` appended) evaluates at ``(w, p, λ_g)``:

* ``f, g, ∇f, J_g`` (nonzeros in the transcription's CSC pattern) and the
  Lagrangian Hessian ``tril ∇²_ww (σ f + λ_gᵀ g)``; the Hessian comes from the
  stage functions mapped over the horizon (the Lagrangian of the multiple-shooting
  NLP is stage-wise: ``σ Δτ L(x_k, u_k) − λ_{gap,k}ᵀ F(x_k, u_k) + μ_kᵀ g(x_k, u_k)``
  per stage, ``σ φ(x_N)`` at the end — the objective (4.34) and the constraints
  of :mod:`mpcbench.transcription`), projected on the pattern of ``hess_lag``;
* for ``convexify = "clip"/"mirror"`` the positive-definite QP Hessian of
  :class:`~mpcbench.solvers.sqp.hessian.BlockConvexifier` (the same blocks, the same
  Cholesky test of ``B − δI``, the eigenvalues of a failing block clipped or
  mirrored). Only the eigenpairs below ``δ`` are computed — Householder
  tridiagonalisation, its eigenvalues by implicit QL, their eigenvectors by
  inverse iteration — and ``B`` gets the rank-one updates
  ``(max(μ, δ) − μ) v vᵀ`` (clip; ``max(|μ|, δ) − μ`` mirror): the same matrix
  as ``V diag(max(μ, δ)) Vᵀ``;
* any number of *gathers* ``out[dst_i] = base_i + α s_i in[src_i]`` registered by
  the QP backends, which so receive ``P``, ``A``, ``q`` and the bounds directly in
  their own patterns and row orders (:meth:`CompiledPreparation.gather`).

Every buffer is allocated once; a call copies ``w, p, λ_g`` into the bound input
buffers and runs the C function (no Python loop over stages, no allocation).
Without a C compiler :func:`compiled_preparation` returns ``None`` and the SQP
backends keep their NumPy path.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import casadi as ca
import numpy as np

from mpcbench.codegen import compile_source
from mpcbench.solvers.sqp.hessian import BlockConvexifier
from mpcbench.solvers.sqp.riccati import RiccatiConvexifier
from mpcbench.transcription import Transcription

_KERNEL = Path(__file__).with_name("prep_kernel.c")
_LINALG = Path(__file__).with_name("linalg_kernel.c")
_P = ctypes.c_void_p


class _Gather(ctypes.Structure):
    _fields_ = [("n", ctypes.c_longlong), ("src", _P), ("dst", _P), ("scale", _P),
                ("base", _P), ("alpha", ctypes.c_double), ("in_", _P), ("out", _P)]


class _Plan(ctypes.Structure):
    _fields_ = [("method", ctypes.c_longlong), ("delta", ctypes.c_double), ("hess", _P),
                ("n_single", ctypes.c_longlong), ("single_src", _P),
                ("n_groups", ctypes.c_longlong), ("group_m", _P), ("group_s", _P),
                ("block_src", _P), ("work", _P), ("scratch", _P),
                ("n_modified", ctypes.c_longlong), ("n_gather", ctypes.c_longlong),
                ("gather", _P)]


def stage_hessian(nlp: Transcription) -> tuple[ca.MX, ca.MX, ca.MX]:
    """``(H, σ, λ_g)``: ``H = tril ∇²_ww (σ f + λ_gᵀ g)`` from mapped stage functions.

    ``H`` is an expression in ``nlp.w``, ``nlp.params`` and the new symbols ``σ``
    and ``λ_g``, on the pattern of ``hess_lag`` (module docstring).
    """
    ocp, N, nx = nlp.ocp, nlp.N, nlp.nx
    ns, ng = nlp.stage_size, ocp.ng
    sigma = ca.MX.sym("sigma")
    lam = ca.MX.sym("lam_g", nlp.ng)
    xs, us, ps = ocp.x, ocp.u, ocp.p
    sig, lgap, mu = ca.SX.sym("s"), ca.SX.sym("lgap", nx), ca.SX.sym("mu", ng)
    z = ca.vertcat(xs, us)
    stage_lag = sig * ocp.dt * ocp.l - ca.dot(lgap, nlp.step(xs, us, ps))
    if ng:
        stage_lag += ca.dot(mu, ocp.g)
    h_stage = ca.Function("stage_hess", [xs, us, ps, sig, lgap, mu],
                          [ca.tril(ca.hessian(stage_lag, z)[0])])
    h_term = ca.Function("term_hess", [xs, ps, sig],
                         [ca.tril(ca.hessian(sig * ocp.l_terminal, xs)[0])])
    w, par = nlp.w, nlp.params
    p = par[nx:]
    stages = ca.reshape(w[: N * ns], ns, N)
    body = ca.reshape(lam[nx:], nx + ng, N)
    Hs = h_stage.map(N)(stages[:nx, :], stages[nx:, :], p, sigma, body[:nx, :], body[nx:, :])
    blocks = [Hs[:, k * ns:(k + 1) * ns] for k in range(N)]
    blocks.append(h_term(w[N * ns:], p, sigma))
    H = ca.project(ca.diagcat(*blocks), nlp.functions["hess_lag"].sparsity_out(0))
    return H, sigma, lam


class CompiledPreparation:
    """The preparation of one transcription as one compiled call (module docstring).

    Parameters
    ----------
    nlp
        The transcription.
    lib
        The compiled library (from :func:`compiled_preparation`).
    conv
        The block convexifier whose blocks to make positive definite in C, or
        ``None`` (Hessian nonzeros only, e.g. for the Riccati convexification).
    """

    def __init__(self, nlp: Transcription, fn: ca.Function, lib: Path,
                 conv: BlockConvexifier | None):
        self.nlp, self.fn = nlp, fn
        self._lib = ctypes.CDLL(str(lib))
        self._call = self._lib.mpcbench_prepare
        self._call.restype = ctypes.c_int
        self._call.argtypes = [_P, _P, _P, _P, _P]
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.f_buf, self.g, self.grad_f, self.jac_nz, self.hess_nz = self.out
        # the generated code uses the slots behind the inputs and outputs as scratch
        self._arg_ptrs = (_P * max(fn.sz_arg(), len(self.args)))(
            *[a.ctypes.data for a in self.args])
        self._res_ptrs = (_P * max(fn.sz_res(), len(self.out)))(
            *[o.ctypes.data for o in self.out])
        self._iw = np.zeros(max(fn.sz_iw(), 1), dtype=np.int64)
        self._w = np.zeros(max(fn.sz_w(), 1))
        self._keep: list[np.ndarray] = []  # every array the plan points into
        self._gathers: list[_Gather] = []
        self.conv = conv
        self.Px: np.ndarray | None = None
        plan = self._plan = _Plan()
        plan.hess = self.hess_nz.ctypes.data
        if conv is not None:
            self._convexifier(conv)
        self.w_in = self.args[0]
        # the QP's constraint and bound vectors (mpcbench.solvers.sqp.qp.QpData)
        self.lg, self.ug = np.zeros(nlp.ng), np.zeros(nlp.ng)
        self.lb, self.ub = np.zeros(nlp.n_w), np.zeros(nlp.n_w)
        self.gather(self.g, self.lg, base=nlp.lbg, alpha=-1.0)
        self.gather(self.g, self.ug, base=nlp.ubg, alpha=-1.0)
        self.gather(self.w_in, self.lb, base=nlp.lbw, alpha=-1.0)
        self.gather(self.w_in, self.ub, base=nlp.ubw, alpha=-1.0)

    # ------------------------------------------------------------ set-up
    def _ptr(self, arr: np.ndarray | None, dtype: type) -> int | None:
        if arr is None:
            return None
        a = np.ascontiguousarray(arr, dtype=dtype)
        self._keep.append(a)
        return a.ctypes.data

    def _convexifier(self, conv: BlockConvexifier) -> None:
        plan = self._plan
        plan.method = {"clip": 1, "mirror": 2}[conv.method]
        plan.delta = conv.delta
        plan.n_single = conv.single_vars.size
        plan.single_src = self._ptr(conv.single_nz, np.int64)
        plan.n_groups = len(conv.groups)
        ms, ss, srcs, s_max = [], [], [], 1
        for grp in conv.groups:
            m, s = grp["vars"].shape
            src = np.full((m, s, s), -1, dtype=np.int64)
            src[grp["block"], grp["i"], grp["j"]] = grp["nz"]
            src[grp["block"], grp["j"], grp["i"]] = grp["nz"]
            ms.append(m)
            ss.append(s)
            srcs.append(src.reshape(-1))
            s_max = max(s_max, s)
        plan.group_m = self._ptr(np.array(ms, dtype=np.int64), np.int64)
        plan.group_s = self._ptr(np.array(ss, dtype=np.int64), np.int64)
        plan.block_src = self._ptr(np.concatenate(srcs) if srcs else np.zeros(1, np.int64),
                                   np.int64)
        self._work = np.zeros(conv._work.size)
        plan.work = self._work.ctypes.data
        self._scratch = np.zeros(4 * s_max * s_max + 16 * s_max)
        plan.scratch = self._scratch.ctypes.data
        self.Px = np.zeros(conv.nnz)
        self.gather(self._work, self.Px, src=conv.src)

    def gather(self, source: np.ndarray, target: np.ndarray, src: np.ndarray | None = None,
               dst: np.ndarray | None = None, scale: np.ndarray | None = None,
               base: np.ndarray | None = None, alpha: float = 1.0) -> None:
        """Register ``target[dst_i] = base_i + α scale_i source[src_i]`` after each evaluation.

        ``source`` and ``target`` must be float64 buffers that live as long as this
        object (outputs of it, or a backend's own buffers); ``None`` index arrays are
        the identity, ``None`` scale is 1 and ``None`` base 0. Gathers run in the
        order registered.
        """
        for arr in (source, target):
            if arr.dtype != np.float64 or not arr.flags.c_contiguous:
                raise ValueError("gather buffers must be contiguous float64 arrays")
        n = len(src) if src is not None else len(dst) if dst is not None else len(target)
        self._keep.extend([source, target])
        self._gathers.append(_Gather(n, self._ptr(src, np.int64), self._ptr(dst, np.int64),
                                     self._ptr(scale, np.float64), self._ptr(base, np.float64),
                                     float(alpha), source.ctypes.data, target.ctypes.data))
        self._sync()

    def _sync(self) -> None:
        self._gather_arr = (_Gather * max(len(self._gathers), 1))(*self._gathers)
        self._plan.n_gather = len(self._gathers)
        self._plan.gather = ctypes.cast(self._gather_arr, _P)

    # -------------------------------------------------------------- use
    @property
    def n_modified(self) -> int:
        """Blocks the last call modified."""
        return int(self._plan.n_modified)

    def __call__(self, w: np.ndarray, par: np.ndarray, lam_g: np.ndarray,
                 sigma: float = 1.0) -> None:
        """Evaluate at ``(w, par, λ_g)``; results in :attr:`out`, :attr:`Px` and the gathers.

        Raises ``RuntimeError`` if the evaluation fails.
        """
        a = self.args
        a[0][:] = w
        a[1][:] = par
        a[2][:] = lam_g
        a[3][0] = sigma
        flag = self._call(self._arg_ptrs, self._res_ptrs, self._iw.ctypes.data,
                          self._w.ctypes.data, ctypes.byref(self._plan))
        if flag:
            raise RuntimeError(f"the compiled SQP preparation failed (flag {flag})")
        if self.conv is not None:
            self.conv.n_modified += self.n_modified


def compiled_preparation(nlp: Transcription, conv: BlockConvexifier | None
                         ) -> CompiledPreparation | None:
    """The compiled preparation of ``nlp`` (``conv``: see the class), or ``None``.

    ``None`` where the transcription is not compiled or no C compiler is found.
    """
    if not nlp.compiled:
        return None
    H, sigma, lam = stage_hessian(nlp)
    w, par = nlp.w, nlp.params
    fn = ca.Function("mpcbench_sqp_prep", [w, par, lam, sigma],
                     [nlp.f_expr, nlp.g_expr, ca.gradient(nlp.f_expr, w),
                      ca.jacobian(nlp.g_expr, w), H],
                     ["w", "p", "lam_g", "sigma"], ["f", "g", "grad_f", "jac_g", "hess"])
    gen = ca.CodeGenerator("mpcbench_sqp_prep.c", {"with_header": False})
    gen.add(fn)
    source = (gen.dump() + "\n#define PREP_FUNCTION mpcbench_sqp_prep\n"
              + _LINALG.read_text() + _KERNEL.read_text())
    lib = compile_source(source, f"sqp_prep_{nlp.ocp.name}")
    if lib is None:
        return None
    return CompiledPreparation(nlp, fn, lib, conv)


_RICCATI = Path(__file__).with_name("riccati_kernel.c")


class _Riccati(ctypes.Structure):
    _fields_ = [("N", ctypes.c_longlong), ("nx", ctypes.c_longlong), ("nu", ctypes.c_longlong),
                ("n_hess", ctypes.c_longlong), ("h_stage", _P), ("h_i", _P), ("h_j", _P),
                ("n_jac", ctypes.c_longlong), ("j_sel", _P), ("j_stage", _P), ("j_i", _P),
                ("j_j", _P), ("nnz", ctypes.c_longlong), ("src", _P),
                ("H", _P), ("G", _P), ("M", _P), ("P", _P), ("work", _P), ("scratch", _P),
                ("n_modified", ctypes.c_longlong)]


class CompiledRiccati:
    """:meth:`~mpcbench.solvers.sqp.riccati.RiccatiConvexifier.transform` as one C call
    (``riccati_kernel.c``; the same sweep, the eigenpairs below ``δ`` of a
    failing ``R̃`` by the routines of the compiled preparation).

    ``rc`` is the convexifier whose index maps and cost-to-go array (``rc.P``) it uses.
    """

    def __init__(self, rc: RiccatiConvexifier, lib: Path):
        self.rc = rc
        self._fn = ctypes.CDLL(str(lib)).mpcbench_riccati
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [_P, _P, _P, _P, ctypes.c_double, _P, ctypes.c_longlong, _P,
                             ctypes.c_double, _P, _P]
        N, nx, nu, ns = rc.N, rc.nx, rc.nu, rc.ns
        keep = self._keep = [np.ascontiguousarray(a, dtype=np.int64) for a in (
            rc.h_stage, rc.h_i, rc.h_j, rc.j_sel, rc.j_stage, rc.j_i, rc.j_j, rc.src)]
        bufs = self._bufs = [np.zeros((N + 1) * ns * ns), np.zeros(N * nx * ns),
                             np.zeros(N * ns * ns), np.zeros(N * ns * ns + nx * nx),
                             np.zeros(nx * ns + 4 * nu * nu + 2 * nu * nx + 3 * nu
                                      + 2 * nu * nu + 16 * nu)]
        rc.P = np.zeros((N + 1, nx, nx))  # C-contiguous: the kernel writes it
        self._r = _Riccati(N, nx, nu, rc.h_stage.size, *(k.ctypes.data for k in keep[:3]),
                           rc.j_sel.size, *(k.ctypes.data for k in keep[3:7]), rc.nnz,
                           keep[7].ctypes.data, bufs[0].ctypes.data, bufs[1].ctypes.data,
                           bufs[2].ctypes.data, rc.P.ctypes.data, bufs[3].ctypes.data,
                           bufs[4].ctypes.data, 0)
        self._none = np.zeros(1)
        self._none_i = np.zeros(1, dtype=np.int64)

    def transform(self, hess_nz: np.ndarray, jac_nz: np.ndarray, c_dyn: np.ndarray,
                  delta: float, active: np.ndarray | None, d_active: np.ndarray | None,
                  rho: float) -> tuple[np.ndarray, np.ndarray]:
        """``(P̃ nonzeros, gradient shift)``: the arguments of the NumPy ``transform``."""
        rc = self.rc
        hess = np.ascontiguousarray(hess_nz, dtype=float)
        jac = np.ascontiguousarray(jac_nz, dtype=float)
        gv = np.ascontiguousarray(c_dyn, dtype=float)
        n_act = 0 if active is None else int(active.size)
        act = np.ascontiguousarray(active, dtype=np.int64) if n_act else self._none_i
        dact = np.ascontiguousarray(d_active, dtype=float) if n_act else self._none
        Px, dq = np.empty(rc.nnz), np.empty(rc.n)
        flag = self._fn(ctypes.byref(self._r), hess.ctypes.data, jac.ctypes.data,
                        gv.ctypes.data, float(delta), act.ctypes.data, n_act, dact.ctypes.data,
                        float(rho), Px.ctypes.data, dq.ctypes.data)
        if flag:
            raise RuntimeError(f"the compiled Riccati convexification failed (flag {flag})")
        rc.n_modified_last = int(self._r.n_modified)
        rc.n_modified += rc.n_modified_last
        return Px, dq


def compiled_riccati(rc: RiccatiConvexifier) -> CompiledRiccati | None:
    """The compiled Riccati convexification of ``rc``, or ``None`` without a C compiler."""
    source = ("#include <math.h>\n#ifndef CASADI_SYMBOL_EXPORT\n"
              "#define CASADI_SYMBOL_EXPORT __attribute__((visibility(\"default\")))\n#endif\n"
              + _LINALG.read_text() + _RICCATI.read_text())
    lib = compile_source(source, "sqp_riccati")
    return None if lib is None else CompiledRiccati(rc, lib)
