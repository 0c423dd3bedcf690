"""The weighted least-squares problem of a fit: residuals r(θ) over every data set and their
exact Jacobian dr/dθ through the compiled run.

A data set is one run of the target's flattened diagram (``x[k+1] = step(t_k, x_k, u_k, p)``
at the spec's sample time, from its known start values, driven by its measured inputs); a
model is run alone as block ``plant`` of a diagram whose every input is an Inport, so that the
measured inputs are the run's external inputs ``u_k`` (each held over a sample, sampled from its
column by zero-order hold or linear interpolation). The model's signals at the measured times
are interpolated linearly between samples, so irregular and differing timestamps per signal
need no resampling of the data, and the residual of output ``o`` at time ``t_i`` is
``√w_o · (ŷ_o(t_i; θ) − y_o,i)``.

Start values to estimate, and the nodes of multiple shooting, need derivatives with respect to
the state at the start of a run: the model is then run in its start-value form (:func:`
start_value_model`), ``x = x₀ + d`` with the deviation ``d`` as its state (``d(t₀) = 0``) and
the start ``x₀`` as parameters ``start.<state>``, so that a start value is a parameter like any
other. With ``segments = K`` each record is cut into K runs at sample boundaries; a run after the
first starts from nodes (every state, estimated, initialised from the data where the state is
measured and from the chained simulation at the start otherwise) and the residual gains the
continuity rows ``√w_c (x_end,j − x₀,j+1)``, weighted :data:`CONTINUITY_WEIGHT` per state's scale.

The Jacobian is exact: the forward-mode (tangent) pass of :class:`toolkit.sensitivity.
RunDerivatives` carries the state's derivative with respect to the estimated parameters along
the run in generated C (compiled once per structure, cached), and the interpolation is linear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from toolkit.diagram import Diagram, FlatDiagram
from toolkit.errors import ToolkitError
from toolkit.fit.data import DataFile, FitError, Signal, read_data
from toolkit.fit.spec import DataSpec, Estimate, FitSpec, Output
from toolkit.model import FinalizedModel, Model
from toolkit.names import did_you_mean
from toolkit.sensitivity import Run, RunDerivatives, select_parameters

PLANT = "plant"
#: Sample time of a model's run when the spec gives none [s].
MODEL_SAMPLE_TIME = 1e-3
#: √weight of a continuity row of multiple shooting, per unit of the state's scale: a mismatch
#: of 1e-3 of the scale weighs as much as one residual of a signal at its noise level.
CONTINUITY_WEIGHT = 1e3
START = "start."
DEVIATION = "deviation."


def start_value_model(model: FinalizedModel) -> FinalizedModel:
    """``model`` with its start values as parameters: states ``deviation.<state>`` starting at
    0, parameters ``start.<state>`` (the start values, units and bounds of the states), and
    every state of ``model`` an output ``<state> = start.<state> + deviation.<state>`` beside its
    outputs, so that a start value is differentiated like any parameter."""
    m = Model(model.name, model.description)
    # the model's current values (with_parameters changes p, not the declarations)
    p = [m.parameter(n, float(value), unit=v.unit, min=v.min, max=v.max,
                     description=v.description)
         for (n, v), value in zip(model.parameters.items(), model.p)]
    x0 = [m.parameter(START + v.name, float(start), unit=v.unit, min=v.min, max=v.max,
                      description=f"start value of {v.name}")
          for v, start in zip(model.states, model.x0)]
    d = [m.state(DEVIATION + v.name, unit=v.unit, description=f"{v.name} minus its start")
         for v in model.states]
    u = [m.input(v.name, start=v.start, unit=v.unit, min=v.min, max=v.max,
                 description=v.description) for v in model.inputs]
    x = ca.vertcat(*x0) + ca.vertcat(*d)
    args = (m.time, x, ca.vertcat(*u) if u else ca.SX(0, 1), ca.vertcat(*p) if p else
            ca.SX(0, 1))
    xdot = model.ode(*args)
    for i, state in enumerate(d):
        m.der(state, xdot[i])
    for i, v in enumerate(model.states):
        m.output(v.name, x[i], unit=v.unit, description=v.description)
    if model.outputs:
        y = model.out(*args)
        for i, v in enumerate(model.outputs):
            m.output(v.name, y[i], unit=v.unit, description=v.description)
    return m.finalize()


def _safe(name: str) -> str:
    return name.replace(".", "_")


@dataclass(frozen=True)
class Target:
    """What is fitted: a flattened diagram and how the spec's names map onto it.

    For a model (``model`` set) the names are the model's own (``motor.R``, ``load.w``,
    ``motor.v``); for a diagram they are the diagram's (``block.param``, ``block.port``, the
    Inports' names)."""

    name: str
    flat: FlatDiagram
    model: FinalizedModel | None = None
    starts: bool = False       # run in the start-value form (:func:`start_value_model`)

    def parameter(self, name: str) -> str:
        """The flattened diagram's name of the parameter ``name``."""
        if self.model is None:
            return name
        if name not in self.model.parameters:
            raise FitError(f"model {self.model.name} has no parameter {name!r}"
                           + did_you_mean(name, self.model.parameters)
                           + f"; its parameters: {', '.join(self.model.parameters)}")
        return f"{PLANT}.{name}"

    def signals(self) -> list[str]:
        """Every signal name the data may hold (a model's states and outputs)."""
        if self.model is not None:
            return [v.name for v in self.model.states] + [v.name for v in self.model.outputs]
        return list(self.flat.signals.names()) + list(self.flat.outport_sources)

    def csv_columns(self) -> dict[str, str]:
        """A diagram's signal components by the column names ``toolkit simulate`` writes
        (``plant.speed.load.w``: a signal and its component label) -> ``block.port[i]``."""
        key = ("fit", "csv columns")
        if key not in self.flat.cache:
            found = {}
            for name in [*self.flat.signals.names(), *self.flat.outport_sources]:
                cols, info = self.flat.signal_columns(name)
                for i in range(cols.size):
                    found[info.column(i)] = f"{name}[{i}]" if cols.size > 1 else name
            self.flat.cache[key] = found
        return self.flat.cache[key]

    def knows(self, name: str) -> bool:
        """Whether ``name`` is a signal of the target (a diagram's also as ``block.port[i]``
        or as the column ``toolkit simulate`` writes for it)."""
        if self.model is not None or name in self.signals():
            return name in self.signals()
        if name in self.csv_columns():
            return True
        try:
            self.flat.signal_columns(name)
        except ToolkitError:
            return False
        return True

    def inputs(self) -> list[str]:
        """The names of the external inputs, in the order of the run's ``u``."""
        if self.model is not None:
            return [v.name for v in self.model.inputs]
        return list(self.flat.inputs.names())

    def signal(self, name: str, where: str) -> tuple[str, str]:
        """The flattened diagram's reference of the scalar signal ``name`` and its unit."""
        ref = name
        if self.model is not None:
            if name not in self.signals():
                known = self.signals()
                shown = ", ".join(known[:12]) + (f", ... ({len(known)} in all)"
                                                 if len(known) > 12 else "")
                raise FitError(f"{where}: {name!r} is no state or output of model "
                               f"{self.model.name}" + did_you_mean(name, known)
                               + f"; its states and outputs: {shown}")
            ref = f"{PLANT}.out_{_safe(name)}"
        else:
            ref = self.csv_columns().get(name, name)
        try:
            cols, info = self.flat.signal_columns(ref)
        except ToolkitError:
            raise FitError(f"{where}: {name!r} is no signal of diagram {self.flat.name}"
                           + did_you_mean(name, self.signals())) from None
        if cols.size != 1:
            raise FitError(f"{where}: signal {name!r} has {cols.size} components; name one "
                           f"({name}[0], ...)")
        return ref, info.units[0] if info.units else ""

    def states(self) -> list[str]:
        """The model's states (none for a diagram)."""
        return [v.name for v in self.model.states] if self.model is not None else []

    def state(self, name: str, where: str = "") -> str:
        """The flattened diagram's name of a state's start: an entry of ``x0``, or the parameter
        ``plant.start.<state>`` in the start-value form."""
        if self.model is None:
            return name
        states = self.states()
        if name not in states:
            raise FitError(f"{where + ': ' if where else ''}model {self.model.name} has no state "
                           f"{name!r}" + did_you_mean(name, states)
                           + f"; its states: {', '.join(states)}")
        return f"{PLANT}.{START}{name}" if self.starts else f"{PLANT}.x[{states.index(name)}]"

    def input_unit(self, index: int) -> str:
        if self.model is not None:
            return self.model.inputs[index].unit
        units = [u for slot in self.flat.inputs for u in (slot.units or ("",) * slot.width)]
        return units[index] if index < len(units) else ""


def model_target(model: FinalizedModel, sample_time: float | None = None, *,
                 starts: bool = False, observe=None) -> Target:
    """A model alone, every input an Inport ``input_<name>``, states and outputs as signals
    ``plant.out_<name>``, run every ``sample_time`` [s] (default :data:`MODEL_SAMPLE_TIME`);
    ``starts``: in the start-value form (start values as parameters ``plant.start.<state>``);
    ``observe``: the outputs to compute (default: all; fewer make the tangent pass cheaper)."""
    from toolkit.blocks import Inport, PlantBlock

    dt = MODEL_SAMPLE_TIME if sample_time is None else sample_time
    name = f"{model.name}_fit" + ("_starts" if starts else "")
    d = Diagram(name, dt, description=f"{model.name} driven by measured inputs")
    observed = [v.name for v in model.states] + [v.name for v in model.outputs
                                                  if observe is None or v.name in observe]
    run = start_value_model(model) if starts else model
    d.add(PlantBlock(PLANT, run, inputs={f"in_{_safe(v.name)}": [v.name] for v in model.inputs},
                     outputs={f"out_{_safe(n)}": [n] for n in observed}))
    for var in model.inputs:
        port = Inport(f"input_{_safe(var.name)}", default=var.start, unit=var.unit)
        d.add(port)
        d.connect(f"{port.name}.y", f"{PLANT}.in_{_safe(var.name)}")
    return Target(model.name, d.flatten(), model, starts)


def diagram_target(diagram: Diagram | FlatDiagram, sample_time: float | None = None) -> Target:
    """A diagram (its own sample time; ``sample_time``, when given, must equal it)."""
    flat = diagram if isinstance(diagram, FlatDiagram) else diagram.flatten()
    if sample_time is not None and not math.isclose(sample_time, flat.sample_time):
        raise FitError(f"diagram {flat.name} runs every {flat.sample_time:g} s; a fit spec's "
                       f"sample_time ({sample_time:g} s) applies to a model only: drop it")
    return Target(flat.name, flat)


def resolve_target(spec: FitSpec) -> Target:
    """The model or diagram the spec names (``FILE.py:FACTORY`` relative to the spec)."""
    from pathlib import Path

    from toolkit.packages import find_runnable

    ref = spec.model
    head, sep, tail = ref.rpartition(":")
    if sep and head.endswith(".py") and spec.path is not None and not Path(head).is_absolute():
        ref = f"{spec.path.parent / head}:{tail}"
    found = find_runnable(ref)
    starts = bool(spec.start_values) or spec.solver["segments"] > 1
    if found.kind == "model":
        return model_target(found.package.model(found.name) if found.package is not None
                            else found.build(), spec.sample_time, starts=starts,
                            observe={o.signal for o in spec.outputs})
    if starts:
        raise FitError(f"{spec.path}: {spec.model} is a diagram; start values to estimate and "
                       "multiple shooting (segments > 1) need a model")
    return diagram_target(found.runnable(None), spec.sample_time)


@dataclass
class Matched:
    """One measured output over one run: its reference in the run's signals, the data and the
    linear interpolation of the samples ``k`` and ``k+1`` (weight ``frac`` on ``k+1``, both
    counted from the run's first sample) at its times."""

    output: Output
    ref: str
    time: np.ndarray
    values: np.ndarray
    k: np.ndarray
    frac: np.ndarray
    unit: str

    def model(self, g: np.ndarray, column: int) -> np.ndarray:
        """The model at the measured times from the run's signal columns ``g``."""
        return (1 - self.frac) * g[self.k, column] + self.frac * g[self.k + 1, column]


@dataclass
class Segment:
    """One run of a data set (the whole record, or a piece of it under multiple shooting).

    ``columns``: the problem's θ index of each parameter the run's engine differentiates by;
    ``positions``: the engine's signal column of each matched output; ``state_positions``: of
    each state (for continuity), and ``next_nodes`` the θ indices of the next run's start."""

    run: Run
    engine: RunDerivatives
    matched: list[Matched]
    columns: np.ndarray
    positions: list[int]
    state_positions: list[int] = field(default_factory=list)
    next_nodes: np.ndarray | None = None


@dataclass
class Experiment:
    """A data set: its runs (one, or one per shooting segment) and their matched outputs."""

    spec: DataSpec
    data: DataFile
    segments: list[Segment]
    outputs: list[Output]
    units: dict[str, str]

    @property
    def name(self) -> str:
        return self.spec.name

    def series(self, per_segment: list[list[np.ndarray]] | None = None):
        """Per matched output: ``(output, unit, times, measured[, model])`` over the whole
        record (the segments joined)."""
        out = []
        for o in self.outputs:
            parts = [(m, i, j) for i, seg in enumerate(self.segments)
                     for j, m in enumerate(seg.matched) if m.output is o]
            t = np.concatenate([m.time for m, _, _ in parts])
            y = np.concatenate([m.values for m, _, _ in parts])
            item = (o, self.units[o.signal], t, y)
            if per_segment is not None:
                item += (np.concatenate([per_segment[i][j] for _, i, j in parts]),)
            out.append(item)
        return out


def _sample_input(sig: Signal, how: str, times: np.ndarray, what: str) -> np.ndarray:
    if sig.time.size == 0:
        raise FitError(f"{sig.where}: the input {what} has no values")
    tol = 1e-9 * max(1.0, abs(times[-1]))
    if sig.time[0] > times[0] + tol or (how == "linear" and sig.time[-1] < times[-1] - tol):
        raise FitError(f"{sig.where}: the input {what} covers {sig.time[0]:g}..{sig.time[-1]:g} s"
                       f", shorter than the experiment ({times[0]:g}..{times[-1]:g} s); give "
                       "values over the whole run or shorten its duration")
    if how == "linear":
        return np.interp(times, sig.time, sig.values)
    idx = np.searchsorted(sig.time, times + tol, side="right") - 1
    return sig.values[idx]


def _check_unit(sig: Signal, unit: str, what: str) -> None:
    if sig.unit is not None and sig.unit != unit:
        raise FitError(f"{sig.where}: the data are in [{sig.unit}], the model's {what} in "
                       f"[{unit or '1'}]; convert the column to [{unit or '1'}]")


@dataclass
class _Record:
    """A data set read and checked: its samples, inputs, known starts and outputs."""

    spec: DataSpec
    data: DataFile
    n: int
    u: np.ndarray
    known: dict[str, float]
    outputs: list[tuple[Output, str, str, Signal]]   # output, ref, unit, measured
    t0: float = 0.0                                  # the time of the first sample [s]


def _read_record(target: Target, spec: DataSpec, outputs: tuple[Output, ...],
                 data: DataFile | None) -> _Record:
    data = read_data(spec.file) if data is None else data
    flat = target.flat
    dt = flat.sample_time
    # the run starts at the file's first time (a logger's clock need not start at 0)
    lasts = data.stop - data.start
    stop = lasts if spec.duration is None else spec.duration
    if spec.duration is not None and lasts < spec.duration - 1e-9 * max(1.0, stop):
        raise FitError(f"{spec.where}: data set {spec.name!r} lasts {lasts:g} s ({spec.file})"
                       f", shorter than its experiment's duration {spec.duration:g} s; shorten "
                       "the duration or give the whole record")
    n = int(math.floor(stop / dt + 1e-9)) + 1
    if n < 2:
        raise FitError(f"{spec.where}: data set {spec.name!r} is shorter than one sample "
                       f"({dt:g} s)")
    times = data.start + np.arange(n) * dt
    names = target.inputs()
    u = np.tile(flat.u0, (n, 1)) if flat.nu else np.zeros((n, 0))
    used = {"time", "t"}
    for inp in spec.inputs:
        if inp.name not in names:
            raise FitError(f"{spec.where}: {inp.name!r} is no input of {target.name}"
                           + did_you_mean(inp.name, names)
                           + f"; its inputs: {', '.join(names) or '(none)'}")
        j = names.index(inp.name)
        if inp.value is not None:
            u[:, j] = inp.value
            continue
        sig = data.signal(inp.column, f"input {inp.name}")
        _check_unit(sig, target.input_unit(j), f"input {inp.name}")
        u[:, j] = _sample_input(sig, inp.interpolation, times, inp.name)
        used.add(inp.column)
    for col in data.signals:
        if col not in used and not target.knows(col):
            raise FitError(f"{data.path}: column {col!r} is no signal of {target.name}"
                           + did_you_mean(col, [*target.signals(), *names])
                           + "; name the columns after the model's states, outputs and inputs")
    starts = {target.state(k, spec.where): v for k, v in spec.start.items()}
    found = []
    for out in outputs:
        if out.signal in data.signals:
            ref, unit = target.signal(out.signal, out.where)
            sig = data.signals[out.signal]
            _check_unit(sig, unit, f"output {out.signal}")
            found.append((out, ref, unit, sig))
    if not found:
        raise FitError(f"{spec.where}: data set {spec.name!r} ({spec.file}) holds none of the "
                       f"outputs {', '.join(o.signal for o in outputs)}")
    return _Record(spec, data, n, u, starts, found, data.start)


def _match(out: Output, ref: str, unit: str, sig: Signal, first: int, last: int, dt: float,
           closed: bool, start: float = 0.0) -> Matched:
    """The samples of ``sig`` within the run of samples ``first``..``last`` (the end sample
    itself only when ``closed``: the last run of a record)."""
    t0, t1 = start + first * dt, start + last * dt
    eps = 1e-9 * dt
    keep = (sig.time >= t0 - eps) & ((sig.time <= t1 + eps) if closed else (sig.time < t1 - eps))
    t = sig.time[keep]
    pos = (t - t0) / dt
    k = np.clip(np.floor(pos + 1e-9).astype(int), 0, last - first - 1)
    frac = np.clip(pos - k, 0.0, 1.0)
    return Matched(out, ref, t, sig.values[keep], k, frac, unit)


def _engine(run: Run, refs: list[str], names: list[str]) -> RunDerivatives:
    try:
        # one metric per signal: only its column matters (the engine's columns follow them)
        return RunDerivatives(run, [f"integral({r})" for r in refs], names)
    except ToolkitError as exc:
        raise FitError(str(exc)) from None


def build_experiment(target: Target, record: _Record, parameters: list[str],
                     start_columns: dict[str, int], nodes: list[dict[str, int]]) -> Experiment:
    """The runs of one data set: ``parameters`` (flat names) at θ indices 0.., the estimated
    start values ``{state: θ index}``, and per further segment its nodes ``{state: θ index}``
    (the record is cut into ``1 + len(nodes)`` runs of equal length)."""
    flat, dt, n = target.flat, target.flat.sample_time, record.n
    k = len(nodes) + 1
    bounds = [int(round(i * (n - 1) / k)) for i in range(k + 1)]
    if min(np.diff(bounds)) < 2:
        raise FitError(f"{record.spec.where}: {k} segments of data set {record.spec.name!r} "
                       f"({n} samples) leave fewer than two samples per segment; use fewer")
    states = target.states()
    refs_out = [ref for _, ref, _, _ in record.outputs]
    state_refs = [f"{PLANT}.out_{_safe(x)}" for x in states] if k > 1 else []
    refs = list(dict.fromkeys(refs_out + state_refs))
    segments = []
    for j in range(k):
        first, last = bounds[j], bounds[j + 1]
        own = start_columns if j == 0 else nodes[j - 1]
        names = parameters + [target.state(x) for x in own]
        columns = np.array(list(range(len(parameters))) + list(own.values()), dtype=int)
        known = record.known if j == 0 else {}
        # the known start values: parameters in the start-value form, else the state's x0
        where = {"p": known} if target.starts else {"x0": known}
        try:
            run = Run.of(flat, last - first + 1, u=record.u[first:last + 1],
                         t0=record.t0 + first * dt,
                         name=record.spec.name + (f"#{j}" if k > 1 else ""), **where)
        except ToolkitError as exc:
            raise FitError(f"{record.spec.where}: {exc}") from None
        matched = [_match(o, ref, unit, sig, first, last, dt, j == k - 1, record.t0)
                   for o, ref, unit, sig in record.outputs]
        segments.append(Segment(run, _engine(run, refs, names), matched, columns,
                                [refs.index(r) for r in refs_out],
                                [refs.index(r) for r in state_refs],
                                np.array(list(nodes[j].values()), dtype=int) if j < k - 1
                                else None))
    units = {o.signal: unit for o, _, unit, _ in record.outputs}
    return Experiment(record.spec, record.data, segments, [o for o, _, _, _ in record.outputs],
                      units)


class FitProblem:
    """Weighted residuals of every data set and their Jacobian, as functions of θ: the
    estimated parameters in the spec's order and units, then the estimated start values of each
    data set, then (multiple shooting) the nodes of each further segment."""

    def __init__(self, target: Target, estimates: tuple[Estimate, ...],
                 outputs: tuple[Output, ...], data: tuple[DataSpec, ...],
                 files: dict[str, DataFile] | None = None,
                 start_values: tuple[Estimate, ...] = (), segments: int = 1):
        self.target = target
        if (start_values or segments > 1) and not target.starts:
            raise FitError(f"{target.name}: start values to estimate and multiple shooting need "
                           "a model in its start-value form (model_target(..., starts=True))")
        flat_names = [target.parameter(e.name) for e in estimates]
        try:
            selection = select_parameters(target.flat, flat_names)
        except ToolkitError as exc:
            raise FitError(str(exc)) from None
        for out in outputs:   # every output a signal of the target, before any data is read
            target.signal(out.signal, out.where)
        for sv in start_values:
            target.state(sv.name, sv.where)
        files = files or {}
        records = [_read_record(target, d, outputs, files.get(d.name)) for d in data]
        for out in outputs:
            if data and not any(o is out for r in records for o, _, _, _ in r.outputs):
                raise FitError(f"{out.where}: output {out.signal!r} is in none of the data sets "
                               f"({', '.join(str(d.file.name) for d in data)}); add its column "
                               "or drop the output")
        p0 = target.flat.p0
        names, units, start, lower, upper, scale, where = [], [], [], [], [], [], []

        def add(name, unit, value, est: Estimate | None, lo=-math.inf, hi=math.inf, sc=None):
            value = est.start if est is not None and est.start is not None else value
            lo, hi = (est.lower, est.upper) if est is not None else (lo, hi)
            if not lo <= value <= hi:
                raise FitError(f"{est.where}: {est.name!r} starts at {value:g} (the model's "
                               f"value), outside its bounds [{lo:g}, {hi:g}]; give a start "
                               "within them or move the bounds")
            names.append(name)
            units.append(unit)
            start.append(value)
            lower.append(lo)
            upper.append(hi)
            scale.append(est.scale if est is not None and est.scale is not None else
                         (sc if sc is not None else (abs(value) or 1.0)))
            return len(names) - 1

        for i, e in enumerate(estimates):
            add(e.name, selection.units[i], p0[selection.index[i]], e)
        self.n_parameters = len(names)
        state_vars = {v.name: v for v in target.model.states} if target.model is not None else {}
        start_columns = []
        for r in records:
            own = {}
            for sv in start_values:
                label = f"start.{sv.name}" + (f"[{r.spec.name}]" if len(records) > 1 else "")
                known = r.known.get(target.state(sv.name), state_vars[sv.name].start)
                own[sv.name] = add(label, state_vars[sv.name].unit, known, sv)
            start_columns.append(own)
        self.n_reported = len(names)
        node_columns = []
        for r in records:
            per = []
            for j in range(1, segments):
                per.append({x: add(f"node.{x}[{r.spec.name}#{j}]", v.unit, 0.0, None, v.min,
                                   v.max, 1.0) for x, v in state_vars.items()})
            node_columns.append(per)
        self.names, self.units = tuple(names), tuple(units)
        self.start = np.array(start, dtype=float)
        self.lower, self.upper = np.array(lower), np.array(upper)
        self.scale = np.array(scale, dtype=float)
        self.experiments = [build_experiment(target, r, flat_names, sc, nc)
                            for r, sc, nc in zip(records, start_columns, node_columns)]
        self.runs = 0          # simulations (forward passes)
        self.tangent_runs = 0  # forward passes that carried the tangents too
        if segments > 1:
            self._initial_nodes()
        weights, measured = [], []
        for e in self.experiments:
            for seg in e.segments:
                for m in seg.matched:
                    weights.append(np.full(m.time.size, math.sqrt(m.output.weight)))
                    measured.append(m.values)
                if seg.next_nodes is not None:
                    weights.append(CONTINUITY_WEIGHT / self.scale[seg.next_nodes])
                    measured.append(np.zeros(seg.next_nodes.size))
        self.sqrt_w = np.concatenate(weights)
        self.measured = np.concatenate(measured)
        self.n_data = sum(m.time.size for e in self.experiments for seg in e.segments
                          for m in seg.matched)

    @property
    def size(self) -> int:
        """The number of data residuals (continuity rows not counted)."""
        return self.n_data

    def _initial_nodes(self) -> None:
        """Nodes from the data where a state is measured (interpolated at the node's time),
        else from the runs chained at the start θ; their scales from the chained states."""
        theta = self.start
        for e in self.experiments:
            for seg in e.segments[:-1]:
                g, _ = seg.engine.tangent(theta[seg.columns])
                end = g[-1, seg.state_positions]
                peak = np.max(np.abs(g[:, seg.state_positions]), axis=0)
                t_end = seg.run.t0 + (seg.run.n_steps - 1) * seg.run.flat.sample_time
                for i, (x, col) in enumerate(zip(self.target.states(), seg.next_nodes)):
                    sig = e.data.signals.get(x)
                    value = float(np.interp(t_end, sig.time, sig.values)) \
                        if sig is not None and sig.time.size else float(end[i])
                    theta[col] = min(max(value, self.lower[col]), self.upper[col])
                    self.scale[col] = float(peak[i]) if peak[i] > 0 else 1.0

    def predictions(self, theta) -> list[list[list[np.ndarray]]]:
        """Per experiment, per segment, per matched output: the model at the measured times."""
        theta = np.asarray(theta, dtype=float).ravel()
        out = []
        for e in self.experiments:
            per = []
            for seg in e.segments:
                g = seg.engine.forward(theta[seg.columns]).g
                self.runs += 1
                per.append([m.model(g, c) for m, c in zip(seg.matched, seg.positions)])
            out.append(per)
        return out

    def residual(self, theta) -> np.ndarray:
        """r(θ): the weighted residuals of every data set (model − data)."""
        r, _ = self._evaluate(theta, jacobian=False)
        return r

    def residual_jacobian(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """r(θ) and dr/dθ (rows: residuals, columns: θ)."""
        return self._evaluate(theta, jacobian=True)

    def _evaluate(self, theta, jacobian: bool):
        theta = np.asarray(theta, dtype=float).ravel()
        preds, jacs = [], []
        width = theta.size
        for e in self.experiments:
            for seg in e.segments:
                th = theta[seg.columns]
                if jacobian:
                    g, dg = seg.engine.tangent(th)
                    self.tangent_runs += 1
                else:
                    g, dg = seg.engine.forward(th).g, None
                self.runs += 1
                for m, c in zip(seg.matched, seg.positions):
                    preds.append(m.model(g, c))
                    if jacobian:
                        block = np.zeros((m.time.size, width))
                        block[:, seg.columns] = ((1 - m.frac)[:, None] * dg[m.k, c, :]
                                                 + m.frac[:, None] * dg[m.k + 1, c, :])
                        jacs.append(block)
                if seg.next_nodes is not None:
                    preds.append(g[-1, seg.state_positions] - theta[seg.next_nodes])
                    if jacobian:
                        block = np.zeros((seg.next_nodes.size, width))
                        block[:, seg.columns] = dg[-1, seg.state_positions, :]
                        block[np.arange(seg.next_nodes.size), seg.next_nodes] -= 1.0
                        jacs.append(block)
        r = self.sqrt_w * (np.concatenate(preds) - self.measured)
        return r, (self.sqrt_w[:, None] * np.vstack(jacs) if jacobian else None)

    def parameter_vector(self, theta) -> np.ndarray:
        """The flattened diagram's full parameter vector at θ (the first data set's starts)."""
        seg = self.experiments[0].segments[0]
        return seg.engine.full_parameters(np.asarray(theta, dtype=float)[seg.columns])


def build_problem(spec: FitSpec, target: Target | None = None, *, use: str = "fit",
                  files: dict[str, DataFile] | None = None, segments: int | None = None
                  ) -> FitProblem:
    """The problem of the spec's ``use`` data sets (``"fit"`` or ``"validation"``); held-out
    data sets are never cut into segments, and their start values are not estimated."""
    target = resolve_target(spec) if target is None else target
    data = spec.fit_data if use == "fit" else spec.validation_data
    if segments is None:
        segments = spec.solver["segments"] if use == "fit" else 1
    return FitProblem(target, spec.parameters, spec.outputs, data, files,
                      spec.start_values if use == "fit" else (), segments)


__all__ = ["Target", "model_target", "diagram_target", "resolve_target", "start_value_model",
           "Experiment", "Segment", "Matched", "FitProblem", "build_problem",
           "MODEL_SAMPLE_TIME", "CONTINUITY_WEIGHT"]
