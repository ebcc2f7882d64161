"""mpcbench: compare solvers on robot-in-the-loop stochastic nonlinear MPC.

The public API for writing plugins and scripts:

* a **formulation** is a class with ``build(scenario) -> Problem`` (and optionally
  ``scenarios()``, ``networks()``, ``description``, ``fingerprint()``,
  ``reference_tables()``), registered under the entry-point
  group ``mpcbench.formulations``;
* a **solver backend** is a class ``Backend(variant)`` with ``name``,
  ``setup(transcription, options)``, ``solve(x0, p, guess) -> Solution`` and
  ``reset()`` (class attributes ``family``, ``variants``, ``description``,
  classmethod ``available_variants()``; ``listed = False`` keeps it out of
  ``mpcbench list``), registered under ``mpcbench.solvers``.

See the README section "Adding a plugin" for complete, tested examples.
"""

from __future__ import annotations

from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import (
    ConfigError,
    FormulationError,
    MpcbenchError,
    SolverUnavailableError,
    UnknownPluginError,
)
from mpcbench.metrics import run_metrics
from mpcbench.ocp import OCP, ChanceConstraint
from mpcbench.optimality import PlanQuality, plan_quality
from mpcbench.problem import Estimator, MetricSpec, Plant, Problem, ReferenceTable
from mpcbench.registry import formulation, solver
from mpcbench.solution import Solution, Solver, Status
from mpcbench.transcription import Transcription

__version__ = "0.1.0"

__all__ = [
    "OCP",
    "ChanceConstraint",
    "ConfigError",
    "Estimator",
    "FormulationError",
    "MetricSpec",
    "MpcbenchError",
    "PlanQuality",
    "Plant",
    "Problem",
    "ReferenceTable",
    "Solution",
    "Solver",
    "SolverUnavailableError",
    "Status",
    "Transcription",
    "UnknownPluginError",
    "formulation",
    "plan_quality",
    "run_closed_loop",
    "run_metrics",
    "solver",
]
