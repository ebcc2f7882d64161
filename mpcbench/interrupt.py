"""Ctrl-C that survives native solvers.

CasADi's Ipopt interface notices a pending Ctrl-C itself, swallows the
``KeyboardInterrupt`` and reports a failed solve (``NonIpopt_Exception_Thrown``), so
a study would run on. :func:`install` records every SIGINT in a flag as well;
backends call :func:`check` after native code returns, which raises
``KeyboardInterrupt`` again if one was swallowed.
"""

from __future__ import annotations

import signal
import threading

_requested = threading.Event()


def _handler(signum, frame):  # noqa: ARG001 - signal handler signature
    _requested.set()
    raise KeyboardInterrupt


def install() -> None:
    """Record SIGINT (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is threading.main_thread():
        _requested.clear()
        signal.signal(signal.SIGINT, _handler)


def requested() -> bool:
    return _requested.is_set()


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a Ctrl-C arrived (and was swallowed) meanwhile."""
    if _requested.is_set():
        raise KeyboardInterrupt
