"""Backend options, declared once: a pydantic model per backend, a docstring per field.

Every backend describes its options as a subclass of :class:`BackendOptions` (strict
pydantic: no lax casts, unknown names refused), one field per option with its type,
its range (``Field(gt=0)``, ``Literal[...]``) and a docstring under it. The
cross-backend concepts are declared here, once, as small models a backend's options
inherit when it can honour them:

* :class:`TimeLimit` — ``time_limit``, seconds per solve;
* :class:`WarmStart` — ``warm_start``, start from the previous solve's multipliers;
* :class:`Tolerance` — ``tol``, the backend's convergence tolerance;
* :class:`Verbose` — ``verbose``, let the solver print its log.

Each backend maps them onto its native settings in one place (e.g. Ipopt's
``max_wall_time``). :func:`parse_options` validates a dict from a study file or a
test; every problem is one line of one shape::

    <backend>: option '<name>': <what is wrong>; <what is valid>

:func:`describe` gives the rows ``mpcbench list --options SOLVER`` prints.
"""

from __future__ import annotations

import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, TypeVar, get_args, get_origin

import annotated_types
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from mpcbench.errors import ConfigError, one_line

#: words a study file may use for "no value" in an option that takes none
NONE_WORDS = ("none",)


class OptionError(ValueError):
    """Raised by a model's own check: ``option`` is wrong in the way ``text`` says."""

    def __init__(self, option: str, text: str, valid: str = ""):
        super().__init__(text)
        self.option, self.text, self.valid = option, text, valid


def _none_word(value: Any) -> Any:
    return None if isinstance(value, str) and value.lower() in NONE_WORDS else value


def _as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


#: an optional option: ``None``, or the word ``"none"`` in a study file
NoneWord = BeforeValidator(_none_word)
#: a tuple option, given as a TOML or JSON list
FromList = BeforeValidator(_as_tuple)


class BackendOptions(BaseModel):
    """Base of every backend's options: strict types, unknown names refused, frozen."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True,
                              use_attribute_docstrings=True, allow_inf_nan=False)


class TimeLimit(BackendOptions):
    time_limit: Annotated[float | None, NoneWord] = Field(None, gt=0)
    """Seconds per solve; the solve stops with status ``time_limit`` (or ``acceptable``)
    when it runs out. ``none``: no limit."""


class WarmStart(BackendOptions):
    warm_start: bool = True
    """Start each solve from the previous solve's multipliers (shifted one interval),
    besides the closed loop's shifted plan."""


class Tolerance(BackendOptions):
    tol: float = Field(1e-6, gt=0)
    """Convergence tolerance of the solve (the backend's own measure; see its docs)."""


class Verbose(BackendOptions):
    verbose: bool = False
    """Let the solver print its iteration log."""


Options = TypeVar("Options", bound=BackendOptions)


def parse_options(model: type[Options], options: Mapping[str, Any] | None,
                  backend: str) -> Options:
    """``options`` validated as ``model``; any problem is a one-line :class:`ConfigError`."""
    options = dict(options or {})
    unknown = sorted(set(options) - set(model.model_fields), key=str)
    if unknown and model.model_config.get("extra") == "forbid":
        raise option_error(backend, str(unknown[0]), "unknown option",
                           "valid options: " + ", ".join(model.model_fields))
    try:
        return model(**options)
    except ValidationError as exc:
        err = exc.errors()[0]
        cause = err.get("ctx", {}).get("error")
        if isinstance(cause, OptionError):
            raise option_error(backend, cause.option, cause.text, cause.valid) from None
        name = str(err["loc"][0]) if err["loc"] else "?"
        field = model.model_fields.get(name)
        valid = f"expected {domain(field)}" if field is not None else err["msg"]
        raise option_error(backend, name, f"got {err.get('input')!r}", valid) from None


def option_error(backend: str, option: str, problem: str, valid: str = "") -> ConfigError:
    """The one error shape of every option problem (see the module docstring)."""
    return ConfigError(one_line(f"{backend}: option {option!r}: {problem}"
                                + (f"; {valid}" if valid else "")))


# ------------------------------------------------------------ documentation
_BOUNDS = ((annotated_types.Gt, "gt", ">"), (annotated_types.Ge, "ge", ">="),
           (annotated_types.Lt, "lt", "<"), (annotated_types.Le, "le", "<="))


def _kind(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Annotated:
        return _kind(get_args(tp)[0])
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        parts = [a for a in get_args(tp) if a is not type(None)]
        text = " or ".join(_kind(a) for a in parts)
        return text + " or none" if len(parts) < len(get_args(tp)) else text
    if origin is tuple:
        return f"a list of {_kind(get_args(tp)[0])}s" if get_args(tp) else "a list"
    if origin is dict or tp is dict:
        return "a table"
    return {bool: "true or false", int: "an integer", float: "a number",
            str: "a string"}.get(tp, getattr(tp, "__name__", str(tp)))


def domain(field: Any) -> str:
    """What a field accepts, in words: ``"a number > 0 or none"``, ``"one of 'a', 'b'"``."""
    kind = _kind(field.annotation)
    bounds = [f"{sign} {getattr(m, attr)}" for m in field.metadata
              for cls, attr, sign in _BOUNDS if isinstance(m, cls)]
    if not bounds:
        return kind
    head, optional, tail = kind.partition(" or none")
    return f"{head} {' and '.join(bounds)}{optional}{tail}"


@dataclass(frozen=True)
class OptionDoc:
    """One row of ``mpcbench list --options``."""

    name: str
    domain: str
    default: Any
    doc: str


def describe(model: type[BackendOptions], defaults: Mapping[str, Any] | None = None
             ) -> list[OptionDoc]:
    """Every option of ``model``: name, accepted values, default (``defaults`` first), doc."""
    defaults = dict(defaults or {})
    rows = []
    for name, field in model.model_fields.items():
        default = defaults.get(name, field.get_default(call_default_factory=True))
        rows.append(OptionDoc(name, domain(field), default,
                              one_line(field.description or "")))
    return rows
