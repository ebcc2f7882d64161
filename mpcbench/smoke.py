"""One-step smoke check of solver backends, for ``mpcbench list``, cached on disk.

A backend is *available* when, on the canal 1D ``1S`` problem with a short horizon
(N = :data:`HORIZON`), ``setup`` does not raise and one ``solve`` from the
formulation's initial state returns a :class:`~mpcbench.solution.Solution` (of any
status) without raising. Otherwise it is unavailable, with the reason in one line.

Verdicts are cached in ``smoke.json`` in the compiled-code cache folder
(:func:`mpcbench.codegen.cache_dir`, default ``~/.cache/mpcbench``), keyed by the
backend's name, the versions of :data:`PACKAGES` (mpcbench's among them) and the
package that provides the plugin with its version, so a second
``mpcbench list`` is instant; ``mpcbench list --recheck`` runs the checks again.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from mpcbench import atomic, codegen, registry
from mpcbench.preflight import build_formulation, describe
from mpcbench.setups import set_up, setup_error
from mpcbench.solution import Solution
from mpcbench.transcription import Transcription

#: prediction horizon of the smoke problem
HORIZON = 5
#: the smoke problem: formulation, its options and the scenario
FORMULATION, OPTIONS, SCENARIO = "canal", {"network": "1d", "settings": {"N": HORIZON}}, "1S"
#: packages whose versions key the cached verdicts (with mpcbench's own)
PACKAGES = ("mpcbench", "casadi", "qpsolvers", "osqp", "clarabel")
#: longest reason shown in ``mpcbench list``
MAX_REASON = 240


@dataclass(frozen=True)
class Verdict:
    """The outcome of one backend's smoke check."""

    available: bool
    #: why it is unavailable (one line); empty when available
    reason: str = ""


@dataclass(frozen=True)
class SmokeProblem:
    """What every check solves: the problem's transcription, initial state and parameters."""

    transcription: Transcription
    x0: np.ndarray
    p: np.ndarray | None


def cache_path() -> Path:
    """The verdict cache file, beside the compiled code."""
    return codegen.cache_dir() / "smoke.json"


def _version(package: str) -> str:
    try:
        return version(package)
    except PackageNotFoundError:
        return "none"


def cache_key(name: str) -> str:
    """The cache key of backend ``name``: its name, the versions of :data:`PACKAGES` and
    the distribution and version of the package that provides the plugin."""
    entry = registry.plugins(registry.SOLVERS).get(registry.split_solver_name(name)[0])
    provider = None if entry is None else entry.provider
    return json.dumps([name, {pkg: _version(pkg) for pkg in PACKAGES}, provider],
                      sort_keys=True)


@cache
def smoke_problem() -> SmokeProblem:
    """The canal 1D ``1S`` problem with N = :data:`HORIZON`, at its initial state."""
    problem = build_formulation(FORMULATION, OPTIONS).build(SCENARIO)
    problem.plant.reset(np.random.default_rng(0))
    x0 = problem.estimator.reset(problem.plant)
    return SmokeProblem(Transcription(problem.ocp), np.asarray(x0, dtype=float),
                        problem.ocp.p_default)


def check(name: str) -> Verdict:
    """Set up backend ``name`` on the smoke problem and solve it once."""
    where = f"the canal 1D {SCENARIO} problem (N = {HORIZON})"
    smoke = smoke_problem()
    try:
        solver = set_up(name, {}, smoke.transcription)
    except Exception as exc:  # noqa: BLE001 - any failure of a plugin becomes one line
        return Verdict(False, f"set-up fails on {where}: {setup_error(exc)}")
    try:
        solution = solver.solve(smoke.x0, smoke.p, None)
    except Exception as exc:  # noqa: BLE001 - any failure of a plugin becomes one line
        return Verdict(False, f"solve raises on {where}: {setup_error(exc)}")
    if not isinstance(solution, Solution):
        return Verdict(False, f"solve on {where} returned {type(solution).__name__}, "
                       "not a Solution")
    return Verdict(True)


def _load() -> dict[str, Any]:
    try:
        data = json.loads(cache_path().read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}  # no cache yet, or a damaged one: check again
    return data if isinstance(data, dict) else {}


def _save(found: dict[str, Verdict]) -> None:
    """Merge ``found`` into the cache file; a cache that cannot be written is not an error."""
    data = _load() | {cache_key(name): asdict(v) for name, v in found.items()}
    with contextlib.suppress(OSError):
        atomic.write_text(cache_path(), json.dumps(data, indent=1, sort_keys=True))


def verdicts(names: list[str], recheck: bool = False,
             notify: Callable[[str], None] | None = None) -> dict[str, Verdict]:
    """The smoke verdict of every backend in ``names``, from the cache where it has one.

    ``recheck`` ignores the cache. ``notify`` gets one line before checks are run.
    """
    cached = {} if recheck else _load()
    out: dict[str, Verdict] = {}
    for name in names:
        entry = cached.get(cache_key(name))
        if isinstance(entry, dict) and isinstance(entry.get("available"), bool):
            out[name] = Verdict(entry["available"], str(entry.get("reason", "")))
    todo = [name for name in names if name not in out]
    if not todo:
        return out
    if notify is not None:
        notify(f"mpcbench: smoke-checking {len(todo)} solver backend(s), one step each; "
               "the verdicts are cached (--recheck to check again) ...")
    try:
        smoke_problem()
    except Exception as exc:  # noqa: BLE001 - not the backends' fault: not cached
        reason = f"not checked: the smoke problem cannot be built ({describe(exc)})"
        return out | dict.fromkeys(todo, Verdict(False, reason))
    found = {name: check(name) for name in todo}
    _save(found)
    return out | found


def solver_rows(recheck: bool = False, notify: Callable[[str], None] | None = None
                ) -> list[tuple[str, bool, str]]:
    """``(name, available, note)`` for every listed solver variant, smoke-checked."""
    rows = registry.solver_names()
    found = verdicts([name for name, ok, _ in rows if ok], recheck=recheck, notify=notify)
    out = []
    for name, ok, note in rows:
        if ok and not found[name].available:
            reason = found[name].reason
            ok, note = False, (reason if len(reason) <= MAX_REASON
                               else reason[:MAX_REASON - 1] + "…")
        out.append((name, ok, note))
    return out
