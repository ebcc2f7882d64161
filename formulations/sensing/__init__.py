"""Chapter-3 machinery shared by the sensed-process formulations (tanks, field).

:mod:`.model` builds a controller model, plant and estimator from a process
description (:class:`ProcessSpec`); :mod:`.settings` holds the numbers they share.
This package is a library for formulation families, not a formulation plugin itself.
"""

from formulations.sensing.model import (
    ProcessSpec,
    SensingEstimator,
    SensingModel,
    SensingPlant,
)
from formulations.sensing.settings import SensingSettings

__all__ = ["ProcessSpec", "SensingEstimator", "SensingModel", "SensingPlant", "SensingSettings"]
