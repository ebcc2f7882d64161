"""The solver backend contract: one base class every backend builds on.

A backend subclasses :class:`Backend` and writes only what is its own:

* class data — ``family``, ``variants``, ``description``, ``Options`` (a
  :class:`~mpcbench.options.BackendOptions` model, a docstring per option),
  ``capabilities`` (:class:`Capabilities`: what problems it takes) and
  ``suite`` (the variants and options cross-backend suites and tests run);
* ``unavailable(variant)`` — why a variant cannot run here (a missing package), if so;
* ``prepare(transcription, opts)`` — set up on the common NLP, options validated;
* ``solve_from(x0, p, guess, clock)`` — one solve from a valid initial state;
* ``reset()`` — forget everything a previous run left.

The base owns the rest, once for every backend: the variant check (one error,
:class:`~mpcbench.errors.UnknownVariantError`), availability, option validation, the
capability check at set-up, the invalid-initial-state guard (status
``invalid_input``), the timing of each solve, the per-solve deadline
(:class:`SolveClock`) and the interrupt check after native code returns
(:mod:`mpcbench.interrupt`). A plain class with the same methods still works as a
backend (the :class:`~mpcbench.solution.Solver` protocol); the base is the short way.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from mpcbench import interrupt
from mpcbench.errors import ConfigError, SolverUnavailableError, UnknownVariantError
from mpcbench.ocp import OCP
from mpcbench.options import BackendOptions, parse_options
from mpcbench.solution import Solution, Status

#: the forms a chance constraint of an OCP comes in (see :func:`chance_form`)
CHANCE_FORMS = ("joint", "lifted")


@dataclass(frozen=True)
class Capabilities:
    """What problems a backend takes, as data: checked before any work starts."""

    #: takes OCPs with path inequalities ``g(x, u, p) <= 0``
    path_inequalities: bool = True
    #: takes inputs bounded on one side only
    one_sided_input_bounds: bool = True
    #: forms of a stated chance constraint it takes (:func:`chance_form`)
    chance_forms: tuple[str, ...] = CHANCE_FORMS
    #: cannot run without a C compiler (a backend that falls back to CasADi's VM can)
    needs_compiler: bool = False
    #: starts from the closed loop's guess and its own previous multipliers
    warm_start: bool = True
    #: honours the ``time_limit`` option per solve
    time_limit: bool = True
    #: how to get a problem it refuses, appended to the refusal (e.g. a formulation option)
    note: str = ""
    #: what the backend solves instead of the formulation's NLP, in a few words (empty: the
    #: NLP itself, to its tolerance); a study checks such a backend's applied plans on the
    #: NLP along the loop by default (:data:`mpcbench.study.APPROXIMATION_CHECK_EVERY`)
    approximates: str = ""


def chance_form(ocp: OCP) -> str | None:
    """The form of the OCP's chance constraint (thesis (4.29)–(4.31)); ``None`` if it states none.

    ``"joint"``: the barrier on the joint probability sits in the stage cost; ``"lifted"``:
    the joint probability is lifted into an input bounded by a path inequality
    (:attr:`~mpcbench.ocp.ChanceConstraint.lifted`). Other path inequalities (a process'
    rate limits) may come with either.
    """
    if ocp.chance_constraint is None:
        return None
    return "lifted" if ocp.chance_constraint.lifted else "joint"


def refusal(capabilities: Capabilities, ocp: OCP, backend: str, problem: str) -> str | None:
    """One line naming ``backend`` and ``problem`` if it cannot take ``ocp``; else ``None``."""
    from mpcbench.codegen import find_compiler

    why = None
    form = chance_form(ocp)
    if ocp.ng and not capabilities.path_inequalities:
        why = f"it has {ocp.ng} path inequalities g(x, u, p) <= 0 per stage"
        if form == "lifted":
            why += " (the chance constraint in the lifted form among them)"
    elif form is not None and form not in capabilities.chance_forms:
        why = (f"its chance constraint is in the {form} form (accepted: "
               f"{', '.join(capabilities.chance_forms) or 'none'})")
    elif not capabilities.one_sided_input_bounds:
        lo, hi = np.isfinite(ocp.u_lb), np.isfinite(ocp.u_ub)
        one_sided = [ocp.input_names[i] for i in np.flatnonzero(lo != hi)]
        if one_sided:
            why = f"inputs bounded on one side only: {', '.join(one_sided)}"
    if why is None and capabilities.needs_compiler and find_compiler() is None:
        why = "there is no C compiler here (set MPCBENCH_CC or install gcc)"
    if why is None:
        return None
    note = f"; {capabilities.note}" if capabilities.note else ""
    return f"{backend} cannot take {problem}: {why}, which {backend} does not accept{note}"


def capabilities_of(cls: type) -> Capabilities:
    """A backend class's declared capabilities (a class without any: it takes everything)."""
    caps = getattr(cls, "capabilities", None)
    return caps if isinstance(caps, Capabilities) else Capabilities()


def check_variant(cls: type, variant: str | None) -> str:
    """``variant`` of backend class ``cls`` (its first one if ``None``), or the one error."""
    variants = tuple(getattr(cls, "variants", ()))
    if variant is None:
        if not variants:
            raise UnknownVariantError(f"solver {cls.family!r} declares no variants")
        return variants[0]
    if variant not in variants + tuple(getattr(cls, "hidden_variants", ())):
        raise UnknownVariantError(
            f"unknown solver '{cls.family}:{variant}'; choose a variant of "
            f"{cls.family!r}: "
            + ", ".join(f"{cls.family}:{v}" for v in variants))
    return variant


@dataclass
class SolveClock:
    """The wall clock of one solve: started by :meth:`Backend.solve`, with its deadline."""

    limit: float | None = None
    started: float = field(default_factory=time.perf_counter)

    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def expired(self) -> bool:
        """Past the ``time_limit`` option (never without one)."""
        return self.limit is not None and self.elapsed() > self.limit


def invalid_initial_state(x0: np.ndarray, nlp: Any) -> Solution | None:
    """The ``invalid_input`` solution for an initial state of wrong size or not finite."""
    names = nlp.ocp.state_names
    if x0.size != nlp.nx:
        message = f"initial state has {x0.size} numbers, expected {nlp.nx}"
    elif not np.all(np.isfinite(x0)):
        bad = [names[i] for i in np.flatnonzero(~np.isfinite(x0))]
        message = f"non-finite initial state: {', '.join(bad)}"
    else:
        return None
    start = np.nan_to_num(x0) if x0.size == nlp.nx else np.zeros(nlp.nx)
    return Solution(X=np.tile(start, (nlp.N + 1, 1)), U=np.zeros((nlp.N, nlp.nu)),
                    status=Status.INVALID_INPUT, extras={"message": message})


class Backend:
    """Base of the solver backends (see the module docstring for what a subclass writes)."""

    family: ClassVar[str] = ""
    variants: ClassVar[tuple[str, ...]] = ()
    #: variants accepted by name but not listed (e.g. plugins a build may lack)
    hidden_variants: ClassVar[tuple[str, ...]] = ()
    description: ClassVar[str] = ""
    #: ``False`` keeps the backend out of ``mpcbench list`` (it still runs in studies)
    listed: ClassVar[bool] = True
    capabilities: ClassVar[Capabilities] = Capabilities()
    Options: ClassVar[type[BackendOptions]] = BackendOptions
    #: option defaults of this family over those of :attr:`Options`
    option_defaults: ClassVar[Mapping[str, Any]] = {}
    #: native status -> shared status; anything not in it maps to ``numerical_error``
    status_table: ClassVar[Mapping[Any, Status]] = {}
    #: what cross-backend suites (``mpcbench bench``, the contract tests) run by
    #: default: variant -> options
    suite: ClassVar[Mapping[str, Mapping[str, Any]]] = {}
    #: ``False`` leaves the backend out of the generated contract tests (fault injection)
    contract: ClassVar[bool] = True

    def __init__(self, variant: str | None = None):
        cls = type(self)
        self.variant = check_variant(cls, variant)
        self.name = f"{cls.family}:{self.variant}"
        reason = cls.unavailable(self.variant)
        if reason is not None:
            raise SolverUnavailableError(f"{self.name}: {reason}")
        self.nlp: Any = None
        self.opts: Any = None

    # ------------------------------------------------------------ class data
    @classmethod
    def unavailable(cls, variant: str) -> str | None:
        """Why ``variant`` cannot run on this machine (one line), or ``None``."""
        return None

    @classmethod
    def available_variants(cls) -> list[str]:
        return [v for v in cls.variants if cls.unavailable(v) is None]

    @classmethod
    def parse_options(cls, options: Mapping[str, Any] | None, name: str | None = None
                      ) -> Any:
        """``options`` over the family defaults, validated (one-line :class:`ConfigError`)."""
        return parse_options(cls.Options, {**cls.option_defaults, **(options or {})},
                             name or cls.family)

    @classmethod
    def map_status(cls, native: Any) -> Status:
        """The shared status of a native one (:attr:`status_table`)."""
        return cls.status_table.get(native, Status.NUMERICAL_ERROR)

    # ----------------------------------------------------------------- setup
    def setup(self, transcription: Any, options: Mapping[str, Any] | None = None) -> None:
        """Refuse a problem the capabilities exclude, validate ``options``, then prepare."""
        ocp = transcription.ocp
        why = refusal(self.capabilities, ocp, self.name, f"OCP {ocp.name!r}")
        if why is not None:
            raise ConfigError(why)
        opts = self.parse_options(options, self.name)
        self.nlp, self.opts = transcription, opts
        self.prepare(transcription, opts)

    def prepare(self, transcription: Any, opts: Any) -> None:
        """Set up on ``transcription`` with the validated ``opts`` (the backend's own part)."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget every run-specific state (multipliers, workspaces, previous plans)."""

    # ----------------------------------------------------------------- solve
    def solve(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None) -> Solution:
        """One solve: the state checked, the backend's :meth:`solve_from` timed.

        ``solve_time`` is the wall time of the whole call unless the backend reports a
        narrower one (e.g. without mpcbench's own re-evaluation of the plan).
        """
        clock = SolveClock(getattr(self.opts, "time_limit", None))
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        sol = invalid_initial_state(x0, self.nlp)
        if sol is None:
            sol = self.solve_from(x0, p, guess, clock)
            interrupt.check()  # a Ctrl-C native code swallowed
        if not np.isfinite(sol.solve_time):
            sol.solve_time = clock.elapsed()
        return sol

    def solve_from(self, x0: np.ndarray, p: np.ndarray | None, guess: Solution | None,
                   clock: SolveClock) -> Solution:
        """One solve from a finite initial state of the right size (the backend's own part)."""
        raise NotImplementedError
