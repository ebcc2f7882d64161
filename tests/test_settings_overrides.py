"""Strict overrides of a family's settings dataclass (mpcbench.settings)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from mpcbench.errors import ConfigError
from mpcbench.settings import with_strict_overrides


@dataclass(frozen=True)
class Example:
    gain: float = 1.0
    steps: int = 3
    name: str = "a"
    on: bool = True
    limits: tuple[float, ...] = (1.0, 2.0)


def test_lists_become_tuples_checked_item_by_item():
    out = with_strict_overrides(Example(), {"limits": [3, 4.5, 6]}, "ex")
    assert out.limits == (3.0, 4.5, 6.0) and all(isinstance(v, float) for v in out.limits)
    assert with_strict_overrides(Example(), {"limits": (7.0,)}, "ex").limits == (7.0,)


@pytest.mark.parametrize(("value", "message"), [
    (3.0, "must be a list of values"),
    ("1, 2", "must be a list of values"),
    ({"a": 1}, "must be a list of values"),
    ([], "non-empty list"),
    ([1.0, "x"], r"'limits\[1\]' must be a number"),
    ([1.0, math.inf], r"'limits\[1\]' must be finite"),
    ([True], r"'limits\[0\]' must be a number"),
])
def test_bad_lists_are_one_line_errors_naming_the_item(value, message):
    with pytest.raises(ConfigError, match=message):
        with_strict_overrides(Example(), {"limits": value}, "ex")


@pytest.mark.parametrize(("name", "value", "message"), [
    ("gain", "big", "must be a number"), ("gain", math.nan, "must be finite"),
    ("steps", 2.5, "must be an integer"), ("name", 3, "must be a string"),
    ("on", 1, "must be true or false"), ("nosuch", 1, "unknown ex setting"),
])
def test_scalars_keep_their_strict_types(name, value, message):
    with pytest.raises(ConfigError, match=message):
        with_strict_overrides(Example(), {name: value}, "ex")
