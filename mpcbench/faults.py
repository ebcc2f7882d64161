"""Fault-injection backends, for testing a study set-up against misbehaving solvers.

``fault:hang`` never returns (sleeps ``options["seconds"]``, default an hour, in
Python: a time limit's alarm stops it), ``fault:stuck`` does the same as native code
that never returns to Python would (signals blocked while it sleeps: only killing
its process stops it; never use it outside a supervised worker),
``fault:raise`` raises from ``solve`` (a buggy backend), ``fault:nan`` returns a NaN
plan that claims success, ``fault:fail`` returns a failed status with a zero plan,
``fault:die`` ends its process at once (a crashed worker; never use it serially).

``options["once"]``, a file path: misbehave only while that file does not exist
(the first misbehaviour creates it), then act like ``fault:fail``: a fault that a
retry gets past.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpcbench.solution import Solution, Status


class FaultSolver:
    family = "fault"
    variants = ("hang", "stuck", "raise", "nan", "fail", "die")
    #: what ``stuck`` keeps from reaching Python while it sleeps
    BLOCKED = (signal.SIGALRM, signal.SIGINT, signal.SIGTERM)
    description = "fault injection (hangs, raises, NaN plans, failures) for testing"
    #: usable in studies, but not shown by ``mpcbench list``
    listed = False

    def __init__(self, variant: str = "fail"):
        self.variant = variant
        self.name = f"fault:{variant}"

    @classmethod
    def available_variants(cls) -> list[str]:
        return list(cls.variants)

    def setup(self, transcription: Any, options: dict[str, Any] | None = None) -> None:
        self.nlp = transcription
        self.seconds = float((options or {}).get("seconds", 3600.0))
        once = (options or {}).get("once")
        self.once = None if once is None else Path(once)

    def reset(self) -> None:
        pass

    def solve(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None) -> Solution:
        N, nx, nu = self.nlp.N, self.nlp.nx, self.nlp.nu
        variant = self.variant
        if self.once is not None:
            if self.once.exists():
                variant = "fail"
            else:
                self.once.touch()
        if variant == "hang":
            time.sleep(self.seconds)
        if variant == "stuck":
            before = signal.pthread_sigmask(signal.SIG_BLOCK, self.BLOCKED)
            try:
                time.sleep(self.seconds)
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
