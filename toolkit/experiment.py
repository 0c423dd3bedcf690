"""Experiments: how long to run a model, from where, with which parameters and inputs (TOML).

::

    description = "pole tilted by 0.1 rad, cart at rest"
    model = "cart_pole"          # the package model whose names the tables below use
    diagram = "balance"          # optional: the diagram that runs it (default: the model alone)
    duration = 5.0               # [s]
    sample_time = 0.001          # [s]

    [parameters]                 # overrides of the model's parameters
    m_pole = 0.5

    [start]                      # start values of the model's states
    theta = 0.1

    [inputs]                     # model inputs: a number (constant) ...
    F = 0.0
    [inputs.F_dist]              # ... or a table: value[i] from time[i] on ("hold", default)
    time = [0.0, 1.0, 1.1]       # [s], increasing
    value = [0.0, 5.0, 0.0]      # or interpolation = "linear" between the points
    interpolation = "hold"

Every error names the file, the line and the key at fault; :meth:`Experiment.check` names the
model's parameters, states and inputs an experiment may use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from toolkit.errors import ExperimentError
from toolkit.names import did_you_mean
from toolkit.parameters import key_line, read_toml

if TYPE_CHECKING:
    from toolkit.model import FinalizedModel

_TOP = ("description", "model", "diagram", "duration", "sample_time", "parameters", "start",
        "inputs")
INTERPOLATIONS = ("hold", "linear")


@dataclass(frozen=True)
class InputTable:
    """An input given as points: ``value[i]`` from ``time[i]`` on (``hold``) or interpolated
    linearly between them (``linear``); before the first point the first value, after the last
    the last value. Times [s], values in the input's unit."""

    time: tuple[float, ...]
    value: tuple[float, ...]
    interpolation: str = "hold"

    def expression(self, t: ca.SX) -> ca.SX:
        """The input as an SX expression of time ``t`` [s]."""
        if self.interpolation == "linear" and len(self.time) > 1:
            # pw_lin extrapolates the end segments; the table holds its end values instead
            inside = ca.fmin(ca.fmax(t, self.time[0]), self.time[-1])
            return ca.pw_lin(inside, ca.DM(self.time), ca.DM(self.value))
        y = ca.SX(self.value[0])
        for ti, vi in zip(self.time[1:], self.value[1:]):
            y = ca.if_else(t >= ti, vi, y)
        return y

    def at(self, t) -> np.ndarray:
        """Values at the times ``t`` [s] (numpy), the same as :meth:`expression`."""
        t = np.asarray(t, dtype=float)
        if self.interpolation == "linear":
            return np.interp(t, self.time, self.value)
        idx = np.searchsorted(np.asarray(self.time), t, side="right") - 1
        return np.asarray(self.value)[np.clip(idx, 0, None)]


@runtime_checkable
class ExperimentProtocol(Protocol):
    """What every experiment offers the engine, whatever its package's format: the toolkit's
    :class:`Experiment` (a TOML file of this module) and a package's own (the wheeled robot's
    ``Scenario``) alike. A diagram factory takes one (or None for its default); the commands,
    sweeps and sensitivities read these four attributes and nothing else of it. What only the
    toolkit's format says (the model or diagram it names, parameters, start values, inputs) is
    read from an :class:`Experiment` (``isinstance``), never guessed with ``getattr``."""

    #: the experiment's name (its file's stem), used in output names and messages
    name: str
    #: one line about it
    description: str
    #: simulated time [s]
    duration: float
    #: the sample time [s] it is run at
    sample_time: float


@dataclass(frozen=True)
class Experiment:
    """A parsed experiment file (see the module doc). Durations and sample times in s."""

    name: str
    path: Path | None
    description: str = ""
    model: str | None = None
    diagram: str | None = None
    duration: float = 1.0
    sample_time: float = 1e-3
    parameters: Mapping[str, float] = field(default_factory=dict)
    start: Mapping[str, float] = field(default_factory=dict)
    inputs: Mapping[str, float | InputTable] = field(default_factory=dict)
    package: str = ""
    text: str = field(default="", repr=False)

    def where(self, key: str | None = None, table: str | None = None) -> str:
        """``file:line`` of ``key`` (in ``[table]``), or the file, for messages."""
        if self.path is None:
            return f"experiment {self.name!r}"
        line = key_line(self.text, key, table) if key else None
        if key and table and line is None:  # a sub-table [table.key], e.g. [inputs.F_dist]
            line = key_line(self.text, f"{table}.{key}")
        return f"{self.path}:{line}" if line else str(self.path)

    def _owner(self) -> str:
        return f"experiment {self.name!r}" + (f" of package {self.package!r}"
                                              if self.package else "")

    def check(self, model: "FinalizedModel") -> "Experiment":
        """Raise :class:`ExperimentError` unless every name is a parameter, state or input of
        ``model`` and every value lies within the variable's declared bounds; returns self."""
        known = {"parameters": ("parameter", model.parameters),
                 "start": ("state", [v.name for v in model.states]),
                 "inputs": ("input", [v.name for v in model.inputs])}
        for table, (kind, names) in known.items():
            for key in getattr(self, table):
                if key not in names:
                    raise ExperimentError(
                        f"{self.where(key, table)}: {self._owner()}: {key!r} in [{table}] is "
                        f"not {'an' if kind == 'input' else 'a'} {kind} of model {model.name}" + did_you_mean(key, names)
                        + f"; its {kind}s: {', '.join(names) or '(none)'}")
        for table, given in (("parameters", self.parameters), ("start", self.start),
                             ("inputs", self.inputs)):
            for key, value in given.items():
                var = model.variables[key]
                values = value.value if isinstance(value, InputTable) else (value,)
                bad = [v for v in values if not var.min <= v <= var.max]
                if bad:
                    raise ExperimentError(
                        f"{self.where(key, table)}: {self._owner()}: {var.kind} {key!r} = "
                        f"{bad[0]:g} is outside its bounds {var.bounds_text()}")
        return self

    def n_steps(self) -> int:
        """Samples in the run: duration / sample_time (a whole number, checked on load)."""
        return int(round(self.duration / self.sample_time))


def _number(exp_path: Path, text: str, value, key: str, table: str | None, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        line = key_line(text, key, table)
        raise ExperimentError(f"{exp_path}:{line or '?'}: {key!r} must be a finite number "
                              f"({what}), got {value!r}")
    return float(value)


def _table(path: Path, text: str, key: str, spec: dict) -> InputTable:
    at = f"{path}:{key_line(text, key, 'inputs') or key_line(text, 'inputs.' + key) or '?'}"
    unknown = set(spec) - {"time", "value", "interpolation"}
    if unknown:
        bad = sorted(unknown)[0]
        raise ExperimentError(f"{at}: input table {key!r} has the unknown key {bad!r}; use time, "
                              "value and interpolation" + did_you_mean(bad, ("time", "value",
                                                                             "interpolation")))
    times, values = spec.get("time"), spec.get("value")
    if not isinstance(times, list) or not isinstance(values, list) or not times \
            or len(times) != len(values):
        raise ExperimentError(f"{at}: input table {key!r} needs lists time = [...] and value = "
                              "[...] of equal, non-zero length")
    nums = []
    for seq in (times, values):
        for v in seq:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ExperimentError(f"{at}: input table {key!r}: {v!r} is not a finite number")
        nums.append(tuple(float(v) for v in seq))
    if any(b <= a for a, b in zip(nums[0], nums[0][1:])):
        raise ExperimentError(f"{at}: input table {key!r}: times must increase strictly, got "
                              f"{list(nums[0])}")
    interpolation = spec.get("interpolation", "hold")
    if interpolation not in INTERPOLATIONS:
        raise ExperimentError(f"{at}: input table {key!r}: interpolation {interpolation!r} is "
                              f"not one of {', '.join(INTERPOLATIONS)}"
                              + did_you_mean(str(interpolation), INTERPOLATIONS))
    return InputTable(nums[0], nums[1], interpolation)


def load_experiment(path: Path | str, *, package: str = "", name: str | None = None
                    ) -> Experiment:
    """Read and check an experiment file (names are checked against a model by
    :meth:`Experiment.check`). ``name`` defaults to the file's stem."""
    path = Path(path)
    data, text = read_toml(path, ExperimentError)
    for key in data:
        if key not in _TOP:
            raise ExperimentError(f"{path}:{key_line(text, key) or '?'}: unknown key {key!r} in "
                                  "an experiment" + did_you_mean(key, _TOP)
                                  + f"; known keys: {', '.join(_TOP)}")
    for key in ("description", "model", "diagram"):
        if key in data and not isinstance(data[key], str):
            raise ExperimentError(f"{path}:{key_line(text, key) or '?'}: {key!r} must be a "
                                  f"string, got {data[key]!r}")
    timing = {}
    for key, default in (("duration", 1.0), ("sample_time", 1e-3)):
        value = _number(path, text, data.get(key, default), key, None, "seconds")
        if value <= 0:
            raise ExperimentError(f"{path}:{key_line(text, key) or '?'}: {key} must be positive "
                                  f"(seconds), got {value:g}")
        timing[key] = value
    ratio = timing["duration"] / timing["sample_time"]
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        raise ExperimentError(f"{path}:{key_line(text, 'duration') or '?'}: duration "
                              f"{timing['duration']:g} s is not a whole number of samples of "
                              f"{timing['sample_time']:g} s")
    tables: dict[str, dict] = {}
    for table in ("parameters", "start", "inputs"):
        raw = data.get(table, {})
        if not isinstance(raw, dict):
            raise ExperimentError(f"{path}:{key_line(text, table) or '?'}: {table!r} must be a "
                                  f"table [{table}] of name = value lines")
        values: dict = {}
        for key, value in raw.items():
            if table == "inputs" and isinstance(value, dict):
                values[key] = _table(path, text, key, value)
            else:
                values[key] = _number(path, text, value, key, table,
                                      "an input value or a table" if table == "inputs" else
                                      f"a {table} value")
        tables[table] = values
    return Experiment(name or path.stem, path, data.get("description", ""), data.get("model"),
                      data.get("diagram"), timing["duration"], timing["sample_time"],
                      tables["parameters"], tables["start"], tables["inputs"], package, text)


__all__ = ["Experiment", "ExperimentProtocol", "InputTable", "load_experiment", "INTERPOLATIONS"]
