"""Canal formulation plugin: the thesis' irrigation canals with robots in the loop.

``CanalFormulation(network="1d").build("1S")`` gives the :class:`~mpcbench.problem.Problem`
of Table 5.1's row "1 robot S". Scenarios: ``none``, ``1S``, ``2S``, ``1SA``, ``2SA``.
Networks: the presets ``1d`` and ``2d`` or a TOML file (see :mod:`.network`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from formulations.canal.defaults import DEFAULTS, CanalSettings
from formulations.canal.model import SCENARIOS, CanalModel, Scenario
from formulations.canal.network import Network, preset_names
from formulations.canal.simulation import CanalEstimator, CanalPlant
from mpcbench.errors import UnknownPluginError
from mpcbench.problem import MetricSpec, Problem

__all__ = ["CanalFormulation", "CanalSettings", "Network", "SCENARIOS", "Scenario"]

#: scenarios of the thesis' tables per network preset
TABLE_SCENARIOS = {"1d": ("none", "1S", "2S", "1SA", "2SA"), "2d": ("none", "1S", "1SA", "2SA")}


class CanalFormulation:
    """Irrigation canal SMPC (thesis chapters 4–5) on a given network.

    Parameters
    ----------
    network
        Preset name (``"1d"``, ``"2d"``) or path to a network TOML file.
    settings
        Overrides of :class:`~formulations.canal.defaults.CanalSettings` by name.
    """

    name = "canal"
    description = "irrigation canal networks with sensing/actuating robots (thesis ch. 4-5)"

    def __init__(self, network: str | Path | Network = "1d",
                 settings: dict[str, Any] | None = None):
        self.network = network if isinstance(network, Network) else Network.load(network)
        self.settings: CanalSettings = DEFAULTS.with_overrides(settings)

    def fingerprint(self) -> dict[str, Any]:
        """Everything a run depends on beyond the study: resolved settings and the network.

        A changed default (a regime's values) or network file then means a new run id.
        """
        return {"settings": self.settings.as_dict(),
                "network": self.network.spec.model_dump(mode="json", by_alias=True)}

    @staticmethod
    def scenarios() -> dict[str, str]:
        return {k: v.description for k, v in SCENARIOS.items()}

    @staticmethod
    def networks() -> list[str]:
        return preset_names()

    def model(self, scenario: str) -> CanalModel:
        """The model of a named scenario; ``"<n>S"``/``"<n>SA"`` give n robots (any n)."""
        if scenario in SCENARIOS:
            return CanalModel(self.network, SCENARIOS[scenario], self.settings)
        match = re.fullmatch(r"([1-9][0-9]?)(SA|S)", scenario)
        if match is None:
            raise UnknownPluginError(
                f"unknown canal scenario {scenario!r}; choose from {', '.join(SCENARIOS)} "
                "(or '<n>S' / '<n>SA' for n robots)"
            )
        n, kind = int(match[1]), match[2]
        desc = f"{n} robots sensing" + (" and actuating" if kind == "SA" else "")
        return CanalModel(self.network, Scenario(scenario, n, kind == "SA", desc),
                          self.settings)

    def build(self, scenario: str) -> Problem:
        model = self.model(scenario)
        net = self.network
        travel = tuple(tuple(range(j * model.d, (j + 1) * model.d)) for j in range(model.n_r))
        return Problem(
            formulation=self.name,
            scenario=scenario,
            ocp=model.ocp(),
            plant=CanalPlant(model),
            estimator=CanalEstimator(model),
            metrics=MetricSpec(
                names=tuple(net.pool_names),
                reference=net.pool_array("reference"),
                upper=net.pool_array("max"),
                travel_groups=travel,
            ),
            sampling_time=self.settings.dt,
            duration=self.settings.duration,
            info={"network": net.name, "settings": self.settings.as_dict(),
                  "pool_positions": net.positions.tolist(),
                  "gate_links": net.links(), "dimension": net.dimension},
        )
