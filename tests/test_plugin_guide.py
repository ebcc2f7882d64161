"""The plugin guide's examples run: docs/plugins.md cannot rot.

The two Python blocks of the guide (a formulation, a solver backend) are extracted,
executed as modules, and used together in a short closed loop; the example solver
is checked against Ipopt on the same NLP (independent truth).
"""

from __future__ import annotations

import re
import types
from pathlib import Path

import numpy as np
import pytest

from mpcbench import ConfigError, Problem, Status, Transcription, run_closed_loop, run_metrics
from solvers.casadi_nlp import CasadiNlpSolver

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def load_block(source: str, name: str) -> types.ModuleType:
    module = types.ModuleType(name)
    exec(compile(source, f"{GUIDE}:{name}", "exec"), module.__dict__)  # noqa: S102
    return module


@pytest.fixture(scope="module")
def guide():
    blocks = python_blocks(GUIDE.read_text(encoding="utf-8"))
    assert len(blocks) == 2, "the guide has one formulation and one solver block"
    return load_block(blocks[0], "guide_formulation"), load_block(blocks[1], "guide_solver")


@pytest.fixture(scope="module")
def onetank(guide):
    problem = guide[0].OneTankFormulation(N=8).build("fixed")
    return problem, Transcription(problem.ocp)


def test_the_example_formulation_builds_a_problem(guide, onetank):
    problem, tr = onetank
    assert isinstance(problem, Problem)
    assert problem.ocp.nx == 1 and problem.ocp.nu == 1 and tr.N == 8
    assert set(guide[0].OneTankFormulation.scenarios()) == {"fixed"}
    with pytest.raises(KeyError, match="unknown onetank scenario"):
        guide[0].OneTankFormulation().build("robot")


def test_the_example_solver_matches_ipopt(guide, onetank):
    problem, tr = onetank
    mine = guide[1].SlsqpSolver("default")
    mine.setup(tr, {})
    ref = CasadiNlpSolver("ipopt")
    ref.setup(tr, {})
    x0 = np.array([9.5])
    a, b = mine.solve(x0, None, None), ref.solve(x0, None, None)
    assert a.status is Status.SUCCESS and b.status.ok
    # same optimum: equal cost; inputs equal up to Ipopt's tolerance on the last one,
    # whose only curvature is the small effort weight (x_N has no cost)
    ipopt_cost = tr.cost(b.X, b.U, x0)
    assert a.cost == pytest.approx(ipopt_cost, rel=1e-4)
    assert a.cost <= ipopt_cost + 1e-7
    assert tr.evaluate(a.X, a.U, x0).max_violation < 1e-8
    np.testing.assert_allclose(a.U[:-1], b.U[:-1], atol=1e-5)
    np.testing.assert_allclose(a.U[-1], b.U[-1], atol=1e-3)


def test_the_example_solver_rejects_bad_options(guide, onetank):
    _, tr = onetank
    with pytest.raises(ConfigError, match="maxiterations"):
        guide[1].SlsqpSolver("default").setup(tr, {"maxiterations": 3})
    with pytest.raises(ConfigError, match="variant"):
        guide[1].SlsqpSolver("fast")


def test_the_examples_run_a_closed_loop_together(guide, onetank):
    problem, tr = onetank
    solver = guide[1].SlsqpSolver("default")
    solver.setup(tr, {})
    trace = run_closed_loop(problem, solver, tr, seed=0, steps=15)
    m = run_metrics(problem.metrics, trace, problem.ocp.state_names, problem.sampling_time)
    assert m["failures"] == 0 and m["steps"] == 15
    level = trace["true_level_tank"].to_numpy()
    assert np.all(np.isfinite(level))
    # starting 0.5 below the reference, the controller fills the tank toward it
    assert abs(level[-1] - 10.0) < abs(level[0] - 10.0)
    assert trace["input_flow_tank"].iloc[0] > guide[0].DEMAND
