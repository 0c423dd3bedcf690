"""The fit spec (TOML): which model, which parameters and start values to estimate, which
outputs to match with which noise levels, which data sets::

    description = "motor and load of the drivetrain from a voltage step"
    model = "drivetrain"          # NAME, PACKAGE:NAME or FILE.py:FACTORY: a model or a diagram
    sample_time = 2e-4            # [s] of the simulated run (default: 1 ms, a diagram's own)

    [parameters]                  # estimated: bounds, start (default: the model's value), scale
    "motor.R" = { min = 0.1, max = 10.0 }
    "load.J" = { min = 1e-4, max = 0.1, start = 1e-3 }

    [start_values]                # start values of states, estimated per fit data set (a model)
    "load.w" = { min = -10.0, max = 10.0 }   # start: the data set's known one, else the model's

    [[output]]                    # a measured signal, compared with the model's by name
    signal = "motor.l.i"
    sigma = 0.05                  # its noise level [its unit]: weight 1/sigma² (or weight = w)

    [[data]]                      # a data set (experiment); several are fitted together
    name = "step"
    file = "data/step.csv"        # CSV or Parquet, relative to this spec
    duration = 0.3                # [s] (default: the file's last time)
    inputs = { "motor.v" = "hold", "load_torque.tau" = 0.0 }  # a column held or "linear"ly
                                  # interpolated, or a constant; unnamed inputs: their start
    start = { "load.w" = 0.0 }    # known start values of this experiment
    use = "fit"                   # or "validation": held out, checked after the fit

    [solver]
    starts = 1                    # the given start, then seeded draws within the bounds
    seed = 0
    max_iter = 100
    tol = 1e-10                   # on the relative decrease of the cost
    segments = 1                  # > 1: multiple shooting, each record cut into this many runs

Every error names the file and line of the key at fault. (One reader function, written so that
it can move onto the toolkit's declarative schema layer when there is one.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from toolkit.fit.data import FitError
from toolkit.names import did_you_mean
from toolkit.parameters import key_line, read_toml

TOP = ("description", "model", "sample_time", "parameters", "start_values", "output", "data",
       "solver")
ESTIMATE_FIELDS = ("min", "max", "start", "scale")
OUTPUT_FIELDS = ("signal", "sigma", "weight")
DATA_FIELDS = ("name", "file", "duration", "inputs", "start", "use")
INTERPOLATIONS = ("hold", "linear")
SOLVER = {"starts": 1, "seed": 0, "max_iter": 100, "tol": 1e-10, "segments": 1}


@dataclass(frozen=True)
class Estimate:
    """A parameter to estimate: its bounds, start and scale
    (``None``: the model's value; scale ``None``: ``|start|``, or 1 when it is 0)."""

    name: str
    lower: float = -math.inf
    upper: float = math.inf
    start: float | None = None
    scale: float | None = None
    where: str = ""


@dataclass(frozen=True)
class Output:
    """A measured output and its weight in the residual ``√weight · (model − data)``."""

    signal: str
    weight: float = 1.0
    where: str = ""


@dataclass(frozen=True)
class Input:
    """How a data set drives an input: a column (``interpolation`` hold or linear) or a
    constant ``value``."""

    name: str
    interpolation: str | None = None
    column: str | None = None
    value: float | None = None


@dataclass(frozen=True)
class DataSpec:
    """A data set of the spec: its file, duration [s], inputs, known start values, use."""

    name: str
    file: Path
    duration: float | None
    inputs: tuple[Input, ...]
    start: dict[str, float]
    use: str
    where: str = ""


@dataclass(frozen=True)
class FitSpec:
    """A parsed fit spec (see the module doc)."""

    path: Path | None
    model: str
    sample_time: float | None
    parameters: tuple[Estimate, ...]
    start_values: tuple[Estimate, ...]
    outputs: tuple[Output, ...]
    data: tuple[DataSpec, ...]
    solver: dict = field(default_factory=lambda: dict(SOLVER))
    description: str = ""

    @property
    def fit_data(self) -> tuple[DataSpec, ...]:
        return tuple(d for d in self.data if d.use == "fit")

    @property
    def validation_data(self) -> tuple[DataSpec, ...]:
        return tuple(d for d in self.data if d.use == "validation")


def _number(value, where: str, what: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise FitError(f"{where}: {what} must be a number, got {value!r}")
    if positive and not (value > 0 and math.isfinite(value)):
        raise FitError(f"{where}: {what} must be a positive finite number, got {value!r}")
    return float(value)


def _tables(data: dict, text: str, path: Path, table: str, fields: tuple[str, ...],
            needs: str):
    """``(file:line, entry)`` of each ``[[table]]``, its fields checked against ``fields``."""
    raw = data.get(table, [])
    if not isinstance(raw, list) or not raw or not all(isinstance(o, dict) for o in raw):
        raise FitError(f"{path}: give [[{table}]] tables with {needs}")
    lines = [i for i, line in enumerate(text.splitlines(), 1)
             if line.strip().startswith(f"[[{table}]]")]
    for i, entry in enumerate(raw):
        where = f"{path}:{lines[i] if i < len(lines) else '?'}"
        for key in entry:
            if key not in fields:
                raise FitError(f"{where}: [[{table}]] has unknown field {key!r}"
                               + did_you_mean(key, fields) + f"; fields: {', '.join(fields)}")
        yield where, entry


def _estimates(data: dict, text: str, path: Path, table: str) -> tuple[Estimate, ...]:
    raw = data.get(table, {})
    if not isinstance(raw, dict):
        raise FitError(f"{path}:{key_line(text, table) or '?'}: [{table}] must be a table of "
                       "NAME = { min = ..., max = ... }")
    out = []
    for name, fields in raw.items():
        where = f"{path}:{key_line(text, name, table) or '?'}"
        if isinstance(fields, (int, float)) and not isinstance(fields, bool):
            fields = {"start": fields}
        if not isinstance(fields, dict):
            raise FitError(f"{where}: {name!r} must be {{ min = ..., max = ..., start = ... }}")
        for key in fields:
            if key not in ESTIMATE_FIELDS:
                raise FitError(f"{where}: {name!r} has unknown field {key!r}"
                               + did_you_mean(key, ESTIMATE_FIELDS)
                               + f"; fields: {', '.join(ESTIMATE_FIELDS)}")
        lo = _number(fields.get("min", -math.inf), where, f"{name}.min")
        hi = _number(fields.get("max", math.inf), where, f"{name}.max")
        if not lo < hi:
            raise FitError(f"{where}: {name!r}: min = {lo:g} is not below max = {hi:g}")
        start = fields.get("start")
        if start is not None:
            start = _number(start, where, f"{name}.start")
            if not lo <= start <= hi:
                raise FitError(f"{where}: {name!r}: the start {start:g} is outside its bounds "
                               f"[{lo:g}, {hi:g}]; move the start or the bounds")
        scale = fields.get("scale")
        if scale is not None:
            scale = _number(scale, where, f"{name}.scale", positive=True)
        out.append(Estimate(str(name), lo, hi, start, scale, where))
    return tuple(out)


def _inputs(raw, where: str) -> tuple[Input, ...]:
    if not isinstance(raw, dict):
        raise FitError(f"{where}: inputs must be a table NAME = \"hold\" | \"linear\" | number "
                       "| { column = ..., interpolation = ... }")
    out = []
    for name, how in raw.items():
        if isinstance(how, (int, float)) and not isinstance(how, bool):
            out.append(Input(name, value=_number(how, where, f"input {name}")))
            continue
        if isinstance(how, str):
            how = {"interpolation": how}
        if not isinstance(how, dict) or set(how) - {"column", "interpolation"}:
            raise FitError(f"{where}: input {name!r}: give \"hold\", \"linear\", a number or "
                           "{ column = \"...\", interpolation = \"hold\" }")
        interp = how.get("interpolation", "hold")
        if interp not in INTERPOLATIONS:
            raise FitError(f"{where}: input {name!r}: interpolation {interp!r} is not one of "
                           f"{', '.join(INTERPOLATIONS)}" + did_you_mean(str(interp),
                                                                         INTERPOLATIONS))
        out.append(Input(name, interp, str(how.get("column", name))))
    return tuple(out)


def load_spec(path: Path | str) -> FitSpec:
    """Read and check a fit spec; every error names the file and line at fault."""
    path = Path(path)
    data, text = read_toml(path, FitError)
    for key in data:
        if key not in TOP:
            raise FitError(f"{path}:{key_line(text, key) or '?'}: unknown key {key!r}"
                           + did_you_mean(key, TOP) + f"; a fit spec has {', '.join(TOP)}")
    if not isinstance(data.get("model"), str) or not data["model"].strip():
        raise FitError(f"{path}: give model = \"NAME\" (a model or a diagram: NAME, "
                       "PACKAGE:NAME or FILE.py:FACTORY)")
    sample_time = data.get("sample_time")
    if sample_time is not None:
        sample_time = _number(sample_time, f"{path}:{key_line(text, 'sample_time')}",
                              "sample_time", positive=True)
    parameters = _estimates(data, text, path, "parameters")
    start_values = _estimates(data, text, path, "start_values")
    if not parameters and not start_values:
        raise FitError(f"{path}: nothing to estimate; list the parameters in [parameters] (or "
                       "start values in [start_values])")
    outputs = []
    for where, o in _tables(data, text, path, "output", OUTPUT_FIELDS, 'signal = "NAME"'):
        if not isinstance(o.get("signal"), str):
            raise FitError(f"{where}: [[output]] needs signal = \"NAME\"")
        if "sigma" in o and "weight" in o:
            raise FitError(f"{where}: give sigma (noise level) or weight, not both")
        weight = 1.0
        if "sigma" in o:
            weight = 1.0 / _number(o["sigma"], where, "sigma", positive=True) ** 2
        elif "weight" in o:
            weight = _number(o["weight"], where, "weight", positive=True)
        if any(x.signal == o["signal"] for x in outputs):
            raise FitError(f"{where}: output {o['signal']!r} is listed twice")
        outputs.append(Output(o["signal"], weight, where))
    sets = []
    for where, d in _tables(data, text, path, "data", DATA_FIELDS, 'file = "FILE.csv"'):
        if not isinstance(d.get("file"), str):
            raise FitError(f"{where}: [[data]] needs file = \"FILE.csv\"")
        name = str(d.get("name", Path(d["file"]).stem))
        if any(s.name == name for s in sets):
            raise FitError(f"{where}: two data sets are named {name!r}; name each once")
        file = Path(d["file"])
        file = file if file.is_absolute() else path.parent / file
        duration = d.get("duration")
        if duration is not None:
            duration = _number(duration, where, "duration", positive=True)
        start = d.get("start", {})
        if not isinstance(start, dict):
            raise FitError(f"{where}: start must be a table STATE = value")
        start = {k: _number(v, where, f"start value {k}") for k, v in start.items()}
        use = d.get("use", "fit")
        if use not in ("fit", "validation"):
            raise FitError(f"{where}: use = {use!r}: give \"fit\" or \"validation\"")
        sets.append(DataSpec(name, file, duration, _inputs(d.get("inputs", {}), where), start,
                             use, where))
    if not any(s.use == "fit" for s in sets):
        raise FitError(f"{path}: every data set is for validation; give one with use = \"fit\"")
    solver = dict(SOLVER)
    raw = data.get("solver", {})
    if not isinstance(raw, dict):
        raise FitError(f"{path}: [solver] must be a table")
    for key, value in raw.items():
        where = f"{path}:{key_line(text, key, 'solver') or '?'}"
        if key not in SOLVER:
            raise FitError(f"{where}: unknown solver option {key!r}" + did_you_mean(key, SOLVER)
                           + f"; options: {', '.join(SOLVER)}")
        if key in ("starts", "max_iter", "seed", "segments"):
            if isinstance(value, bool) or not isinstance(value, int) or value < (key != "seed"):
                raise FitError(f"{where}: {key} must be a whole number "
                               f"{'>= 1' if key != 'seed' else '>= 0'}, got {value!r}")
            solver[key] = value
        else:
            solver[key] = _number(value, where, key, positive=True)
    return FitSpec(path, data["model"].strip(), sample_time, parameters, start_values,
                   tuple(outputs), tuple(sets), solver, str(data.get("description", "")))


__all__ = ["FitSpec", "Estimate", "Output", "Input", "DataSpec", "load_spec", "INTERPOLATIONS"]
