"""Reference numbers of the shipped formulations: a restructuring must leave them as they are.

Writes one ``.npz`` of

* the built OCP's expressions evaluated at seeded random points: dynamics ``f``,
  stage cost ``l`` and each of its named terms (the chance barrier among them) and
  the path inequalities ``g`` (keys ``<case>/<what>``);
* three steps of plant and estimator under seeded random inputs: the controller
  state (which the compiled variance step, the proximities and the mean drift make)
  and the plant's true values (keys ``<case>/estimate``, ``<case>/plant``);
* closed-loop traces of a few scenarios with a deterministic backend on the
  virtual machine (no C compiler involved), every numeric column but the timings
  (keys ``<case>/trace``, with the column names in ``<case>/trace_columns``);
* the numerical environment the traces were made in (key ``environment``,
  :func:`environment`): the expressions and the plant and estimator steps are the same
  bits on any machine, but the traces run an iterative QP solver whose last bits (and
  so, after a few dozen closed-loop steps, its iteration counts and the robots' paths)
  depend on the library versions and on the vector instructions the CPU offers.

``tests/test_formulation_reference.py`` rebuilds the same numbers from the code
under test and asserts they are bit for bit the stored ones. To regenerate (only
when a change of the numbers is intended), from the root of the tree::

    PYTHONPATH=$PWD python tests/data/make_formulation_reference.py \\
        tests/data/formulation_reference.npz

``--steps`` and ``--horizon`` make longer references (e.g. ``--steps 100 --horizon
30`` for the default horizon); the stored file uses the defaults below.
"""

from __future__ import annotations

import argparse
import json
import platform
import zlib
from typing import Any

import numpy as np

from mpcbench import registry
from mpcbench.closed_loop import run_closed_loop
from mpcbench.runner import package_versions
from mpcbench.transcription import Transcription

#: case name -> (formulation, options without the horizon, scenario)
CASES: dict[str, tuple[str, dict[str, Any], str]] = {
    **{f"canal_1d_{s}": ("canal", {"network": "1d"}, s)
       for s in ("none", "1S", "2S", "1SA", "2SA")},
    **{f"canal_2d_{s}": ("canal", {"network": "2d"}, s) for s in ("none", "1S", "1SA", "2SA")},
    "canal_1d_1S_lifted": ("canal", {"network": "1d", "settings": {"chance_form": "lifted"}},
                           "1S"),
    "canal_1d_2S_calm": ("canal", {"network": "1d", "settings": {"regime": "calm"}}, "2S"),
    **{f"tanks_{s}": ("tanks", {}, s) for s in ("fixed", "sensing", "actuating")},
    **{f"field_{s}": ("field", {}, s) for s in ("fixed", "1drone", "2drones")},
}

#: cases run in closed loop, and the backend
TRACED = ("canal_1d_none", "canal_1d_1S", "canal_1d_2SA", "canal_2d_1SA",
          "canal_1d_1S_lifted", "tanks_sensing", "field_1drone")
BACKEND = "sqp-rti:osqp"
STEPS, HORIZON, SEED, POINTS = 40, 10, 7, 6


def problem(case: str, horizon: int):
    """The problem of ``case`` with ``N = horizon``."""
    name, options, scenario = CASES[case]
    options = dict(options)
    options["settings"] = {**options.get("settings", {}), "N": horizon}
    return registry.formulation(name, **options).build(scenario)


def _box(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, centre: np.ndarray,
         spread: float) -> np.ndarray:
    """Uniform in the box, or ``centre ± spread`` where it is unbounded."""
    lo = np.where(np.isfinite(lo), lo, centre - spread)
    hi = np.where(np.isfinite(hi), hi, centre + spread)
    return rng.uniform(lo, hi)


def expression_values(prob, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """``f``, ``l``, each cost term and ``g`` at :data:`POINTS` random points."""
    ocp = prob.ocp
    x0 = prob.estimator.reset(prob.plant)
    variances = np.asarray(ocp.state_groups[ocp.chance_constraint.variance_group])
    out: dict[str, list] = {}
    terms = {k: _function(ocp, v) for k, v in ocp.cost_terms.items()}
    funs = ocp.functions()
    for _ in range(POINTS):
        x = _box(rng, ocp.x_lb, ocp.x_ub, x0, 1.0)
        x[variances] = rng.uniform(-0.01, 0.3, variances.size)
        u = _box(rng, ocp.u_lb, ocp.u_ub, np.full(ocp.nu, -0.5), 0.5)
        args = (x, u, ocp.p_default)
        out.setdefault("f", []).append(np.asarray(funs["f"](*args)).ravel())
        out.setdefault("l", []).append(np.asarray(funs["l"](*args)).ravel())
        for k, fun in terms.items():
            out.setdefault(f"term_{k}", []).append(np.asarray(fun(*args)).ravel())
        if "g" in funs:
            out.setdefault("g", []).append(np.asarray(funs["g"](*args)).ravel())
    return {k: np.array(v) for k, v in out.items()}


def _function(ocp, expr):
    import casadi as ca

    return ca.Function("term", [ocp.x, ocp.u, ocp.p], [expr])


def plant_and_estimator(prob, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Controller state and true values over three steps of random inputs."""
    ocp, plant, est = prob.ocp, prob.plant, prob.estimator
    plant.reset(rng)
    states, truth = [est.reset(plant)], [list(plant.record().values())]
    for _ in range(3):
        u = _box(rng, ocp.u_lb, ocp.u_ub, np.full(ocp.nu, -0.5), 0.5)
        plant.step(u, prob.sampling_time, rng)
        states.append(est.update(u, plant, prob.sampling_time))
        truth.append(list(plant.record().values()))
    return {"estimate": np.array(states), "plant": np.array(truth, dtype=float)}


def _timing(column: str) -> bool:
    """Whether a trace column holds a wall-clock time (which no rerun reproduces)."""
    return column == "solve_time" or column.startswith("extra_t_") or column.endswith("_time")


def trace(prob, steps: int) -> dict[str, np.ndarray]:
    """The closed loop's numeric columns but timings, and their names."""
    tr = Transcription(prob.ocp, compiled=False)
    solver = registry.solver(BACKEND)
    solver.setup(tr, {})
    frame = run_closed_loop(prob, solver, tr, seed=SEED, steps=steps)
    cols = [c for c in frame.columns if c != "status" and not _timing(c)]
    values = frame[cols].to_numpy(dtype=float)
    return {"trace": values, "trace_columns": np.array(cols),
            "trace_status": frame["status"].to_numpy(dtype=str)}


#: the libraries whose versions decide the traces' last bits
TRACE_LIBRARIES = ("casadi", "numpy", "scipy", "osqp", "qdldl")


def environment() -> str:
    """The numerical environment the traces depend on, as JSON: library versions, the
    machine and the CPU features NumPy dispatches its loops on."""
    from numpy._core._multiarray_umath import __cpu_features__

    return json.dumps({"libraries": package_versions(TRACE_LIBRARIES),
                       "machine": platform.machine(),
                       "cpu_features": sorted(k for k, on in __cpu_features__.items() if on)},
                      sort_keys=True)


def reference(steps: int = STEPS, horizon: int = HORIZON, traced=TRACED
              ) -> dict[str, np.ndarray]:
    """Every stored array, by key."""
    out: dict[str, np.ndarray] = {}
    for case in CASES:
        prob = problem(case, horizon)
        rng = np.random.default_rng(zlib.crc32(case.encode()))
        parts = {**expression_values(prob, rng), **plant_and_estimator(prob, rng)}
        if case in traced:
            parts.update(trace(problem(case, horizon), steps))
        out.update({f"{case}/{k}": v for k, v in parts.items()})
    out["environment"] = np.array(environment())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", help="the .npz to write")
    parser.add_argument("--steps", type=int, default=STEPS)
    parser.add_argument("--horizon", type=int, default=HORIZON)
    args = parser.parse_args()
    np.savez_compressed(args.out, **reference(args.steps, args.horizon))


if __name__ == "__main__":
    main()
