"""What a fit reports: estimates with standard errors and correlations, the residual variance,
identifiability, residual statistics, a held-out validation and the fitted parameters TOML.

Uncertainty is the linearisation at the optimum: with the weighted Jacobian ``J`` (N residuals
× p parameters) and the residual variance ``s² = rᵀr / (N − p)``, the covariance of θ̂ is
``s² (JᵀJ)⁻¹``; the 95 % intervals are θ̂ ± t₀.₉₇₅(N − p)·se. (With ``sigma`` set to the true
noise levels s² is near 1; a value far from 1 says the noise levels, or the model, are off.)

Identifiability is read from the Jacobian scaled to relative changes, ``J·diag(|θ̂|)`` (a
parameter at 0: its spec scale): its singular values give the rank (those above
:data:`RANK_TOLERANCE` × the largest) and the condition number, and each right singular vector
below the tolerance is a direction the data cannot see, named as the parameter combination that
stays fixed along it (two parameters that enter only as a product a·b: the direction
``+ln a − ln b``, "only a·b is determined").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from toolkit.fit.problem import FitProblem
from toolkit.fit.solve import Solution

#: Singular values of the relative Jacobian below this fraction of the largest count as zero.
RANK_TOLERANCE = 1e-6
#: Null-direction components smaller than this (of a unit vector) are left out of its name.
COMPONENT_CUTOFF = 0.05


def t_quantile_975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom: tabulated up to 4,
    then the Cornish–Fisher expansion to 1/ν³ (within 3e-3 at ν = 5, 2e-4 at 10, 2e-6 at 30;
    the normal 1.95996 as ν → ∞)."""
    z = 1.959963984540054
    if dof <= 0:
        return math.inf
    if dof <= 4:
        return (12.706204736174694, 4.302652729749462, 3.182446305283708,
                2.7764451051977934)[dof - 1]
    v = float(dof)
    return (z + (z ** 3 + z) / (4 * v) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * v ** 2)
            + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * v ** 3))


@dataclass(frozen=True)
class Identifiability:
    """Rank and condition of the relative Jacobian, and the directions it cannot see."""

    singular_values: np.ndarray
    rank: int
    condition: float
    null_directions: tuple[str, ...]
    unidentifiable: tuple[str, ...]   # parameters with a share in a null direction

    def text(self) -> str:
        n = self.singular_values.size
        head = (f"identifiability: rank {self.rank} of {n}, condition "
                f"{self.condition:.3g} of the relative Jacobian J·diag(|θ|)")
        if not self.null_directions:
            return head + ": every parameter is determined by the data"
        return "\n".join([head + ": the data cannot separate"]
                         + [f"  {d}" for d in self.null_directions])


def _name_direction(names, v) -> str:
    keep = [(n, c) for n, c in zip(names, v) if abs(c) >= COMPONENT_CUTOFF]
    sign = -1.0 if keep and keep[0][1] < 0 else 1.0
    terms = " ".join(f"{'+' if sign * c > 0 else '-'}{abs(c):.2f}·ln({n})" for n, c in keep)
    if len(keep) == 2:
        (a, ca_), (b, cb) = keep
        # ln a·α + ln b·β stays fixed along (ca, cb) when α·ca + β·cb = 0: α = −cb, β = ca
        alpha, beta = -cb * sign, ca_ * sign
        if alpha < 0:
            alpha, beta = -alpha, -beta
        ratio = beta / alpha
        if abs(ratio - round(ratio)) < 0.05 and round(ratio) != 0:
            p = int(round(ratio))
            other = b if p == 1 else (f"{b}^{p}" if p > 0 else (f"/{b}" if p == -1 else
                                                                f"/{b}^{-p}"))
            combo = f"{a}·{other}" if p > 0 else f"{a}{other}"
        else:
            combo = f"{a}·{b}^{ratio:.3g}"
        return f"{a} and {b} ({terms}): only {combo} is determined"
    return f"the direction {terms}: only the combinations orthogonal to it are determined"


def identifiability(problem: FitProblem, theta: np.ndarray, jacobian: np.ndarray
                    ) -> Identifiability:
    """Rank, condition and null directions of the relative Jacobian at ``theta``."""
    rel = np.where(theta != 0, np.abs(theta), problem.scale)
    js = jacobian * rel
    _, s, vt = np.linalg.svd(js, full_matrices=False)
    top = s[0] if s.size and s[0] > 0 else 1.0
    rank = int(np.sum(s > RANK_TOLERANCE * top))
    cond = float(top / s[-1]) if s.size and s[-1] > 0 else math.inf
    names, bad, dirs = problem.names, set(), []
    for i in range(rank, s.size):
        dirs.append(_name_direction(names, vt[i]))
        bad |= {n for n, c in zip(names, vt[i]) if abs(c) >= COMPONENT_CUTOFF}
    return Identifiability(s, rank, cond, tuple(dirs), tuple(n for n in names if n in bad))


@dataclass(frozen=True)
class SignalStats:
    """Residual statistics of one output of one data set (unweighted, in the signal's unit)."""

    data: str
    signal: str
    unit: str
    count: int
    mean: float
    rms: float
    normalized_rms: float      # rms · √weight: ≈ 1 when sigma is the noise level
    lag1: float                # autocorrelation at one sample: ≈ 0 for white residuals
    time: np.ndarray = field(repr=False, default=None)
    measured: np.ndarray = field(repr=False, default=None)
    model: np.ndarray = field(repr=False, default=None)


def autocorrelation(e: np.ndarray, lags: int) -> np.ndarray:
    """The sample autocorrelation of ``e`` at lags 0..``lags`` (1 at lag 0)."""
    e = np.asarray(e, dtype=float) - np.mean(e)
    d = float(e @ e)
    if d == 0:
        return np.zeros(lags + 1)
    return np.array([float(e[:e.size - k] @ e[k:]) / d for k in range(lags + 1)])


def signal_stats(problem: FitProblem, theta: np.ndarray) -> list[SignalStats]:
    """Per data set and output: residual statistics and the model at the measured times."""
    out = []
    for e, per in zip(problem.experiments, problem.predictions(theta)):
        for o, unit, t, measured, y in e.series(per):
            res = y - measured
            rms = float(np.sqrt(np.mean(res ** 2))) if res.size else math.nan
            out.append(SignalStats(e.name, o.signal, unit, res.size, float(np.mean(res)),
                                   rms, rms * math.sqrt(o.weight),
                                   float(autocorrelation(res, 1)[1]) if res.size > 1 else 0.0,
                                   t, measured, y))
    return out


@dataclass
class FitResult:
    """Everything a fit reports (see the module doc)."""

    problem: FitProblem
    solution: Solution
    standard_errors: np.ndarray
    correlation: np.ndarray
    residual_variance: float
    dof: int
    identifiability: Identifiability
    stats: list[SignalStats]
    validation: list[SignalStats]
    description: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        return self.problem.names

    @property
    def theta(self) -> np.ndarray:
        return self.solution.theta

    def intervals(self, level_quantile: float | None = None) -> np.ndarray:
        """The 95 % confidence intervals (p × 2)."""
        q = t_quantile_975(self.dof) if level_quantile is None else level_quantile
        return np.column_stack([self.theta - q * self.standard_errors,
                                self.theta + q * self.standard_errors])

    def table(self) -> str:
        """Estimates, standard errors, 95 % intervals and correlations, as aligned text."""
        ci = self.intervals()
        rows = [("parameter", "start", "estimate", "std. error", "95 % interval", "unit")]
        bad = set(self.identifiability.unidentifiable)
        for i, n in enumerate(self.names):
            se = self.standard_errors[i]
            interval = (f"[{ci[i, 0]:.6g}, {ci[i, 1]:.6g}]" if np.isfinite(se) and n not in bad
                        else "not identifiable")
            rows.append((n, f"{self.solution.start[i]:.6g}", f"{self.theta[i]:.6g}",
                         f"{se:.3g}" if np.isfinite(se) and n not in bad else "-", interval,
                         self.problem.units[i] or "1"))
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        lines = ["  ".join(c.ljust(w) if j in (0, 4, 5) else c.rjust(w)
                           for j, (c, w) in enumerate(zip(r, widths))).rstrip() for r in rows]
        lines += ["", "correlation of the estimates:"]
        w = max(len(n) for n in self.names)
        for i, n in enumerate(self.names):
            lines.append(n.ljust(w) + "  " + "  ".join(
                f"{self.correlation[i, j]:+.3f}" if np.isfinite(self.correlation[i, j])
                else "   n/a" for j in range(len(self.names))))
        return "\n".join(lines)

    def stats_table(self, stats: list[SignalStats], title: str) -> str:
        rows = [("data set", "signal", "samples", "mean", "rms", "rms/sigma", "lag-1 acf")]
        for s in stats:
            unit = f" {s.unit}" if s.unit else ""
            rows.append((s.data, s.signal, str(s.count), f"{s.mean:.3g}{unit}",
                         f"{s.rms:.4g}{unit}", f"{s.normalized_rms:.3f}", f"{s.lag1:+.3f}"))
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        return "\n".join([title] + ["  ".join(c.ljust(w) if j < 2 else c.rjust(w)
                                              for j, (c, w) in enumerate(zip(r, widths)))
                                    for r in rows])

    def text(self) -> str:
        """The whole report as text."""
        sol = self.solution
        n, p = self.problem.size, len(self.names)
        lines = [f"fit of {self.problem.target.name}: {n} residuals from "
                 f"{len(self.problem.experiments)} data set(s), {p} parameters",
                 f"cost ½ rᵀr = {sol.cost:.9g} after {sol.iterations} iterations "
                 f"({sol.reason}); {sol.runs} runs of the model, {sol.tangent_runs} of them "
                 "with the exact Jacobian",
                 f"residual variance s² = rᵀr/(N − p) = {self.residual_variance:.4g} "
                 f"(N − p = {self.dof}; near 1 when sigma is the noise level)"]
        if sol.shooting is not None:
            ms = sol.shooting
            lines.insert(1, f"multiple shooting: cost {ms.cost:.9g} (data and continuity rows) "
                            f"after {ms.iterations} iterations from {len(ms.starts)} start(s); "
                            "then single shooting from its optimum:")
            tried = ms.starts
        else:
            tried = sol.starts
        if len(tried) > 1:
            lines.append("starts: " + "; ".join(f"{i + 1}: cost {c:.6g}" for i, (_, c, _) in
                                                enumerate(tried)))
        lines += ["", self.table(), "", self.identifiability.text(), "",
                  self.stats_table(self.stats, "residuals (model − data) of the fitted data:")]
        if self.validation:
            lines += ["", self.stats_table(self.validation,
                                           "validation on held-out data (not fitted):")]
        return "\n".join(lines)

    def parameters(self) -> dict[str, float]:
        """The fitted parameters by the spec's names."""
        return {n: float(v) for n, v in zip(self.names, self.theta)}

    def toml(self, source: str = "a fit spec", block: str | None = None) -> str:
        """The fitted parameters as a parameter file: for a model its ``[parameters]`` with the
        model's names (``toolkit simulate MODEL --params FILE``, build, export-fmu, linearize),
        for a diagram ``"block.param"`` keys (``--params`` of simulate, ``--values`` of tune
        and sensitivity); ``block``: a model's parameters as those of the diagram block of that
        name (``plant``: the model in its open-loop diagram or a loop around it). Standard
        errors and intervals are comments."""
        model = self.problem.target.model
        lines = [f"# written by toolkit fit from {source}",
                 f"# cost {self.solution.cost:.9g}, residual variance {self.residual_variance:.4g}"
                 f", {self.problem.size} residuals",
                 f"description = {_toml_string(self.description or 'fitted parameters')}"]
        if model is not None and block is None:
            lines.append(f"model = {_toml_string(model.name)}")
        ci = self.intervals()
        first = self.problem.n_parameters
        for i, name in enumerate(self.names[first:], start=first):
            # a start value belongs to its data set, not to the model's parameters
            lines.append(f"# estimated {name} = {self.theta[i]!r} ± {self.standard_errors[i]:.3g}"
                         + (f" [{self.problem.units[i]}]" if self.problem.units[i] else ""))
        lines += ["", "[parameters]"]
        for i, (name, value) in enumerate(list(self.parameters().items())[:first]):
            se = self.standard_errors[i]
            note = (f"  # ± {se:.3g} (95 %: {ci[i, 0]:.6g} .. {ci[i, 1]:.6g})"
                    if np.isfinite(se) and name not in self.identifiability.unidentifiable
                    else "  # not identifiable from these data")
            unit = self.problem.units[i]
            key = f"{block}.{name}" if block and model is not None else name
            lines.append(f"{_toml_string(key)} = {value!r}{note}" + (f" [{unit}]" if unit
                                                                       else ""))
        return "\n".join(lines) + "\n"


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def analyse(problem: FitProblem, solution: Solution, validation: FitProblem | None = None,
            description: str = "") -> FitResult:
    """The report of ``solution``: uncertainty, identifiability, residuals, validation."""
    jac, r = solution.jacobian, solution.residual
    n, p = jac.shape
    dof = n - p
    s2 = float(r @ r) / dof if dof > 0 else math.nan
    ident = identifiability(problem, solution.theta, jac)
    u, s, vt = np.linalg.svd(jac, full_matrices=False)
    keep = s > RANK_TOLERANCE * (s[0] if s.size and s[0] > 0 else 1.0)
    inv_s2 = np.where(keep, 1.0 / np.where(keep, s, 1.0) ** 2, 0.0)
    cov = (vt.T * inv_s2) @ vt * s2
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    for name in ident.unidentifiable:
        se[problem.names.index(name)] = math.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov / np.outer(se, se)
    corr[~np.isfinite(corr)] = math.nan
    bad = [problem.names.index(n) for n in ident.unidentifiable]
    corr[bad, :] = corr[:, bad] = math.nan   # no correlation of what the data do not determine
    np.fill_diagonal(corr, [1.0 if np.isfinite(x) else math.nan for x in se])
    stats = signal_stats(problem, solution.theta)
    checked = signal_stats(validation, solution.theta) if validation is not None else []
    return FitResult(problem, solution, se, corr, s2, dof, ident, stats, checked, description)


__all__ = ["FitResult", "Identifiability", "SignalStats", "analyse", "identifiability",
           "autocorrelation", "signal_stats", "t_quantile_975", "RANK_TOLERANCE"]
