"""How reports and figures speak of a formulation's runs: in the formulation's own words.

A formulation may offer ``presentation() -> Presentation``; reports and figures ask the
runs' formulation for it (built with the first run's options, as for its published
tables), so runs recorded before a formulation named its words are shown in them too.
Without the method, or when the formulation can no longer be built, the generic words
below are used.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache

from mpcbench import registry


@dataclass(frozen=True)
class Presentation:
    """The words for a formulation's cases, outputs and their values."""

    #: the formulation option whose value names a report section (a canal's ``network``);
    #: ``None``: one section per formulation
    case_option: str | None = None
    #: the word for such a case in headings (``"Network"``)
    case_word: str = "Formulation"
    #: the word for one output in table titles (``"pool"``, ``"zone"``)
    output_word: str = "output"
    #: what an output's value is (``"level"``, ``"temperature"``)
    quantity: str = "value"
    #: the unit of that value, for axis labels and tables (``""``: none stated)
    unit: str = ""

    def case(self, formulation: str, options: dict) -> str:
        """The name of the section a run of ``formulation`` with ``options`` belongs to."""
        if self.case_option is None:
            return formulation
        return str(options.get(self.case_option, "?"))

    def say(self, text: str) -> str:
        """``text`` with ``{output}``, ``{outputs}``, ``{quantity}`` and ``{in_units}``
        in these words."""
        return text.format(output=self.output_word, outputs=f"{self.output_word}s",
                           quantity=self.quantity, in_units=self.in_units)

    @property
    def quantity_with_unit(self) -> str:
        return f"{self.quantity} [{self.unit}]" if self.unit else self.quantity

    @property
    def in_units(self) -> str:
        """``in m``, or ``in level units`` when no unit is stated."""
        return f"in {self.unit}" if self.unit else f"in {self.quantity} units"


GENERIC = Presentation()


def presentation_of(formulation: str, options: str | dict | None) -> Presentation:
    """The presentation ``formulation`` (built with ``options``, a dict or its JSON text)
    offers, else :data:`GENERIC`."""
    text = options if isinstance(options, str) else json.dumps(options or {}, sort_keys=True)
    return _cached(formulation, text)


@lru_cache(maxsize=64)
def _cached(formulation: str, options_json: str) -> Presentation:
    try:
        form = registry.formulation(formulation, **(json.loads(options_json) or {}))
        words = form.presentation()
    except Exception:  # noqa: BLE001 - no words of its own: the generic ones
        return GENERIC
    return words if isinstance(words, Presentation) else GENERIC
