"""mpcbench's own small exception hierarchy.

Every error meant for a user derives from :class:`MpcbenchError`; the CLI prints
its message on one line and exits with code 2 instead of showing a traceback.
"""

from __future__ import annotations


class MpcbenchError(Exception):
    """Base of every error mpcbench raises on purpose."""


class ConfigError(MpcbenchError, ValueError):
    """A study file, network file or option is malformed; the message names the field."""


class FormulationError(MpcbenchError, ValueError):
    """A formulation or scenario cannot be built as asked."""


class UnknownPluginError(MpcbenchError, KeyError):
    """A formulation, scenario or solver name that nothing provides."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class SolverUnavailableError(MpcbenchError, RuntimeError):
    """A solver backend exists but cannot run on this machine (missing package)."""
