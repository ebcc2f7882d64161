"""Field formulation plugin: mobile sensors (drones) over a solar collector field.

``FieldFormulation().build("1drone")`` gives the :class:`~mpcbench.problem.Problem`;
scenarios ``fixed``, ``1drone``, ``2drones`` (see :mod:`.model`); every number in
:mod:`.defaults`. The chapter-3 machinery is :mod:`formulations.sensing.model`.
"""

from __future__ import annotations

from typing import Any

from formulations.field.defaults import DEFAULTS, FieldSettings
from formulations.field.model import SCENARIOS, field_model
from formulations.sensing.model import SensingEstimator, SensingModel, SensingPlant
from mpcbench.errors import UnknownPluginError
from mpcbench.problem import Problem

__all__ = ["SCENARIOS", "FieldFormulation", "FieldSettings"]


class FieldFormulation:
    """Drones whose proximity reduces the uncertainty of solar-field cells; HTF flow per row.

    Parameters
    ----------
    settings
        Overrides of :class:`~formulations.field.defaults.FieldSettings` by name
        (e.g. ``{"rows": 3, "cols": 3, "N": 10}``).
    """

    name = "field"
    description = "drones over a solar collector field; HTF flow regulates outlet temperatures"

    def __init__(self, settings: dict[str, Any] | None = None):
        self.settings: FieldSettings = DEFAULTS.with_overrides(settings)

    @staticmethod
    def scenarios() -> dict[str, str]:
        return {k: v.description for k, v in SCENARIOS.items()}

    def model(self, scenario: str) -> SensingModel:
        if scenario not in SCENARIOS:
            raise UnknownPluginError(
                f"unknown field scenario {scenario!r}; choose from {', '.join(SCENARIOS)}"
            )
        return field_model(self.settings, SCENARIOS[scenario])

    def build(self, scenario: str = "1drone") -> Problem:
        model = self.model(scenario)
        s, spec = self.settings, model.spec
        return Problem(
            formulation=self.name, scenario=scenario, ocp=model.ocp(),
            plant=SensingPlant(model), estimator=SensingEstimator(model),
            metrics=model.metrics(), sampling_time=s.dt, duration=s.duration,
            info={"settings": s.as_dict(), "cell_positions": spec.points.tolist(),
                  "nominal_flows": spec.flow_nominal.tolist(),
                  "chance_constraint": {"x_max": spec.upper.tolist(), "theta": s.theta}},
        )
