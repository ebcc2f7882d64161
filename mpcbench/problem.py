"""What a formulation builds: the :class:`Problem` a closed loop runs.

See ``ARCHITECTURE.md``, contract *Formulation*: ``build(scenario) -> Problem``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mpcbench.ocp import OCP


@runtime_checkable
class Plant(Protocol):
    """The true system, stepped by Euler–Maruyama with the run's own generator."""

    def reset(self, rng: np.random.Generator) -> None: ...

    def step(self, u: np.ndarray, dt: float, rng: np.random.Generator) -> None: ...

    def outputs(self) -> np.ndarray:
        """The true values the metrics look at (e.g. water levels)."""
        ...

    def record(self) -> dict[str, float]:
        """Named true quantities to store in the step trace."""
        ...


@runtime_checkable
class Estimator(Protocol):
    """Turns what the plant reveals into the controller's state ``x`` of the OCP."""

    def reset(self, plant: Plant) -> np.ndarray: ...

    def update(self, u: np.ndarray, plant: Plant, dt: float) -> np.ndarray: ...


@dataclass(frozen=True)
class MetricSpec:
    """What the metrics compare: named outputs, their references and upper limits."""

    names: tuple[str, ...]
    reference: np.ndarray
    upper: np.ndarray
    #: OCP state groups whose total path length is reported (robot travel)
    travel_groups: tuple[tuple[int, ...], ...] = ()


@dataclass
class Problem:
    """One scenario of a formulation, ready for a closed loop."""

    formulation: str
    scenario: str
    ocp: OCP
    plant: Plant
    estimator: Estimator
    metrics: MetricSpec
    sampling_time: float
    duration: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.sampling_time))
