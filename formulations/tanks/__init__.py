"""Tanks formulation plugin: the thesis' Figure 3.1 — one robot on a line, two tanks.

``TanksFormulation().build("sensing")`` gives the :class:`~mpcbench.problem.Problem`;
scenarios ``fixed``, ``sensing``, ``actuating`` (see :mod:`.model`); every number in
:mod:`.defaults`. The chapter-3 machinery (proximity (3.3), estimator (3.4), variance
(4.12), relaxed chance barrier (4.31)) is the shared :mod:`mpcbench.formulations.sensing`, on
which the canal and field families stand too.
"""

from __future__ import annotations

from typing import Any

from mpcbench.formulations.sensing.formulation import Scenario, SensingFormulation
from mpcbench.formulations.sensing.model import ProcessSpec, SensingModel
from mpcbench.formulations.tanks.defaults import DEFAULTS, TanksSettings
from mpcbench.formulations.tanks.model import SCENARIOS, tanks_spec
from mpcbench.presentation import Presentation

__all__ = ["SCENARIOS", "TanksFormulation", "TanksSettings"]


class TanksFormulation(SensingFormulation):
    """Two tanks monitored by a robot moving along one line (thesis §3, Figure 3.1).

    Parameters
    ----------
    settings
        Overrides of :class:`~mpcbench.formulations.tanks.defaults.TanksSettings` by name.
    """

    name = "tanks"
    description = "one robot on a line monitoring two tanks (thesis Fig. 3.1)"
    DEFAULTS = DEFAULTS
    SCENARIOS = SCENARIOS
    PRESENTATION = Presentation(case_word="Formulation", output_word="tank", quantity="level")
    settings: TanksSettings

    def spec(self, scenario: Scenario) -> ProcessSpec:
        return tanks_spec(self.settings, scenario.name)

    def info(self, model: SensingModel) -> dict[str, Any]:
        return {**super().info(model), "measurement_points": model.spec.points.tolist(),
                "chance_constraint": {"x_max": model.spec.upper.tolist(),
                                      "theta": self.settings.theta}}
