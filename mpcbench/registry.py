"""Plugin discovery through entry points.

Formulations register under ``mpcbench.formulations`` (a class taking keyword
options, with ``build(scenario) -> Problem``); solver backends under
``mpcbench.solvers`` (a class taking the variant name, e.g. ``"ipopt"`` for
``casadi:ipopt``). A third-party package adds its own entry points; nothing in
mpcbench changes. A plugin that fails to import is reported with its error and
the others keep working. A plugin class with ``listed = False`` (e.g. the
fault-injection backend for tests) works as usual but is left out of
``mpcbench list``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import Any

from mpcbench.errors import SolverUnavailableError, UnknownPluginError

FORMULATIONS = "mpcbench.formulations"
SOLVERS = "mpcbench.solvers"


@dataclass(frozen=True)
class PluginEntry:
    name: str
    target: str
    obj: Any = None
    error: str | None = None
    #: ``"<distribution> <version>"`` of the package that provides the plugin, if known
    provider: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def is_listed(entry: PluginEntry) -> bool:
    """Whether ``mpcbench list`` shows the plugin (a broken one always: its error is news)."""
    return not entry.ok or getattr(entry.obj, "listed", True) is not False


@cache
def plugins(group: str) -> dict[str, PluginEntry]:
    """Every plugin of ``group``, loaded; a broken one carries its import error."""
    out: dict[str, PluginEntry] = {}
    for ep in entry_points(group=group):
        dist = getattr(ep, "dist", None)
        provider = None if dist is None else f"{dist.metadata['Name']} {dist.version}"
        try:
            out[ep.name] = PluginEntry(ep.name, ep.value, ep.load(), provider=provider)
        except Exception as exc:  # noqa: BLE001 - any import failure is reported, not raised
            out[ep.name] = PluginEntry(ep.name, ep.value, error=f"{type(exc).__name__}: {exc}",
                                       provider=provider)
    return out


def _get(group: str, name: str, kind: str) -> Any:
    table = plugins(group)
    if name not in table:
        raise UnknownPluginError(
            f"unknown {kind} {name!r}; installed: {', '.join(sorted(table)) or 'none'} "
            "(see `mpcbench list`)"
        )
    entry = table[name]
    if not entry.ok:
        raise SolverUnavailableError(f"{kind} plugin {name!r} failed to load: {entry.error}")
    return entry.obj


def formulation(name: str, **options: Any) -> Any:
    """An instance of formulation ``name`` with its options (e.g. ``network="2d"``)."""
    return _get(FORMULATIONS, name, "formulation")(**options)


def split_solver_name(name: str) -> tuple[str, str | None]:
    family, _, variant = name.partition(":")
    return family, (variant or None)


def solver(name: str) -> Any:
    """A fresh solver backend for ``family:variant`` (e.g. ``casadi:ipopt``)."""
    family, variant = split_solver_name(name)
    cls = _get(SOLVERS, family, "solver")
    variants = list(getattr(cls, "variants", ()))
    if variant is None:
        variant = variants[0] if variants else None
    elif variants and variant not in variants:
        raise UnknownPluginError(
            f"unknown solver {name!r}; {family} offers: "
            + ", ".join(f"{family}:{v}" for v in variants)
        )
    return cls(variant) if variant is not None else cls()


def solver_names() -> list[tuple[str, bool, str]]:
    """``(name, available here, note)`` for every solver variant of every listed backend.

    "Available" here means importable with its packages present; ``mpcbench list``
    adds a one-step smoke check (:mod:`mpcbench.smoke`).
    """
    rows = []
    for family, entry in sorted(plugins(SOLVERS).items()):
        if not is_listed(entry):
            continue
        if not entry.ok:
            rows.append((family, False, entry.error or ""))
            continue
        cls = entry.obj
        variants = list(getattr(cls, "variants", ())) or [None]
        probe = getattr(cls, "available_variants", None)
        available = set(probe()) if probe is not None else set(variants)
        for v in variants:
            name = family if v is None else f"{family}:{v}"
            ok = v in available
            rows.append((name, ok, getattr(cls, "description", "") if ok else
                         "not available on this machine"))
    return rows
