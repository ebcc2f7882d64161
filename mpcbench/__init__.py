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


def _resolve_source_folders() -> None:
    """Let a source checkout (the repository on ``PYTHONPATH``, nothing installed) import
    ``mpcbench.formulations`` and ``mpcbench.solvers`` from the top-level folders
    ``formulations/`` and ``solvers/``, as an install does through pyproject's
    ``package-dir`` mapping."""
    here = _Path(__file__).resolve().parent
    root = here.parent
    if (here / "formulations").is_dir():  # an installed wheel: the folders are inside
        return
    if all((root / name / "__init__.py").is_file() for name in ("formulations", "solvers")):
        __path__.append(str(root))  # noqa: F821 (the package's own search path)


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
