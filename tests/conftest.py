"""Shared fixtures: small canal problems that compile and solve in seconds."""

from __future__ import annotations

import pytest

from formulations.canal import CanalFormulation
from mpcbench.transcription import Transcription

SMALL = {"N": 8}


@pytest.fixture(scope="session")
def small_1s():
    """1D canal, one sensing robot, a short horizon."""
    problem = CanalFormulation("1d", settings=SMALL).build("1S")
    return problem, Transcription(problem.ocp)


@pytest.fixture(scope="session")
def small_2sa_2d():
    """2D canal, two sensing-and-actuating robots, a short horizon."""
    problem = CanalFormulation("2d", settings=SMALL).build("2SA")
    return problem, Transcription(problem.ocp)
