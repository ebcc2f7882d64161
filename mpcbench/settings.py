"""Strict overrides of a formulation's frozen settings dataclass.

A study's ``settings = {...}`` table is applied to a family's defaults by
:func:`with_strict_overrides`: unknown names, wrong types (a bool or a string
where a number belongs, a fraction where an integer belongs, a scalar where a list of
values belongs) and non-finite numbers are refused with one line naming the setting
and what it accepts. Ranges are the dataclass's own business (its ``__post_init__``).
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Any, TypeVar

from mpcbench.errors import ConfigError

T = TypeVar("T")


def strict_value(family: str, name: str, value: Any, current: Any) -> Any:
    """``value`` checked against the type of the default ``current``; a :class:`ConfigError`."""
    where = f"{family} setting {name!r}"
    if isinstance(current, tuple):  # one value per output, say: each as its default's
        if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__iter__"):
            raise ConfigError(f"{where} must be a list of values, got {value!r}")
        items = list(value)
        if not items:
            raise ConfigError(f"{where} must be a non-empty list, got {value!r}")
        like = current[0] if current else 0.0
        return tuple(strict_value(family, f"{name}[{i}]", v, like)
                     for i, v in enumerate(items))
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    if isinstance(current, int):
        if not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if not math.isfinite(value):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    return float(value)


def with_strict_overrides(settings: T, overrides: dict[str, Any] | None, family: str) -> T:
    """A copy of the dataclass ``settings`` with ``overrides`` applied, strictly typed."""
    if not overrides:
        return settings
    if not isinstance(overrides, dict):
        raise ConfigError(f"{family} settings must be a table of name = value, got "
                          f"{overrides!r}")
    known = {f.name for f in fields(settings)}  # type: ignore[arg-type]
    unknown = sorted(str(k) for k in set(overrides) - known)
    if unknown:
        raise ConfigError(f"unknown {family} setting(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(known))}")
    cast = {k: strict_value(family, k, v, getattr(settings, k)) for k, v in overrides.items()}
    return replace(settings, **cast)  # type: ignore[type-var]
