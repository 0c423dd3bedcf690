"""Levenberg–Marquardt with bounds on the fit problem's exact Jacobian, from one or several
starts.

In the scaled variables ``z = θ / scale`` each iteration solves
``(JᵀJ + λ·D²) δ = −Jᵀr`` with ``D² = diag(JᵀJ)`` (Marquardt's scaling, so a parameter's units
do not matter), as the least-squares problem ``[J; √λ D] δ ≈ [−r; 0]``: JᵀJ is never formed,
so the heavy continuity rows of multiple shooting do not square its condition. It
projects ``z + δ`` onto the bounds and accepts the step when the cost ``½ rᵀr`` drops, then
lowers λ (×0.3), else raises it (×10) and tries again (each trial is one tangent pass, so an
accepted step brings the next Jacobian along). It stops when the
relative drop of the cost is below ``tol``, the scaled step below √tol, the projected gradient
vanishes, or after ``max_iter`` iterations. Further starts after the given one are drawn
uniformly within the bounds (log-uniformly when both bounds are positive and a decade or more
apart; within ×/÷ 2 of the start for an unbounded side), from ``seed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from toolkit.fit.problem import FitProblem
from toolkit.progress import InterruptFlag


@dataclass
class Solution:
    """The best start's optimum: θ̂, its residuals and Jacobian, the cost ½ rᵀr, iterations,
    why it stopped, and every start's (θ₀, cost) for the report."""

    theta: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray
    cost: float
    iterations: int
    reason: str
    start: np.ndarray
    starts: list[tuple[np.ndarray, float, str]] = field(default_factory=list)
    runs: int = 0
    tangent_runs: int = 0
    shooting: "Solution | None" = None   # the multiple-shooting solve it was polished from


def _draw(problem: FitProblem, rng: np.random.Generator) -> np.ndarray:
    """A start within the bounds for the reported entries; shooting nodes keep theirs."""
    out = problem.start.copy()
    n = problem.n_reported
    for i, (lo, hi, x0) in enumerate(zip(problem.lower[:n], problem.upper[:n],
                                         problem.start[:n])):
        a = lo if math.isfinite(lo) else (x0 / 2 if x0 > 0 else x0 - max(abs(x0), 1.0))
        b = hi if math.isfinite(hi) else (x0 * 2 if x0 > 0 else x0 + max(abs(x0), 1.0))
        if a > 0 and b / a >= 10:
            out[i] = math.exp(rng.uniform(math.log(a), math.log(b)))
        else:
            out[i] = rng.uniform(a, b)
    return out


def levenberg_marquardt(problem: FitProblem, theta0: np.ndarray, *, max_iter: int = 100,
                        tol: float = 1e-10, report: Callable[[str], None] | None = None,
                        label: str = "") -> Solution:
    """Minimise ½‖r(θ)‖² from ``theta0`` within the problem's bounds (see the module doc)."""
    scale, lo, hi = problem.scale, problem.lower / problem.scale, problem.upper / problem.scale
    z = np.clip(np.asarray(theta0, dtype=float) / scale, lo, hi)
    r, jac = problem.residual_jacobian(z * scale)
    js = jac * scale
    cost = 0.5 * float(r @ r)
    lam, reason, it = 1e-3, f"{max_iter} iterations (max_iter) reached", 0
    with InterruptFlag() as stop:
        for it in range(1, max_iter + 1):
            g = js.T @ r
            # the projected gradient: components pushing out of an active bound do not count
            free = ~(((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0)))
            if not np.isfinite(cost) or np.max(np.abs(g[free]), initial=0.0) <= tol * max(
                    cost, 1e-300):
                reason = "the gradient vanishes"
                break
            d = np.sqrt(np.sum(js * js, axis=0))
            d[d <= 0] = 1.0
            accepted = False
            rhs = np.concatenate([-r, np.zeros(d.size)])
            while lam < 1e16:
                step = np.linalg.lstsq(np.vstack([js, math.sqrt(lam) * np.diag(d)]), rhs,
                                       rcond=None)[0]
                z_new = np.clip(z + step, lo, hi)
                r_new, jac_new = problem.residual_jacobian(z_new * scale)
                cost_new = 0.5 * float(r_new @ r_new)
                if np.isfinite(cost_new) and cost_new < cost:
                    accepted = True
                    break
                lam *= 10
            if not accepted:
                reason = "no step lowers the cost (a minimum to round-off)"
                break
            drop, moved = (cost - cost_new) / max(cost, 1e-300), float(np.max(np.abs(z_new - z)))
            z, r, js, cost = z_new, r_new, jac_new * scale, cost_new
            lam = max(lam * 0.3, 1e-12)
            if report is not None:
                report(f"fit{label}: iteration {it}: cost {cost:.9g}, step {moved:.3g} (scaled), "
                       f"lambda {lam:.2g}")
            if stop.set:
                raise KeyboardInterrupt("the fit was interrupted; nothing was written")
            if drop < tol:
                reason = f"the cost drops by less than tol = {tol:g} (relative)"
                break
            if moved < math.sqrt(tol) * max(1.0, float(np.max(np.abs(z)))):
                reason = "the step is below sqrt(tol)"
                break
    return Solution(z * scale, r, js / scale, cost, it, reason, np.asarray(theta0, float))


def solve(problem: FitProblem, *, starts: int = 1, seed: int = 0, max_iter: int = 100,
          tol: float = 1e-10, report: Callable[[str], None] | None = None,
          theta0: np.ndarray | None = None) -> Solution:
    """The best of ``starts`` Levenberg–Marquardt runs: from ``theta0`` (default: the
    problem's start), then from seeded draws within the bounds."""
    rng = np.random.default_rng(seed)
    best, tried = None, []
    for i in range(starts):
        if i == 0:
            first = problem.start if theta0 is None else np.asarray(theta0, dtype=float)
        theta0_i = first if i == 0 else _draw(problem, rng)
        label = f" (start {i + 1}/{starts})" if starts > 1 else ""
        sol = levenberg_marquardt(problem, theta0_i, max_iter=max_iter, tol=tol, report=report,
                                  label=label)
        tried.append((theta0_i, sol.cost, sol.reason))
        if best is None or sol.cost < best.cost:
            best = sol
    best.starts = tried
    best.runs, best.tangent_runs = problem.runs, problem.tangent_runs
    return best


__all__ = ["Solution", "levenberg_marquardt", "solve"]
