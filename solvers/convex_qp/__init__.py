"""Convex-relaxed QP backend through cvxpy: real-time iteration or sequential convex programming.

Names: ``convex-qp:clarabel``, ``convex-qp:osqp``. At each control step the
stochastic NMPC (thesis (4.34)–(4.37)) is replaced by a convex QP in the step
``(Δx, Δu)`` from a linearisation trajectory ``(x̄, ū)`` (the shifted previous
plan). The QP is modelled **once** in
:class:`~mpcbench.solvers.convex_qp.model.ParametricQp` as a cvxpy problem with
:class:`cvxpy.Parameter` s that satisfies DPP, so cvxpy canonicalises
it on the first solve only; every later solve refills parameter values.

The QP at a linearisation point
-------------------------------
With ``z_k = (x_k, u_k)``, ``Δz_k = z_k − z̄_k`` and the common transcription's
step ``F`` (explicit Euler of (4.36)/(4.37) by default)::

    min   Σ_k Δτ (q_kᵀ Δz_k + ½ ‖R_k Δz_k‖²) + q_Nᵀ Δx_N + ½ ‖R_N Δx_N‖²
          + ½ µ Σ_k ‖Δu_k‖² + ρ Σ s
    s.t.  Δx_0 = x̂_0 − x̄_0
          Δx_{k+1} = A_k Δx_k + B_k Δu_k + (F(z̄_k) − x̄_{k+1})          linearised dynamics
          max(u_lb − ū_k, −δ) ≤ Δu_k ≤ min(u_ub − ū_k, δ)            bounds + trust region
          x_lb ≤ x̄_k + Δx_k ≤ x_ub  (finite bounds, k ≥ 1)
          g(z̄_k) + G_k Δz_k ≤ 0     (the OCP's own path inequalities, if any)
          x̄_µ,k + Δx_µ,k + z (σ̄_k + Δv_k / (2 σ̄_k)) ≤ x_max + s_k,  s_k ≥ 0   tightening

**Cost convexification.** ``q_k`` and ``H_k`` are the exact gradient and Hessian
of the *model* stage cost ``Δτ·L`` (4.35) at ``z̄_k``, where the model is ``L``
without the terms in ``drop_cost_terms`` (default: the barrier (4.31), which the
tightening replaces). ``H_k`` is projected onto the positive semi-definite cone
by clipping its eigenvalues at zero, ``H_k⁺ = V max(Λ, 0) Vᵀ``, and enters the
QP through its factor ``R_k = max(Λ, 0)^{1/2} Vᵀ`` (``½ ‖R_k Δz‖² = ½ Δzᵀ H_k⁺ Δz``;
a parameter matrix times a variable is DPP, a parametrised ``quad_form`` is not),
block by block and with only the rows its positive eigenvalues need
(:mod:`.sparse_data`).
For the canal, tracking, gate effort and the quartic robot effort have PSD
Hessians; only the distance-times-variance term (bilinear in robot position and
variance) is changed by the projection. The proximal term ``½ µ ‖Δu‖²`` and the
trust region ``δ`` (a fraction ``trust_region`` of each input's range) vanish at
a fixed point ``Δz = 0``, so they change convergence, not the converged plan.

**Chance constraint.** The barrier on the joint probability (4.30)–(4.31) is
replaced by the classical deterministic tightening of each pool's mean level,
``x_µ,i ≤ x_max,i − z σ_i`` with ``σ_i = √(x_σ²,i)``: by (4.29),
``p_i ≥ Φ(z)`` exactly when that holds. The joint level ``θ`` is split across the
``n_p`` pools either by Bonferroni (``risk_split="bonferroni"``, default:
``P(some pool violates) ≤ Σ (1 − p_i) ≤ 1 − θ`` with ``z = Φ⁻¹(1 − (1 − θ)/n_p)``,
valid without independence) or as in the thesis' product (4.30) of independent
pools (``"independent"``: ``p_i ≥ θ^{1/n_p}``, ``z = Φ⁻¹(θ^{1/n_p})``). ``σ`` is
concave in the variance, so its tangent at ``v̄ = max(x̄_σ², variance_floor)``
bounds it from above: the linear constraint is conservative and exact at ``v̄``.
It is imposed at stages ``1..N`` (``x_0`` is given; ``terminal_tightening=False``
leaves out stage ``N``), softened by an ℓ1-penalised slack (weight
``slack_weight``, exact for large weights; ``None`` makes it hard).

**Modes.** ``mode="rti"`` solves one QP per control step around the shifted
previous plan (real-time iteration); ``mode="scp"`` (default) re-linearises
around each QP solution until ``‖Δz‖_∞ ≤ tol`` or ``max_iter`` QPs.

**Re-evaluation.** Because the relaxation differs from the barrier NLP, every
returned plan is measured on the common NLP by mpcbench
(:meth:`~mpcbench.transcription.Transcription.evaluate`): ``Solution.cost`` is that
cost (with the barrier), ``extras["nlp_cost"]``/``extras["nlp_violation"]`` hold
the cost and largest constraint violation (the plan's dynamics gaps are those of
the linearised model), next to the QP's own ``qp_objective``.

Options: :class:`mpcbench.solvers.convex_qp.options.ConvexQpOptions`, a docstring per field.
An OCP gets no tightening when neither its chance constraint nor the options
``mean_group``/``variance_group`` name its mean and variance state groups.

Modules: :mod:`.options`, :mod:`.tightening` (the chance constraint's back-off),
:mod:`.sparse_data` (stage matrices and cost factors as parameters of their nonzeros),
:mod:`.model` (the parametric QP and its linearisation), :mod:`.solver` (the backend).
"""

from mpcbench.solvers.convex_qp.options import ConvexQpOptions
from mpcbench.solvers.convex_qp.solver import ConvexQpSolver, cvxpy_status
from mpcbench.solvers.convex_qp.sparse_data import hessian_blocks, psd_factor
from mpcbench.solvers.convex_qp.tightening import tightening_z

__all__ = ["ConvexQpOptions", "ConvexQpSolver", "cvxpy_status", "hessian_blocks",
           "psd_factor", "tightening_z"]
