"""Calibrate a model's parameters from measured data: weighted nonlinear least squares with the
exact Jacobian through the compiled run, uncertainty, identifiability and validation.

::

    from toolkit.fit import fit
    result = fit("models/drivetrain/calibration/motor_and_load.toml")
    print(result.text())                 # estimates ± standard errors, correlations, ...
    result.parameters(), result.toml()   # the fitted set; a parameter file every command reads

The parts: :mod:`toolkit.fit.data` reads CSV and Parquet data sets, :mod:`toolkit.fit.spec`
the fit spec (TOML), :mod:`toolkit.fit.problem` builds the residuals and their Jacobian,
:mod:`toolkit.fit.solve` runs Levenberg–Marquardt with bounds from one or several starts,
:mod:`toolkit.fit.report` analyses the optimum. ``toolkit fit SPEC.toml`` is the command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from toolkit.fit.data import DataFile, FitError, read_data
from toolkit.fit.problem import FitProblem, Target, build_problem, resolve_target
from toolkit.fit.report import FitResult, analyse
from toolkit.fit.solve import Solution, solve
from toolkit.fit.spec import FitSpec, load_spec


def fit(spec: FitSpec | Path | str, *, target: Target | None = None,
        files: dict[str, DataFile] | None = None,
        report: Callable[[str], None] | None = None) -> FitResult:
    """Fit the spec (a :class:`FitSpec` or its TOML file): solve on its fit data sets, then
    analyse, checking the held-out (``use = "validation"``) ones. ``target`` (default: the
    spec's model, resolved) and ``files`` (data by data set name instead of reading the files)
    let a caller reuse a compiled target over many fits; ``report(line)`` gets one progress
    line per iteration."""
    spec = spec if isinstance(spec, FitSpec) else load_spec(spec)
    target = resolve_target(spec) if target is None else target
    options = {k: v for k, v in spec.solver.items() if k != "segments"}
    problem = build_problem(spec, target, files=files, segments=1)
    if spec.solver["segments"] > 1:
        # multiple shooting finds the basin; single shooting from its optimum then polishes
        # it (a few iterations) and gives the Jacobian the analysis reads
        shooting = build_problem(spec, target, files=files)
        k = spec.solver["segments"]
        found = solve(shooting, report=None if report is None else (
            lambda line: report(line.replace("fit", f"fit, {k} shooting segments", 1))),
            **options)
        start = found.theta[:shooting.n_reported]
        solution = solve(problem, report=report, **{**options, "starts": 1}, theta0=start)
        solution.runs += found.runs
        solution.tangent_runs += found.tangent_runs
        solution.shooting = found
        solution.start = problem.start.copy()
    else:
        solution = solve(problem, report=report, **options)
    held_out = build_problem(spec, target, use="validation", files=files) \
        if spec.validation_data else None
    return analyse(problem, solution, held_out, spec.description)


__all__ = ["fit", "FitError", "FitSpec", "FitProblem", "FitResult", "Solution", "Target",
           "load_spec", "read_data", "build_problem", "resolve_target", "solve", "analyse"]
