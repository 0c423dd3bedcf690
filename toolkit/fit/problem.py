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

The Jacobian is exact: the forward-mode (tangent) pass of :class:`toolkit.sensitivity.
RunDerivatives` carries the state's derivative with respect to the estimated parameters along
the run in generated C (compiled once per structure, cached), and the interpolation is linear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from toolkit.diagram import Diagram, FlatDiagram
from toolkit.errors import ToolkitError
from toolkit.fit.data import DataFile, FitError, Signal, read_data
from toolkit.fit.spec import DataSpec, Estimate, FitSpec, Output
from toolkit.model import FinalizedModel
from toolkit.names import did_you_mean
from toolkit.sensitivity import Run, RunDerivatives, select_parameters

PLANT = "plant"
#: Sample time of a model's run when the spec gives none [s].
MODEL_SAMPLE_TIME = 1e-3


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
                raise FitError(f"{where}: {name!r} is no state or output of model "
                               f"{self.model.name}" + did_you_mean(name, self.signals())
                               + f"; its states and outputs: {', '.join(self.signals())}")
            ref = f"{PLANT}.out_{_safe(name)}"
        try:
            cols, info = self.flat.signal_columns(ref)
        except ToolkitError:
            raise FitError(f"{where}: {name!r} is no signal of diagram {self.flat.name}"
                           + did_you_mean(name, self.signals())) from None
        if cols.size != 1:
            raise FitError(f"{where}: signal {name!r} has {cols.size} components; name one "
                           f"({name}[0], ...)")
        return ref, info.units[0] if info.units else ""

    def state(self, name: str) -> str:
        """The flattened diagram's name of a state (for start values)."""
        if self.model is None:
            return name
        states = [v.name for v in self.model.states]
        if name not in states:
            raise FitError(f"model {self.model.name} has no state {name!r}"
                           + did_you_mean(name, states) + f"; its states: {', '.join(states)}")
        return f"{PLANT}.x[{states.index(name)}]"

    def input_unit(self, index: int) -> str:
        if self.model is not None:
            return self.model.inputs[index].unit
        units = [u for slot in self.flat.inputs for u in (slot.units or ("",) * slot.width)]
        return units[index] if index < len(units) else ""


def model_target(model: FinalizedModel, sample_time: float | None = None) -> Target:
    """A model alone, every input an Inport ``input_<name>``, states and outputs as signals
    ``plant.out_<name>``, run every ``sample_time`` [s] (default :data:`MODEL_SAMPLE_TIME`)."""
    from toolkit.blocks import Inport, PlantBlock

    dt = MODEL_SAMPLE_TIME if sample_time is None else sample_time
    d = Diagram(f"{model.name}_fit", dt, description=f"{model.name} driven by measured inputs")
    observed = [v.name for v in model.states] + [v.name for v in model.outputs]
    d.add(PlantBlock(PLANT, model, inputs={f"in_{_safe(v.name)}": [v.name] for v in model.inputs},
                     outputs={f"out_{_safe(n)}": [n] for n in observed}))
    for var in model.inputs:
        port = Inport(f"input_{_safe(var.name)}", default=var.start, unit=var.unit)
        d.add(port)
        d.connect(f"{port.name}.y", f"{PLANT}.in_{_safe(var.name)}")
    return Target(model.name, d.flatten(), model)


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
    if found.kind == "model":
        return model_target(found.package.model(found.name) if found.package is not None
                            else found.build(), spec.sample_time)
    return diagram_target(found.runnable(None), spec.sample_time)


@dataclass
class Matched:
    """One measured output of one data set: its model column, the data and the linear
    interpolation of the samples ``k`` and ``k+1`` (weight ``frac`` on ``k+1``) at its times."""

    output: Output
    ref: str
    time: np.ndarray
    values: np.ndarray
    k: np.ndarray
    frac: np.ndarray
    unit: str


@dataclass
class Experiment:
    """A data set as a run of the target and its matched outputs."""

    spec: DataSpec
    data: DataFile
    run: Run
    engine: RunDerivatives
    matched: list[Matched]

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def size(self) -> int:
        return sum(m.time.size for m in self.matched)

    def model_signals(self, g: np.ndarray) -> list[np.ndarray]:
        """Each matched output's model values at its measured times from the columns ``g``."""
        return [(1 - m.frac) * g[m.k, j] + m.frac * g[m.k + 1, j]
                for j, m in enumerate(self.matched)]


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


def build_experiment(target: Target, spec: DataSpec, selection, outputs: tuple[Output, ...],
                     data: DataFile | None = None) -> Experiment:
    """One data set as a run of ``target`` with its inputs, start values and outputs checked
    (names, units, time span) against the data."""
    data = read_data(spec.file) if data is None else data
    flat = target.flat
    dt = flat.sample_time
    stop = data.stop if spec.duration is None else spec.duration
    if spec.duration is not None and data.stop < spec.duration - 1e-9 * max(1.0, stop):
        raise FitError(f"{spec.where}: data set {spec.name!r} lasts {data.stop:g} s ({spec.file})"
                       f", shorter than its experiment's duration {spec.duration:g} s; shorten "
                       "the duration or give the whole record")
    n = int(math.floor(stop / dt + 1e-9)) + 1
    if n < 2:
        raise FitError(f"{spec.where}: data set {spec.name!r} is shorter than one sample "
                       f"({dt:g} s)")
    times = np.arange(n) * dt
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
    known = set(target.signals())
    for col in data.signals:
        if col not in used and col not in known:
            raise FitError(f"{data.path}: column {col!r} is no signal of {target.name}"
                           + did_you_mean(col, [*known, *names])
                           + "; name the columns after the model's states, outputs and inputs")
    x0 = {target.state(k): v for k, v in spec.start.items()}
    try:
        run = Run.of(flat, n, x0=x0, u=u, name=spec.name)
    except ToolkitError as exc:
        raise FitError(f"{spec.where}: {exc}") from None
    matched = []
    for out in outputs:
        if out.signal not in data.signals:
            continue
        ref, unit = target.signal(out.signal, out.where)
        sig = data.signals[out.signal]
        _check_unit(sig, unit, f"output {out.signal}")
        keep = (sig.time >= -1e-12) & (sig.time <= times[-1] * (1 + 1e-12))
        t = sig.time[keep]
        pos = t / dt
        k = np.minimum(np.floor(pos + 1e-9).astype(int), n - 2)
        frac = np.clip(pos - k, 0.0, 1.0)
        matched.append(Matched(out, ref, t, sig.values[keep], k, frac, unit))
    if not matched:
        raise FitError(f"{spec.where}: data set {spec.name!r} ({spec.file}) holds none of the "
                       f"outputs {', '.join(o.signal for o in outputs)}")
    # one metric per matched output: only its signal column matters (the engine's columns
    # follow the metrics' order)
    engine = RunDerivatives(run, [f"integral({m.ref})" for m in matched], selection)
    return Experiment(spec, data, run, engine, matched)


class FitProblem:
    """Weighted residuals of every data set and their Jacobian, as functions of θ (the
    estimated parameters in the spec's order and units)."""

    def __init__(self, target: Target, estimates: tuple[Estimate, ...],
                 outputs: tuple[Output, ...], data: tuple[DataSpec, ...],
                 files: dict[str, DataFile] | None = None):
        self.target = target
        self.estimates = estimates
        self.names = tuple(e.name for e in estimates)
        flat_names = [target.parameter(e.name) for e in estimates]
        try:
            self.selection = select_parameters(target.flat, flat_names)
        except ToolkitError as exc:
            raise FitError(str(exc)) from None
        self.units = self.selection.units
        p0 = target.flat.p0[self.selection.index]
        self.start = np.array([e.start if e.start is not None else p0[i]
                               for i, e in enumerate(estimates)], dtype=float)
        self.lower = np.array([e.lower for e in estimates])
        self.upper = np.array([e.upper for e in estimates])
        for i, e in enumerate(estimates):
            if not self.lower[i] <= self.start[i] <= self.upper[i]:
                raise FitError(f"{e.where}: {e.name!r} starts at {self.start[i]:g} (the model's "
                               f"value), outside its bounds [{self.lower[i]:g}, "
                               f"{self.upper[i]:g}]; give a start within them or move the "
                               "bounds")
        self.scale = np.array([e.scale if e.scale is not None else
                               (abs(self.start[i]) or 1.0) for i, e in enumerate(estimates)])
        for out in outputs:   # every output a signal of the target, before any data is read
            target.signal(out.signal, out.where)
        files = files or {}
        self.experiments = [build_experiment(target, d, self.selection, outputs,
                                             files.get(d.name)) for d in data]
        for out in outputs:
            if data and not any(m.output is out for e in self.experiments for m in e.matched):
                raise FitError(f"{out.where}: output {out.signal!r} is in none of the data sets "
                               f"({', '.join(str(d.file.name) for d in data)}); add its column "
                               "or drop the output")
        self.sqrt_w = np.concatenate([np.full(m.time.size, math.sqrt(m.output.weight))
                                      for e in self.experiments for m in e.matched])
        self.measured = np.concatenate([m.values for e in self.experiments for m in e.matched])
        self.runs = 0          # simulations (forward passes)
        self.tangent_runs = 0  # forward passes that carried the tangents too

    @property
    def size(self) -> int:
        return self.measured.size

    def _full(self, theta) -> np.ndarray:
        return np.asarray(theta, dtype=float).ravel()

    def predictions(self, theta) -> list[list[np.ndarray]]:
        """Per experiment, per matched output: the model at the measured times (no tangents)."""
        theta = self._full(theta)
        out = []
        for e in self.experiments:
            g = e.engine.forward(theta).g
            out.append(e.model_signals(g))
            self.runs += 1
        return out

    def residual(self, theta) -> np.ndarray:
        """r(θ): the weighted residuals of every data set (model − data)."""
        pred = np.concatenate([y for per in self.predictions(theta) for y in per])
        return self.sqrt_w * (pred - self.measured)

    def residual_jacobian(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """r(θ) and dr/dθ (rows: residuals, columns: the estimated parameters)."""
        theta = self._full(theta)
        preds, jacs = [], []
        for e in self.experiments:
            g, dg = e.engine.tangent(theta)
            self.runs += 1
            self.tangent_runs += 1
            for j, m in enumerate(e.matched):
                preds.append((1 - m.frac) * g[m.k, j] + m.frac * g[m.k + 1, j])
                jacs.append((1 - m.frac)[:, None] * dg[m.k, j, :]
                            + m.frac[:, None] * dg[m.k + 1, j, :])
        r = self.sqrt_w * (np.concatenate(preds) - self.measured)
        return r, self.sqrt_w[:, None] * np.vstack(jacs)

    def parameter_vector(self, theta) -> np.ndarray:
        """The flattened diagram's full parameter vector at θ."""
        p = self.target.flat.p0.copy()
        p[self.selection.index] = self._full(theta)
        return p


def build_problem(spec: FitSpec, target: Target | None = None, *, use: str = "fit",
                  files: dict[str, DataFile] | None = None) -> FitProblem:
    """The problem of the spec's ``use`` data sets (``"fit"`` or ``"validation"``)."""
    target = resolve_target(spec) if target is None else target
    data = spec.fit_data if use == "fit" else spec.validation_data
    return FitProblem(target, spec.parameters, spec.outputs, data, files)


__all__ = ["Target", "model_target", "diagram_target", "resolve_target", "Experiment",
           "Matched", "FitProblem", "build_problem", "build_experiment", "MODEL_SAMPLE_TIME"]
