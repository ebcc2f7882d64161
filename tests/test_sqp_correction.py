"""The full SQP's second-order correction (option ``second_order_correction``).

Checked on Nocedal & Wright's Example 15.4, the textbook case of the Maratos effect:
``min 2(x₁² + x₂² − 1) − x₁`` s.t. ``x₁² + x₂² = 1``, solution ``(1, 0)`` with
``λ* = 3/2``. Near the solution the exact SQP step ``d`` raises both the objective
and the violation, so the ℓ1 merit test rejects it; the corrected step, the QP with
``c(x + d) − J d`` in place of ``c(x)`` (solved here in closed form), passes and
brings the iterate closer to the solution. Then on the canal: the corrections are
counted and the closed loop's solves still meet the tolerance.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from sqp_settings import OLDER_FULL_SQP

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.solvers.sqp.evaluator import Linearization
from mpcbench.solvers.sqp.merit import MeritLineSearch
from mpcbench.solvers.sqp.options import SqpOptions
from mpcbench.transcription import Transcription

LAMBDA = 1.5  # the optimal multiplier: the Lagrangian's Hessian is (4 − 2λ) I = I


def _f(x: np.ndarray) -> float:
    return 2.0 * (x @ x - 1.0) - x[0]


def _c(x: np.ndarray) -> np.ndarray:
    return np.array([x @ x - 1.0])


def _qp_step(x: np.ndarray, c_value: float) -> np.ndarray:
    """``min ∇fᵀd + ½ dᵀd`` s.t. ``2xᵀd + c_value = 0``, in closed form."""
    grad, jac = 4.0 * x - np.array([1.0, 0.0]), 2.0 * x
    mult = (c_value - jac @ grad) / (jac @ jac)  # d = −∇f − y Jᵀ with J d + c_value = 0
    return -grad - mult * jac


def _search(theta: float, correction: str):
    """The merit search at ``(cos θ, sin θ)`` along the exact SQP step; ``correction``:
    ``"none"``, ``"qp"`` (the corrected QP in closed form) or ``"failing"`` (it gives none)."""
    x = np.array([np.cos(theta), np.sin(theta)])
    nlp = SimpleNamespace(lbw=np.full(2, -np.inf), ubw=np.full(2, np.inf),
                          lbg=np.zeros(1), ubg=np.zeros(1))
    ev = SimpleNamespace(objective=lambda w, par: _f(w), constraints=lambda w, par: _c(w))
    merit = MeritLineSearch(nlp, ev, SqpOptions(nonmonotone=1))
    merit.start()
    lin = Linearization(f=_f(x), g=_c(x), grad_f=4.0 * x - np.array([1.0, 0.0]),
                        jac_nz=2.0 * x)
    d = _qp_step(x, float(_c(x)[0]))
    seen = []

    def corrected(w_trial: np.ndarray, g_trial: np.ndarray) -> np.ndarray | None:
        seen.append(w_trial.copy())
        if correction == "failing":
            return None
        return _qp_step(x, float(g_trial[0] - 2.0 * x @ (w_trial - x)))

    alpha, ok, step = merit.search(x, np.zeros(0), lin, d, nu=2.0 * LAMBDA,
                                   correction=None if correction == "none" else corrected)
    return x, d, alpha, ok, step, seen


def test_the_exact_step_on_the_circle_is_the_textbook_one():
    theta = 0.3
    _, d, *_ = _search(theta, "none")
    np.testing.assert_allclose(d, [np.sin(theta) ** 2, -np.sin(theta) * np.cos(theta)],
                               rtol=1e-12)


@pytest.mark.parametrize("theta", [0.05, 0.2, 0.4])  # near the solution: a local remedy
def test_backtracking_cuts_the_maratos_step_and_the_correction_keeps_a_full_one(theta):
    x, d, alpha, ok, step, seen = _search(theta, "none")
    assert ok and alpha < 1.0 and step is d  # the full step raised the merit function
    x, d, alpha, ok, step, seen = _search(theta, "qp")
    assert ok and alpha == 1.0 and step is not d
    np.testing.assert_allclose(seen[0], x + d, rtol=0, atol=0)  # corrected at x + d
    solution = np.array([1.0, 0.0])
    assert np.linalg.norm(x + step - solution) < np.linalg.norm(x - solution)
    assert abs(_c(x + step)[0]) < abs(_c(x + d)[0])  # the violation the step left


def test_a_correction_that_fails_falls_back_to_backtracking():
    x, d, alpha, ok, step, seen = _search(0.3, "failing")
    assert len(seen) == 1 and ok and alpha < 1.0 and step is d


def test_the_canal_closed_loop_counts_its_corrections_and_meets_the_tolerance():
    problem = registry.formulation("canal", network="1d",
                                   settings={"N": 10, "regime": "binding"}).build("1SA")
    tr = Transcription(problem.solver_ocp, compiled=False)
    counts = {}
    # the older proximal-curvature settings: along this loop they leave full steps that
    # the line search rejects, which is where a correction is tried (with the present
    # defaults every full step of these 12 steps is accepted)
    for on in (True, False):
        solver = registry.solver("sqp:osqp")
        solver.setup(tr, {"preset": "mpc", "second_order_correction": on,
                          **OLDER_FULL_SQP})
        trace = run_closed_loop(problem, solver, tr, seed=0, steps=12)
        assert set(trace["status"]) <= {"success", "acceptable"}
        counts[on] = (trace["extra_corrections_tried"].sum(),
                      trace["extra_corrections_taken"].sum())
    assert counts[False] == (0, 0)
    assert counts[True][0] >= counts[True][1] >= 1  # 3 tried, 2 taken here
