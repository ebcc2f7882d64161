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


class UnknownVariantError(UnknownPluginError, ConfigError):
    """A solver variant its backend does not offer (a name error and a bad option alike)."""


class SolverUnavailableError(MpcbenchError, RuntimeError):
    """A solver backend exists but cannot run on this machine (missing package)."""


def validation_message(exc, source: str, fields: list[str] | None = None) -> str:
    """One line from a pydantic ``ValidationError``: where, the first problem, how many.

    ``fields`` lists the allowed top-level fields, named when an unknown one is given.
    Control characters in field names are escaped so the message stays on one line.
    """
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
    loc = loc.encode("unicode_escape").decode("ascii")
    msg = err["msg"]
    if err["type"] == "value_error" and "error" in err.get("ctx", {}):
        msg = str(err["ctx"]["error"])  # our own validators' message, without a prefix
    if err["type"] == "extra_forbidden":
        msg = "unknown field"
        if fields and len(err["loc"]) == 1:
            msg += f"; allowed fields: {', '.join(fields)}"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return one_line(f"{source}: field '{loc}': {msg}{more}")


def one_line(text: str) -> str:
    """``text`` with its line breaks (and the indentation after them) folded into spaces."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())
