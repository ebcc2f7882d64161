"""Hard time limits inside the process that runs a closed loop.

Every solve of a run is called through :meth:`Deadlines.call`, which arms a one-shot
``SIGALRM`` for the earlier of the solve's deadline (``solve_time_limit``) and the
run's (``run_time_limit``). When it rings, :class:`SolveTimeout` is raised in the
solve: Python-level code (an SQP loop, a QP interface, a CasADi call that checks
for interrupts) stops at once, whatever the backend does with limits, and the loop
counts the step as abandoned. Code that never returns to Python (a native library
stuck in a loop) cannot be stopped from inside; for that, each deadline is also
written to ``slots`` (shared memory, ``time.monotonic`` seconds) where the process
that supervises the worker reads it, and kills the worker once a deadline has
passed by more than a grace margin (:mod:`mpcbench.pool`).

The cost per step is two ``setitimer`` calls and two stores into a shared array,
and nothing at all without limits. The alarm needs the main thread of its process
(workers run their closed loop there); elsewhere only the supervisor's kill and the
relabelling of a late plan after it returns apply.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable, MutableSequence
from typing import Any

#: indices into the shared slots: the deadline of the solve in progress, of the run
SOLVE, RUN = 0, 1
INF = math.inf


class SolveTimeout(BaseException):
    """Raised inside a solve that outlived its deadline.

    A ``BaseException``, like ``KeyboardInterrupt``, so that a backend's
    ``except Exception`` does not mistake it for a failure of its own and go on.
    """


def new_slots() -> list[float]:
    """Slots for a loop that nobody supervises (every deadline still applies inside)."""
    return [INF, INF]


class Deadlines:
    """The time limits of one closed-loop run, as a context manager around the loop.

    ``solve_limit`` and ``run_limit`` are seconds (``None``: no limit). ``slots``,
    two floats (:data:`SOLVE`, :data:`RUN`), receive the absolute deadlines for a
    supervising process; they hold ``inf`` when nothing is due.
    """

    def __init__(self, solve_limit: float | None, run_limit: float | None,
                 slots: MutableSequence[float] | None = None):
        self.solve_limit, self.run_limit = solve_limit, run_limit
        self.slots = new_slots() if slots is None else slots
        self.run_deadline = INF
        self.fired = False
        self._armed = False
        self._alarm = (hasattr(signal, "setitimer")
                       and threading.current_thread() is threading.main_thread())
        self._previous: Any = None

    def __enter__(self) -> Deadlines:
        if self.run_limit is not None:
            self.run_deadline = time.monotonic() + self.run_limit
        self.slots[SOLVE], self.slots[RUN] = INF, self.run_deadline
        limited = self.solve_limit is not None or self.run_limit is not None
        self._alarm = self._alarm and limited
        if self._alarm:
            self._previous = signal.signal(signal.SIGALRM, self._ring)
        return self

    def __exit__(self, *exc: object) -> None:
        self._disarm()
        if self._alarm:
            signal.signal(signal.SIGALRM, self._previous)
        self.slots[SOLVE] = self.slots[RUN] = INF

    def run_over(self) -> bool:
        """Whether the run's deadline has passed."""
        return time.monotonic() > self.run_deadline

    def call(self, fn: Callable[..., Any], *args: Any) -> tuple[Any, bool]:
        """``(fn(*args), cut)``: ``cut`` when the deadline rang during the call.

        The result is then ``None`` if the call was interrupted, or what it returned
        all the same if it caught :class:`SolveTimeout` itself.
        """
        now = time.monotonic()
        deadline = self.run_deadline
        if self.solve_limit is not None:
            deadline = min(deadline, now + self.solve_limit)
        if deadline == INF:
            return fn(*args), False
        self.slots[SOLVE] = deadline
        self.fired = False
        result = None
        try:
            try:
                if self._alarm:
                    self._armed = True
                    signal.setitimer(signal.ITIMER_REAL, max(deadline - now, 1e-6))
                result = fn(*args)
            finally:
                self._disarm()
        except SolveTimeout:
            result = None
        self._armed = False
        self.slots[SOLVE] = INF
        return result, self.fired

    def _ring(self, signum: int, frame: Any) -> None:  # noqa: ARG002 - handler signature
        if self._armed:  # at most once per call, and never after the call has ended
            self._armed = False
            self.fired = True
            raise SolveTimeout

    def _disarm(self) -> None:
        self._armed = False
        if self._alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
