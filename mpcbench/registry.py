"""Plugin discovery through entry points.

Formulations register under ``mpcbench.formulations`` (a class taking keyword
options, with ``build(scenario) -> Problem``); solver backends under
``mpcbench.solvers`` (a class taking the variant name, e.g. ``"ipopt"`` for
``casadi:ipopt``). A third-party package adds its own entry points; nothing in
mpcbench changes. A plugin that fails to import is reported with its error and
the others keep working. A plugin class with ``listed = False`` works as usual but
is left out of ``mpcbench list``.

Plugins can also be registered without packaging them: :func:`register` adds one to
this process (a backend defined in a test), and the environment variable
:data:`PLUGINS_ENV` names ``group:name=module:attribute`` entries (separated by
``;``, group ``solvers`` or ``formulations``) that every process loads — the CLI, the
process-pool workers (spawned with the parent's environment) and subprocesses alike.
The test suite registers its fault-injection backend (:mod:`mpcbench.faults`) so.
"""

from __future__ import annotations

import importlib
import os
import textwrap
from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import Any

from mpcbench.backend import capabilities_of, check_variant, refusal
from mpcbench.errors import (
    ConfigError,
    MpcbenchError,
    SolverUnavailableError,
    UnknownPluginError,
)
from mpcbench.ocp import OCP
from mpcbench.options import BackendOptions, describe

FORMULATIONS = "mpcbench.formulations"
SOLVERS = "mpcbench.solvers"
#: environment variable of plugins every process loads (see the module docstring)
PLUGINS_ENV = "MPCBENCH_PLUGINS"
_GROUPS = {"solvers": SOLVERS, "formulations": FORMULATIONS}
#: plugins registered in this process, by group
_registered: dict[str, dict[str, PluginEntry]] = {}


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


def _load(name: str, target: str, load: Any, provider: str | None = None) -> PluginEntry:
    try:
        return PluginEntry(name, target, load(), provider=provider)
    except Exception as exc:  # noqa: BLE001 - any import failure is reported, not raised
        return PluginEntry(name, target, error=f"{type(exc).__name__}: {exc}",
                           provider=provider)


def _attribute(target: str) -> Any:
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


@cache
def _entry_points(group: str) -> dict[str, PluginEntry]:
    out: dict[str, PluginEntry] = {}
    for ep in entry_points(group=group):
        dist = getattr(ep, "dist", None)
        provider = None if dist is None else f"{dist.metadata['Name']} {dist.version}"
        out[ep.name] = _load(ep.name, ep.value, ep.load, provider)
    return out


@cache
def _from_environment(value: str, group: str) -> dict[str, PluginEntry]:
    out: dict[str, PluginEntry] = {}
    for item in filter(None, (part.strip() for part in value.split(";"))):
        where, _, target = item.partition("=")
        short, _, name = where.partition(":")
        if short not in _GROUPS or not name or ":" not in target:
            raise ConfigError(f"{PLUGINS_ENV}: entry {item!r} is not GROUP:NAME=MODULE:ATTRIBUTE "
                              f"with GROUP one of {', '.join(_GROUPS)}")
        if _GROUPS[short] == group:
            out[name] = _load(name, target, lambda t=target: _attribute(t))
    return out


def plugins(group: str) -> dict[str, PluginEntry]:
    """Every plugin of ``group``, loaded; a broken one carries its import error.

    Entry points first, then :data:`PLUGINS_ENV`, then :func:`register` (a later
    source replaces an earlier plugin of the same name).
    """
    return {**_entry_points(group), **_from_environment(os.environ.get(PLUGINS_ENV, ""), group),
            **_registered.get(group, {})}


def register(name: str, obj: Any, group: str = SOLVERS) -> None:
    """Add plugin ``obj`` (a backend or formulation class) as ``name`` to this process."""
    if group not in _GROUPS.values():
        raise ConfigError(f"unknown plugin group {group!r}; use {SOLVERS} or {FORMULATIONS}")
    target = f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', obj)}"
    _registered.setdefault(group, {})[name] = PluginEntry(name, target, obj)


def unregister(name: str, group: str = SOLVERS) -> None:
    """Remove a plugin :func:`register` added (no error if there is none)."""
    _registered.get(group, {}).pop(name, None)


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


def solver_class(family: str) -> Any:
    """The backend class of solver family ``family`` (e.g. ``casadi``)."""
    return _get(SOLVERS, family, "solver")


def solver(name: str) -> Any:
    """A fresh solver backend for ``family:variant`` (e.g. ``casadi:ipopt``)."""
    family, variant = split_solver_name(name)
    cls = solver_class(family)
    if not getattr(cls, "variants", ()):
        return cls()
    return cls(check_variant(cls, variant))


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


def solver_variants(select: Any = None) -> list[tuple[str, dict[str, Any], bool]]:
    """``(name, options, in suite)`` of every available variant of the backends ``select``
    accepts (default: the listed ones), each backend's declared ``suite`` entries first
    (its first available variant if it declares none), by family name."""
    out: list[tuple[str, dict[str, Any], bool]] = []
    for family, entry in sorted(plugins(SOLVERS).items()):
        if not entry.ok or not (is_listed(entry) if select is None else select(entry.obj)):
            continue
        cls = entry.obj
        probe = getattr(cls, "available_variants", None)
        have = list(probe()) if probe is not None else list(getattr(cls, "variants", ()))
        suite = dict(getattr(cls, "suite", {}) or {}) or ({have[0]: {}} if have else {})
        out += [(f"{family}:{v}", dict(o), True) for v, o in suite.items() if v in have]
        out += [(f"{family}:{v}", {}, False) for v in have if v not in suite]
    return out


def suite_solvers() -> list[tuple[str, dict[str, Any]]]:
    """``(name, options)`` of what cross-backend suites run (``mpcbench bench``): the
    ``suite`` entries of every listed backend available here."""
    return [(name, opts) for name, opts, in_suite in solver_variants() if in_suite]


def pairing_refusal(solver: str, ocp: OCP, formulation: str, scenario: str) -> str | None:
    """One line naming both if backend ``solver`` cannot take the scenario's OCP; else ``None``.

    Reads the backend's declared :class:`Capabilities` only: nothing is set up or
    compiled, so a study can refuse an impossible pairing before any work starts.
    """
    cls = solver_class(split_solver_name(solver)[0])
    return refusal(capabilities_of(cls), ocp, solver,
                   f"formulation {formulation!r} scenario {scenario!r}")


def approximation(solver: str) -> str:
    """What backend ``solver`` solves instead of the formulation's NLP (its declared
    :attr:`~mpcbench.backend.Capabilities.approximates`); empty for the NLP itself and for
    a backend not installed here (which the study's own checks name)."""
    try:
        cls = solver_class(split_solver_name(solver)[0])
    except MpcbenchError:
        return ""
    return capabilities_of(cls).approximates


def options_text(solver: str) -> str:
    """The options of backend ``solver`` (``family`` or ``family:variant``), as text."""
    cls = solver_class(split_solver_name(solver)[0])
    model = getattr(cls, "Options", None)
    if not (isinstance(model, type) and issubclass(model, BackendOptions)):
        return f"{solver}: options not declared as a model (see its documentation)"
    lines = [f"Options of {cls.family} ({model.__name__}):"]
    for row in describe(model, getattr(cls, "option_defaults", {})):
        lines.append(f"  {row.name} = {row.default!r}    ({row.domain})")
        lines += [f"      {part}" for part in textwrap.wrap(row.doc, 84)]
    if model.model_config.get("extra") == "allow":
        lines.append("  any other name is passed on to the solver unchanged")
    return "\n".join(lines)
