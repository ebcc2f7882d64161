"""Every shipped formulation computes, bit for bit, the numbers stored in tests/data.

``tests/data/formulation_reference.npz`` holds the OCP expressions at random points,
three plant and estimator steps and short closed-loop traces of each formulation as
``tests/data/make_formulation_reference.py`` made them (its docstring says how and
when to regenerate). A change of how the formulations are put together must leave
all of them exactly as they are. The traces run an iterative QP solver whose last bits
depend on the library versions and the CPU: they are compared where the stored
environment is this one, and skipped, saying what differs, elsewhere.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"


def _maker():
    spec = importlib.util.spec_from_file_location(
        "make_formulation_reference", DATA / "make_formulation_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MAKER = _maker()


@pytest.fixture(scope="module")
def stored():
    with np.load(DATA / "formulation_reference.npz") as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def rebuilt():
    return MAKER.reference()


def _case(key: str) -> str | None:
    return key.split("/")[0] if "/" in key else None


def _is_trace(key: str) -> bool:
    return key.split("/")[-1].startswith("trace")


def test_the_reference_covers_every_case_and_trace(stored):
    cases = {_case(k) for k in stored} - {None}
    assert cases == set(MAKER.CASES)
    assert {k.split("/")[0] for k in stored if k.endswith("/trace")} == set(MAKER.TRACED)
    for case in MAKER.TRACED:  # a trace that stopped early or failed would prove little
        assert stored[f"{case}/trace"].shape[0] == MAKER.STEPS
        assert set(stored[f"{case}/trace_status"]) == {"success"}


def _stored_columns(case: str, stored: dict, rebuilt: dict) -> np.ndarray:
    """The rebuilt trace restricted to the stored trace's columns, in their order: a trace
    may gain columns (a new recorded quantity), the stored ones must stay as they are."""
    names = list(rebuilt[f"{case}/trace_columns"])
    missing = [c for c in stored[f"{case}/trace_columns"] if c not in names]
    assert not missing, f"{case}: the trace lost the columns {missing}"
    return rebuilt[f"{case}/trace"][:, [names.index(c) for c in stored[f"{case}/trace_columns"]]]


def _compare(keys: list[str], case: str, stored: dict, rebuilt: dict) -> None:
    for key in keys:
        want, got = stored[key], rebuilt[key]
        if key == f"{case}/trace_columns":
            continue  # compared through the values below
        if key == f"{case}/trace":
            got = _stored_columns(case, stored, rebuilt)
        assert want.shape == got.shape, key
        if want.dtype.kind in "US":
            assert np.array_equal(want, got), key
        else:
            assert np.array_equal(want, got, equal_nan=True), (
                f"{key}: max |difference| {np.nanmax(np.abs(want - got)):.3g}")


@pytest.mark.parametrize("case", list(MAKER.CASES))
def test_numbers_are_bit_identical_to_the_reference(case, stored, rebuilt):
    keys = sorted(k for k in stored if _case(k) == case)
    assert keys == sorted(k for k in rebuilt if _case(k) == case)
    _compare([k for k in keys if not _is_trace(k)], case, stored, rebuilt)


def _environment_difference(stored: dict) -> str:
    """What differs between the stored traces' environment and this one ('' if nothing)."""
    if "environment" not in stored:
        return "the reference does not say which environment made its traces"
    want, got = json.loads(str(stored["environment"])), json.loads(MAKER.environment())
    return "; ".join(f"{key}: stored {want.get(key)}, here {got.get(key)}"
                     for key in sorted(set(want) | set(got)) if want.get(key) != got.get(key))


@pytest.mark.parametrize("case", list(MAKER.TRACED))
def test_traces_are_bit_identical_to_the_reference(case, stored, rebuilt):
    difference = _environment_difference(stored)
    if difference:
        pytest.skip(f"the stored traces come from another numerical environment ({difference}):"
                    " regenerate them as tests/data/make_formulation_reference.py says, from a"
                    " commit whose traces are known good")
    keys = sorted(k for k in stored if _case(k) == case and _is_trace(k))
    assert keys, f"{case}: no stored trace"
    _compare(keys, case, stored, rebuilt)


def test_the_environment_difference_names_what_changed(stored):
    here = json.loads(MAKER.environment())
    other = dict(here, libraries={**here["libraries"], "osqp": "0.0-not-this"})
    assert _environment_difference({"environment": json.dumps(other)}) == (
        f"libraries: stored {other['libraries']}, here {here['libraries']}")
    assert _environment_difference({"environment": MAKER.environment()}) == ""
    assert "does not say" in _environment_difference({})
