"""Options of the C/GMRES backend, a docstring per field (:mod:`mpcbench.options`)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, model_validator

from mpcbench.options import BackendOptions, NoneWord, OptionError


def _legacy_precondition(value: Any) -> Any:
    """``True``/``False`` of older study files: the default preconditioner, or none."""
    if isinstance(value, bool):
        return "riccati" if value else "none"
    return value


def _never(value: Any) -> Any:
    return None if value == "never" else value


#: the ``pure`` preset: C/GMRES alone from the first step on (options given beside
#: ``preset`` win)
PURE: dict[str, Any] = {"init": "newton", "reinit_tol": None, "saturation": "condensed",
                        "merit": "cost", "boundary_rule": "clip", "lm_shift": 1e-3,
                        "lm_max": 1e6, "products": "exact", "newton_iter": 500,
                        "gamma_x": 1e-3, "state_margin": 0.2}


class CgmresOptions(BackendOptions):
    """C/GMRES settings (see :mod:`mpcbench.solvers.cgmres.solver` for the method)."""

    preset: Literal["assisted", "pure"] = "assisted"
    """``assisted``: the field defaults below, an Ipopt solve initialises the
    continuation and re-solves whenever the corrected ``‖F‖`` stays above
    ``reinit_tol``. ``pure``: no other solver at all — initialisation by
    Newton–GMRES, no re-solve, and a corrector that is a descent method (condensed
    saturation, cost merit, clipped steps, Levenberg–Marquardt shift from ``1e-3`` up
    to ``1e6``, exact GMRES products, up to 500 updates per call, a weaker state barrier
    ``gamma_x = 1e-3`` within ``state_margin = 0.2``: :data:`PURE`); options given beside
    it override these. The variants
    ``cgmres:single-pure`` and ``cgmres:multiple-pure`` select it."""

    k: int = Field(3, ge=1)
    """GMRES iterations per update (with the Riccati preconditioner 1–3 suffice)."""
    zeta: Annotated[float | None, NoneWord] = Field(None, gt=0)
    """Stabilisation ``ζ`` of ``dF/dt = -ζF`` (``none``: ``1/Δt``); ``ζΔt ≤ 1`` for a
    stable discrete update, ``ζΔt = 1`` makes a corrector update a full Newton step."""
    h: float = Field(1e-6, gt=0)
    """Forward-difference step (in norm: directions are normalised first)."""
    products: Literal["difference", "exact"] = "difference"
    """GMRES products ``(∂F/∂U) v``: ``difference``, forward differences with step
    ``h`` (Ohtsuka's FDGMRES, one ``F`` evaluation each); ``exact``, CasADi's forward
    mode (one forward sweep each), which stays exact where an input sits so close to
    its bound that its dummy is smaller than ``h`` (central differences do not: the
    difference is meaningless there either way). ``h`` still differences the time and
    state direction of the predictor."""
    sampling_time: Annotated[float | None, NoneWord] = Field(None, gt=0)
    """``Δt`` between calls (``none``: the OCP's ``Δτ``, which is the canal's sampling time)."""
    r_v: float = Field(1e-3, gt=0)
    """Dummy-input penalty (:mod:`mpcbench.solvers.cgmres.problem`); it keeps F regular at an
    active input bound. ``1e-4`` is closer to the common NLP but makes the dummy
    equations so stiff near an active gate bound that Newton needs many damped steps
    after each measurement."""
    gamma_x: float = Field(1e-2, ge=0)
    """Weight ``γ_x`` of the state barrier (:mod:`mpcbench.solvers.cgmres.problem`;
    ``pure``: ``1e-3``). Where the NLP's optimum puts a state on its bound (a robot at a
    gate or gauge on the edge of its workspace) the barrier holds it about ``γ_x / g``
    inside, ``g`` the pull of the rest of the cost, so a robot parked at a gate on that
    edge operates it at less than full effect (measured in docs/cgmres.md, "The
    workspace barrier's bias")."""
    state_margin: float = Field(0.5, gt=0)
    """Margin ``m`` of the state barrier (:mod:`mpcbench.solvers.cgmres.problem`): it
    acts only within ``m`` of a bound (``pure``: ``0.2``)."""
    barrier_delta: float = Field(1e-3, gt=0, lt=1)
    """Relaxation threshold of the state barrier (:mod:`mpcbench.solvers.cgmres.problem`)."""
    alpha: float = Field(0.0, ge=0)
    """Growth rate of the horizon ``T(t) = T_f (1 - e^{-αt})`` (Ohtsuka's choice for
    starting from rest), ``t`` counted from the initialisation; 0 keeps it fixed."""
    mode: Literal["corrector", "predictor"] = "corrector"
    """``corrector``: correct the shifted plan at the measured state by Newton–GMRES
    updates; ``predictor``: Ohtsuka's original one continuation update per call."""
    substeps: int = Field(1, ge=1)
    """Predictor: continuation updates per call, each over ``Δt / substeps``, the
    state predicted along ``ẋ = f(x, u_0)`` between them (several updates per
    sampling period)."""
    init: Literal["ipopt", "newton"] = "ipopt"
    """Initialisation: solve the C/GMRES problem by Ipopt once, then polish by
    Newton–GMRES (``ipopt``), or Newton–GMRES from the guess only (``newton``)."""
    init_tol: float = Field(1e-6, gt=0)
    """``‖F‖`` target of the initialisation."""
    init_iter: int = Field(50, ge=0)
    """Newton iteration limit of the initialisation."""
    f_tol: float = Field(1e-3, gt=0)
    """``‖F‖`` up to ``f_tol`` is ``success``."""
    f_max: float = Field(1.0, gt=0)
    """``‖F‖`` up to ``f_max`` is ``acceptable``, above it ``diverged`` (and the next call
    re-initialises)."""
    precondition: Annotated[Literal["riccati", "block", "none"],
                            BeforeValidator(_legacy_precondition)] = "riccati"
    """GMRES right preconditioner: ``riccati`` (the exact Newton-matrix inverse,
    :mod:`mpcbench.solvers.cgmres.riccati`), ``block`` (stage-wise ``(u, v, μ)`` blocks of
    ``∂²H/∂ū²``) or ``none``."""
    riccati_reg: float = Field(1e-10, ge=0)
    """``riccati_reg I`` added to each ``R̄`` of the Riccati preconditioner."""
    newton_iter: int = Field(8, ge=1)
    """Corrector: at most this many updates per call."""
    newton_tol: float = Field(1e-7, gt=0)
    """Corrector: stop below this ``‖F‖``."""
    reinit_tol: Annotated[float | None, BeforeValidator(_never), NoneWord] = Field(1e-3, gt=0)
    """Corrector: re-solve by Ipopt when the corrected ``‖F‖`` stays above it; ``never``
    (or ``none``): C/GMRES as the thesis ran it, Ipopt only for the initialisation
    (needs ``init = "ipopt"`` to re-solve at all)."""
    shift: bool = True
    """Corrector: shift the previous plan one interval before correcting it."""
    boundary_fraction: float = Field(0.9, gt=0)
    """Corrector: a step may shrink a dummy ``v`` by at most this fraction (and, with
    ``boundary_inputs``, cover at most this fraction of a bounded input's distance to
    its bound); ``>= 1`` switches the rule off."""
    saturation: Literal["dummy", "condensed"] = "dummy"
    """Corrector: how the input boxes enter the Newton–GMRES steps. ``dummy``: the
    dummies ``v`` and multipliers ``μ`` are unknowns like the inputs (Ohtsuka's
    device); ``condensed``: after every step they are put back on their manifold
    ``c(u, v) = 0``, ``∂H/∂v = 0`` (:meth:`.continuation.Continuation.condense`), so
    ``F`` is the gradient of the reduced cost in ``u`` alone and the quadratic
    ``c`` no longer spoils a long step in a flat input."""
    lm_shift: float = Field(0.0, ge=0)
    """Corrector: Levenberg–Marquardt shift ``ρ`` of the Newton–GMRES system,
    ``(∂F/∂U + ρ P_u) ΔU = -F`` (``P_u``: the physical inputs' rows; the Riccati
    preconditioner is shifted alike, :mod:`.riccati`); each call starts at this
    value, a rejected step is retried with ``ρ`` ten times larger (up to
    ``lm_max``) and one accepted without backtracking divides it by three (not below
    this value).
    0: the plain Newton step."""
    merit: Literal["residual", "cost"] = "residual"
    """Corrector: what the line search lowers. ``residual``: ``‖F‖`` (Newton on
    ``F = 0``, which also climbs to saddles and stalls where the tracked optimum
    folds); ``cost``: the augmented problem's cost, Armijo's rule along the step
    (needs ``saturation = "condensed"``, on whose manifold ``F`` is that cost's
    gradient): a descent method, which slides to a neighbouring optimum where the
    tracked one folds. The cost is that of the rollout of the inputs, so multiple
    shooting then keeps its states and costates on that rollout (zero defects)."""
    lm_max: float = Field(1e2, gt=0)
    """Corrector: largest ``ρ`` a rejected step is retried with (``lm_shift > 0``)."""
    boundary_rule: Literal["scale", "clip"] = "scale"
    """Corrector: how a step keeps the unknowns inside their bounds. ``scale``: the
    whole step is shortened to the fraction-to-the-boundary length of its most
    constrained component (``boundary_fraction``, ``boundary_inputs``); ``clip``:
    each bounded input moves at most that fraction of its own distance to its bound
    and the others take their full step (needs ``saturation = "condensed"``, in
    which the dummies follow the inputs)."""
    boundary_inputs: bool = False
    """Corrector: apply the fraction-to-the-boundary rule to the bounded inputs too."""
    compiled: bool | None = None
    """Compile the update to C (cached; its GMRES loop is the C driver of
    :mod:`mpcbench.solvers.cgmres.native` around CasADi-generated pieces) or run the unrolled
    update graph of :mod:`mpcbench.solvers.cgmres.update` in CasADi's VM; ``none``: as the
    transcription is."""

    @model_validator(mode="before")
    @classmethod
    def _preset(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("preset") == "pure":
            return {**PURE, **data}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> CgmresOptions:
        if self.merit == "cost" and self.saturation != "condensed":
            raise OptionError("merit", f"got {self.merit!r} with saturation = "
                              f"{self.saturation!r}", "merit = 'cost' needs saturation = "
                              "'condensed' (F is the cost's gradient only there)")
        if self.boundary_rule == "clip" and self.saturation != "condensed":
            raise OptionError("boundary_rule", f"got {self.boundary_rule!r} with saturation "
                              f"= {self.saturation!r}", "boundary_rule = 'clip' needs "
                              "saturation = 'condensed' (the dummies must follow the inputs)")
        return self
