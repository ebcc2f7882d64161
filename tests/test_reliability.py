"""Faults and limits: the loop records failures, applies its fallback and goes on."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mpcbench.closed_loop import run_closed_loop
from mpcbench.solution import Status
from mpcbench.solvers.casadi_nlp import CasadiNlpSolver
from mpcbench.transcription import Transcription


def _ipopt(tr, **opts):
    s = CasadiNlpSolver("ipopt")
    s.setup(tr, opts)
    return s


def test_late_plans_count_as_failures_and_the_loop_goes_on(small_1s):
    problem, tr = small_1s
    trace = run_closed_loop(problem, _ipopt(tr), tr, seed=0, steps=5, solve_time_limit=1e-9)
    assert (trace["status"] == Status.TIME_LIMIT.value).all()
    assert trace["fallback"].all() and len(trace) == 5
    assert np.isfinite(trace["true_level_P1"]).all()


def test_run_time_limit_truncates_the_run(small_1s):
    problem, tr = small_1s
    trace = run_closed_loop(problem, _ipopt(tr), tr, seed=0, steps=1000, run_time_limit=1e-9)
    assert trace.attrs["truncated"] and len(trace) == 1


def test_nan_in_the_estimate_stops_the_run_and_keeps_the_trace(small_1s):
    problem, tr = small_1s

    class BrokenSensor:
        def __init__(self, inner):
            self.inner, self.k = inner, 0

        def reset(self, plant):
            self.k = 0
            return self.inner.reset(plant)

        def update(self, u, plant, dt):
            self.k += 1
            x = self.inner.update(u, plant, dt)
            if self.k >= 3:
                x = x.copy()
                x[2] = np.nan
            return x

    broken = dataclasses.replace(problem, estimator=BrokenSensor(problem.estimator))
    trace = run_closed_loop(broken, _ipopt(tr), tr, seed=0, steps=10)
    assert len(trace) == 3 and trace["status"].iloc[-1] == Status.NUMERICAL_ERROR.value


def test_infeasible_bounds_are_a_failed_status_with_fallback(small_1s):
    problem, _ = small_1s
    ocp = problem.ocp
    x_lb = ocp.x_lb.copy()
    x_lb[0] = 5.0  # the robot starts at 1.25: the initial state violates its bound
    tr = Transcription(dataclasses.replace(ocp, x_lb=x_lb, name=ocp.name + "_infeasible"))
    trace = run_closed_loop(problem, _ipopt(tr, max_iter=50), tr, seed=0, steps=3)
    assert trace["fallback"].all()
    assert set(trace["status"]) <= {s.value for s in Status if not s.ok}


@pytest.mark.slow  # the default run has Ctrl-C in tests/test_interruptions.py
def test_sigint_stops_cleanly_and_a_resumed_study_completes(tmp_path):
    study = tmp_path / "int.toml"
    study.write_text(
        'name = "int"\nscenarios = ["1S"]\nseeds = 5\nduration = 12.0\nexecutor = "serial"\n'
        '[formulation_options]\nnetwork = "1d"\nsettings = { N = 8 }\n')
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "mpcbench.cli", "run", str(study), "-o", str(out), "-q",
           "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and len(list((out / "runs").glob("*.parquet"))) < 1:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "finished runs are saved" in err
    assert "Traceback" not in err
    kept = list((out / "runs").glob("*.parquet"))
    assert 1 <= len(kept) < 5
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert len(list((out / "runs").glob("*.parquet"))) == 5


@pytest.mark.slow  # the default run has every executor's hang in tests/test_time_limits.py
def test_a_hung_run_is_killed_and_the_study_goes_on(tmp_path, monkeypatch):
    import json

    from mpcbench.results import ResultsStore
    from mpcbench.runner import execute
    from mpcbench.study import expand, parse_study

    monkeypatch.setenv("MPCBENCH_HANG_GRACE", "3")
    study = parse_study({
        "name": "hang", "scenarios": ["1S"], "seeds": 2, "duration": 4.0,
        "run_time_limit": 1.0, "formulation_options": {"network": "1d",
                                                       "settings": {"N": 6}},
        "solvers": [{"name": "fault:stuck", "options": {"seconds": 1e6}},
                    {"name": "casadi:ipopt"}]})
    # compile the ipopt runs' code first: from a cold cache their first step alone can
    # outlast the short grace, and they would be killed as hung
    warm = [r for r in expand(study) if r.solver == "casadi:ipopt"][:1]
    execute(warm, ResultsStore(tmp_path / "warm"), executor="serial", show_progress=False)
    store = ResultsStore(tmp_path)
    t0 = time.time()
    done = execute(expand(study), store, executor="process", workers=2,
                   show_progress=False).done
    assert time.time() - t0 < 120
    assert len(done) == 2 and all("ipopt" in rid for rid in done)
    failed = json.loads((tmp_path / "failed_runs.json").read_text())
    assert len(failed) == 2 and all("killed" in msg for msg in failed.values())


def test_a_backend_that_raises_fails_its_runs_only(tmp_path):
    """A buggy plugin (``fault:raise``) costs its own runs, recorded with the error;
    the other backend's runs of the same study finish, and a re-run retries only the
    failed ones."""
    import json

    from mpcbench.results import ResultsStore
    from mpcbench.runner import execute
    from mpcbench.study import expand, parse_study

    study = parse_study({
        "name": "buggy", "scenarios": ["1S"], "seeds": 2, "duration": 3.0,
        "formulation_options": {"network": "1d", "settings": {"N": 6}},
        "solvers": [{"name": "fault:raise"}, {"name": "casadi:ipopt"}]})
    store = ResultsStore(tmp_path)
    outcome = execute(expand(study), store, executor="serial", show_progress=False)
    done = outcome.done
    assert len(done) == 2 and all("ipopt" in rid for rid in done)
    failed = json.loads((tmp_path / "failed_runs.json").read_text())
    assert failed == outcome.failed
    assert len(failed) == 2 and all("injected backend bug" in m for m in failed.values())
    # re-run: the finished runs are skipped, only the failed ones are tried again
    again = execute(expand(study), store, executor="serial", show_progress=False)
    assert again.done == [] and sorted(again.skipped) == sorted(done)
    assert again.failed.keys() == failed.keys()
    assert sorted(store.run_ids()) == sorted(done)
    assert json.loads((tmp_path / "failed_runs.json").read_text()).keys() == failed.keys()


def test_faulty_backends_are_survived_by_the_loop(small_1s):
    from mpcbench.faults import FaultSolver

    problem, tr = small_1s
    for variant in ("nan", "fail"):
        solver = FaultSolver(variant)
        solver.setup(tr, {})
        trace = run_closed_loop(problem, solver, tr, seed=0, steps=4)
        assert trace["fallback"].all() and np.isfinite(trace["true_level_P1"]).all()


def test_cgmres_made_to_diverge_fails_cleanly_in_closed_loop(small_1s):
    from mpcbench.solvers.cgmres import CgmresSolver

    problem, tr = small_1s
    solver = CgmresSolver("single")
    solver.setup(tr, {"zeta": 1e9, "init": "newton", "reinit_tol": 1e9, "f_max": 1e-3})
    trace = run_closed_loop(problem, solver, tr, seed=0, steps=6)
    assert len(trace) == 6 and np.isfinite(trace["true_level_P1"]).all()
    assert trace["fallback"].any()
    assert set(trace.loc[trace["fallback"], "status"]) <= {s.value for s in Status if not s.ok}


def test_a_qp_solver_that_raises_is_a_failed_status(small_1s, monkeypatch):
    import qpsolvers

    from mpcbench.solvers.sqp import SqpSolver

    problem, tr = small_1s

    def boom(*args, **kwargs):
        raise RuntimeError("injected QP crash")

    monkeypatch.setattr(qpsolvers, "solve_problem", boom)
    solver = SqpSolver("piqp")
    solver.setup(tr, {})
    trace = run_closed_loop(problem, solver, tr, seed=0, steps=3)
    assert trace["fallback"].all() and len(trace) == 3


def test_per_backend_solve_time_limit_overrides_the_studys():
    from mpcbench.study import expand, parse_study

    study = parse_study({"name": "x", "scenarios": ["1S"], "seeds": 1, "solve_time_limit": 2.0,
                         "solvers": [{"name": "casadi:ipopt", "solve_time_limit": 0.5},
                                     {"name": "casadi:fatrop"}]})
    limits = {r.solver: r.solve_time_limit for r in expand(study)}
    assert limits == {"casadi:ipopt": 0.5, "casadi:fatrop": 2.0}
