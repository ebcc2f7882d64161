"""CasADi ``nlpsol`` backend: Ipopt (default), fatrop and other plugins of the PyPI wheel.

Names: ``casadi:ipopt``, ``casadi:fatrop``, ``casadi:sqpmethod``, ... The NLP is the
common transcription; all functions the solver needs are generated as C by
CasADi (``generate_dependencies``), compiled once and cached on disk
(:mod:`mpcbench.codegen`), then loaded with ``nlpsol(name, plugin, "lib.so")``.

**Warm start for MPC (Ipopt).** Each solve starts from the shifted previous
solution, primal *and* multipliers. Ipopt is told to trust that point
(``warm_start_init_point``) with tiny bound pushes so the iterate is not moved back
into the interior, and to start its barrier parameter small (``mu_init = 1e-3``)
since the point is already near-optimal; ``mu_strategy = monotone`` is the
strategy that keeps a small initial µ. Any of these may be overridden by
passing Ipopt option names in ``options``.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from mpcbench import interrupt
from mpcbench.codegen import compile_source
from mpcbench.errors import ConfigError, SolverUnavailableError
from mpcbench.solution import Solution, Status
from mpcbench.transcription import Transcription

IPOPT_STATUS = {
    "Solve_Succeeded": Status.SUCCESS,
    "Solved_To_Acceptable_Level": Status.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
    "Maximum_CpuTime_Exceeded": Status.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": Status.TIME_LIMIT,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Diverging_Iterates": Status.DIVERGED,
    "Invalid_Number_Detected": Status.NUMERICAL_ERROR,
    "Restoration_Failed": Status.NUMERICAL_ERROR,
    "Error_In_Step_Computation": Status.NUMERICAL_ERROR,
    "NonIpopt_Exception_Thrown": Status.NUMERICAL_ERROR,
}

IPOPT_MPC_OPTIONS: dict[str, Any] = {
    "tol": 1e-6,
    "acceptable_tol": 1e-4,
    "acceptable_iter": 5,
    "max_iter": 200,
    "mu_strategy": "monotone",
    "mu_init": 1e-3,
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-8,
    "warm_start_bound_frac": 1e-8,
    "warm_start_slack_bound_push": 1e-8,
    "warm_start_slack_bound_frac": 1e-8,
    "warm_start_mult_bound_push": 1e-8,
    "print_level": 0,
    "sb": "yes",
    "linear_solver": "mumps",
}

#: backend-level options (not passed to the plugin)
BACKEND_OPTIONS = ("compiled", "warm_start", "time_limit")


def _plugin_options(plugin: str, user: dict[str, Any], nlp: Transcription) -> dict[str, Any]:
    opts: dict[str, Any] = {"print_time": False, "record_time": True,
                            "error_on_fail": False}
    if plugin == "ipopt":
        ipopt = dict(IPOPT_MPC_OPTIONS)
        ipopt.update(user)
        if "time_limit" in user:
            ipopt["max_wall_time"] = float(user["time_limit"])
        for key in BACKEND_OPTIONS:
            ipopt.pop(key, None)
        opts["ipopt"] = ipopt
    elif plugin == "fatrop":
        fat = {"print_level": 0, "tol": 1e-6, "mu_init": 1e-2, "max_iter": 200}
        fat.update({k: v for k, v in user.items() if k not in BACKEND_OPTIONS})
        opts.update({
            "structure_detection": "auto",
            "debug": False,
            "equality": [bool(lo == hi) for lo, hi in zip(nlp.lbg, nlp.ubg, strict=True)],
            "fatrop": fat,
        })
    else:
        opts.update({k: v for k, v in user.items() if k not in BACKEND_OPTIONS})
        if plugin in ("sqpmethod", "feasiblesqpmethod"):
            opts.setdefault("print_header", False)
            opts.setdefault("print_iteration", False)
            opts.setdefault("print_status", False)
            opts.setdefault("qpsol", "qrqp")
            opts.setdefault("qpsol_options", {"print_iter": False, "print_header": False,
                                              "error_on_fail": False})
    return opts


class CasadiNlpSolver:
    """An ``nlpsol`` plugin on the common NLP, warm-started from the shifted plan.

    Options (all optional): ``compiled`` (default True), ``warm_start`` (True),
    ``time_limit`` (s, Ipopt's ``max_wall_time``), and any option of the plugin
    (for Ipopt e.g. ``tol``, ``max_iter``, ``mu_init``).
    """

    family = "casadi"
    variants = ("ipopt", "fatrop", "sqpmethod", "blocksqp")
    description = "CasADi nlpsol (Ipopt, fatrop, ...) on compiled functions"

    def __init__(self, variant: str = "ipopt"):
        if not ca.has_nlpsol(variant):
            raise SolverUnavailableError(
                f"CasADi has no nlpsol plugin {variant!r} on this machine; available here: "
                + ", ".join(v for v in self.variants if ca.has_nlpsol(v))
            )
        self.variant = variant
        self.name = f"casadi:{variant}"
        self._solver: ca.Function | None = None
        self._last: dict[str, np.ndarray] | None = None

    @classmethod
    def available_variants(cls) -> list[str]:
        return [v for v in cls.variants if ca.has_nlpsol(v)]

    # ----------------------------------------------------------------- setup
    def setup(self, transcription: Transcription, options: dict[str, Any] | None = None) -> None:
        options = dict(options or {})
        self.nlp = transcription
        self.compiled = bool(options.get("compiled", transcription.compiled))
        self.warm_start = bool(options.get("warm_start", True))
        opts = _plugin_options(self.variant, options, transcription)
        try:
            self._solver = self._make(opts)
        except RuntimeError as exc:
            raise ConfigError(f"{self.name}: cannot set up the solver ({exc})") from None
        self._last = None

    def _make(self, opts: dict[str, Any]) -> ca.Function:
        nlp = self.nlp
        name = f"{self.variant}_{nlp.ocp.name}"
        base = ca.nlpsol(name, self.variant, nlp.nlp_dict(), opts)
        if not self.compiled:
            return base
        with tempfile.TemporaryDirectory() as tmp:
            cwd = os.getcwd()
            os.chdir(tmp)  # generate_dependencies writes to the working directory
            try:
                base.generate_dependencies(f"{name}.c", {"with_header": False})
            finally:
                os.chdir(cwd)
            lib = compile_source((Path(tmp) / f"{name}.c").read_text(), f"{name}_deps")
        if lib is None:
            return base
        return ca.nlpsol(name, self.variant, str(lib), opts)

    def reset(self) -> None:
        self._last = None

    # ----------------------------------------------------------------- solve
    def solve(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None) -> Solution:
        nlp = self.nlp
        t0 = time.perf_counter()
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if not np.all(np.isfinite(x0)):
            bad = [nlp.ocp.state_names[i] for i in np.flatnonzero(~np.isfinite(x0))]
            X = np.tile(np.nan_to_num(x0), (nlp.N + 1, 1))
            return Solution(X=X, U=np.zeros((nlp.N, nlp.nu)), status=Status.INVALID_INPUT,
                            solve_time=time.perf_counter() - t0,
                            extras={"message": f"non-finite initial state: {', '.join(bad)}"})
        if guess is None:
            guess = nlp.initial_guess(x0)
        w0 = nlp.pack(guess.X, guess.U)
        w0[: nlp.nx] = x0
        args: dict[str, Any] = dict(
            x0=w0, p=nlp.param_vector(x0, p), lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg
        )
        if self.warm_start and self._last is not None:
            args["lam_x0"] = nlp.shift_w(self._last["lam_x"])
            args["lam_g0"] = nlp.shift_lam_g(self._last["lam_g"])
        try:
            res = self._solver(**args)
            stats = self._solver.stats()
        except RuntimeError as exc:  # a plugin that throws instead of reporting
            interrupt.check()
            X, U = guess.X, guess.U
            return Solution(X=X, U=U, status=Status.NUMERICAL_ERROR,
                            solve_time=time.perf_counter() - t0,
                            extras={"message": str(exc)[:200]})
        elapsed = time.perf_counter() - t0
        interrupt.check()  # CasADi reports a Ctrl-C during the solve as a failure
        w = np.asarray(res["x"]).reshape(-1)
        status = self._status(stats, w)
        X, U = nlp.unpack(w)
        mult = {"lam_x": np.asarray(res["lam_x"]).reshape(-1),
                "lam_g": np.asarray(res["lam_g"]).reshape(-1)}
        self._last = mult if status.ok else None
        extras = {k: float(v) for k, v in stats.items()
                  if k.startswith("t_wall_") and isinstance(v, float)}
        return Solution(X=X, U=U, status=status, iterations=int(stats.get("iter_count", 0)),
                        solve_time=elapsed, cost=float(res["f"]), multipliers=mult,
                        extras=extras)

    def _status(self, stats: dict[str, Any], w: np.ndarray) -> Status:
        if not np.all(np.isfinite(w)):
            return Status.NUMERICAL_ERROR
        ret = str(stats.get("return_status", ""))
        if ret in IPOPT_STATUS:
            return IPOPT_STATUS[ret]
        if stats.get("success", False):
            return Status.SUCCESS
        low = ret.lower()
        if "iter" in low:
            return Status.MAX_ITER
        if "infeas" in low:
            return Status.INFEASIBLE
        return Status.NUMERICAL_ERROR
