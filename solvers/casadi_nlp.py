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
passing Ipopt option names in ``options``. The shared options (:class:`CasadiOptions`)
map onto the plugin's in :func:`_plugin_options`: ``time_limit`` is Ipopt's
``max_wall_time``, ``tol`` the plugin's tolerance(s), ``verbose`` its log.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from pydantic import ConfigDict

from mpcbench import interrupt
from mpcbench.backend import Backend, SolveClock
from mpcbench.codegen import compile_source
from mpcbench.errors import ConfigError
from mpcbench.options import TimeLimit, Tolerance, Verbose, WarmStart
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

class CasadiOptions(TimeLimit, WarmStart, Tolerance, Verbose):
    """Options of ``casadi:<plugin>``; any other name is an option of the plugin itself
    (for Ipopt e.g. ``max_iter``, ``mu_init``), passed on unchanged."""

    model_config = ConfigDict(extra="allow")

    compiled: bool | None = None
    """Generate the plugin's functions as C and compile them (cached); ``none``: as the
    transcription is (compiled by default)."""


#: the plugin option names of ``tol`` (plugins not named here get it only when it is set)
TOL_NAMES = {"ipopt": ("tol",), "fatrop": ("tol",), "sqpmethod": ("tol_pr", "tol_du"),
             "feasiblesqpmethod": ("tol_pr", "tol_du"), "blocksqp": ("opttol", "nlinfeastol")}


def _plugin_options(plugin: str, opts: CasadiOptions, nlp: Transcription) -> dict[str, Any]:
    """The nlpsol options: the shared options mapped onto the plugin's, its own passed on."""
    user = dict(opts.model_extra or {})
    if plugin in TOL_NAMES and ("tol" in opts.model_fields_set or plugin in ("ipopt", "fatrop")):
        user.update(dict.fromkeys(TOL_NAMES[plugin], opts.tol))
    elif "tol" in opts.model_fields_set:
        user["tol"] = opts.tol
    out: dict[str, Any] = {"print_time": opts.verbose, "record_time": True,
                           "error_on_fail": False}
    if plugin == "ipopt":
        ipopt = {**IPOPT_MPC_OPTIONS, **({"print_level": 5} if opts.verbose else {}), **user}
        if opts.time_limit is not None:
            ipopt["max_wall_time"] = float(opts.time_limit)
        out["ipopt"] = ipopt
    elif plugin == "fatrop":
        out.update({
            "structure_detection": "auto",
            "debug": False,
            "equality": [bool(lo == hi) for lo, hi in zip(nlp.lbg, nlp.ubg, strict=True)],
            "fatrop": {"print_level": 0, "tol": 1e-6, "mu_init": 1e-2, "max_iter": 200, **user},
        })
    else:
        out.update(user)
        if plugin in ("sqpmethod", "feasiblesqpmethod"):
            for key in ("print_header", "print_iteration", "print_status"):
                out.setdefault(key, opts.verbose)
            out.setdefault("qpsol", "qrqp")
            out.setdefault("qpsol_options", {"print_iter": False, "print_header": False,
                                             "error_on_fail": False})
    return out


class CasadiNlpSolver(Backend):
    """An ``nlpsol`` plugin on the common NLP, warm-started from the shifted plan."""

    family = "casadi"
    variants = ("ipopt", "fatrop", "sqpmethod", "blocksqp")
    #: other nlpsol plugins of CasADi, usable by name where this build has them
    hidden_variants = ("bonmin", "knitro", "snopt", "worhp", "madnlp", "feasiblesqpmethod",
                       "alpaqa", "ampl", "scpgen", "qrsqp")
    description = "CasADi nlpsol (Ipopt, fatrop, ...) on compiled functions"
    Options = CasadiOptions
    status_table = IPOPT_STATUS
    suite = {"ipopt": {}, "fatrop": {}}

    def __init__(self, variant: str = "ipopt"):
        super().__init__(variant)
        self._solver: ca.Function | None = None
        self._last: dict[str, np.ndarray] | None = None

    @classmethod
    def unavailable(cls, variant: str) -> str | None:
        if ca.has_nlpsol(variant):
            return None
        return (f"CasADi has no nlpsol plugin {variant!r} on this machine; available here: "
                + ", ".join(cls.available_variants()))

    # ----------------------------------------------------------------- setup
    def prepare(self, transcription: Transcription, opts: CasadiOptions) -> None:
        self.compiled = transcription.compiled if opts.compiled is None else opts.compiled
        try:
            self._solver = self._make(_plugin_options(self.variant, opts, transcription))
        except RuntimeError as exc:
            raise ConfigError(f"{self.name}: cannot set up the solver ({exc})") from None
        self._last = None

    def _make(self, opts: dict[str, Any]) -> ca.Function:
        nlp = self.nlp
        name = f"{self.variant}_{nlp.ocp.identifier}"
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
    def solve_from(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None,
                   clock: SolveClock) -> Solution:
        nlp = self.nlp
        if guess is None:
            guess = nlp.initial_guess(x0)
        w0 = nlp.pack(guess.X, guess.U)
        w0[: nlp.nx] = x0
        args: dict[str, Any] = dict(
            x0=w0, p=nlp.param_vector(x0, p), lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg
        )
        if self.opts.warm_start and self._last is not None:
            args["lam_x0"] = nlp.shift_w(self._last["lam_x"])
            args["lam_g0"] = nlp.shift_lam_g(self._last["lam_g"])
        try:
            res = self._solver(**args)
            stats = self._solver.stats()
        except RuntimeError as exc:  # a plugin that throws instead of reporting
            return Solution(X=guess.X, U=guess.U, status=Status.NUMERICAL_ERROR,
                            extras={"message": str(exc)[:200]})
        elapsed = clock.elapsed()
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
        if ret in self.status_table:
            return self.map_status(ret)
        if stats.get("success", False):
            return Status.SUCCESS
        low = ret.lower()
        if "iter" in low:
            return Status.MAX_ITER
        if "infeas" in low:
            return Status.INFEASIBLE
        return Status.NUMERICAL_ERROR
