"""Gradient-based tuning of a diagram's runtime parameters over one or several experiments.

A tuning spec (TOML)::

    description = "PD gains of the servo"
    diagram = "servo.py:servo_loop"      # NAME, PACKAGE:NAME or FILE.py:FACTORY (relative here);
                                         # a model runs alone (its parameters plant.NAME); a
                                         # glass-box FILE.fmu; or a connection file (a
                                         # co-simulation: parameters participant.block.param,
                                         # no experiments, forward mode; docs/cosim-gradients.md)
    experiments = ["step", "push"]       # optional: the package's experiments or .toml files
    duration = 5.0                       # [s]: runs without experiments (or override theirs)

    [parameters]                         # what to tune: bounds, optional start (default: current)
    "K.k" = { min = 0.0, max = 50.0 }
    "plant.c" = { min = 0.1, max = 2.0, start = 0.5 }

    [[objective]]                        # minimise Σ weight · metric, summed over experiments
    metric = "ise(e.y[0])"
    weight = 1.0

    [[constraint]]                       # every experiment (or those named) must satisfy it
    metric = "softpeak(K.y, beta=5)"
    max = 20.0                           # and/or min = ...
    experiments = ["push"]

    [solver]
    starts = 3            # the given start, then seeded uniform draws within the bounds
    seed = 0
    max_iter = 200
    tol = 1e-10
    mode = "auto"         # forward | adjoint | auto (toolkit.sensitivity)

IPOPT (CasADi ``nlpsol``, limited-memory Hessian) gets the exact gradient of the objective and
the exact Jacobian of the constraints from :mod:`toolkit.sensitivity`; one progress line per
iteration shows the objective and the constraint violation. The best start's result is checked
by plain simulations (``toolkit.simulate``, no AD), where every smoothed metric is also reported
in its exact, non-smoothed form, and constraints are checked on both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from toolkit.diagram import Diagram, FlatDiagram
from toolkit.errors import SensitivityError, ToolkitError
from toolkit.names import did_you_mean
from toolkit.schema import Array, Document, Field, Positions, Table, read
from toolkit.sensitivity import (MODES, Metric, Run, RunDerivatives, nonsmooth_operations,
                                 parse_metric, select_parameters)

_TOP = ("description", "diagram", "experiments", "duration", "parameters", "objective",
        "constraint", "solver")
_SOLVER = {"starts": 1, "seed": 0, "max_iter": 200, "tol": 1e-10, "mode": "auto"}
#: Largest constraint violation accepted as feasible (units of the constrained metric).
FEASIBILITY_TOLERANCE = 1e-6


# ------------------------------------------------------------------------------------ spec
@dataclass(frozen=True)
class Term:
    """A weighted metric of the objective, or a constrained metric with bounds ``[lo, hi]``."""

    metric: Metric
    weight: float = 1.0
    lower: float = -math.inf
    upper: float = math.inf
    experiments: tuple[str, ...] | None = None   # None: every experiment
    where: str = ""

    def applies(self, experiment: str) -> bool:
        """Whether this term belongs to the run of ``experiment``."""
        return self.experiments is None or experiment in self.experiments


@dataclass(frozen=True)
class TuneSpec:
    """A parsed tuning spec (see the module doc)."""

    path: Path | None
    diagram: str
    experiments: tuple[str, ...]
    duration: float | None
    parameters: dict[str, dict]
    objective: tuple[Term, ...]
    constraints: tuple[Term, ...]
    solver: dict
    description: str = ""
    text: str = field(default="", repr=False)

    def where(self, key: str | None = None, table: str | None = None) -> str:
        """``file:line`` of a key for messages (the file alone when the line is unknown)."""
        if self.path is None:
            return "tuning spec"
        path = ((table,) if table else ()) + (key,)
        line = Positions(self.text).line(path) if key else None
        return f"{self.path}:{line}" if line else str(self.path)


def _err(where: str, message: str) -> SensitivityError:
    return SensitivityError(f"{where}: {message}")


_EXPERIMENT_NAMES = Field("experiments", list, items=str,
                          doc="the experiments it applies to (default: every one)")
#: The field tables of a tuning spec (the rules across fields are in :func:`load_spec`).
TUNED_PARAMETER = Table("a tuned parameter", (
    Field("min", float, default=-math.inf, finite=False),
    Field("max", float, default=math.inf, finite=False),
    Field("start", float, doc="default: the current value"),
))
OBJECTIVE = Table("[[objective]]", (
    Field("metric", str, required=True, doc='KIND(SIGNAL), e.g. "ise(e.y[0])"'),
    Field("weight", float, default=1.0),
    _EXPERIMENT_NAMES,
))
CONSTRAINT = Table("[[constraint]]", (
    Field("metric", str, required=True, doc='KIND(SIGNAL), e.g. "softpeak(K.y, beta=5)"'),
    Field("min", float, finite=False),
    Field("max", float, finite=False),
    _EXPERIMENT_NAMES,
))
SOLVER = Table("[solver]", (
    Field("starts", int, default=_SOLVER["starts"], min=1,
          doc="the given start, then seeded uniform draws within the bounds"),
    Field("seed", int, default=_SOLVER["seed"], min=0),
    Field("max_iter", int, default=_SOLVER["max_iter"], min=1),
    Field("tol", float, default=_SOLVER["tol"]),
    Field("mode", str, default=_SOLVER["mode"], choices=MODES),
))
TUNE_FILE = Table("a tuning spec", (
    Field("description", str, default=""),
    Field("diagram", str, required=True, doc="NAME, PACKAGE:NAME or FILE.py:FACTORY"),
    Field("experiments", list, items=str, default=[],
          doc="the package's experiments or .toml files"),
    Field("duration", float, min=0.0, exclusive_min=True, unit="s",
          doc="runs without experiments (or override theirs)"),
    Field("parameters", Table("[parameters]", values=Field("", TUNED_PARAMETER)),
          required=True, doc="what to tune: bounds, optional start"),
    Field("objective", Array(OBJECTIVE), default=[]),
    Field("constraint", Array(CONSTRAINT), default=[]),
    Field("solver", SOLVER, default={}),
))


def _terms(doc: Document, table: str, bounds: bool) -> tuple[Term, ...]:
    out = []
    for k, entry in enumerate(doc.values[table]):
        where = doc.where(table, k)
        try:
            metric = parse_metric(entry["metric"])
        except SensitivityError as exc:
            raise _err(doc.where(table, k, "metric"), str(exc)) from None
        exps = entry.get("experiments")
        exps = None if exps is None else tuple(exps)
        if bounds:
            if "min" not in entry and "max" not in entry:
                raise _err(where, f"constraint on {metric.text} needs min = ... and/or max = ...")
            lo, hi = entry.get("min", -math.inf), entry.get("max", math.inf)
            if lo > hi:
                raise _err(where, f"constraint on {metric.text}: min {lo:g} > max {hi:g}, no "
                           "value can satisfy it")
            out.append(Term(metric, 1.0, lo, hi, exps, where))
        else:
            out.append(Term(metric, entry["weight"], experiments=exps, where=where))
    return tuple(out)


def load_spec(path: Path | str) -> TuneSpec:
    """Read and check a tuning spec (fields: :data:`TUNE_FILE`); every error names the file,
    the line and the key."""
    path = Path(path)
    doc = read(path, TUNE_FILE, error=SensitivityError)
    data = doc.values
    if not data["parameters"]:
        raise doc.error(("parameters",), "[parameters] is missing: name what to tune, e.g. "
                        "\"k.k\" = { min = 0.0, max = 10.0 }")
    checked: dict[str, dict] = {}
    for name, spec in data["parameters"].items():
        where = doc.where("parameters", name)
        if spec["min"] > spec["max"]:
            raise _err(where, f"parameter {name!r}: infeasible bounds, min {spec['min']:g} > "
                       f"max {spec['max']:g}")
        checked[name] = {"min": spec["min"], "max": spec["max"], "start": spec.get("start"),
                         "where": where}
    objective = _terms(doc, "objective", bounds=False)
    if not objective:
        raise doc.error((), "[[objective]] is missing: at least one metric = \"...\" to "
                        "minimise")
    return TuneSpec(path, data["diagram"], tuple(data["experiments"]), data.get("duration"),
                    checked, objective, _terms(doc, "constraint", bounds=True),
                    {key: data["solver"][key] for key in _SOLVER}, data["description"], doc.text)


# ------------------------------------------------------------------------------------ runs
def build_runs(spec: TuneSpec, note=None) -> list[tuple[str, Run, Diagram | FlatDiagram]]:
    """``(experiment name, Run, diagram)`` of every experiment of ``spec`` (one run named after
    the diagram when it lists none); relative files are relative to the spec's folder. A
    model runs alone (see :func:`toolkit.packages.package_run`; ``note`` hears how, once)."""
    # The spec names its diagram: resolved by the one resolver (toolkit.packages.resolve)
    from toolkit.packages import package_run

    base = spec.path.parent if spec.path is not None else None
    cosim = _connection_runs(spec, base)
    if cosim is not None:
        return cosim
    try:
        return [package_run(spec.diagram, name, spec.duration, base, note if i == 0 else None)
                for i, name in enumerate(spec.experiments or (None,))]
    except SensitivityError as exc:
        raise _err(spec.where("diagram"), str(exc)) from None


def _connection_runs(spec: TuneSpec, base: Path | None):
    """The one run of a spec whose ``diagram`` is a connection file (a co-simulation,
    :class:`toolkit.fmi.gradients.CosimRun`), or None for a diagram or model."""
    from toolkit.fmi.gradients import CosimRun, is_connection_file

    path = Path(spec.diagram) if base is None else base / spec.diagram
    if not is_connection_file(path):
        return None
    from toolkit.errors import FmiError
    from toolkit.fmi.connections import load_connections, open_setup
    from toolkit.packages import build_diagram

    if spec.experiments or spec.duration is not None:
        raise _err(spec.where("experiments" if spec.experiments else "duration"),
                   f"{spec.diagram} is a connection file: its step and stop time are its own; "
                   "remove experiments and duration")
    try:
        opened = open_setup(load_connections(path), build_diagram)
    except FmiError as exc:
        raise _err(spec.where("diagram"), str(exc)) from None
    diagram = next((d for d in opened.diagrams.values() if d is not None), None)
    return [(path.stem, CosimRun(opened, path.stem), diagram)]


def _select(run, names):
    """The chosen parameters of a run of a diagram, or of a co-simulation."""
    return run.select(names) if hasattr(run, "select") else select_parameters(run.flat, names)


# --------------------------------------------------------------------------------- problem
class Problem:
    """The tuning problem: θ (the chosen parameters) → objective and constraint values, with
    their exact derivatives, over every run. Evaluations at the same θ are computed once."""

    def __init__(self, spec: TuneSpec, runs, mode: str | None = None):
        self.spec = spec
        self.mode = mode or spec.solver["mode"]
        self.names = list(spec.parameters)
        self.labels = [label for label, _, _ in runs]
        known = set(self.labels)
        for term in spec.objective + spec.constraints:
            for e in term.experiments or ():
                if e not in known:
                    raise _err(term.where, f"{term.metric.text}: experiment {e!r} is not one of "
                               f"the spec's runs ({', '.join(sorted(known))})"
                               + did_you_mean(e, known))
        self.engines, self.plans = [], []
        #: one constraint row per (constraint, run it applies to)
        self.rows = [(k, label) for k, t in enumerate(spec.constraints) for label in self.labels
                     if t.applies(label)]
        selection = None
        for label, run, _ in runs:
            try:
                sel = _select(run, self.names)
            except SensitivityError as exc:
                bad = next((n for n in self.names if f"'{n}'" in str(exc)), self.names[0])
                raise _err(spec.parameters[bad]["where"], str(exc)) from None
            if selection is not None and sel.names != selection.names:
                raise _err(spec.where("parameters"), f"run {label!r} has other parameter "
                           "components than the first run; tune parameters both share")
            selection = sel
            metrics = [t.metric for t in spec.objective + spec.constraints if t.applies(label)]
            try:
                engine = (run.derivatives(metrics, sel) if hasattr(run, "derivatives")
                          else RunDerivatives(run, metrics, sel))
            except SensitivityError as exc:
                term = next((t for t in spec.objective + spec.constraints
                             if t.metric.text in str(exc)), None)
                raise _err(term.where if term else spec.where(), f"run {label!r}: {exc}") \
                    from None
            index = {m.text: i for i, m in enumerate(engine.metrics)}
            objective = {}
            for t in spec.objective:
                if t.applies(label):
                    objective[index[t.metric.text]] = objective.get(index[t.metric.text], 0.0) \
                        + t.weight
            cons = [(row, {index[spec.constraints[k].metric.text]: 1.0})
                    for row, (k, owner) in enumerate(self.rows) if owner == label]
            self.engines.append(engine)
            self.plans.append((objective, cons))
        self.selection = selection
        self.lower, self.upper, self.start = self._bounds(runs[0][1])
        self.lbg = np.array([spec.constraints[k].lower for k, _ in self.rows])
        self.ubg = np.array([spec.constraints[k].upper for k, _ in self.rows])
        self.evaluations = 0
        self._cache: dict[tuple, tuple] = {}

    def _bounds(self, run: Run):
        lo, hi, start = [], [], []
        comp = {}
        for name in self.names:
            comp[name] = _select(run, [name]).names
        for name, entry in self.spec.parameters.items():
            width = len(comp[name])
            values = run.p[_select(run, [name]).index]
            s = values if entry["start"] is None else np.full(width, entry["start"])
            lo += [entry["min"]] * width
            hi += [entry["max"]] * width
            start += list(s)
            bad = [v for v in s if not entry["min"] <= v <= entry["max"]]
            if bad:
                raise _err(entry["where"], f"parameter {name!r}: start {bad[0]:g} lies outside "
                           f"its bounds [{entry['min']:g}, {entry['max']:g}]; move the start or "
                           "the bounds")
        return np.array(lo), np.array(hi), np.array(start, dtype=float)

    @property
    def n(self) -> int:
        return len(self.selection)

    @property
    def ng(self) -> int:
        return len(self.rows)

    def evaluate(self, theta, gradient: bool = True):
        """``(f, g, ∂f/∂θ, ∂g/∂θ)`` at ``theta`` (the derivatives None without ``gradient``)."""
        key = (tuple(np.asarray(theta, dtype=float).ravel()), gradient)
        hit = self._cache.get(key) or (self._cache.get((key[0], True)) if not gradient else None)
        if hit is not None:
            return hit
        self.evaluations += 1
        f, g = 0.0, np.zeros(self.ng)
        df, dg = np.zeros(self.n), np.zeros((self.ng, self.n))
        for engine, (objective, cons) in zip(self.engines, self.plans):
            functions = [objective] + [w for _, w in cons]
            if gradient:
                _, scalars, jac, _ = engine.evaluate(functions, theta, mode=self.mode)
            else:
                values = engine.values(theta)
                scalars = np.array([sum(w * values[i] for i, w in fn.items())
                                    for fn in functions])
                jac = None
            f += scalars[0]
            for (k, _), value in zip(cons, scalars[1:]):
                g[k] = value
            if jac is not None:
                df += jac[0]
                for (k, _), row in zip(cons, jac[1:]):
                    dg[k] = row
        out = (f, g, df if gradient else None, dg if gradient else None)
        self._cache = {key: out}
        return out

    def violation(self, theta, g) -> float:
        """Largest violation of a constraint or a bound at ``theta`` (0 when feasible)."""
        parts = [0.0]
        if g.size:
            parts += [float(np.max(self.lbg - g)), float(np.max(g - self.ubg))]
        theta = np.asarray(theta, dtype=float)
        parts += [float(np.max(self.lower - theta)), float(np.max(theta - self.upper))]
        return max(parts)


class _Values(ca.Callback):
    def __init__(self, problem: Problem):
        ca.Callback.__init__(self)
        self.problem = problem
        self.construct("tune_values", {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.problem.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1) if i == 0 else ca.Sparsity.dense(self.problem.ng, 1)

    def eval(self, arg):
        f, g, _, _ = self.problem.evaluate(np.asarray(arg[0]).ravel(), gradient=False)
        return [f, g]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _Jacobian(self.problem, name, opts)
        return self._jacobian


class _Jacobian(ca.Callback):
    def __init__(self, problem: Problem, name: str, opts):
        ca.Callback.__init__(self)
        self.problem = problem
        self.construct(name, opts)

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        return (ca.Sparsity.dense(self.problem.n, 1), ca.Sparsity.dense(1, 1),
                ca.Sparsity.dense(self.problem.ng, 1))[i]

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1 if i == 0 else self.problem.ng, self.problem.n)

    def eval(self, arg):
        _, _, df, dg = self.problem.evaluate(np.asarray(arg[0]).ravel(), gradient=True)
        return [df[None, :], dg]


class _Iterations(ca.Callback):
    def __init__(self, problem: Problem, report: Callable[[str], None], label: str):
        ca.Callback.__init__(self)
        self.problem, self.report, self.label = problem, report, label
        self.iteration = 0
        self.history: list[tuple[int, float, float]] = []
        self.construct("tune_iterations", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.problem.n, 1)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.problem.ng, 1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        x = np.asarray(arg[0]).ravel()
        f = float(arg[1])
        g = np.asarray(arg[2]).ravel()
        v = self.problem.violation(x, g)
        self.history.append((self.iteration, f, v))
        self.report(f"{self.label} iteration {self.iteration:3d}  objective {f:.10g}  "
                    f"constraint violation {v:.3g}")
        self.iteration += 1
        return [0]


# ---------------------------------------------------------------------------------- result
@dataclass(frozen=True)
class Start:
    """One start of the optimiser: where it began and ended, and how."""

    start: np.ndarray
    theta: np.ndarray
    objective: float
    violation: float
    status: str
    iterations: int
    history: tuple[tuple[int, float, float], ...]


@dataclass(frozen=True)
class Check:
    """Metrics of one run from a plain simulation (no AD): ``{metric text: value}`` for the
    metrics of the spec and the exact forms of the smoothed ones, at the start and the result."""

    run: str
    before: dict[str, float]
    after: dict[str, float]
    results: tuple = ()   # (SimResult before, SimResult after)


@dataclass(frozen=True)
class TuneResult:
    """The outcome of :func:`tune`: the best start's parameters and the checks."""

    spec: TuneSpec
    names: tuple[str, ...]
    start: np.ndarray
    theta: np.ndarray
    objective_before: float
    objective_after: float
    violation: float
    starts: tuple[Start, ...]
    checks: tuple[Check, ...]
    constraint_checks: tuple[tuple[str, str, float, bool, float | None, bool | None], ...]
    nonsmooth: dict
    notes: tuple[str, ...]

    @property
    def feasible(self) -> bool:
        return self.violation <= FEASIBILITY_TOLERANCE

    def parameters(self) -> dict[str, float]:
        """``{"block.param[i]": value}`` of the tuned parameters."""
        return dict(zip(self.names, map(float, self.theta)))

    def toml(self) -> str:
        """The tuned parameter set as TOML: a ``[parameters]`` table of ``"block.param"``
        keys, read by ``--params`` of ``toolkit tune``, ``sensitivity`` and ``linearize``."""
        src = self.spec.path.name if self.spec.path is not None else "a tuning spec"
        lines = [f"# written by toolkit tune from {src}",
                 f"description = {_toml_string(self.spec.description or 'tuned parameters')}",
                 f"diagram = {_toml_string(self.spec.diagram)}",
                 f"objective_before = {float(self.objective_before)!r}",
                 f"objective_after = {float(self.objective_after)!r}", "", "[parameters]"]
        lines += [f"{_toml_string(n)} = {v!r}" for n, v in self.parameters().items()]
        return "\n".join(lines) + "\n"

    def table(self) -> str:
        """Before/after table: parameters, then every metric of every run (plain simulation)."""
        rows = [("", "before", "after")]
        rows += [(n, f"{a:.8g}", f"{b:.8g}") for n, a, b in zip(self.names, self.start,
                                                                self.theta)]
        rows.append(("objective (AD)", f"{self.objective_before:.8g}",
                     f"{self.objective_after:.8g}"))
        for check in self.checks:
            for key in check.before:
                rows.append((f"{check.run}: {key}", f"{check.before[key]:.8g}",
                             f"{check.after[key]:.8g}"))
        widths = [max(len(r[c]) for r in rows) for c in range(3)]
        return "\n".join("  ".join(c.rjust(w) if i else c.ljust(w)
                                   for i, (c, w) in enumerate(zip(r, widths))) for r in rows)


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


# ----------------------------------------------------------------------------------- tune
def _draws(problem: Problem, count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    starts = [problem.start.copy()]
    scale = np.maximum(np.abs(problem.start), 1.0)
    lo = np.where(np.isfinite(problem.lower), problem.lower, problem.start - scale)
    hi = np.where(np.isfinite(problem.upper), problem.upper, problem.start + scale)
    for _ in range(count - 1):
        starts.append(lo + rng.random(problem.n) * (hi - lo))
    return starts


def _check(problem: Problem, runs, theta_before, theta_after) -> tuple[Check, ...]:
    from toolkit.simulation import simulate

    checks = []
    for engine, (label, run, _) in zip(problem.engines, runs):
        metrics = list(engine.metrics)
        metrics += [m.exact() for m in engine.metrics if m.exact() is not None
                    and m.exact().text not in {x.text for x in engine.metrics}]
        record = {m.signal: m.signal for m in metrics}
        values, results = [], []
        for theta in (theta_before, theta_after):
            if hasattr(engine, "result"):   # a co-simulation: a plain run of the master
                value, res = engine.result(theta, metrics)
                values.append(value)
                results.append(res)
                continue
            res = simulate(run.flat, run.n_steps, x0=run.x0, p=engine.full_parameters(theta),
                           u=run.u, record=record, progress=False)
            values.append({m.text: m.evaluate(res[m.signal], run.flat.sample_time,
                                              res.time)[0] for m in metrics})
            results.append(res)
        checks.append(Check(label, values[0], values[1], tuple(results)))
    return tuple(checks)


def tune(spec: TuneSpec, *, runs=None, report: Callable[[str], None] = print) -> TuneResult:
    """Optimise ``spec``'s parameters (see the module doc); ``report`` gets one line per
    iteration and per start. Raises :class:`SensitivityError` on bad input, or when the
    objective is not finite at the start."""
    runs = runs if runs is not None else build_runs(spec)
    problem = Problem(spec, runs)
    try:
        f0, g0, df0, dg0 = problem.evaluate(problem.start, gradient=True)
    except SensitivityError as exc:
        raise _err(spec.where("parameters"), f"the objective is not finite at the start: "
                   f"{exc}") from None
    if not np.isfinite(f0) or not np.all(np.isfinite(df0)):
        raise _err(spec.where("parameters"), f"the objective is not finite at the start "
                   f"(value {f0}, gradient {df0.tolist()}); choose a start where every run "
                   "and metric is defined")
    bad_g = [(spec.constraints[k], label) for (k, label), v in zip(problem.rows, g0)
             if not np.isfinite(v)]
    if bad_g:
        term, label = bad_g[0]
        raise _err(term.where, f"constraint {term.metric.text} is not finite at the start of "
                   f"run {label!r}")
    starts = []
    for k, theta0 in enumerate(_draws(problem, spec.solver["starts"], spec.solver["seed"])):
        label = f"start {k + 1}/{spec.solver['starts']}"
        iterations = _Iterations(problem, report, label)
        values = _Values(problem)
        x = ca.MX.sym("theta", problem.n)
        f, g = values(x)
        solver = ca.nlpsol("tune", "ipopt", {"x": x, "f": f, "g": g}, {
            "ipopt.hessian_approximation": "limited-memory", "ipopt.print_level": 0,
            "ipopt.tol": spec.solver["tol"], "ipopt.max_iter": spec.solver["max_iter"],
            "ipopt.constr_viol_tol": FEASIBILITY_TOLERANCE / 100, "ipopt.sb": "yes",
            "print_time": False, "iteration_callback": iterations,
            "error_on_fail": False})
        try:
            sol = solver(x0=theta0, lbx=problem.lower, ubx=problem.upper,
                         lbg=problem.lbg, ubg=problem.ubg)
        except RuntimeError as exc:
            if isinstance(exc.__cause__, ToolkitError):
                raise exc.__cause__ from None
            raise _err(spec.where(), f"{label}: IPOPT failed: {exc}") from None
        theta = np.clip(np.asarray(sol["x"]).ravel(), problem.lower, problem.upper)
        fk, gk, _, _ = problem.evaluate(theta, gradient=False)
        status = solver.stats()["return_status"]
        starts.append(Start(theta0, theta, fk, problem.violation(theta, gk), status,
                            iterations.iteration, tuple(iterations.history)))
        report(f"{label}: {status}, objective {fk:.10g}, constraint violation "
               f"{starts[-1].violation:.3g}")
    feasible = [s for s in starts if s.violation <= FEASIBILITY_TOLERANCE]
    best = min(feasible, key=lambda s: s.objective) if feasible else \
        min(starts, key=lambda s: s.violation)
    checks = _check(problem, runs, problem.start, best.theta)
    constraint_checks = []
    for t in spec.constraints:
        for check in checks:
            if not t.applies(check.run):
                continue
            value = check.after[t.metric.text]
            ok = t.lower - FEASIBILITY_TOLERANCE <= value <= t.upper + FEASIBILITY_TOLERANCE
            exact = t.metric.exact()
            ev = check.after[exact.text] if exact is not None else None
            eok = None if ev is None else \
                t.lower - FEASIBILITY_TOLERANCE <= ev <= t.upper + FEASIBILITY_TOLERANCE
            constraint_checks.append((check.run, t.metric.text, value, ok, ev, eok))
    nonsmooth = {}
    for label, _, diagram in runs:
        nonsmooth.update(nonsmooth_operations(diagram))
    notes = [f"{t.metric.text}: {t.metric.note()}" for t in spec.objective + spec.constraints
             if t.metric.smoothness != "smooth"]
    if nonsmooth:
        notes.append("non-smooth blocks (derivative of the active branch at a kink): "
                     + "; ".join(f"{b} ({', '.join(ops)})" for b, ops in nonsmooth.items()))
    return TuneResult(spec, problem.selection.names, problem.start, best.theta, f0,
                      best.objective, best.violation, tuple(starts), checks,
                      tuple(constraint_checks), nonsmooth, tuple(notes))


__all__ = ["TuneSpec", "Term", "load_spec", "build_runs", "Problem", "tune", "TuneResult",
           "Start", "Check", "FEASIBILITY_TOLERANCE"]
