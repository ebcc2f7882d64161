"""Pre-flight: every problem of a study is built once, in the parent, before any run starts.

A typo in the formulation options, a setting the formulation refuses, an unreadable
network file or a duration shorter than one sampling interval then stops the study
with one line naming the scenario, before any worker starts and before anything is
written. The built problems also give each run its default duration and the size of
the study, which is refused above :data:`MAX_RUNS`, :data:`MAX_STEPS_PER_RUN` or
:data:`MAX_HORIZON` unless forced.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from typing import Any

from mpcbench import registry
from mpcbench.errors import ConfigError, MpcbenchError, one_line
from mpcbench.inputs import run_inputs
from mpcbench.study import RunSpec

#: most runs in one study without ``--force``
MAX_RUNS = 10_000
#: most closed-loop steps in one run without ``--force``
MAX_STEPS_PER_RUN = 1_000_000
#: longest prediction horizon (intervals ``N``) without ``--force``
MAX_HORIZON = 10_000


@dataclass(frozen=True)
class ProblemFacts:
    """What the parent keeps of a built problem."""

    sampling_time: float
    duration: float
    horizon: int


def describe(exc: BaseException) -> str:
    """One line for an exception: our own errors by message, others with their type."""
    text = str(exc) if isinstance(exc, MpcbenchError) else f"{type(exc).__name__}: {exc}"
    return one_line(text)


def options_key(formulation: str, options: dict[str, Any]) -> str:
    """A formulation and its options as one hashable key."""
    return json.dumps([formulation, options], sort_keys=True, default=str)


def build_formulation(name: str, options: dict[str, Any]) -> Any:
    """Formulation ``name`` built with ``options``; any failure is a one-line ConfigError."""
    try:
        return registry.formulation(name, **options)
    except MpcbenchError as exc:
        raise ConfigError(describe(exc)) from None
    except Exception as exc:  # noqa: BLE001 - any failure of a plugin becomes one line
        shown = json.dumps(options, sort_keys=True, default=str)
        raise ConfigError(f"formulation {name!r} with formulation_options {shown}: "
                          f"{describe(exc)}") from None


def scenario_error(run: RunSpec, exc: BaseException) -> ConfigError:
    """The one-line error for a scenario of ``run`` whose problem cannot be built."""
    return ConfigError(f"scenario {run.scenario!r} of formulation {run.formulation!r}: "
                       f"{describe(exc)}")


def _facts(form: Any, run: RunSpec) -> ProblemFacts:
    try:
        problem = form.build(run.scenario)
        return ProblemFacts(float(problem.sampling_time), float(problem.duration),
                            int(problem.ocp.N))
    except Exception as exc:  # noqa: BLE001 - any failure of a plugin becomes one line
        raise scenario_error(run, exc) from None


def check_run_count(n_runs: int, force: bool = False) -> None:
    """Refuse more than :data:`MAX_RUNS` runs unless ``force`` (checked before expanding)."""
    if n_runs > MAX_RUNS and not force:
        raise ConfigError(f"study too large: {n_runs:,} runs (limit {MAX_RUNS:,}); "
                          "pass --force to run it anyway")


def _check_size(runs: list[RunSpec], facts: dict[str, ProblemFacts],
                horizon_only: bool = False) -> None:
    steps = [round(r.duration / facts[r.group_key[0]].sampling_time) for r in runs]
    horizon = max(f.horizon for f in facts.values())
    if horizon_only and horizon > MAX_HORIZON:
        raise ConfigError(f"prediction horizon N up to {horizon:,} (limit {MAX_HORIZON:,}); "
                          "pass --force to use it anyway")
    if horizon_only:
        return
    if len(runs) > MAX_RUNS or max(steps) > MAX_STEPS_PER_RUN or horizon > MAX_HORIZON:
        raise ConfigError(
            f"study too large: {len(runs):,} runs, up to {max(steps):,} steps per run "
            f"({sum(steps):,} steps in all), horizon N up to {horizon:,} (limits: "
            f"{MAX_RUNS:,} runs, {MAX_STEPS_PER_RUN:,} steps per run, N {MAX_HORIZON:,}); "
            "pass --force to run it anyway")


def prepare(runs: list[RunSpec], force: bool = False,
            horizon_only: bool = False) -> list[RunSpec]:
    """``runs`` checked and completed: every distinct problem built once, durations and
    :mod:`inputs <mpcbench.inputs>` (file hashes, version, fingerprint) filled in.

    Raises :class:`ConfigError` (one line naming the scenario or field) when a problem
    cannot be built, a duration is shorter than the sampling time, or, unless
    ``force``, the study exceeds the size limits (``horizon_only``: the horizon's
    alone, for commands that do not run the study's runs). Runs prepared before pass
    unchanged.
    """
    if all(r.duration is not None and r.inputs is not None for r in runs):
        return runs
    forms: dict[str, Any] = {}
    inputs: dict[str, dict[str, Any]] = {}
    facts: dict[str, ProblemFacts] = {}
    out = []
    for run in runs:
        okey, pkey = options_key(run.formulation, run.formulation_options), run.group_key[0]
        if okey not in forms:
            forms[okey] = build_formulation(run.formulation, run.formulation_options)
            inputs[okey] = run_inputs(forms[okey], run.formulation, run.formulation_options)
        if pkey not in facts:
            facts[pkey] = _facts(forms[okey], run)
        fact = facts[pkey]
        duration = fact.duration if run.duration is None else run.duration
        if duration < fact.sampling_time:
            raise ConfigError(f"duration {duration:g} s of scenario {run.scenario!r} is "
                              f"shorter than its sampling time {fact.sampling_time:g} s")
        out.append(replace(run, duration=duration, inputs=inputs[okey]))
    if out and not force:
        _check_size(out, facts, horizon_only)
    return out
