"""mpcbench: compare solvers on robot-in-the-loop stochastic nonlinear MPC.

The public API for writing plugins and scripts:

* a **formulation** is a class with ``build(scenario) -> Problem`` (and optionally
  ``scenarios()``, ``networks()``, ``description``, ``fingerprint()``,
  ``reference_tables()``), registered under the entry-point
  group ``mpcbench.formulations``;
* a **solver backend** subclasses :class:`Backend` (options as a
  :class:`BackendOptions` model, :class:`Capabilities` as data, ``prepare`` and
  ``solve_from``; see :mod:`mpcbench.backend`) — or is any class ``Backend(variant)``
  with ``name``, ``setup(transcription, options)``, ``solve(x0, p, guess) ->
  Solution`` and ``reset()`` — registered under ``mpcbench.solvers`` (or in-process
  with :func:`register`). :func:`pairing_refusal` says why a backend cannot take a
  problem, before anything is set up.

See the README section "Adding a plugin" for complete, tested examples.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys
from pathlib import Path as _Path

from mpcbench.backend import Backend, Capabilities, SolveClock
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import (
    ConfigError,
    FormulationError,
    MpcbenchError,
    SolverUnavailableError,
    UnknownPluginError,
    UnknownVariantError,
)
from mpcbench.experiment import ClosedLoop, set_up, simulate
from mpcbench.metrics import run_metrics
from mpcbench.ocp import OCP, ChanceConstraint
from mpcbench.optimality import PlanQuality, plan_quality
from mpcbench.options import BackendOptions, TimeLimit, Tolerance, Verbose, WarmStart
from mpcbench.presentation import Presentation
from mpcbench.problem import Estimator, MetricSpec, Plant, Problem, ReferenceTable
from mpcbench.registry import formulation, pairing_refusal, register, solver
from mpcbench.solution import Solution, Solver, Status
from mpcbench.transcription import Transcription


class _SourceFolders(importlib.abc.MetaPathFinder):
    """Finds ``mpcbench.formulations`` and ``mpcbench.solvers`` in the top-level folders
    of a source checkout (the repository on ``PYTHONPATH``, nothing installed), as an
    install does through pyproject's ``package-dir`` mapping. Only these two names: the
    rest of the repository is not made importable under the package."""

    def __init__(self, folders: dict[str, _Path]):
        self.folders = folders

    def find_spec(self, fullname: str, path: object = None, target: object = None):
        folder = self.folders.get(fullname)
        if folder is None:
            return None
        return importlib.util.spec_from_file_location(
            fullname, folder / "__init__.py", submodule_search_locations=[str(folder)])


def _resolve_source_folders() -> None:
    """Install :class:`_SourceFolders` when the folders lie beside this package (a source
    checkout), ahead of any installed copy; an installed wheel has them inside."""
    here = _Path(__file__).resolve().parent
    if (here / "formulations").is_dir():
        return
    folders = {f"mpcbench.{name}": here.parent / name for name in ("formulations", "solvers")}
    if all((folder / "__init__.py").is_file() for folder in folders.values()):
        sys.meta_path.insert(0, _SourceFolders(folders))


_resolve_source_folders()

__version__ = "0.1.0"

__all__ = [
    "OCP",
    "Backend",
    "BackendOptions",
    "Capabilities",
    "ClosedLoop",
    "ChanceConstraint",
    "ConfigError",
    "Estimator",
    "FormulationError",
    "MetricSpec",
    "MpcbenchError",
    "PlanQuality",
    "Plant",
    "Presentation",
    "Problem",
    "ReferenceTable",
    "SolveClock",
    "Solution",
    "Solver",
    "SolverUnavailableError",
    "Status",
    "TimeLimit",
    "Tolerance",
    "Transcription",
    "UnknownPluginError",
    "UnknownVariantError",
    "Verbose",
    "WarmStart",
    "formulation",
    "pairing_refusal",
    "plan_quality",
    "register",
    "run_closed_loop",
    "run_metrics",
    "set_up",
    "simulate",
    "solver",
]
