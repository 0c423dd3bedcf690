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

Every error names the file, the line and the key at fault (the fields: :data:`EXPERIMENT_FILE`);
:meth:`Experiment.check` names the model's parameters, states and inputs an experiment may use.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import casadi as ca
import numpy as np

from toolkit.errors import ExperimentError
from toolkit.names import did_you_mean
from toolkit.schema import Field, Positions, Table, read

if TYPE_CHECKING:
    from toolkit.model import FinalizedModel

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
        line = Positions(self.text).line(((table,) if table else ()) + (key,)) if key else None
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


def _increasing(times: list) -> str | None:
    if any(b <= a for a, b in zip(times, times[1:])):
        return f"must increase strictly, got {times}"
    return None


#: An input given as points (``[inputs.NAME]``).
INPUT_TABLE = Table("an input table", (
    Field("time", list, items=float, required=True, unit="s", check=_increasing,
          doc="times of the points, increasing"),
    Field("value", list, items=float, required=True, doc="values of the points"),
    Field("interpolation", str, default="hold", choices=INTERPOLATIONS,
          doc="hold (from each time on) or linear (between the points)"),
))
#: The field table of an experiment file.
EXPERIMENT_FILE = Table("an experiment", (
    Field("description", str, default=""),
    Field("model", str, doc="the package model whose names the tables use"),
    Field("diagram", str, doc="the diagram that runs it (default: the model alone)"),
    Field("duration", float, default=1.0, min=0.0, exclusive_min=True, unit="s"),
    Field("sample_time", float, default=1e-3, min=0.0, exclusive_min=True, unit="s"),
    Field("parameters", Table("[parameters]", values=Field("", float, doc="a parameter value")),
          default={}, doc="overrides of the model's parameters"),
    Field("start", Table("[start]", values=Field("", float, doc="a state's start value")),
          default={}, doc="start values of the model's states"),
    Field("inputs", Table("[inputs]", values=Field("", (float, INPUT_TABLE),
                                                   doc="a constant or an input table")),
          default={}, doc="model inputs"),
))


def load_experiment(path: Path | str, *, package: str = "", name: str | None = None
                    ) -> Experiment:
    """Read and check an experiment file (names are checked against a model by
    :meth:`Experiment.check`). ``name`` defaults to the file's stem."""
    path = Path(path)
    doc = read(path, EXPERIMENT_FILE, error=ExperimentError)
    data = doc.values
    ratio = data["duration"] / data["sample_time"]
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        raise doc.error(("duration",), f"duration {data['duration']:g} s is not a whole number "
                        f"of samples of {data['sample_time']:g} s")
    inputs: dict = {}
    for key, value in data["inputs"].items():
        if isinstance(value, dict):
            if not value["time"] or len(value["time"]) != len(value["value"]):
                raise doc.error(("inputs", key), f"input table {key!r} needs lists time = [...] "
                                "and value = [...] of equal, non-zero length")
            value = InputTable(tuple(value["time"]), tuple(value["value"]),
                               value["interpolation"])
        inputs[key] = value
    return Experiment(name or path.stem, path, data["description"], data.get("model"),
                      data.get("diagram"), data["duration"], data["sample_time"],
                      data["parameters"], data["start"], inputs, package, doc.text)


__all__ = ["Experiment", "InputTable", "load_experiment", "INTERPOLATIONS", "EXPERIMENT_FILE",
           "INPUT_TABLE"]
