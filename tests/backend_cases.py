"""Backend lists of the cross-backend tests, generated from the registry (never by hand).

Each backend's declared ``suite`` entries run by default; every other available variant
of it is marked ``slow`` (:func:`mpcbench.registry.solver_variants`).
"""

from __future__ import annotations

from typing import Any

import pytest

from mpcbench import registry
from mpcbench.errors import MpcbenchError


def _params(select: Any = None) -> list[Any]:
    rows = registry.solver_variants(select)
    return [pytest.param(name, opts, id=name, marks=() if in_suite else pytest.mark.slow)
            for name, opts, in_suite in sorted(rows, key=lambda row: not row[2])]


def suite_params() -> list[Any]:
    """``(name, options)`` params of the listed backends (what ``mpcbench bench`` runs)."""
    return _params()


def contract_params() -> list[Any]:
    """``(name, options)`` params of every backend held to the contract (class attribute
    ``contract``, listed or not: a backend a test registers joins in; fault injection
    does not)."""
    return _params(lambda cls: getattr(cls, "contract", True) is not False)


def set_up(name: str, options: dict[str, Any], transcription: Any) -> Any:
    """Backend ``name`` set up on ``transcription``; a variant outside the declared suites
    that cannot be set up here is skipped (``mpcbench list`` calls it unavailable)."""
    solver = registry.solver(name)
    try:
        solver.setup(transcription, dict(options))
    except MpcbenchError as exc:
        if name in {n for n, _, in_suite in registry.solver_variants(lambda c: True) if in_suite}:
            raise
        pytest.skip(f"{name} cannot be set up here: {exc}")
    return solver
