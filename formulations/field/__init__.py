"""Field formulation plugin: mobile sensors (drones) over a solar collector field.

``FieldFormulation().build("1drone")`` gives the :class:`~mpcbench.problem.Problem`;
scenarios ``fixed``, ``1drone``, ``2drones`` (see :mod:`.model`); every number in
:mod:`.defaults`. The chapter-3 machinery is the shared :mod:`mpcbench.formulations.sensing`.
"""

from __future__ import annotations

from typing import Any

from mpcbench.formulations.field.defaults import DEFAULTS, FieldSettings
from mpcbench.formulations.field.model import SCENARIOS, field_spec
from mpcbench.formulations.sensing.formulation import Scenario, SensingFormulation
from mpcbench.formulations.sensing.model import ProcessSpec, SensingModel
from mpcbench.presentation import Presentation

__all__ = ["SCENARIOS", "FieldFormulation", "FieldSettings"]


class FieldFormulation(SensingFormulation):
    """Drones whose proximity reduces the uncertainty of solar-field cells; HTF flow per row.

    Parameters
    ----------
    settings
        Overrides of :class:`~mpcbench.formulations.field.defaults.FieldSettings` by name
        (e.g. ``{"rows": 3, "cols": 3, "N": 10}``).
    """

    name = "field"
    description = "drones over a solar collector field; HTF flow regulates outlet temperatures"
    DEFAULTS = DEFAULTS
    SCENARIOS = SCENARIOS
    PRESENTATION = Presentation(case_word="Formulation", output_word="cell",
                                quantity="temperature")
    settings: FieldSettings

    def spec(self, scenario: Scenario) -> ProcessSpec:
        return field_spec(self.settings, scenario.name)

    def info(self, model: SensingModel) -> dict[str, Any]:
        spec = model.spec
        return {**super().info(model), "cell_positions": spec.points.tolist(),
                "nominal_flows": spec.input_nominal.tolist(),
                "chance_constraint": {"x_max": spec.upper.tolist(),
                                      "theta": self.settings.theta}}
