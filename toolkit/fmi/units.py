"""Units: the Modelica unit expressions of FMU variables as SI base-unit exponents, factor and offset."""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass

from toolkit.errors import ToolkitWarning


@dataclass(frozen=True)
class UnitDefinition:
    """A unit and its SI base-unit exponents (``base`` empty when the unit is not understood)."""

    name: str
    base: tuple[tuple[str, int], ...] = ()
    factor: float = 1.0
    offset: float = 0.0



# ------------------------------------------------------------------------------------------ units
_SI_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
# symbol -> (base exponents, factor)
_UNIT_SYMBOLS: dict[str, tuple[dict[str, int], float]] = {
    "kg": ({"kg": 1}, 1.0), "g": ({"kg": 1}, 1e-3), "m": ({"m": 1}, 1.0),
    "s": ({"s": 1}, 1.0), "A": ({"A": 1}, 1.0), "K": ({"K": 1}, 1.0),
    "mol": ({"mol": 1}, 1.0), "cd": ({"cd": 1}, 1.0), "rad": ({"rad": 1}, 1.0),
    "sr": ({"rad": 2}, 1.0), "deg": ({"rad": 1}, math.pi / 180), "rev": ({"rad": 1}, 2 * math.pi),
    "min": ({"s": 1}, 60.0), "h": ({"s": 1}, 3600.0), "Hz": ({"s": -1}, 1.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0), "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0),
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0), "W": ({"kg": 1, "m": 2, "s": -3}, 1.0),
    "C": ({"A": 1, "s": 1}, 1.0), "V": ({"kg": 1, "m": 2, "s": -3, "A": -1}, 1.0),
    "Ohm": ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0), "l": ({"m": 3}, 1e-3),
    "S": ({"kg": -1, "m": -2, "s": 3, "A": 2}, 1.0), "F": ({"kg": -1, "m": -2, "s": 4, "A": 2}, 1.0),
    "Wb": ({"kg": 1, "m": 2, "s": -2, "A": -1}, 1.0), "T": ({"kg": 1, "s": -2, "A": -1}, 1.0),
    "H": ({"kg": 1, "m": 2, "s": -2, "A": -2}, 1.0),
    # A temperature difference in degC is one in K; the offset of an absolute temperature is
    # declared by unit_definition for the plain unit "degC" only.
    "degC": ({"K": 1}, 1.0),
}
#: Offset to SI of units that are absolute temperatures (value in K = factor * value + offset).
_UNIT_OFFSETS = {"degC": 273.15}
_PREFIXES = {"k": 1e3, "M": 1e6, "G": 1e9, "c": 1e-2, "m": 1e-3, "u": 1e-6, "n": 1e-9,
             "d": 1e-1}


def _parse_unit(text: str) -> tuple[dict[str, int], float]:
    """Base exponents and factor of a Modelica unit expression; ValueError if not understood."""
    pos = 0

    def expression() -> tuple[dict[str, int], float]:
        nonlocal pos
        num = numerator()
        if pos < len(text) and text[pos] == "/":
            pos += 1
            den = group() if text.startswith("(", pos) else factor()
            return _combine(num, den, -1)
        return num

    def group() -> tuple[dict[str, int], float]:
        nonlocal pos
        pos += 1
        inner = expression()
        if not text.startswith(")", pos):
            raise ValueError("missing ')'")
        pos += 1
        return inner

    def numerator() -> tuple[dict[str, int], float]:
        nonlocal pos
        if text.startswith("(", pos):
            return group()
        if text.startswith("1", pos):
            pos += 1
            return {}, 1.0
        result = factor()
        while pos < len(text) and text[pos] == ".":
            pos += 1
            result = _combine(result, factor(), 1)
        return result

    def factor() -> tuple[dict[str, int], float]:
        nonlocal pos
        m = re.compile(r"([A-Za-z]+)([+-]?\d+)?").match(text, pos)
        if not m:
            raise ValueError(f"expected a unit symbol at position {pos}")
        pos = m.end()
        base, scale = _operand(m.group(1))
        exp = int(m.group(2) or 1)
        return {k: v * exp for k, v in base.items()}, scale ** exp

    result = expression()
    if pos != len(text):
        raise ValueError(f"unexpected {text[pos]!r} at position {pos}")
    return {k: v for k, v in result[0].items() if v}, result[1]


def _operand(symbol: str) -> tuple[dict[str, int], float]:
    if symbol in _UNIT_SYMBOLS:
        return _UNIT_SYMBOLS[symbol]
    if len(symbol) > 1 and symbol[0] in _PREFIXES and symbol[1:] in _UNIT_SYMBOLS:
        base, factor = _UNIT_SYMBOLS[symbol[1:]]
        return base, factor * _PREFIXES[symbol[0]]
    raise ValueError(f"unknown unit symbol {symbol!r}")


def _combine(a, b, sign: int):
    exps = dict(a[0])
    for k, v in b[0].items():
        exps[k] = exps.get(k, 0) + sign * v
    return exps, a[1] * (b[1] if sign > 0 else 1.0 / b[1])


def unit_definition(unit: str, used_by: str = "") -> UnitDefinition:
    """The :class:`UnitDefinition` of a Modelica unit string such as ``N.m``, ``m/s2``, ``kg.m2``.

    A unit the parser does not understand is declared without base units (legal FMI) and a
    :class:`ToolkitWarning` says so, naming ``used_by`` (the first variable with that unit).
    """
    try:
        exps, factor = _parse_unit(unit)
    except ValueError as exc:
        user = f" of {used_by}" if used_by else ""
        warnings.warn(f"unit {unit!r}{user} is not a Modelica/SI unit expression ({exc}); it is "
                      "declared in the FMU without base units; write it like 'N.m', 'm/s2' or "
                      "'kg.m2'", ToolkitWarning, stacklevel=3)
        return UnitDefinition(unit)
    base = tuple((k, exps[k]) for k in _SI_BASE if exps.get(k))
    return UnitDefinition(unit, base, float(factor), _UNIT_OFFSETS.get(unit, 0.0))


__all__ = ["UnitDefinition", "unit_definition"]
