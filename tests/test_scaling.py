"""Problem scaling (mpcbench.scaling): the scaled OCP is the same problem, the closed loop
is unchanged by it, and a canal in metres or kilometres runs the same closed loop."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.errors import FormulationError
from mpcbench.formulations.canal import CanalFormulation
from mpcbench.formulations.canal.network import Network
from mpcbench.ocp import OCP
from mpcbench.scaling import Scaling
from mpcbench.transcription import Transcription

SMALL = {"N": 8}


class ScaledCanal(CanalFormulation):
    """The canal with the process' own scaling switched on."""

    def scaling(self, model, ocp: OCP):
        return model.scaling(ocp)


def _values(ocp: OCP, x: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
    f = ca.Function("v", [ocp.x, ocp.u], [ocp.f, ocp.l, ocp.g])
    return dict(zip(("f", "l", "g"), (np.asarray(v).ravel() for v in f(x, u)), strict=True))


def test_the_scaled_ocp_is_the_same_problem_in_other_variables():
    model_ocp = CanalFormulation("1d", settings={**SMALL, "chance_form": "lifted"}).build(
        "2SA").ocp
    problem = ScaledCanal("1d", settings={**SMALL, "chance_form": "lifted"}).build("2SA")
    scaling, scaled = problem.scaling, problem.solver_ocp
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = model_ocp.x_lb.clip(-5, None) + rng.uniform(0.0, 1.0, model_ocp.nx)
        x[list(model_ocp.state_groups["level_mean"])] = rng.uniform(9.0, 11.0, 7)
        u = rng.uniform(-0.5, 0.5, model_ocp.nu)
        want = _values(model_ocp, x, u)
        got = _values(scaled, scaling.to_solver_state(x), scaling.to_solver_input(u))
        np.testing.assert_allclose(got["f"] * scaling.x_scale, want["f"], rtol=1e-12,
                                   atol=1e-14)
        assert got["l"] == pytest.approx(want["l"], rel=1e-12)
        np.testing.assert_allclose(got["g"], want["g"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(scaling.to_model_state(scaled.x_lb), model_ocp.x_lb)
    np.testing.assert_allclose(scaling.to_model_input(scaled.u_ub), model_ocp.u_ub)
    # the boxes of positions, velocities and flows become [-1, 1]
    boxed = np.isfinite(model_ocp.u_lb) & np.isfinite(model_ocp.u_ub)
    np.testing.assert_allclose(scaled.u_lb[boxed], -1.0)
    np.testing.assert_allclose(scaled.u_ub[boxed], 1.0)
    # the chance constraint predicts the same probabilities from the scaled state
    means, variances = (list(model_ocp.state_groups[g]) for g in ("level_mean",
                                                                    "level_variance"))
    X = rng.uniform(9.0, 11.5, (20, model_ocp.nx))
    X[:, variances] = rng.uniform(0.0, 0.3, (20, 7))
    Z = scaling.to_solver_state(X)
    np.testing.assert_allclose(
        scaled.chance_constraint.probabilities(Z[:, means], Z[:, variances]),
        model_ocp.chance_constraint.probabilities(X[:, means], X[:, variances]),
        rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("change, why", [
    ({"x_scale": 0.0}, "positive"), ({"u_scale": -1.0}, "positive"),
    ({"x_offset": np.nan}, "finite"), ({"cost_scale": 0.0}, "cost_scale"),
    ({"cost_scale": np.inf}, "cost_scale")])
def test_malformed_scalings_are_refused(change, why):
    args = {"x_scale": np.ones(3), "x_offset": np.zeros(3), "u_scale": np.ones(2),
            "u_offset": np.zeros(2)}
    for key, value in change.items():
        args[key] = value if key == "cost_scale" else np.full(np.size(args[key]), value)
    with pytest.raises(FormulationError, match=why):
        Scaling(**args)


def test_a_scaling_of_the_wrong_size_or_uneven_means_is_refused():
    ocp = CanalFormulation("1d", settings=SMALL).build("1S").ocp
    with pytest.raises(FormulationError, match="does not fit"):
        Scaling(np.ones(3), np.zeros(3), np.ones(2), np.zeros(2)).ocp(ocp)
    x_scale = np.ones(ocp.nx)
    x_scale[list(ocp.state_groups["level_mean"])[0]] = 2.0
    with pytest.raises(FormulationError, match="one scale d for all its means"):
        Scaling(x_scale, np.zeros(ocp.nx), np.ones(ocp.nu), np.zeros(ocp.nu)).ocp(ocp)


def _trace(form: CanalFormulation, scenario: str, backend: str, options: dict, steps: int):
    """A closed loop; Ipopt on CasADi's virtual machine (no code to compile for a few steps)."""
    problem = form.build(scenario)
    tr = Transcription(problem.solver_ocp, compiled=backend != "casadi:ipopt")
    solver = registry.solver(backend)
    solver.setup(tr, dict(options))
    return problem, run_closed_loop(problem, solver, tr, seed=3, steps=steps)


def test_scaling_leaves_the_ipopt_closed_loop_as_it_was():
    """Ipopt's optimum does not depend on the variables it is stated in: the scaled and
    the unscaled problem give the same closed loop to solver tolerance. (In ``1SA`` the
    cost is so flat in the robot's velocity — a quartic weight of 0.1 on speeds of
    0.01 — that plans with equal costs to 1e-10 differ in it by a few per cent.)"""
    tight = {"tol": 1e-10, "acceptable_iter": 0}
    _, plain = _trace(CanalFormulation("1d", settings=SMALL), "1S", "casadi:ipopt", tight, 8)
    _, scaled = _trace(ScaledCanal("1d", settings=SMALL), "1S", "casadi:ipopt", tight, 8)
    assert not plain["fallback"].any() and not scaled["fallback"].any()
    for col in [c for c in plain.columns if c.startswith(("state_", "input_", "true_"))]:
        np.testing.assert_allclose(scaled[col], plain[col], rtol=1e-5, atol=1e-6, err_msg=col)
    np.testing.assert_allclose(scaled["stage_cost"], plain["stage_cost"], rtol=1e-5,
                               atol=1e-9)


def _in_km() -> tuple[dict, dict]:
    """The 1D canal in metres and the same canal in kilometres, as network data and the
    settings that carry a length (L, R, robot speed) or a length in a weight (q_v: per
    length², r_r: per (length/s)⁴)."""
    metres = Network.preset("1d").spec.model_dump(mode="json", by_alias=True,
                                                  exclude_none=True)
    km = Network.preset("1d").spec.model_dump(mode="json", by_alias=True, exclude_none=True)
    for pool in km["pools"]:
        pool["position"] = [c / 1000 for c in pool["position"]]
    km["robot_starts"] = [[c / 1000 for c in s] for s in km["robot_starts"]]
    base = CanalFormulation("1d").settings
    settings_km = {"L": base.L / 1000, "R": base.R / 1000,
                   "robot_speed": base.robot_speed / 1000, "q_v": base.q_v * 1e6,
                   "r_r": base.r_r * 1e12, "alpha": base.alpha}
    return metres, km, settings_km


@pytest.mark.parametrize("backend, options, tolerance", [
    ("casadi:ipopt", {}, 1e-6), ("convex-qp:clarabel", {"mode": "rti"}, 1e-6),
    pytest.param("sqp-rti:osqp", {"preset": "mpc"}, 1e-6, marks=pytest.mark.slow),
    pytest.param("sqp:osqp", {"preset": "mpc"}, 1e-6, marks=pytest.mark.slow),
    pytest.param("sqp:clarabel", {}, 1e-6, marks=pytest.mark.slow),
    pytest.param("sqp-rti:hpipm", {}, 1e-6, marks=pytest.mark.slow),
    pytest.param("casadi:fatrop", {}, 1e-6, marks=pytest.mark.slow),
    pytest.param("cgmres:single", {}, 1e-6, marks=pytest.mark.slow),
    # OSQP through cvxpy stops at its own tolerance (eps 1e-4): levels and flows agree to a
    # few times it, the robot (a flat direction of the cost) to 2e-3
    pytest.param("convex-qp:osqp", {"mode": "rti"}, (3e-4, 2e-3), marks=pytest.mark.slow),
])
def test_the_same_canal_in_metres_and_kilometres_gives_the_same_closed_loop(
        backend, options, tolerance):
    family, variant = backend.split(":")
    why = registry.solver_class(family).unavailable(variant)
    if why:
        pytest.skip(f"{backend}: {why}")
    metres, km, settings_km = _in_km()
    a = ScaledCanal(Network.from_dict(metres), settings=SMALL)
    b = ScaledCanal(Network.from_dict(km), settings={**SMALL, **settings_km})
    _, in_m = _trace(a, "1S", backend, options, 6)
    _, in_km = _trace(b, "1S", backend, options, 6)
    robot_tolerance = 1e-5
    if isinstance(tolerance, tuple):
        tolerance, robot_tolerance = tolerance
    levels = [c for c in in_m.columns if c.startswith("true_level_")]
    np.testing.assert_allclose(in_km[levels], in_m[levels], rtol=0, atol=tolerance)
    np.testing.assert_allclose(1000 * in_km["state_robot1_x"], in_m["state_robot1_x"],
                               rtol=robot_tolerance, atol=robot_tolerance)
    flows = [c for c in in_m.columns if c.startswith("input_flow_")]
    np.testing.assert_allclose(in_km[flows], in_m[flows], rtol=0, atol=tolerance)


def test_a_scaled_problem_with_a_transcription_of_its_unscaled_ocp_is_refused():
    problem = ScaledCanal("1d", settings=SMALL).build("1S")
    tr = Transcription(problem.ocp, compiled=False)
    solver = registry.solver("casadi:ipopt")
    solver.setup(tr, {})
    with pytest.raises(FormulationError, match=r"Transcription\(problem.solver_ocp\)"):
        run_closed_loop(problem, solver, tr, seed=0, steps=1)
