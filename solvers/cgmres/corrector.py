"""The C/GMRES corrector: Newton–GMRES updates of the shifted plan at the measured state.

Each update is the compiled continuation update with ``ẋ = 0`` (one inexact Newton
step on ``F(·, x_k) = 0`` when ``ζΔt = 1``), optionally shifted by a
Levenberg–Marquardt ``ρ``, followed by a backtracking line search: on ``‖F‖``
(default) or, for pure C/GMRES, Armijo's rule on the augmented cost, whose gradient
``F`` is once the dummies are condensed onto their manifold — a descent method that
follows the tracked optimum and, where it folds, slides to the neighbouring one
(``docs/cgmres.md``). Steps keep the unknowns inside their bounds by a
fraction-to-the-boundary rule, scaled (:meth:`Corrector.max_step`) or clipped per
input (:meth:`Corrector.clip_step`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mpcbench.solvers.cgmres.continuation import Continuation
from mpcbench.solvers.cgmres.options import CgmresOptions
from mpcbench.transcription import Transcription

#: relative rounding level of the cost merit (a few hundred ulps of ``J``)
ROUNDOFF = 1e-13
#: a step accepted below the cost's rounding level that leaves ``‖F‖ ≤ f_tol`` above
#: this share of its previous value ends the correction: ``‖F‖`` has reached its own
#: rounding level (an input pushed hard against its bound sits within 1e-11 of it,
#: where one unit in the last place of the input changes ``F`` by about 1e-6)
STALL = 0.9
#: an undamped accepted step divides the Levenberg–Marquardt ``ρ`` by this (a rejected
#: one multiplies it by ten): a third rather than a tenth keeps ``ρ`` from alternating
#: between a rejected and an accepted value (at the hardest steps measured, 216 instead
#: of 308 updates)
LM_DOWN = 3.0


class Corrector:
    """Corrects a plan at a measured state (``mode = "corrector"``)."""

    def __init__(self, kernel: Continuation, nlp: Transcription, opts: CgmresOptions):
        self.k, self.nlp, self.opts = kernel, nlp, opts

    def max_step(self, U: np.ndarray, U_new: np.ndarray) -> float:
        """Fraction-to-the-boundary rule: the largest ``α ≤ 1`` keeping ``v, μ > 0``, ``u`` in box.

        Dummies and their multipliers may shrink by at most ``1 - τ`` of their
        value in one step (``τ`` = option ``boundary_fraction``), and the bounded
        inputs may cover at most that fraction of their distance to a bound: near
        an active bound ``v → 0``, ``μ → ∞`` and a full Newton step would cross to
        the other branch of ``c(u, v) = 0`` (interior-point practice). With
        ``saturation = "condensed"`` the dummies follow the inputs, and only the
        inputs' rule applies.
        """
        tau = self.opts.boundary_fraction
        d = U_new - U
        alpha = 1.0
        if tau >= 1:
            return 1.0
        condensed = self.opts.saturation == "condensed"
        dummies = U[self.k.nu:self.k.nu + self.k.nd]
        dd = d[self.k.nu:self.k.nu + self.k.nd]
        shrink = dd < 0
        if np.any(shrink) and not condensed:
            alpha = min(alpha, float(np.min(-tau * dummies[shrink] / dd[shrink])))
        inputs = self.opts.boundary_inputs or condensed
        idx = list(self.k.aug.bounded_u) if inputs else []
        if idx:
            u, du = U[idx], d[idx]
            lo, hi = self.k.ocp.u_lb[idx][:, None], self.k.ocp.u_ub[idx][:, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(du < 0, tau * (lo - u) / du, np.where(du > 0, tau * (hi - u) / du,
                                                                     np.inf))
            alpha = min(alpha, float(np.min(lim)))
        return max(alpha, 1e-3) if np.isfinite(alpha) else 1.0


    def correct(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray,
                extras: dict[str, float], iterations: int | None = None,
                tol: float | None = None) -> tuple[dict[str, Any], dict[str, Any], int, float]:
        """Corrector mode: up to ``newton_iter`` Newton–GMRES updates at the measured state.

        Each update is the compiled continuation update with ``ẋ = 0`` (one
        inexact Newton step on ``F(·, x0) = 0`` when ``ζΔt = 1``), shifted by the
        Levenberg–Marquardt ``ρ`` (option ``lm_shift``), followed by a line search
        along it (:meth:`_search`); with ``saturation = "condensed"`` every plan has
        its dummies put back on their manifold first
        (:meth:`.continuation.Continuation.condense`). A step the line search
        rejects is retried from the same plan with ``ρ`` ten times larger while
        ``ρ < lm_max``; an accepted undamped one divides ``ρ`` by three (:data:`LM_DOWN`,
        not below ``lm_shift``).
        It stops at ``‖F‖ ≤ tol`` (``newton_tol``), at a step accepted below the
        cost's rounding level that lowers ``‖F‖ ≤ f_tol`` by less than a tenth
        (:data:`STALL`), at a step that cannot be accepted, or after ``iterations``
        (``newton_iter``) updates. Returns ``(out,
        plan, updates, update time)``: ``out`` carries the next state (plan,
        trajectories, cost) as the update function's outputs do, ``plan`` the
        returned unknowns.
        """
        opts, k = self.opts, self.k
        iterations = opts.newton_iter if iterations is None else iterations
        tol = opts.newton_tol if tol is None else tol
        t_upd, n_upd = 0.0, 0
        F_cur: float | None = None
        out: dict[str, Any] = {}
        cur = dict(st, Udot=np.zeros_like(st["U"]))  # Newton: no previous direction
        if opts.shift and not st.get("fresh", False):
            # the plan was made for the previous sampling instant: shift it one interval
            # (tail repeated), as the predictor's continuation in time would
            cur.update({key: np.hstack([st[key][:, 1:], st[key][:, -1:]])
                        for key in ("U", "X", "Lam")})
        if opts.saturation == "condensed":
            cur["U"] = k.condense(cur["U"], cur["t"])
        if opts.merit == "cost" and k.multiple:
            cur = k.on_rollout(cur, x0, p)
        merit = self._merit(cur, x0, p)
        rho = opts.lm_shift
        while n_upd < iterations:
            t0 = time.perf_counter()
            new = k.update(cur, x0, p, k.zeta, k.Dt, 0.0, cur["t"], rho)
            t_upd += time.perf_counter() - t0
            n_upd += 1
            if F_cur is None:
                F_cur = extras["F_norm_before"] = new["F_norm"]
                out = dict(new, U=cur["U"], X=cur["X"], Lam=cur["Lam"], Udot=new["Udot"])
            if not F_cur > tol or not np.all(np.isfinite(new["U"])):
                break
            found = self._search(cur, new, F_cur, merit, x0, p, extras)
            if found is None:
                if 0 < rho < opts.lm_max:
                    rho *= 10  # a shorter, better conditioned step from the same plan
                    continue
                break  # no progress: keep the current plan
            F_prev = F_cur
            plan, F_cur, Xb, Lb, Fu, merit, undamped, resolved = found
            cur = dict(plan, U=k.keep_branch(plan["U"]))
            out = dict(new, U=cur["U"], X=cur["X"], Lam=cur["Lam"], Xb=Xb, Lb=Lb, Fu_norm=Fu)
            out["cost"] = None
            if undamped:  # the model held over the whole step: trust it more
                rho = max(rho / LM_DOWN, opts.lm_shift)
            if F_cur <= tol or (not resolved and F_cur <= opts.f_tol
                                and F_cur > STALL * F_prev):
                break  # converged, or stalled at the rounding level below f_tol
        if out.get("cost", 0.0) is None:  # the cost of the corrected plan, once
            out["cost"] = self.nlp.cost(np.vstack([x0, out["Xb"].T]), cur["U"][: k.nu].T,
                                        x0, p)
        if F_cur is None:  # no update allowed
            F_cur = k.residual(cur, x0, p)[0]
        extras["F_norm"] = float(F_cur)
        extras["lm_shift"] = float(rho)
        return out, cur, n_upd, t_upd

    def clip_step(self, U: np.ndarray, U_new: np.ndarray) -> np.ndarray:
        """``boundary_rule = "clip"``: each bounded input moves at most the fraction
        ``τ`` (``boundary_fraction``) of its own distance to the bound it approaches.

        Unlike the scaled step of :meth:`max_step`, one input close to its bound does
        not shorten the step of all others (a bent, projected step; the line search
        checks the decrease along the step actually taken).
        """
        idx = list(self.k.aug.bounded_u)
        if not idx:
            return U_new
        tau = min(self.opts.boundary_fraction, 1.0)
        lo, hi = self.k.ocp.u_lb[idx][:, None], self.k.ocp.u_ub[idx][:, None]
        u = U[idx]
        out = U_new.copy()
        out[idx] = np.clip(U_new[idx], u - tau * (u - lo), u + tau * (hi - u))
        return out

    def _merit(self, plan: dict[str, Any], x0: np.ndarray,
               p: np.ndarray) -> tuple[float, np.ndarray] | None:
        """``(J, H_ū)`` of a plan for the ``cost`` merit (``None`` for ``residual``)."""
        if self.opts.merit != "cost":
            return None
        return self.k.merit(plan["U"], x0, p, plan["t"]), self.k.residual_parts(plan, x0, p)[4]

    def _search(self, cur: dict[str, Any], new: dict[str, Any], F_cur: float,
                merit: tuple[float, np.ndarray] | None, x0: np.ndarray, p: np.ndarray,
                extras: dict[str, float]) -> tuple[Any, ...] | None:
        """Backtracking from the fraction-to-the-boundary step (:meth:`max_step`).

        ``merit = "residual"``: the first step (halving down to ``1/16``) that lowers
        ``‖F‖``, the lowest found. ``merit = "cost"``: the first that satisfies Armijo's
        condition ``J(α) ≤ J + 10⁻⁴ α ∇Jᵀd`` on the augmented cost ``J``
        (:meth:`.continuation.Continuation.merit`, whose gradient on the dummies'
        manifold is the ``u`` rows of ``F``), provided ``d`` descends (``∇Jᵀd < 0``;
        the merit is the cost of the rollout of ``U``, so in multiple shooting every
        trial has its ``X, Λ`` put on that rollout, :meth:`.continuation.Continuation.on_rollout`),
        relaxed by the cost's rounding level ``ROUNDOFF·max(1, |J|)``; a step whose
        predicted decrease is below that level (the residual left in stiff
        directions, e.g. an input a hair from its bound, where ``∇Jᵀd`` is ``‖F‖²``
        over a huge curvature) is accepted when it lowers ``‖F‖`` without raising
        ``J`` beyond that level, as in Ipopt's line search.
        ``None`` when no step is accepted; otherwise ``(plan, ‖F‖, X, Λ, ‖H_ū‖,
        merit, undamped, resolved)`` of the accepted plan, ``undamped`` when it took
        the first step tried, ``resolved`` unless it was accepted below the cost's
        rounding level.
        """
        nu = self.k.nu
        clip = self.opts.boundary_rule == "clip"
        alpha = 1.0 if clip else self.max_step(cur["U"], new["U"])
        slope = 0.0
        if merit is not None:
            slope = float(np.sum(merit[1][:nu] * (new["U"][:nu] - cur["U"][:nu])))
            if not slope < 0:
                return None
        best: tuple[Any, ...] | None = None
        first = alpha
        while True:
            plan = {key: cur[key] + alpha * (new[key] - cur[key]) for key in ("U", "X", "Lam")}
            if clip:
                plan["U"] = self.clip_step(cur["U"], plan["U"])
            if self.opts.saturation == "condensed":
                plan["U"] = self.k.condense(plan["U"], cur["t"])
            plan.update(Udot=new["Udot"], t=cur["t"])
            if merit is not None and self.k.multiple:
                plan = self.k.on_rollout(plan, x0, p)
            F_t, Xb, Lb, Fu, G = self.k.residual_parts(plan, x0, p)
            extras["step"] = alpha
            if merit is None:
                if best is None or F_t < best[1] or not np.isfinite(best[1]):
                    best = (plan, F_t, Xb, Lb, Fu, None, alpha == first, True)
                if F_t < F_cur:
                    return best
            else:
                value = self.k.merit(plan["U"], x0, p, cur["t"])
                noise = ROUNDOFF * max(1.0, abs(merit[0]))
                taken = float(np.sum(merit[1][:nu] * (plan["U"][:nu] - cur["U"][:nu])))
                resolved = -taken > noise
                if resolved:  # the cost resolves the step: Armijo
                    ok = value <= merit[0] + 1e-4 * taken + noise
                else:  # below the cost's rounding: ‖F‖ decides, the cost must not grow
                    ok = F_t < F_cur and value <= merit[0] + noise
                if np.isfinite(F_t) and ok:
                    return plan, F_t, Xb, Lb, Fu, (value, G), alpha == first, resolved
            if not alpha > 0.1:
                return None
            alpha /= 2
