"""The C/GMRES corrector: Newton–GMRES updates of the shifted plan at the measured state.

Each update is the compiled continuation update with ``ẋ = 0`` (one inexact Newton
step on ``F(·, x_k) = 0`` when ``ζΔt = 1``), followed by one ``F`` evaluation for a
step-halving line search on ``‖F‖`` and a fraction-to-the-boundary rule on the
dummies (:meth:`Corrector.max_step`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mpcbench.transcription import Transcription
from solvers.cgmres.continuation import Continuation
from solvers.cgmres.options import CgmresOptions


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
        the other branch of ``c(u, v) = 0`` (interior-point practice).
        """
        tau = self.opts.boundary_fraction
        d = U_new - U
        alpha = 1.0
        if tau >= 1:
            return 1.0
        dummies = U[self.k.nu:self.k.nu + self.k.nd]
        dd = d[self.k.nu:self.k.nu + self.k.nd]
        shrink = dd < 0
        if np.any(shrink):
            alpha = min(alpha, float(np.min(-tau * dummies[shrink] / dd[shrink])))
        idx = list(self.k.aug.bounded_u) if self.opts.boundary_inputs else []
        if idx:
            u, du = U[idx], d[idx]
            lo, hi = self.k.ocp.u_lb[idx][:, None], self.k.ocp.u_ub[idx][:, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(du < 0, tau * (lo - u) / du, np.where(du > 0, tau * (hi - u) / du,
                                                                     np.inf))
            alpha = min(alpha, float(np.min(lim)))
        return max(alpha, 1e-3) if np.isfinite(alpha) else 1.0


    def correct(self, st: dict[str, Any], x0: np.ndarray, p: np.ndarray,
                 extras: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any], int, float]:
        """Corrector mode: up to ``newton_iter`` Newton–GMRES updates at the measured state.

        Each update is the compiled continuation update with ``ẋ = 0`` (one
        inexact Newton step on ``F(·, x0) = 0`` when ``ζΔt = 1``), followed by one
        ``F`` evaluation of the new plan and step halving on ``‖F‖`` growth. It stops
        at ``‖F‖ ≤ newton_tol``, at a step that does not lower ``‖F‖``, or after
        ``newton_iter`` updates. Returns ``(out, plan, updates, update time)``:
        ``out`` carries the next state (plan, trajectories, cost) as the update
        function's outputs do, ``plan`` the returned unknowns.
        """
        t_upd, n_upd = 0.0, 0
        F_cur: float | None = None
        out: dict[str, Any] = {}
        cur = dict(st, Udot=np.zeros_like(st["U"]))  # Newton: no previous direction
        if self.opts.shift and not st.get("fresh", False):
            # the plan was made for the previous sampling instant: shift it one interval
            # (tail repeated), as the predictor's continuation in time would
            cur.update({key: np.hstack([st[key][:, 1:], st[key][:, -1:]])
                        for key in ("U", "X", "Lam")})
        for _ in range(self.opts.newton_iter):
            t0 = time.perf_counter()
            new = self.k.update(cur, x0, p, self.k.zeta, self.k.Dt, 0.0, cur["t"])
            t_upd += time.perf_counter() - t0
            n_upd += 1
            if F_cur is None:
                F_cur = extras["F_norm_before"] = new["F_norm"]
                out = dict(new, U=cur["U"], X=cur["X"], Lam=cur["Lam"], Udot=new["Udot"])
            if not F_cur > self.opts.newton_tol or not np.all(np.isfinite(new["U"])):
                break
            alpha = self.max_step(cur["U"], new["U"])
            plan = {key: cur[key] + alpha * (new[key] - cur[key]) for key in ("U", "X", "Lam")}
            plan.update(Udot=new["Udot"], t=cur["t"])
            F_t, Xb, Lb, Fu = self.k.residual(plan, x0, p)
            while not F_t < F_cur and alpha > 0.1:
                alpha /= 2  # backtrack along the Newton-GMRES step on ‖F‖
                trial = dict(plan, **{key: cur[key] + alpha * (new[key] - cur[key])
                                      for key in ("U", "X", "Lam")})
                F_a, X_a, L_a, Fu_a = self.k.residual(trial, x0, p)
                if F_a < F_t or not np.isfinite(F_t):
                    plan, F_t, Xb, Lb, Fu = trial, F_a, X_a, L_a, Fu_a
            extras["step"] = alpha
            if not F_t < F_cur:
                break  # no progress: keep the current plan
            cur, F_cur = dict(plan, U=self.k.keep_branch(plan["U"])), F_t
            out = dict(new, U=cur["U"], X=cur["X"], Lam=cur["Lam"], Xb=Xb, Lb=Lb, Fu_norm=Fu)
            out["cost"] = None
            if F_cur <= self.opts.newton_tol:
                break
        if out.get("cost", 0.0) is None:  # the cost of the corrected plan, once
            out["cost"] = self.nlp.cost(np.vstack([x0, out["Xb"].T]), cur["U"][: self.k.nu].T,
                                        x0, p)
        extras["F_norm"] = float(F_cur)
        return out, cur, n_upd, t_upd

