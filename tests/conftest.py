"""Shared fixtures: small canal problems that compile and solve in seconds."""

from __future__ import annotations

import pytest

from formulations.canal import CanalFormulation
from mpcbench.transcription import Transcription

#: a short horizon in the calm regime: the numerical tests were built on its instances
SMALL = {"N": 8, "regime": "calm"}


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


@pytest.fixture
def two_pool_network(tmp_path):
    """A user network file: two pools on a line, fed from outside, draining outside."""
    net = tmp_path / "two.toml"
    net.write_text(
        'name = "two"\ndimension = 1\nrobot_starts = [[0.0, 0.0]]\n'
        '[[pools]]\nname = "A"\nposition = [0.0, 0.0]\n'
        '[[pools]]\nname = "B"\nposition = [3.0, 0.0]\n'
        '[[gates]]\nname = "in"\nfrom = "outside"\nto = "A"\n'
        '[[gates]]\nname = "ab"\nfrom = "A"\nto = "B"\n'
        '[[gates]]\nname = "out"\nfrom = "B"\nto = "outside"\n')
    return net
