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

The fields are declared once, as :data:`FIT_FILE` for the toolkit's schema layer
(:mod:`toolkit.schema`), which checks types, bounds and choices and refuses unknown keys; the
rules across fields (min below max, a start within its bounds, sigma or weight) are
:func:`load_spec`'s. Every error names the file, the line and the field at fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from toolkit.fit.data import FitError
from toolkit.schema import Array, Document, Field, Table, read

INTERPOLATIONS = ("hold", "linear")
SOLVER = {"starts": 1, "seed": 0, "max_iter": 100, "tol": 1e-10, "segments": 1}


def _interpolation(value) -> str | None:
    if isinstance(value, str) and value not in INTERPOLATIONS:
        return f"must be {' or '.join(INTERPOLATIONS)} (or a number, or {{ column = ... }})"
    return None


_POSITIVE = dict(min=0.0, exclusive_min=True)
#: The field tables of a fit spec (the rules across fields are in :func:`load_spec`).
ESTIMATE = Table("an estimated value", (
    Field("min", float, default=-math.inf, finite=False),
    Field("max", float, default=math.inf, finite=False),
    Field("start", float, doc="default: the model's value"),
    Field("scale", float, **_POSITIVE, doc="default: the magnitude of the start, or 1 at 0"),
))
OUTPUT = Table("[[output]]", (
    Field("signal", str, required=True, doc="a state or output of the model (block.port)"),
    Field("sigma", float, **_POSITIVE, doc="noise level, in the signal's unit: weight 1/sigma²"),
    Field("weight", float, **_POSITIVE, doc="default 1"),
))
INPUT = Table("an input of a data set", (
    Field("column", str, doc="default: the input's name"),
    Field("interpolation", str, default="hold", choices=INTERPOLATIONS),
))
DATA = Table("[[data]]", (
    Field("name", str, doc="default: the file's stem"),
    Field("file", str, required=True, doc="CSV or Parquet, relative to the spec"),
    Field("duration", float, **_POSITIVE, unit="s", doc="default: the file's span"),
    Field("inputs", Table("inputs", values=Field("", (float, str, INPUT),
                                                  check=_interpolation)), default={},
          doc='a column held ("hold") or "linear"ly interpolated, or a constant'),
    Field("start", Table("start", values=Field("", float)), default={},
          doc="known start values of states"),
    Field("use", str, default="fit", choices=("fit", "validation")),
))
FIT_FILE = Table("a fit spec", (
    Field("description", str, default=""),
    Field("model", str, required=True, doc="NAME, PACKAGE:NAME or FILE.py:FACTORY"),
    Field("sample_time", float, **_POSITIVE, unit="s", doc="of a model's run (default 1 ms)"),
    Field("parameters", Table("[parameters]", values=Field("", (float, ESTIMATE))), default={},
          doc="estimated: NAME = { min, max, start, scale } (a number: the start)"),
    Field("start_values", Table("[start_values]", values=Field("", (float, ESTIMATE))),
          default={}, doc="states whose start is estimated per data set"),
    Field("output", Array(OUTPUT), required=True),
    Field("data", Array(DATA), required=True),
    Field("solver", Table("[solver]", (
        Field("starts", int, default=SOLVER["starts"], min=1,
              doc="the given start, then seeded draws within the bounds"),
        Field("seed", int, default=SOLVER["seed"], min=0),
        Field("max_iter", int, default=SOLVER["max_iter"], min=1),
        Field("tol", float, default=SOLVER["tol"], **_POSITIVE),
        Field("segments", int, default=SOLVER["segments"], min=1,
              doc="> 1: multiple shooting"),
    )), default={}),
))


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


def _estimates(doc: Document, table: str) -> tuple[Estimate, ...]:
    out = []
    for name, fields in doc.values[table].items():
        where = doc.where(table, name)
        if isinstance(fields, float):
            fields = {"start": fields, "min": -math.inf, "max": math.inf}
        lo, hi, start = fields["min"], fields["max"], fields.get("start")
        if not lo < hi:
            raise FitError(f"{where}: {name!r}: min = {lo:g} is not below max = {hi:g}")
        if start is not None and not lo <= start <= hi:
            raise FitError(f"{where}: {name!r}: the start {start:g} is outside its bounds "
                           f"[{lo:g}, {hi:g}]; move the start or the bounds")
        out.append(Estimate(str(name), lo, hi, start, fields.get("scale"), where))
    return tuple(out)


def _inputs(raw: dict) -> tuple[Input, ...]:
    out = []
    for name, how in raw.items():
        if isinstance(how, float):
            out.append(Input(name, value=how))
        elif isinstance(how, str):
            out.append(Input(name, how, name))
        else:
            out.append(Input(name, how["interpolation"], how.get("column", name)))
    return tuple(out)


def load_spec(path: Path | str) -> FitSpec:
    """Read and check a fit spec (fields: :data:`FIT_FILE`); every error names the file, the
    line and the field at fault."""
    path = Path(path)
    doc = read(path, FIT_FILE, error=FitError)
    data = doc.values
    if not data["model"].strip():
        raise doc.error(("model",), "give model = \"NAME\" (a model or a diagram: NAME, "
                        "PACKAGE:NAME or FILE.py:FACTORY)")
    parameters = _estimates(doc, "parameters")
    start_values = _estimates(doc, "start_values")
    if not parameters and not start_values:
        raise doc.error((), "nothing to estimate; list the parameters in [parameters] (or "
                        "start values in [start_values])")
    outputs = []
    for i, o in enumerate(data["output"]):
        where = doc.where("output", i, "signal")
        if "sigma" in o and "weight" in o:
            raise FitError(f"{where}: give sigma (noise level) or weight, not both")
        weight = 1.0 / o["sigma"] ** 2 if "sigma" in o else o.get("weight", 1.0)
        if any(x.signal == o["signal"] for x in outputs):
            raise FitError(f"{where}: output {o['signal']!r} is listed twice")
        outputs.append(Output(o["signal"], weight, where))
    sets = []
    for i, d in enumerate(data["data"]):
        where = doc.where("data", i)
        name = str(d.get("name", Path(d["file"]).stem))
        if any(s.name == name for s in sets):
            raise FitError(f"{where}: two data sets are named {name!r}; name each once")
        file = Path(d["file"])
        sets.append(DataSpec(name, file if file.is_absolute() else path.parent / file,
                             d.get("duration"), _inputs(d["inputs"]), dict(d["start"]),
                             d["use"], where))
    if not any(s.use == "fit" for s in sets):
        raise doc.error(("data",), "every data set is for validation; give one with use = "
                        "\"fit\"")
    return FitSpec(path, data["model"].strip(), data.get("sample_time"), parameters,
                   start_values, tuple(outputs), tuple(sets), dict(data["solver"]),
                   data["description"])


__all__ = ["FitSpec", "Estimate", "Output", "Input", "DataSpec", "load_spec", "FIT_FILE",
           "INTERPOLATIONS"]
