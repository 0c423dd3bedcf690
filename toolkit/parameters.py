"""Parameter files: named sets of parameter values in TOML, validated against a model.

Format::

    description = "Table I of the paper, verbatim"   # optional
    model = "WheeledRobot"                            # optional; checked when present

    [parameters]
    r = 0.3      # wheel radius [m]
    m = 0.13

Every error names the file, the line and the field at fault.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

from toolkit.errors import ParameterError
from toolkit.names import did_you_mean

if TYPE_CHECKING:
    from toolkit.model import FinalizedModel


def key_line(text: str, key: str, table: str | None = None) -> int | None:
    """1-based line number of ``key = ...`` in a TOML text (inside ``[table]`` when given).

    Without ``table``, a table header ``[key]`` counts too (a misspelt table is a top-level key).
    """
    current = None
    for i, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        header = re.match(r"^\[\s*([^\]]+?)\s*\]", stripped)
        if header:
            current = header.group(1)
            if table is None and current == key:
                return i
            continue
        if (table is None or current == table) and re.match(
            rf"^\"?{re.escape(key)}\"?\s*=", stripped
        ):
            return i
    return None


def _line_of_byte(data: bytes, offset: int) -> int:
    """1-based line number of byte ``offset`` in ``data``."""
    return data.count(b"\n", 0, offset) + 1


def read_toml(path: Path, error: type[Exception] = ParameterError) -> tuple[dict, str]:
    """Parse a TOML file; syntax errors name the file and line. Returns (data, text)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read file: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        line = _line_of_byte(Path(path).read_bytes(), exc.start)
        raise error(f"{path}:{line}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x}); "
                    "save the file as UTF-8, as TOML requires") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: malformed TOML: {exc}; fix the syntax at that line") from None


def load_parameter_file(path: Path, model: "FinalizedModel") -> dict[str, float]:
    """Read a parameter file for ``model``; check names and types (bounds: :func:`check_values`)."""
    data, text = read_toml(path)
    loc = lambda key, table="parameters": (  # noqa: E731
        f"{path}:{key_line(text, key, table)}" if key_line(text, key, table) else str(path)
    )
    allowed_top = {"description", "model", "parameters"}
    for key in data:
        if key not in allowed_top:
            raise ParameterError(
                f"{loc(key, None)}: unknown top-level key {key!r}; a parameter file has "
                "'description', 'model' and a [parameters] table" + did_you_mean(key, allowed_top)
            )
    if "model" in data and data["model"] != model.name:
        raise ParameterError(
            f"{loc('model', None)}: parameter file is for model {data['model']!r}, "
            f"not {model.name!r}"
        )
    params = data.get("parameters")
    if not isinstance(params, dict):
        raise ParameterError(f"{path}: missing [parameters] table with name = value lines")
    values: dict[str, float] = {}
    for key, value in params.items():
        if key not in model.parameters:
            raise ParameterError(
                f"{loc(key)}: {key!r} is not a parameter of model {model.name}"
                + did_you_mean(key, model.parameters)
                + f"; known parameters: {', '.join(model.parameters)}"
            )
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(
                f"{loc(key)}: parameter {key!r} must be a number, got {type(value).__name__} "
                f"{value!r}"
            )
        values[key] = float(value)
    try:
        check_values(values, model, str(path), text=text)
    except ParameterError:
        raise
    return values


def check_values(values: Mapping[str, float], model: "FinalizedModel", where: str,
                 text: str | None = None) -> None:
    """Raise :class:`ParameterError` for unknown names, non-finite values or bound violations."""
    for key, value in values.items():
        if key not in model.parameters:
            raise ParameterError(
                f"{where}: {key!r} is not a parameter of model {model.name}"
                + did_you_mean(key, model.parameters)
            )
        var = model.parameters[key]
        line = key_line(text, key, "parameters") if text else None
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
