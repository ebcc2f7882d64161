"""Hard time limits: a solve is stopped at its limit whatever the backend does, in every
executor; a backend stuck in native code costs its run only; normal runs are unchanged."""

from __future__ import annotations

import dataclasses
import json
import signal
import time

import numpy as np
import pandas as pd
import pytest

from mpcbench import study as study_module
from mpcbench.closed_loop import run_closed_loop
from mpcbench.deadline import RUN, SOLVE, Deadlines, SolveTimeout
from mpcbench.faults import FaultSolver
from mpcbench.results import ResultsStore
from mpcbench.runner import execute
from mpcbench.solution import Status
from mpcbench.study import DEFAULT_SOLVE_TIME_LIMIT, expand, parse_study

INF = float("inf")


def test_a_python_level_hang_is_cut_at_its_deadline_and_the_alarm_is_put_away():
    def handler(signum, frame):
        raise AssertionError("the previous handler must not be called")

    before = signal.signal(signal.SIGALRM, handler)
    try:
        slots = [0.0, 0.0]
        with Deadlines(0.2, None, slots) as clock:
            assert slots == [INF, INF]
            t0 = time.monotonic()
            seen: list[float] = []
            result, cut = clock.call(lambda: seen.append(slots[SOLVE]) or time.sleep(30))
            took = time.monotonic() - t0
            assert result is None and cut and 0.2 <= took < 2.0
            assert t0 + 0.2 <= seen[0] <= t0 + 0.3  # the deadline was published
            assert slots[SOLVE] == INF  # and withdrawn
            assert clock.call(lambda: 7) == (7, False)  # the next call starts afresh
        assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
        assert signal.getsignal(signal.SIGALRM) is handler
    finally:
        signal.signal(signal.SIGALRM, before)


def test_a_backend_that_swallows_the_timeout_still_counts_as_cut():
    def stubborn():
        try:
            time.sleep(30)
        except SolveTimeout:
            return "late plan"

    with Deadlines(0.1, None) as clock:
        assert clock.call(stubborn) == ("late plan", True)


def test_the_run_deadline_cuts_a_solve_whose_own_limit_is_far():
    slots = [0.0, 0.0]
    with Deadlines(100.0, 0.2, slots) as clock:
        assert slots[RUN] < INF
        t0 = time.monotonic()
        assert clock.call(time.sleep, 30) == (None, True)
        assert time.monotonic() - t0 < 2.0
    assert slots == [INF, INF]


def test_without_limits_nothing_is_armed():
    with Deadlines(None, None) as clock:
        assert clock.call(lambda: signal.getitimer(signal.ITIMER_REAL)) == ((0.0, 0.0), False)


def _hang(tr, seconds=1e6):
    solver = FaultSolver("hang")
    solver.setup(tr, {"seconds": seconds})
    return solver


def test_a_hanging_solve_is_abandoned_counted_and_the_loop_goes_on(small_1s):
    problem, tr = small_1s
    t0 = time.monotonic()
    trace = run_closed_loop(problem, _hang(tr), tr, seed=0, steps=3, solve_time_limit=0.2)
    assert time.monotonic() - t0 < 10
    assert len(trace) == 3 and (trace["status"] == Status.TIME_LIMIT.value).all()
    assert trace["fallback"].all() and np.isfinite(trace["true_level_P1"]).all()
    assert ((trace["solve_time"] >= 0.2) & (trace["solve_time"] < 1.5)).all()


def test_the_run_time_limit_stops_a_hanging_solve_and_truncates(small_1s):
    problem, tr = small_1s
    trace = run_closed_loop(problem, _hang(tr), tr, seed=0, steps=50, solve_time_limit=100.0,
                            run_time_limit=0.3)
    assert trace.attrs["truncated"] and len(trace) == 1
    assert trace["status"].iloc[0] == Status.TIME_LIMIT.value


def test_limits_that_are_not_reached_change_nothing(small_1s):
    from mpcbench.solvers.casadi_nlp import CasadiNlpSolver

    problem, tr = small_1s
    solver = CasadiNlpSolver("ipopt")
    solver.setup(tr, {})
    free = run_closed_loop(problem, solver, tr, seed=3, steps=6)
    limited = run_closed_loop(problem, solver, tr, seed=3, steps=6,
                              solve_time_limit=DEFAULT_SOLVE_TIME_LIMIT, run_time_limit=600.0)
    cols = [c for c in free.columns if c.startswith(("true_", "state_", "input_", "status",
                                                     "iterations", "cost", "fallback"))]
    assert len(cols) > 10
    pd.testing.assert_frame_equal(free[cols], limited[cols], check_exact=True)


def test_the_default_limit_is_documented_applied_and_kept_out_of_the_run_id():
    study = parse_study({"name": "d", "formulation": "tanks", "scenarios": ["sensing"],
                         "seeds": 1})
    run = expand(study)[0]
    assert run.solve_time_limit is None and run.solve_limit == DEFAULT_SOLVE_TIME_LIMIT
    assert "solve_time_limit" not in run.config
    assert f"default {DEFAULT_SOLVE_TIME_LIMIT:g} s" in study_module.__doc__
    assert DEFAULT_SOLVE_TIME_LIMIT < 35.0  # stops the 35 s step a user met


def _limit_runs() -> list:
    """Four misbehaving runs and a good one, each of 3 one-second steps:

    hang (Python-level, solve limit), stuck (native, solve limit), stuck (native, run
    limit), hang (Python-level, run limit), and sqp-rti:osqp."""
    study = parse_study({
        "name": "limits", "formulation": "tanks", "scenarios": ["sensing"], "seeds": 1,
        "duration": 3.0, "solve_time_limit": 0.3,
        "solvers": [{"name": "fault:hang", "label": "hang-solve"},
                    {"name": "fault:stuck", "label": "stuck-solve"},
                    {"name": "fault:stuck", "label": "stuck-run", "solve_time_limit": 1e3},
                    {"name": "fault:hang", "label": "hang-run", "solve_time_limit": 1e3},
                    {"name": "sqp-rti:osqp"}]})
    runs = expand(study)
    return [dataclasses.replace(r, run_time_limit=0.5) if r.solver_label.endswith("-run")
            else r for r in runs]


@pytest.mark.parametrize("executor", ["serial", "process",
                                      pytest.param("dask", marks=pytest.mark.slow)])
def test_every_executor_stops_what_hangs_and_the_other_runs_go_on(tmp_path, monkeypatch,
                                                                   executor):
    if executor == "dask":
        pytest.importorskip("dask.distributed")
    monkeypatch.setenv("MPCBENCH_HANG_GRACE", "2")
    store = ResultsStore(tmp_path)
    t0 = time.monotonic()
    outcome = execute(_limit_runs(), store, executor=executor, workers=2, show_progress=False)
    assert time.monotonic() - t0 < 120
    label = {rid: rid.split("__")[1] for rid in outcome.done + list(outcome.failed)}
    assert sorted(label[r] for r in outcome.done) == ["hang-run", "hang-solve", "sqp-rti-osqp"]
    failed = {label[r]: msg for r, msg in outcome.failed.items()}
    assert failed.keys() == {"stuck-solve", "stuck-run"}
    assert failed["stuck-solve"].startswith("HungRunError: a solve ran past its "
                                            "solve_time_limit of 0.3 s by more than 2 s")
    assert failed["stuck-run"].startswith("HungRunError: the run ran past its "
                                          "run_time_limit of 0.5 s by more than 2 s")
    assert json.loads((tmp_path / "failed_runs.json").read_text()) == outcome.failed
    by_label = {label[r]: r for r in outcome.done}
    hang = store.trace(by_label["hang-solve"])
    assert len(hang) == 3 and (hang["status"] == Status.TIME_LIMIT.value).all()
    cut = store.meta(by_label["hang-run"])["metrics"]
    assert cut["truncated"] and store.trace(by_label["hang-run"])["fallback"].all()


def test_a_one_run_study_is_supervised_too(tmp_path, monkeypatch):
    monkeypatch.setenv("MPCBENCH_HANG_GRACE", "1")
    run = next(r for r in _limit_runs() if r.solver_label == "stuck-solve")
    t0 = time.monotonic()
    outcome = execute([run], ResultsStore(tmp_path), executor="process", workers=4,
                      show_progress=False)
    assert time.monotonic() - t0 < 60
    assert [rid.split("__")[1] for rid in outcome.failed] == ["stuck-solve"]
    assert "killed" in next(iter(outcome.failed.values()))


def test_a_bad_grace_setting_is_one_line(tmp_path, monkeypatch):
    from mpcbench.errors import ConfigError

    monkeypatch.setenv("MPCBENCH_HANG_GRACE", "soon")
    with pytest.raises(ConfigError, match="MPCBENCH_HANG_GRACE='soon'"):
        execute(_limit_runs()[-1:], ResultsStore(tmp_path), executor="serial",
                show_progress=False)
