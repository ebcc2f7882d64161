"""Options of the SQP backends, validated at the boundary (:class:`ConfigError`)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from mpcbench.errors import ConfigError

_CHOICES = {
    "hessian": ("exact", "gauss-newton"),
    "convexify": ("riccati", "clip", "mirror"),
    "globalization": ("merit", "none"),
    "preset": ("accurate", "mpc"),
    "penalty_update": ("powell", "monotone"),
}

_FLOATS = ("tol", "acceptable_tol", "regularization", "regularization_min", "armijo",
           "active_curvature", "active_multiplier", "active_distance", "backtrack",
           "min_step", "penalty_margin")


@dataclass(frozen=True)
class SqpOptions:
    """SQP settings (all optional when passed as a dict to ``setup``).

    Attributes
    ----------
    preset
        ``"accurate"`` (default; what ``tests/test_sqp.py`` validates against
        Ipopt): QP solvers at tight tolerances (OSQP ``eps`` 1e-9 with polishing,
        up to 20000 ADMM iterations; Clarabel defaults). ``"mpc"``: closed-loop
        speed — full SQP: OSQP ``eps`` 1e-6 with polishing (accurate enough for the
        KKT tolerance 1e-6), Clarabel gap/feasibility 1e-7; SQP-RTI: OSQP ``eps``
        1e-4 without polishing, Clarabel 1e-6 (one inexact QP per sample). The
        settings are in :data:`solvers.sqp.qp.QP_PRESETS`; ``qp`` overrides them.
    tol
    acceptable_tol
        At the iteration limit (or when a QP or the line search fails), a point
        with KKT residual ``<= acceptable_tol`` is returned as ``ACCEPTABLE``.
    max_iter
        SQP iterations (QPs) per solve.
    hessian
        ``"exact"``: the exact Lagrangian Hessian, convexified block by block;
        ``"gauss-newton"``: the Hessian of the objective alone (constraint
        curvature dropped — for the least-squares terms of (4.35) this is the
        Gauss–Newton matrix), convexified the same way.
    convexify
        ``"riccati"`` (default of ``sqp``): the sparsity-preserving backward
        Riccati convexification of :mod:`solvers.sqp.riccati` — the QP keeps the
        exact Hessian's solution wherever the reduced Hessian is positive definite,
        so SQP converges like Newton's method; ``"clip"`` (default of ``sqp-rti``)
        / ``"mirror"``: block-wise eigenvalue modification
        (:mod:`solvers.sqp.hessian`).
    regularization
        Eigenvalue floor ``δ`` of modified blocks (``clip``/``mirror``: of every
        block; ``riccati``: of the stage input blocks ``R̃``).
    regularization_min, adaptive_regularization
        Full SQP only: the floor used is ``max(regularization_min,
        min(regularization, KKT residual))``, so it vanishes near a solution
        (the flat ``r_r u⁴/4`` robot-effort direction keeps its exact curvature).
    regularization_start, regularization_switch
        Full SQP with ``adaptive_regularization`` only: in the first
        ``regularization_switch`` (15) iterations of a solve the floor is
        ``regularization_start`` (``1e-5``; ``none`` switches this off), after
        them ``max(regularization_min, min(regularization, KKT residual))``. The
        early floor is not tied to the KKT residual, or a warm start's small
        residual would bring back the slow floor. With ``1e-8`` throughout, the
        flat last-stage robot velocity, clipped to ``1e-8``, is sent to its bound
        by an exact QP solve and the line search then cuts the whole step.
        Measured on the 1D canal (closed loop, ``mpc`` preset, seed 0, early
        floor against none): iterations per step ``1S`` 4.3 against 9.7 (300
        steps), ``2S`` 3.8 / 8.6, ``1SA`` 5.5 / 9.5, ``2SA`` 4.9 / 9.3 (60 steps);
        median time per step about halved; failed steps 1 / 2, 1 / 1, 1 / 2, 0 / 0.
        Kept for the whole solve, a ``1e-5`` floor failed more steps (``2SA``: 1
        of 60 against none).
    active_curvature, active_multiplier, active_distance
        ``riccati`` only: a variable whose bound multiplier exceeds
        ``active_multiplier`` and that lies within ``active_distance`` of that
        bound gets the proximal term ``½ ρ (d_i − d̄_i)²`` with ``ρ =
        active_curvature`` (``0`` disables it): exact when the bound stays
        active, it keeps negative curvature blocked by active bounds (gate flows
        at zero) from forcing a modification. At some 1SA/2SA optima the
        reduced Hessian has curvature down to about −3 along flows held at zero,
        some with multipliers below 1e-6, so the defaults leave it to the
        modification and the QP-solver path converges only linearly there
        (``tests/test_sqp.py``: the 20-instance test uses 100 and 1e-10); the
        active-set step eliminates the fixed inputs and does not depend on
        ``active_curvature``. Larger values were not made the default: on the
        2SA closed loop they cut failed steps of the QP-solver path from 13 to 3
        of 60 but gave one (instead of none) with the active-set step.
    globalization
        ``"merit"``: backtracking (Armijo) line search on the ℓ1 merit function
        ``φ(w) = f(w) + ν ‖c(w)‖₁``; ``"none"``: full steps.
    armijo, backtrack, min_step
        Sufficient-decrease constant ``η`` in ``φ(w+αd) <= φ(w) + η α Dφ(w; d)``,
        step reduction factor and the smallest step before the search fails.
    nonmonotone
        The Armijo test compares with the largest merit value of the last
        ``nonmonotone`` iterates (``1``: monotone). Lets full steps through where
        the nonlinear dynamics would make the monotone test cut them (Maratos).
    penalty_margin
        The penalty is kept at ``ν >= (1 + margin) ‖λ_QP‖_∞``, which makes the SQP
        step a descent direction of ``φ``.
    penalty_update
        ``"powell"`` (default): ``ν ← max(ν̂, (ν + ν̂)/2)`` with ``ν̂ = (1 + margin)
        ‖λ_QP‖_∞`` (Powell's rule, Nocedal & Wright §18.3), so a penalty driven up by
        the huge multipliers of a poor cold start decays again once the iterates
        improve; ``"monotone"``: ``ν ← max(ν, ν̂)``, never decreased within one
        solve. On the field formulation's cold start the monotone penalty reaches
        ~6e6 and cuts every step to α ≈ 0.004 (219 / >400 iterations); with
        Powell's rule the same starts converge in 33–51 iterations.
    fast_path
        For ``osqp`` and ``clarabel``: set the QP solver up once on the fixed
        sparsity pattern and update its data in place; ``False`` goes through
        ``qpsolvers.solve_problem`` on every QP.
    accept_inexact_qp
        Full SQP with the OSQP fast path: OSQP's last iterate at its iteration
        limit is used as an inexact step (QP status ``inaccurate``), which the merit
        line search accepts only where it does not increase the merit function;
        ``False``: the solve stops with ``NUMERICAL_ERROR``.
    warm_start
        Start from the shifted guess's primal point and from the shifted previous
        multipliers; the QP solver is warm-started with them where it accepts it.
    time_limit
        Seconds per solve (checked between iterations), ``None`` for none.
    qp
        Settings passed to the QP solver (names of that solver).
    rti_initial_sqp
        SQP-RTI only: on a cold start (no guess or no previous multipliers) run the
        full SQP first, so the real-time iterations start from a converged plan.
    report_kkt
        SQP-RTI only: also compute the KKT residual of the returned iterate
        (outside ``t_total``).
    qp_fallback
        A second QP solver for a QP the first one does not solve (iteration limit,
        numerical failure), e.g. ``"clarabel"`` behind OSQP: the same QP is solved
        again by it, and ``extras["qp_fallbacks"]`` counts how often. Default of
        ``sqp-rti``: ``"clarabel"`` (ADMM at 1e-4 runs into its iteration limit on
        the rare ill-conditioned QPs of the actuating scenarios; without a second
        solver the step, and often the next ones, would fall back to the old plan);
        ``None`` (default of ``sqp``) switches it off.
    active_set_step
        Full SQP with the ``riccati`` convexification: first try to solve each QP
        by one Riccati sweep with the inputs predicted at a bound fixed there
        (:mod:`solvers.sqp.active_set`), accepted only if the result satisfies
        the QP's KKT conditions and every reduced Hessian passes the same pivot
        test (``>= δ``) as the convexification; otherwise (and with ``False``)
        the QP goes to the QP solver. ``extras["active_set_steps"]`` counts them.
    """

    preset: str = "accurate"
    tol: float = 1e-6
    acceptable_tol: float = 1e-4
    max_iter: int = 50
    hessian: str = "exact"
    convexify: str = "riccati"
    regularization: float = 1e-8
    regularization_min: float = 1e-14
    adaptive_regularization: bool = True
    regularization_start: float | None = 1e-5
    regularization_switch: int = 15
    active_curvature: float = 1.0
    active_multiplier: float = 1e-6
    active_distance: float = 1e-6
    globalization: str = "merit"
    armijo: float = 1e-4
    backtrack: float = 0.5
    min_step: float = 1e-8
    penalty_margin: float = 0.1
    penalty_update: str = "powell"
    nonmonotone: int = 4
    fast_path: bool = True
    accept_inexact_qp: bool = True
    warm_start: bool = True
    time_limit: float | None = None
    qp: dict[str, Any] = field(default_factory=dict)
    rti_initial_sqp: bool = True
    report_kkt: bool = False
    qp_fallback: str | None = None
    active_set_step: bool = True

    @classmethod
    def from_dict(cls, options: dict[str, Any] | None, solver: str) -> SqpOptions:
        """Validated options; unknown names or bad values raise :class:`ConfigError`."""
        options = dict(options or {})
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ConfigError(
                f"{solver}: unknown option(s) {', '.join(unknown)}; allowed: "
                + ", ".join(sorted(known)))
        for name, choices in _CHOICES.items():
            if name in options and options[name] not in choices:
                raise ConfigError(f"{solver}: option {name!r} must be one of "
                                  f"{', '.join(choices)}, got {options[name]!r}")
        out: dict[str, Any] = {}
        try:
            for name, val in options.items():
                if name in _FLOATS:
                    out[name] = float(val)
                elif name in ("max_iter", "nonmonotone", "regularization_switch"):
                    if int(val) != val or int(val) < 1:
                        raise ValueError("an integer >= 1")
                    out[name] = int(val)
                elif name in ("time_limit", "regularization_start"):
                    out[name] = None if val is None or val == "none" else float(val)
                elif name == "qp_fallback":
                    if val is not None and not (isinstance(val, str) and val):
                        raise ValueError("a QP solver name or none")
                    out[name] = val
                elif name == "qp":
                    if not isinstance(val, dict):
                        raise ValueError("a table of QP solver settings")
                    out[name] = dict(val)
                elif name in ("fast_path", "warm_start", "rti_initial_sqp", "report_kkt",
                              "accept_inexact_qp", "active_set_step",
                              "adaptive_regularization"):
                    if not isinstance(val, bool):
                        raise ValueError("true or false")
                    out[name] = val
                else:
                    out[name] = val
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{solver}: bad value {val!r} for option {name!r} ({exc})"
                              ) from None
        opts = cls(**out)
        checks = [
            ("tol", opts.tol > 0, "> 0"),
            ("acceptable_tol", opts.acceptable_tol >= opts.tol, ">= tol"),
            ("regularization", opts.regularization > 0, "> 0"),
            ("regularization_min", 0 < opts.regularization_min <= opts.regularization,
             "in (0, regularization]"),
            ("regularization_start", opts.regularization_start is None
             or opts.regularization_start > 0, "> 0 or none"),
            ("armijo", 0 < opts.armijo < 0.5, "in (0, 0.5)"),
            ("backtrack", 0 < opts.backtrack < 1, "in (0, 1)"),
            ("min_step", 0 < opts.min_step < 1, "in (0, 1)"),
            ("penalty_margin", opts.penalty_margin >= 0, ">= 0"),
            ("time_limit", opts.time_limit is None or opts.time_limit > 0, "> 0 or none"),
        ]
        for name, ok, what in checks:
            if not ok:
                raise ConfigError(f"{solver}: option {name!r} must be {what}, "
                                  f"got {getattr(opts, name)!r}")
        return opts
