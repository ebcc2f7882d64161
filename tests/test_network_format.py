"""Network files in real units: units, offtakes, offtake schedules, pool delays.

Each against an independent truth: closed forms of the integrator pools, finite
differences of the smoothed schedule, the exact plant against the controller's
shift register, and the presets' fingerprints from before the fields existed.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from mpcbench.errors import ConfigError
from mpcbench.formulations.canal import CanalFormulation
from mpcbench.formulations.canal.defaults import SCHEDULE_WIDTH
from mpcbench.formulations.canal.network import Network
from mpcbench.formulations.canal.plant import CanalPlant
from mpcbench.transcription import Transcription


def _pool(name: str, x: float, **fields) -> dict:
    return {"name": name, "position": [x, 0.0], "disturbance_mean": 0.0,
            "disturbance_variance": 0.0, **fields}


def _network(*pools: dict, units: str = "si") -> dict:
    """Pools in series: an inflow into the first, a gate between each pair."""
    names = [p["name"] for p in pools]
    gates = [{"name": "in", "from": "outside", "to": names[0], "flow_max": 1.0}]
    gates += [{"name": f"{a}-{b}", "from": a, "to": b, "flow_max": 1.0}
              for a, b in zip(names, names[1:], strict=False)]
    return {"name": "t", "units": units, "dimension": 1, "robot_starts": [[0.0, 0.0]],
            "pools": list(pools), "gates": gates}


def _form(data: dict, **settings) -> CanalFormulation:
    """The canal on ``data`` with the settings as written (the format's tests are about the
    file; carrying the thesis' settings over to an si network is tests/test_similarity.py)."""
    return CanalFormulation(Network.from_dict(data),
                            settings={"N": 6, "settings_scale": "thesis", **settings})


def _mean_rate(problem, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The model's ``f`` restricted to the mean levels."""
    ocp = problem.ocp
    f = np.asarray(ca.Function("f", [ocp.x, ocp.u, ocp.p], [ocp.f])(x, u, ocp.p_default))
    return f.ravel()[list(ocp.state_groups["level_mean"])]


# ------------------------------------------------------------------ names
@pytest.mark.parametrize("bad", ["", "\n", "P\t1", "a\x00b", "x\x7f"])
@pytest.mark.parametrize("where", ["pool", "gate", "network"])
def test_empty_names_or_names_with_control_characters_are_one_line_errors(bad, where):
    data = _network(_pool("A", 0.0), _pool("B", 1.0))
    if where == "pool":
        data["pools"][1]["name"] = bad
        data["gates"][1]["to"] = bad
    elif where == "gate":
        data["gates"][0]["name"] = bad
    else:
        data["name"] = bad
    with pytest.raises(ConfigError, match="control characters") as info:
        Network.from_dict(data)
    assert "\n" not in str(info.value)


def test_names_with_spaces_punctuation_and_unicode_are_accepted():
    data = _network(_pool("Pool 1 (head)", 0.0), _pool("Bassin-2", 1.0))
    data["name"] = "Canal d'essai – ouest"
    assert Network.from_dict(data).pool_names == ["Pool 1 (head)", "Bassin-2"]


# ------------------------------------------------------------------ units
@pytest.mark.parametrize(("units", "needle"), [("imperial", "'units'"), (3, "'units'"),
                                               (["si"], "'units'")])
def test_units_other_than_si_or_abstract_are_one_line_errors(units, needle):
    data = _network(_pool("A", 0.0))
    data["units"] = units
    with pytest.raises(ConfigError, match=needle) as info:
        Network.from_dict(data)
    assert "\n" not in str(info.value) and "'abstract' or 'si'" in str(info.value)


def test_units_default_to_abstract_and_si_levels_are_in_metres():
    data = _network(_pool("A", 0.0))
    del data["units"]
    assert Network.from_dict(data).units == "abstract"
    for preset in ("1d", "2d"):
        assert Network.preset(preset).units == "abstract"
        assert CanalFormulation(preset).presentation().unit == ""
    si = _form(_network(_pool("A", 0.0)))
    words = si.presentation()
    assert words.unit == "m" and words.quantity_with_unit == "level [m]"
    assert words.in_units == "in m"
    assert si.build("1S").info["units"] == "si"


def test_the_presets_fingerprints_leave_out_the_fields_they_do_not_use():
    fp = CanalFormulation("1d").fingerprint()
    assert "units" not in fp["network"] and "delay_model" not in fp["settings"]
    assert not {"offtake", "offtake_schedule", "delay", "min"} & set(fp["network"]["pools"][0])
    data = _network(_pool("A", 0.0, offtake=0.1))
    fp = _form(data, delay_model="none").fingerprint()
    assert fp["network"]["units"] == "si" and fp["network"]["pools"][0]["offtake"] == 0.1
    assert fp["settings"]["delay_model"] == "none"


# ---------------------------------------------------------------- offtake
def test_an_offtake_lowers_the_level_at_q_over_area_in_plant_and_model():
    q, area = 0.03, 2.5
    form = _form(_network(_pool("A", 0.0, area=area, offtake=q)))
    problem = form.build("1S")
    shut = np.zeros(problem.ocp.nu)
    x0 = problem.estimator.reset(problem.plant)
    np.testing.assert_allclose(_mean_rate(problem, x0, shut), [-q / area], rtol=1e-15)
    problem.plant.reset(np.random.default_rng(0))
    np.testing.assert_allclose(problem.plant.increment(np.zeros(1), 4.0), [-4.0 * q / area],
                               rtol=1e-15)


def test_an_offtake_adds_to_the_disturbance_mean_and_ignores_its_scale():
    q, area, mean, scale = 0.02, 4.0, -1e-3, 3.0
    pool = _pool("A", 0.0, area=area, offtake=q, disturbance_scale=scale)
    del pool["disturbance_mean"]
    problem = _form(_network(pool), disturbance_mean=mean).build("none")
    x0 = problem.estimator.reset(problem.plant)
    rate = _mean_rate(problem, x0, np.zeros(problem.ocp.nu))
    np.testing.assert_allclose(rate, [scale * mean - q / area], rtol=1e-14)


@pytest.mark.parametrize(("value", "needle"), [(-0.1, "greater than or equal to 0"),
                                               (float("nan"), "finite")])
def test_a_negative_or_nan_offtake_is_refused(value, needle):
    with pytest.raises(ConfigError, match=needle):
        Network.from_dict(_network(_pool("A", 0.0, offtake=value)))


# --------------------------------------------------------------- schedule
@pytest.mark.parametrize(("schedule", "needle"), [
    ([[10.0, 0.1], [5.0, 0.2]], "times must increase strictly, got 5.0 after 10.0"),
    ([[0.0, 0.1], [0.0, 0.2]], "times must increase strictly"),
    ([[0.0, float("nan")]], "finite number"),
    ([[float("nan"), 0.1]], "finite number"),
    ([[-1.0, 0.1]], "the time must be >= 0"),
    ([[0.0, -0.1]], "the withdrawal must be >= 0"),
    ([[0.0, 0.1, 2.0]], "at most 2 items"),
    ([], "at least 1 item"),
    ([1.0, 2.0], "valid list"),
])
def test_a_bad_offtake_schedule_is_one_line_naming_the_pool(schedule, needle):
    with pytest.raises(ConfigError, match=needle) as info:
        Network.from_dict(_network(_pool("A", 0.0, offtake_schedule=schedule)))
    assert "pools.0.offtake_schedule" in str(info.value) and "\n" not in str(info.value)


SCHEDULE = [[3.0, 0.02], [7.0, 0.05], [9.0, 0.0]]


def _scheduled(dt: float = 1.0, area: float = 2.0):
    form = _form(_network(_pool("A", 0.0, area=area, offtake=0.01,
                                offtake_schedule=SCHEDULE)), dt=dt)
    return form.build("1S"), area


def _exact(t: float, area: float) -> float:
    """The exact withdrawal rate of :data:`SCHEDULE` plus the offtake, per level."""
    q = 0.0
    for tk, qk in SCHEDULE:
        if t >= tk:
            q = qk
    return -(0.01 + q) / area


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_the_controllers_schedule_is_exact_at_the_grid_and_away_from_its_steps(dt):
    problem, area = _scheduled(dt)
    ocp = problem.ocp
    clock = ocp.state_groups["clock"]
    assert clock == (ocp.nx - 1,) and ocp.state_names[-1] == "clock"
    x, u = problem.estimator.reset(problem.plant), np.zeros(ocp.nu)
    tol = 0.05 / area * (1 - np.tanh(10)) / 2 * 2  # every jump's tail, twice for safety
    for t in np.arange(0.0, 12.0 + dt / 2, dt):  # the grid: steps one interval ahead
        x[clock] = t
        assert _mean_rate(problem, x, u)[0] == pytest.approx(_exact(t, area), abs=tol)
    w = SCHEDULE_WIDTH * dt
    for t in np.linspace(0.0, 12.0, 241):  # off the grid: away from the smoothed steps
        centres = np.array([tk for tk, _ in SCHEDULE]) - dt / 2
        if np.min(np.abs(t - centres)) >= 10 * w:
            x[clock] = t
            expected = _exact(t + dt / 2, area)  # each step is centred dt/2 early
            assert _mean_rate(problem, x, u)[0] == pytest.approx(expected, abs=tol)


def test_the_schedules_derivative_matches_finite_differences():
    problem, _ = _scheduled(1.0)
    ocp = problem.ocp
    fun = ca.Function("f", [ocp.x, ocp.u, ocp.p], [ocp.f])
    jac = ca.Function("J", [ocp.x, ocp.u, ocp.p], [ca.jacobian(ocp.f, ocp.x)])
    x, u = problem.estimator.reset(problem.plant), np.zeros(ocp.nu)
    c, h = ocp.nx - 1, 1e-6
    level = ocp.state_groups["level_mean"][0]
    checked = 0
    for t in (2.45, 2.5, 2.52, 6.48, 6.5, 8.51, 4.0):  # on and beside the steps' centres
        x[c] = t
        analytic = float(jac(x, u, ocp.p_default)[level, c])
        xp, xm = x.copy(), x.copy()
        xp[c], xm[c] = t + h, t - h
        fd = float(fun(xp, u, ocp.p_default)[level] - fun(xm, u, ocp.p_default)[level]) / (2 * h)
        assert analytic == pytest.approx(fd, rel=1e-6, abs=1e-9)
        checked += abs(analytic) > 1e-3
    assert checked >= 4  # the steep parts were among them


def test_the_plant_withdraws_the_exact_schedule_and_the_clock_runs():
    problem, area = _scheduled(1.0)
    plant, est = problem.plant, problem.estimator
    assert isinstance(plant, CanalPlant)
    rng = np.random.default_rng(0)
    plant.reset(rng)
    x = est.reset(plant)
    u = np.zeros(problem.ocp.nu)
    level = [plant.values[0]]
    for _ in range(12):
        plant.step(u, 1.0, rng)
        x = est.update(u, plant, 1.0)
        level.append(plant.values[0])
    expected = [10.0 + sum(_exact(s, area) for s in range(k)) for k in range(13)]
    np.testing.assert_allclose(level, expected, rtol=0, atol=1e-13)
    assert x[-1] == 12.0 and plant.time == 12.0


def test_the_plant_averages_a_step_between_grid_points():
    data = _network(_pool("A", 0.0, offtake_schedule=[[2.5, 0.2]]))
    problem = _form(data).build("none")
    plant = problem.plant
    plant.reset(np.random.default_rng(0))
    changes = []
    for _ in range(4):
        before = plant.values[0]
        plant.step(np.zeros(problem.ocp.nu), 1.0, np.random.default_rng(0))
        changes.append(plant.values[0] - before)
    np.testing.assert_allclose(changes, [0.0, 0.0, -0.1, -0.2], atol=1e-15)


def test_no_schedule_and_no_delay_means_no_extra_state():
    plain = _form(_network(_pool("A", 0.0, offtake=0.1), _pool("B", 2.0))).build("1S")
    assert plain.ocp.state_names == ("robot1_x", "level_A", "level_B", "var_A", "var_B")
    assert type(plain.plant).__name__ == "SensingPlant"
    ignored = _form(_network(_pool("A", 0.0), _pool("B", 2.0, delay=3.0)),
                    delay_model="none").build("1S")
    assert ignored.ocp.state_names == plain.ocp.state_names
    assert isinstance(ignored.plant, CanalPlant)  # the plant delays all the same


# ------------------------------------------------------------------ delay
def _step_response(tau: float, steps: int = 10, dt: float = 1.0, **settings):
    """Levels of A -> B (B delayed by ``tau``) when the gate A-B opens at step 2."""
    data = _network(_pool("A", 0.0, area=2.0), _pool("B", 2.0, area=4.0, delay=tau))
    problem = _form(data, dt=dt, **settings).build("none")
    plant = problem.plant
    rng = np.random.default_rng(0)
    plant.reset(rng)
    u = np.zeros(problem.ocp.nu)
    U, levels = [], [plant.values.copy()]
    for k in range(steps):
        u[-1] = 0.4 if k >= 2 else 0.0
        U.append(u.copy())
        plant.step(u, dt, rng)
        levels.append(plant.values.copy())
    return problem, np.array(U), np.array(levels)


@pytest.mark.parametrize("tau", [0.0, 3.0, 2.5])
def test_a_step_in_the_inflow_reaches_the_downstream_level_exactly_delay_later(tau):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, _, levels = _step_response(tau)
    t = np.arange(levels.shape[0])
    upstream = 10.0 - 0.4 / 2.0 * np.clip(t - 2.0, 0.0, None)  # the outflow acts at once
    downstream = 10.0 + 0.4 / 4.0 * np.clip(t - 2.0 - tau, 0.0, None)
    np.testing.assert_allclose(levels[:, 0], upstream, rtol=0, atol=1e-14)
    np.testing.assert_allclose(levels[:, 1], downstream, rtol=0, atol=1e-14)


def test_the_inflow_history_integrates_like_a_brute_force_sum():
    """Random step lengths, delays on and off the grid, 500 steps (the buffers grow,
    compact and drop old segments): every delayed integral equals the sum over all
    segments ever recorded."""
    from mpcbench.formulations.canal.plant import InflowHistory

    rng = np.random.default_rng(5)
    delays = np.array([0.0, 1.0, 2.5, 7.3, 40.0])
    history, t, every = InflowHistory(delays), 0.0, []
    for _ in range(500):
        dt, rate = rng.uniform(0.2, 1.5), rng.uniform(-1, 1, delays.size)
        history.push(t, t + dt, rate)
        every.append((t, t + dt, rate))
        S, E, R = (np.array(c) for c in zip(*every, strict=True))
        lo, hi = t - delays, t + dt - delays
        brute = (np.clip(np.minimum(E[:, None], hi) - np.maximum(S[:, None], lo), 0, None)
                 * R).sum(axis=0)
        np.testing.assert_allclose(history.integral(t, dt), brute, rtol=1e-12, atol=1e-12)
        t += dt
    assert history.count - history.first < 100  # only the last 40 s are kept


def test_the_controllers_shift_register_predicts_what_the_plant_does():
    problem, U, levels = _step_response(3.0)
    ocp = problem.ocp
    register = ocp.state_groups["delayed_inflow"]
    assert [ocp.state_names[i] for i in register] == [
        "delayed_inflow_B_1", "delayed_inflow_B_2", "delayed_inflow_B_3"]
    problem.plant.reset(np.random.default_rng(0))
    x0 = problem.estimator.reset(problem.plant)
    means = list(ocp.state_groups["level_mean"])
    euler, rk4 = (Transcription(ocp, integrator=m, compiled=False).functions["step"]
                  for m in ("euler", "rk4"))
    for step, exact in ((euler, True), (rk4, False)):
        X = [x0]
        for u in U:
            X.append(step(X[-1], u, ocp.p_default).full().ravel())
        gap = np.max(np.abs(np.array(X)[:, means] - levels))
        if exact:  # Euler over dt: z_k <- z_(k-1), the plant's delay exactly
            assert gap < 1e-14
        else:  # rk4 turns the register into three lags: the inflow arrives smeared out
            assert gap > 1e-3


def test_the_estimator_carries_the_applied_inflows_down_the_register():
    problem, U, _ = _step_response(3.0)
    plant, est = problem.plant, problem.estimator
    rng = np.random.default_rng(0)
    plant.reset(rng)
    x = est.reset(plant)
    register = list(problem.ocp.state_groups["delayed_inflow"])
    seen = []
    for u in U:
        plant.step(u, 1.0, rng)
        x = est.update(u, plant, 1.0)
        seen.append(x[register])
    flows = U[:, -1]
    for k, z in enumerate(seen):
        np.testing.assert_allclose(z, [flows[k - j] if k - j >= 0 else 0.0 for j in range(3)],
                                   rtol=0, atol=1e-15)


def test_delays_warn_when_rounded_or_longer_than_the_horizon():
    data = _network(_pool("A", 0.0), _pool("B", 2.0, delay=2.4))
    with pytest.warns(UserWarning, match=r"'B'.s delay 2.4 s is not a multiple of dt = 1 s; "
                      r"the controller's model delays its inflow by 2 interval\(s\), 2 s"):
        problem = _form(data).build("1S")
    assert len(problem.ocp.state_groups["delayed_inflow"]) == 2
    data["pools"][1]["delay"] = 8.0
    with pytest.warns(UserWarning, match=r"delay 8 s exceeds the horizon N·dt = 6 s"):
        _form(data, delay_model="none").build("1S")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        data["pools"][1]["delay"] = 4.0
        _form(data).build("1S")  # on the grid and within the horizon: silent


def test_a_delay_that_needs_too_many_register_states_is_one_line():
    from mpcbench.errors import FormulationError

    data = _network(_pool("A", 0.0), _pool("B", 2.0, delay=1e9))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # longer than the horizon
        with pytest.raises(FormulationError, match=r"1,000,000,000 shift-register states "
                           r"at dt = 1 s \(limit 10,000\); use a larger dt or "
                           r'delay_model = "none"'):
            _form(data).build("1S")
        assert _form(data, delay_model="none").build("1S").ocp.nx == 5


def test_a_negative_delay_or_delay_model_is_refused():
    with pytest.raises(ConfigError, match="pools.1.delay"):
        Network.from_dict(_network(_pool("A", 0.0), _pool("B", 2.0, delay=-1.0)))
    with pytest.raises(ConfigError, match="'delay_model' must be one of shift, none"):
        _form(_network(_pool("A", 0.0)), delay_model="pade")


# -------------------------------------------------------------- closed loop
def _si_canal() -> CanalFormulation:
    """A small si canal: 200 m² and 300 m² pools, an offtake, a schedule and a delay."""
    pools = [_pool("A", 0.0, area=200.0, reference=1.2, max=1.5, level0=1.2, offtake=0.02,
                   disturbance_variance=1e-6),
             _pool("B", 2.0, area=300.0, reference=1.0, max=1.3, level0=1.0, delay=2.0,
                   offtake_schedule=[[3.0, 0.05], [6.0, 0.01]], disturbance_variance=1e-6)]
    data = _network(*pools)
    for gate in data["gates"]:
        gate["flow_max"] = 0.5
    return _form(data)


@pytest.mark.parametrize("backend", [
    "casadi:ipopt", "sqp-rti:osqp", "convex-qp:osqp",
    pytest.param("cgmres:single", marks=pytest.mark.slow)])  # compiles C on a cold cache
def test_a_short_closed_loop_of_an_si_canal(backend):
    """The clock and the register in every backend family's OCP: plans succeed, the
    clock is the loop's time, the register holds the applied flows."""
    from mpcbench.closed_loop import run_closed_loop
    from mpcbench.registry import solver

    problem = _si_canal().build("1S")
    tr = Transcription(problem.solver_ocp, compiled=False)
    s = solver(backend)
    s.setup(tr, {})
    trace = run_closed_loop(problem, s, tr, seed=3, steps=8)
    assert len(trace) == 8 and set(trace["status"]) <= {"success", "acceptable"}
    np.testing.assert_array_equal(trace["state_clock"], trace["time"])
    inflow_B = trace["input_flow_A-B"].to_numpy()
    register = trace["state_delayed_inflow_B_1"].to_numpy()
    np.testing.assert_allclose(register[1:], inflow_B[:-1], rtol=1e-12, atol=1e-12)
    assert np.all(np.abs(trace["true_level_A"] - 1.2) < 0.05)


# ------------------------------------------------------------------- docs
def test_the_documented_example_network_and_study_build(tmp_path):
    """docs/networks.md's example: the network loads, the study beside it resolves and
    builds the 18-state controller it describes, with levels in m."""
    import re
    from pathlib import Path

    from mpcbench import registry
    from mpcbench.study import expand, load_study

    text = (Path(__file__).resolve().parents[1] / "docs" / "networks.md").read_text()
    network, study = re.findall(r"```toml\n(.*?)```", text, flags=re.S)
    (tmp_path / "lab_flume.toml").write_text(network)
    (tmp_path / "lab_study.toml").write_text(study)
    (run, *_) = expand(load_study(tmp_path / "lab_study.toml"))
    form = registry.formulation(run.formulation, **run.formulation_options)
    problem = form.build(run.scenario)
    assert problem.ocp.nx == 18 and form.presentation().unit == "m"
    assert len(problem.ocp.state_groups["delayed_inflow"]) == 4 + 6
