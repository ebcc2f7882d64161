"""Fault-injection backends, for testing a study set-up against misbehaving solvers.

``fault:hang`` never returns (sleeps ``options["seconds"]``, default an hour, in
Python: a time limit's alarm stops it), ``fault:stuck`` does the same as native code
that never returns to Python would (signals blocked while it sleeps: only killing
its process stops it; never call it outside a supervised worker),
``fault:raise`` raises from ``solve`` (a buggy backend), ``fault:nan`` returns a NaN
plan that claims success, ``fault:fail`` returns a failed status with a zero plan,
``fault:die`` ends its process at once (a crashed worker; never call it outside a
supervised worker).

``options["once"]``, a file path: misbehave only while that file does not exist
(the first misbehaviour creates it), then act like ``fault:fail``: a fault that a
retry gets past.

Not an entry point: the test suite registers it (``tests/conftest.py`` sets
:data:`mpcbench.registry.PLUGINS_ENV`, so worker processes and CLI subprocesses
see it too); a script can call ``registry.register("fault", FaultSolver)``.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from mpcbench.backend import Backend, SolveClock
from mpcbench.options import BackendOptions
from mpcbench.solution import Solution, Status


class FaultOptions(BackendOptions):
    seconds: float = Field(3600.0, ge=0)
    """How long ``fault:hang`` sleeps in each solve."""
    once: str | None = None
    """A file path: misbehave only while it does not exist (the first misbehaviour
    creates it), then act like ``fault:fail``."""


class FaultSolver(Backend):
    family = "fault"
    variants = ("hang", "stuck", "raise", "nan", "fail", "die")
    #: what ``stuck`` keeps from reaching Python while it sleeps
    BLOCKED = (signal.SIGALRM, signal.SIGINT, signal.SIGTERM)
    description = "fault injection (hangs, raises, NaN plans, failures) for testing"
    #: usable in studies, but not shown by ``mpcbench list``
    listed = False
    #: misbehaves on purpose: not held to the backend contract
    contract = False
    Options = FaultOptions

    def prepare(self, transcription: Any, opts: FaultOptions) -> None:
        self.once = None if opts.once is None else Path(opts.once)

    def solve_from(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None,
                   clock: SolveClock) -> Solution:
        N, nx, nu = self.nlp.N, self.nlp.nx, self.nlp.nu
        variant = self.variant
        if self.once is not None:
            if self.once.exists():
                variant = "fail"
            else:
                self.once.touch()
        if variant == "hang":
            time.sleep(self.opts.seconds)
        if variant == "stuck":
            before = signal.pthread_sigmask(signal.SIG_BLOCK, self.BLOCKED)
            try:
                time.sleep(self.opts.seconds)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, before)
        if variant == "raise":
            raise RuntimeError("injected backend bug")
        if variant == "die":
            os._exit(70)
        if variant == "nan":
            return Solution(X=np.full((N + 1, nx), np.nan), U=np.full((N, nu), np.nan),
                            status=Status.SUCCESS, solve_time=0.0)
        return Solution(X=np.tile(x0, (N + 1, 1)), U=np.zeros((N, nu)),
                        status=Status.NUMERICAL_ERROR, solve_time=0.0)
