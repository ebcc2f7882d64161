"""Ctrl-C and SIGTERM that survive native solvers.

CasADi's Ipopt interface notices a pending Ctrl-C itself, swallows the
``KeyboardInterrupt`` and reports a failed solve (``NonIpopt_Exception_Thrown``), so
a study would run on. :func:`install` records every SIGINT and SIGTERM in a flag as
well; backends call :func:`check` after native code returns, which raises
``KeyboardInterrupt`` again if one was swallowed. SIGTERM (``kill``, a CI timeout,
a batch scheduler) is handled exactly like Ctrl-C; :func:`last_signal` tells the
two apart, for the exit code.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

_requested = threading.Event()
_last: list[int] = []

#: the signals handled like Ctrl-C
SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _handler(signum, frame):  # noqa: ARG001 - signal handler signature
    _last[:] = [signum]
    _requested.set()
    raise KeyboardInterrupt


def install() -> Callable[[], None]:
    """Record SIGINT and SIGTERM (main thread only; elsewhere a no-op).

    Returns a function that puts the previous handlers back (for callers that run
    mpcbench inside a longer-lived process, such as a test session).
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    _requested.clear()
    _last.clear()
    previous = {sig: signal.signal(sig, _handler) for sig in SIGNALS}

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return restore


def requested() -> bool:
    return _requested.is_set()


def last_signal() -> int | None:
    """The signal number of the latest interruption, if one came."""
    return _last[0] if _last else None


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a Ctrl-C or SIGTERM arrived (and was swallowed)."""
    if _requested.is_set():
        raise KeyboardInterrupt
