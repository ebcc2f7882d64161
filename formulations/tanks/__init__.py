"""Tanks formulation plugin: the thesis' Figure 3.1 — one robot on a line, two tanks.

``TanksFormulation().build("sensing")`` gives the :class:`~mpcbench.problem.Problem`;
scenarios ``fixed``, ``sensing``, ``actuating`` (see :mod:`.model`); every number in
:mod:`.defaults`. The chapter-3 machinery (proximity (3.3), estimator (3.4), variance
(4.12), relaxed chance barrier (4.31)) is the generic :mod:`.sensing`, shared with the
``field`` family.
"""

from __future__ import annotations

from typing import Any

from formulations.sensing.model import SensingEstimator, SensingModel, SensingPlant
from formulations.tanks.defaults import DEFAULTS, TanksSettings
from formulations.tanks.model import SCENARIOS, tanks_model
from mpcbench.errors import UnknownPluginError
from mpcbench.problem import Problem

__all__ = ["SCENARIOS", "TanksFormulation", "TanksSettings"]


class TanksFormulation:
    """Two tanks monitored by a robot moving along one line (thesis §3, Figure 3.1).

    Parameters
    ----------
    settings
        Overrides of :class:`~formulations.tanks.defaults.TanksSettings` by name.
    """

    name = "tanks"
    description = "one robot on a line monitoring two tanks (thesis Fig. 3.1)"

    def __init__(self, settings: dict[str, Any] | None = None):
        self.settings: TanksSettings = DEFAULTS.with_overrides(settings)

    @staticmethod
    def scenarios() -> dict[str, str]:
        return {k: v.description for k, v in SCENARIOS.items()}

    def model(self, scenario: str) -> SensingModel:
        if scenario not in SCENARIOS:
            raise UnknownPluginError(
                f"unknown tanks scenario {scenario!r}; choose from {', '.join(SCENARIOS)}"
            )
        return tanks_model(self.settings, SCENARIOS[scenario])

    def build(self, scenario: str = "sensing") -> Problem:
        model = self.model(scenario)
        s = self.settings
        return Problem(
            formulation=self.name, scenario=scenario, ocp=model.ocp(),
            plant=SensingPlant(model), estimator=SensingEstimator(model),
            metrics=model.metrics(), sampling_time=s.dt, duration=s.duration,
            info={"settings": s.as_dict(),
                  "measurement_points": model.spec.points.tolist(),
                  "chance_constraint": {"x_max": model.spec.upper.tolist(),
                                        "theta": s.theta}},
        )
