"""Options of the convex-QP backend, a docstring per field (:mod:`mpcbench.options`)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from mpcbench.options import FromList, NoneWord, TimeLimit, Tolerance

#: default SCP objective tolerance per variant: no finer than the QP solver's accuracy
TOL_OBJECTIVE = {"clarabel": 1e-8, "osqp": 1e-4}


class ConvexQpOptions(TimeLimit, Tolerance):
    """Convex-QP settings (see :mod:`mpcbench.solvers.convex_qp` for the QP and the tightening).

    ``tol`` bounds the SCP step ``‖Δz‖_∞``; ``time_limit`` goes to the QP solver and is
    checked between the QPs of an SCP solve.
    """

    mode: Literal["scp", "rti"] = "scp"
    """``rti``: one QP per control step around the shifted previous plan (real-time
    iteration); ``scp``: re-linearise around each QP solution until ``‖Δz‖_∞ <= tol``
    or ``max_iter`` QPs."""
    max_iter: int = Field(20, ge=1)
    """QPs per SCP solve."""
    tol_objective: Annotated[float | None, NoneWord] = Field(None, ge=0)
    """SCP also stops when the dynamics gaps are below ``tol`` and the QP predicts no
    merit decrease larger than ``tol_objective·max(1, |L|)``; ``none``: the variant's
    default (1e-8 for Clarabel, 1e-4 for OSQP, whose QP solutions are only that
    accurate). Newton on the quartic robot effort converges only linearly in the robot
    velocity, with negligible cost change."""
    trust_region: float = Field(1.0, gt=0)
    """Trust region ``δ`` of the input step, a fraction of each input's range."""
    proximal: float = Field(1e-6, ge=0)
    """Weight ``µ`` of the proximal term ``½ µ ‖Δu‖²``."""
    x_max: Annotated[float | tuple[float, ...] | None, FromList] = None
    """Upper limit of the tightened means, one value or one per pool; ``none``: the
    OCP's :class:`~mpcbench.ocp.ChanceConstraint` (the formulation's limits). An OCP
    without a chance constraint needs it (and ``theta``) to be tightened at all."""
    theta: Annotated[float | None, NoneWord] = Field(None, gt=0, lt=1)
    """Joint level ``θ`` of the chance constraint; ``none``: the OCP's."""
    risk_split: Literal["bonferroni", "independent"] = "bonferroni"
    """How ``θ`` is split over the pools: Bonferroni (valid without independence) or
    as in the thesis' product (4.30) of independent pools."""
    variance_floor: Annotated[float | None, NoneWord] = Field(None, gt=0)
    """Floor of the linearisation variance; ``none``: the OCP's."""
    mean_group: Annotated[str | None, NoneWord] = None
    """State group of the tightened means; ``none``: the one the OCP's chance constraint
    names. An OCP without a chance constraint is tightened only when this,
    ``variance_group``, ``x_max`` and ``theta`` are given."""
    variance_group: Annotated[str | None, NoneWord] = None
    """State group of the variances of those means; ``none``: the chance constraint's."""
    terminal_tightening: bool = True
    """Tighten stage ``N`` too (``false``: stages ``1..N-1``)."""
    slack_weight: Annotated[float | None, NoneWord] = Field(1e2, gt=0)
    """Weight of the ℓ1-penalised slack of the tightening (exact for large weights;
    ``none``: hard constraints). The canal's tightening multipliers are far below it,
    and larger weights slow OSQP down by orders of magnitude."""
    drop_cost_terms: Annotated[tuple[str, ...], FromList] = ("barrier",)
    """Cost terms of the OCP left out of the QP's model cost (the barrier (4.31), which
    the tightening replaces)."""
    compiled: bool = True
    """Compile the linearisation functions to C (where the transcription is compiled)."""
    solver_options: dict[str, Any] | None = None
    """QP solver settings passed through ``cvxpy.Problem.solve``, over
    :data:`mpcbench.solvers.convex_qp.solver.SOLVER_DEFAULTS`."""
