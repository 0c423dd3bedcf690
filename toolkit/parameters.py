"""Parameter files: named sets of parameter values in TOML, validated against a model.

Format::

    description = "Table I of the paper, verbatim"   # optional
    model = "WheeledRobot"                            # optional; checked when present

    [parameters]
    r = 0.3      # wheel radius [m]
    m = 0.13

Every error names the file, the line and the field at fault; the file's fields are the table
:data:`PARAMETER_FILE` of :mod:`toolkit.schema`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

from toolkit.errors import ParameterError
from toolkit.names import did_you_mean
from toolkit.schema import Field, Positions, Table, read, read_text

if TYPE_CHECKING:
    from toolkit.model import FinalizedModel


#: The field table of a parameter file.
PARAMETER_FILE = Table("a parameter file", (
    Field("description", str, doc="what the set is"),
    Field("model", str, doc="the model the set is for (checked when present)"),
    Field("parameters", Table("[parameters]", values=Field("", float, doc="a parameter value, "
                                                             "in the parameter's unit")),
          required=True, doc="name = value lines"),
))


def key_line(text: str, key: str, table: str | None = None) -> int | None:
    """1-based line number of ``key`` in a TOML text (inside ``[table]`` when given), or None.

    A table header ``[key]`` counts too (a misspelt table is a top-level key), and a dotted
    ``key`` not found as one quoted key is a dotted key or sub-table (``inputs.F_dist``). The
    positions come from :class:`toolkit.schema.Positions`.
    """
    positions = Positions(text)
    prefix = (table,) if table else ()
    line = positions.exact(prefix + (key,))
    if line is None and "." in key:  # a dotted key or sub-table: "block.param", [inputs.F]
        line = positions.exact(prefix + tuple(key.split(".")))
    return line


def read_toml(path: Path, error: type[Exception] = ParameterError) -> tuple[dict, str]:
    """Parse a TOML file; syntax errors name the file and line. Returns (data, text)."""
    return read_text(path, error)


def load_parameter_file(path: Path, model: "FinalizedModel") -> dict[str, float]:
    """Read a parameter file for ``model``; check names and types (bounds: :func:`check_values`)."""
    doc = read(path, PARAMETER_FILE, error=ParameterError)
    data = doc.values
    if "model" in data and data["model"] != model.name:
        raise doc.error(("model",), f"parameter file is for model {data['model']!r}, "
                        f"not {model.name!r}")
    values: dict[str, float] = data["parameters"]
    for key in values:
        if key not in model.parameters:
            raise doc.error(("parameters", key),
                            f"{key!r} is not a parameter of model {model.name}"
                            + did_you_mean(key, model.parameters)
                            + f"; known parameters: {', '.join(model.parameters)}")
    check_values(values, model, str(path), text=doc.text)
    return values


def check_values(values: Mapping[str, float], model: "FinalizedModel", where: str,
                 text: str | None = None) -> None:
    """Raise :class:`ParameterError` for unknown names, non-finite values or bound violations
    (``text``: the TOML text the values come from, for the line of each in ``[parameters]``)."""
    positions = Positions(text) if text else None
    for key, value in values.items():
        if key not in model.parameters:
            raise ParameterError(
                f"{where}: {key!r} is not a parameter of model {model.name}"
                + did_you_mean(key, model.parameters)
            )
        var = model.parameters[key]
        line = positions.exact(("parameters", key)) if positions else None
        at = f"{where}:{line}" if line else where
        if not math.isfinite(float(value)):
            raise ParameterError(f"{at}: parameter {key!r} = {value} is not a finite number")
        if not (var.min <= float(value) <= var.max):
            unit = f" {var.unit}" if var.unit else ""
            raise ParameterError(
                f"{at}: parameter {key!r} = {float(value):g}{unit} is outside its bounds "
                f"{var.bounds_text()} ({var.description or 'no description'}); use a value "
                "within the bounds"
            )
