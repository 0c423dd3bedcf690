"""Measured data sets: timestamped signals read from CSV or Parquet.

A data file holds a time column (``time``, in seconds) and one column per measured signal.
CSV files come in two spellings, both read here:

* the toolkit's own (what :meth:`toolkit.result.SimResult.to_csv` writes): ``#`` comment lines
  first, ``# NAME: description [unit]`` documenting a column's unit, then the header row;
* a plain one: a header row whose names may carry their unit, ``load.w [rad/s]``.

An empty cell is a missing value (that signal was not measured at that time): signals may be
sampled at differing, irregular times within one file. A cell that reads ``nan`` is refused
(write the cell empty), as are non-numbers, a time column that does not strictly increase and a
signal named twice. Parquet files (``.parquet``, through pyarrow: ``pip install
'toolkit[parquet]'``) give units as field metadata ``unit`` or in the column name; a null is a
missing value, a NaN is refused.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import ToolkitError

#: Names accepted for the time column (first match wins).
TIME_NAMES = ("time", "t")
_UNIT_IN_NAME = re.compile(r"^\s*(.*?)\s*\[([^\]]*)\]\s*$")
_UNIT_IN_DOC = re.compile(r"^#\s*([^:]+?)\s*:.*\[([^\]]*)\]\s*$")


class FitError(ToolkitError):
    """A fit spec or its measured data is malformed (unknown signal, wrong unit, non-monotone
    time, NaN, data shorter than the experiment, bounds that exclude the start)."""


@dataclass(frozen=True)
class Signal:
    """One measured signal: its samples at ``time`` [s] (missing values dropped), its unit
    (``None``: the file states none) and where it came from (for messages)."""

    name: str
    time: np.ndarray
    values: np.ndarray
    unit: str | None
    where: str


@dataclass(frozen=True)
class DataFile:
    """The signals of one file by name, and the span of its time column [s]."""

    path: Path
    signals: dict[str, Signal] = field(default_factory=dict)
    start: float = 0.0
    stop: float = 0.0

    def signal(self, name: str, what: str = "signal") -> Signal:
        """The signal ``name``; a name the file lacks raises :class:`FitError` naming the
        file's columns."""
        if name not in self.signals:
            from toolkit.names import did_you_mean

            raise FitError(f"{self.path}: has no column {name!r} for the {what}"
                           + did_you_mean(name, self.signals)
                           + f"; its columns: {', '.join(self.signals) or '(none)'}")
        return self.signals[name]


def _split_unit(name: str) -> tuple[str, str | None]:
    m = _UNIT_IN_NAME.match(name)
    return (m.group(1), m.group(2).strip()) if m else (name.strip(), None)


def _columns(path: Path, names: list[str], units: dict[str, str], rows: list[list],
             lines: list[int]) -> DataFile:
    """Check the table and cut it into signals; ``rows`` hold floats or None (missing)."""
    plain = [_split_unit(n) for n in names]
    keys = [k for k, _ in plain]
    for k, unit in plain:
        if unit is not None:
            units.setdefault(k, unit)
    seen = set()
    for k in keys:
        if k in seen:
            raise FitError(f"{path}: column {k!r} appears twice; name each signal once")
        seen.add(k)
    time_key = next((n for n in TIME_NAMES if n in keys), None)
    if time_key is None:
        raise FitError(f"{path}: no time column; name the first column 'time' (seconds)")
    if units.get(time_key, "s") != "s":
        raise FitError(f"{path}: the time column is in [{units[time_key]}]; give it in seconds "
                       "[s]")
    if not rows:
        raise FitError(f"{path}: no data rows below the header")
    ti = keys.index(time_key)
    time = np.empty(len(rows))
    for r, (row, line) in enumerate(zip(rows, lines)):
        if row[ti] is None:
            raise FitError(f"{path}:{line}: the time is missing; every row needs its time")
        time[r] = row[ti]
        if r and not time[r] > time[r - 1]:
            raise FitError(f"{path}:{line}: time {time[r]:.9g} s does not increase (the row "
                           f"before has {time[r - 1]:.9g} s); sort the rows by time and drop "
                           "repeated times")
    signals = {}
    for c, key in enumerate(keys):
        if c == ti:
            continue
        have = np.array([row[c] is not None for row in rows])
        values = np.array([row[c] for row in rows if row[c] is not None], dtype=float)
        signals[key] = Signal(key, time[have], values, units.get(key), f"{path}, column {key!r}")
    return DataFile(path, signals, float(time[0]), float(time[-1]))


def _cell(text: str, path: Path, line: int, column: str) -> float | None:
    text = text.strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        raise FitError(f"{path}:{line}: column {column!r} holds {text!r}, not a number") from None
    if math.isnan(value):
        raise FitError(f"{path}:{line}: column {column!r} is NaN; leave the cell empty for a "
                       "missing value")
    if math.isinf(value):
        raise FitError(f"{path}:{line}: column {column!r} is {text}; give a finite number")
    return value


def read_csv(path: Path | str) -> DataFile:
    """The signals of a CSV file (see the module doc); errors name the file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FitError(f"{path}: data file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FitError(f"{path}: cannot read the data file: {exc}") from None
    units: dict[str, str] = {}
    header, rows, lines = None, [], []
    for number, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or not "".join(row).strip():
            continue
        if row[0].lstrip().startswith("#"):
            m = _UNIT_IN_DOC.match(",".join(row))
            if m and header is None:
                units[m.group(1).strip()] = m.group(2).strip()
            continue
        if header is None:
            header = [c.strip() for c in row]
            continue
        if len(row) != len(header):
            raise FitError(f"{path}:{number}: {len(row)} cells, the header has {len(header)}; "
                           "give every row every column (an empty cell is a missing value)")
        rows.append([_cell(cell, path, number, _split_unit(name)[0])
                     for cell, name in zip(row, header)])
        lines.append(number)
    if header is None:
        raise FitError(f"{path}: no header row; the first line that is not a # comment names "
                       "the columns (time first)")
    return _columns(path, header, units, rows, lines)


def read_parquet(path: Path | str) -> DataFile:
    """The signals of a Parquet file (pyarrow); a null is missing, a NaN refused."""
    path = Path(path)
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise FitError(f"{path}: reading Parquet needs pyarrow: pip install 'toolkit[parquet]'"
                       ) from None
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise FitError(f"{path}: data file not found") from None
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for a bad file
        raise FitError(f"{path}: cannot read the Parquet file: {exc}") from None
    names, units, columns = [], {}, []
    for fld in table.schema:
        names.append(fld.name)
        meta = fld.metadata or {}
        if b"unit" in meta:
            units[_split_unit(fld.name)[0]] = meta[b"unit"].decode()
        try:
            columns.append(table.column(fld.name).to_pylist())
        except Exception:  # noqa: BLE001
            raise FitError(f"{path}: column {fld.name!r} is not numeric") from None
    rows = []
    for r in range(table.num_rows):
        row = []
        for name, col in zip(names, columns):
            v = col[r]
            if v is not None:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise FitError(f"{path}: row {r}: column {name!r} holds {v!r}, not a number")
                if math.isnan(v):
                    raise FitError(f"{path}: row {r}: column {name!r} is NaN; write a null for "
                                   "a missing value")
                if math.isinf(v):
                    raise FitError(f"{path}: row {r}: column {name!r} is not finite")
                v = float(v)
            row.append(v)
        rows.append(row)
    return _columns(path, names, units, rows, [f"row {r}" for r in range(table.num_rows)])


def data_from_columns(label: str, columns: dict, units: dict[str, str] | None = None
                      ) -> DataFile:
    """A data set from arrays in memory (``{"time": ..., NAME: ...}``, NaN: missing), checked
    like a file's; ``label`` names it in messages."""
    names = list(columns)
    arrays = [np.asarray(columns[n], dtype=float).ravel() for n in names]
    if len({a.size for a in arrays}) > 1:
        raise FitError(f"{label}: the columns differ in length; give each the same rows")
    rows = [[None if math.isnan(a[r]) else float(a[r]) for a in arrays]
            for r in range(arrays[0].size if arrays else 0)]
    return _columns(Path(label), names, dict(units or {}), rows,
                    [f"row {r}" for r in range(len(rows))])


def read_data(path: Path | str) -> DataFile:
    """A data file by its suffix: ``.parquet`` (pyarrow) or CSV (anything else)."""
    path = Path(path)
    return read_parquet(path) if path.suffix.lower() in (".parquet", ".pq") else read_csv(path)


__all__ = ["FitError", "Signal", "DataFile", "read_csv", "read_parquet", "read_data",
           "data_from_columns",
           "TIME_NAMES"]
