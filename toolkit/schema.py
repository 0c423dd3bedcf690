"""One schema layer for every TOML file the toolkit reads: a declarative field table, one reader,
and the line of every key for messages.

A file kind declares its fields once::

    OBSTACLE = Table("[[obstacle]]", (
        Field("x", float, required=True, unit="m"),
        Field("y", float, required=True, unit="m"),
        Field("radius", float, required=True, min=0.0, exclusive_min=True, unit="m"),
    ))
    SCENARIO = Table("a scenario file", (
        Field("duration", float, required=True, min=0.0, exclusive_min=True, unit="s"),
        Field("mode", str, default="hybrid", choices=("position", "force", "hybrid")),
        Field("obstacle", Array(OBSTACLE), default=[]),
    ))
    doc = read(path, SCENARIO, error=ScenarioError)   # checked values, defaults filled in
    doc.values["obstacle"][1]["radius"]; doc.where("obstacle", 1, "radius")  # 'file:21'

and every message reads ``file:line: field 'obstacle[1].radius' must be > 0 [m], got -0.2``,
for keys inside ``[[table]]`` entries, dotted keys and inline tables too. Checks across fields
(the reader's own) use :meth:`Document.where` / :meth:`Document.error` for the same positions.

Why a position index of our own over :mod:`tomllib` rather than a library: tomlkit (0.15, the
well-kept style-preserving TOML library) keeps comments and layout but no positions of keys or
values (only its parse errors carry a line), so lines would have to be re-derived from its
rendering; tomllib gives none either. :class:`Positions` is one small scanner over a text that
tomllib has already accepted (so it needs no error handling of its own): key path -> line, for
tables, ``[[arrays of tables]]`` (each entry by index), dotted keys, quoted keys, inline tables
and the elements of arrays. Parsing the largest TOML of the repository (the 2.4 kB
``robustness_E4.toml`` sweep) took 1.7 ms with tomllib plus 1.2 ms for the index, against 12 ms
with ``tomlkit.parse`` (best of 5, side by side on the shared 2-core machine).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from toolkit.errors import ToolkitError
from toolkit.names import did_you_mean

Key = tuple  # a key path: strings (table keys) and ints (indices of arrays)


class SchemaError(ToolkitError):
    """A TOML input file is malformed: unknown key, wrong type, value out of bounds, missing."""


# ------------------------------------------------------------------------------ positions
_BARE = re.compile(r"[A-Za-z0-9_-]+")
_SCALAR = re.compile(r"[^,\]}#\r\n]*")   # a number, boolean or date: up to a delimiter
_WS = " \t"


class Positions:
    """1-based line of every key path of a TOML text (one that :mod:`tomllib` accepts).

    ``positions.line(("participant", 1, "start", "k"))`` is the line of ``k = ...`` in the
    second ``[[participant]]``'s ``[participant.start]`` table; a table's path gives its header
    line, an array element's path (``("record", 2)``) the line the element starts on.
    """

    def __init__(self, text: str):
        self.lines: dict[Key, int] = {}
        self._text = text
        self._i = 0
        self._line = 1
        self._aot: dict[Key, int] = {}      # last index of every array of tables, by its path
        self._scan()
        del self._text

    # -- lookups
    def line(self, path: Sequence) -> int | None:
        """The line of ``path``, else of its nearest ancestor that has one, else None."""
        path = tuple(path)
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return None

    def exact(self, path: Sequence) -> int | None:
        """The line of ``path`` itself, or None."""
        return self.lines.get(tuple(path))

    # -- scanner
    def _peek(self, n: int = 1) -> str:
        return self._text[self._i:self._i + n]

    def _advance(self, n: int = 1) -> None:
        self._line += self._text.count("\n", self._i, self._i + n)
        self._i += n

    def _skip(self, newlines: bool) -> None:
        """Skip blanks and comments (and newlines when ``newlines``)."""
        text = self._text
        while self._i < len(text):
            c = text[self._i]
            if c in _WS or (newlines and c in "\r\n"):
                self._advance()
            elif c == "#":
                end = text.find("\n", self._i)
                self._i = len(text) if end < 0 else end
            else:
                return

    def _scan(self) -> None:
        prefix: Key = ()
        while True:
            self._skip(newlines=True)
            if self._i >= len(self._text):
                return
            line = self._line
            if self._peek(2) == "[[":
                self._advance(2)
                keys = self._key()
                path = self._resolve(keys[:-1]) + keys[-1:]
                self._skip(False)
                self._advance(2)
                index = self._aot[path] = self._aot.get(path, -1) + 1
                prefix = path + (index,)
                self._header(prefix, line)
                self.lines[prefix] = line
            elif self._peek() == "[":
                self._advance()
                prefix = self._resolve(self._key())
                self._skip(False)
                self._advance()
                self._header(prefix, line)
            else:
                self._pair(prefix)

    def _header(self, path: Key, line: int) -> None:
        # a header [a.b.c] defines the tables a and a.b too, unless they came earlier
        for n in range(1, len(path) + 1):
            self.lines.setdefault(path[:n], line)

    def _resolve(self, keys: Key) -> Key:
        """A header's keys with the current index inserted after every array of tables."""
        path: Key = ()
        for k in keys:
            path += (k,)
            if path in self._aot:
                path += (self._aot[path],)
        return path

    def _key(self) -> Key:
        """A (dotted, bare or quoted) key."""
        parts = []
        while True:
            self._skip(False)
            c = self._peek()
            if c == '"' or c == "'":
                parts.append(tomllib.loads(f"k = {self._string()}")["k"])
            else:
                m = _BARE.match(self._text, self._i)
                parts.append(m.group(0))
                self._advance(m.end() - self._i)
            self._skip(False)
            if self._peek() != ".":
                return tuple(parts)
            self._advance()

    def _pair(self, prefix: Key) -> None:
        line = self._line
        keys = self._key()
        for n in range(1, len(keys) + 1):
            self.lines.setdefault(prefix + keys[:n], line)
        self._skip(False)
        self._advance()  # "="
        self._skip(False)
        self._value(prefix + keys)

    def _value(self, path: Key) -> None:
        c = self._peek()
        if c == '"' or c == "'":
            self._string()
        elif c == "[":
            self._advance()
            index = 0
            while True:
                self._skip(newlines=True)
                if self._peek() == "]":
                    self._advance()
                    return
                self.lines.setdefault(path + (index,), self._line)
                self._value(path + (index,))
                index += 1
                self._skip(newlines=True)
                if self._peek() == ",":
                    self._advance()
        elif c == "{":
            self._advance()
            while True:
                self._skip(False)
                if self._peek() == "}":
                    self._advance()
                    return
                self._pair(path)
                self._skip(False)
                if self._peek() == ",":
                    self._advance()
        else:  # number, bool, date: up to the next delimiter
            m = _SCALAR.match(self._text, self._i)
            self._advance(m.end() - self._i)

    def _string(self) -> str:
        """Skip one string literal of any of TOML's four kinds; return its source text."""
        start, text = self._i, self._text
        quote = text[self._i]
        if text.startswith(quote * 3, self._i):
            end = text.find(quote * 3, self._i + 3)
            while quote == '"' and _escaped(text, end):
                end = text.find(quote * 3, end + 1)
            end += 3
            while end < len(text) and text[end] == quote:  # up to two quotes end the content
                end += 1
        else:
            end = self._i + 1
            while text[end] != quote or (quote == '"' and _escaped(text, end)):
                end += 1
            end += 1
        self._advance(end - start)
        return text[start:end]


def _escaped(text: str, at: int) -> bool:
    """Whether the character at ``at`` is escaped by an odd number of backslashes."""
    n = 0
    while at - n - 1 >= 0 and text[at - n - 1] == "\\":
        n += 1
    return n % 2 == 1


# ------------------------------------------------------------------------------ reading
def _line_of_byte(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def read_text(path: Path | str, error: type[Exception] = SchemaError) -> tuple[dict, str]:
    """Parse a TOML file: ``(data, text)``. Missing, unreadable, non-UTF-8 or malformed files
    raise ``error`` naming the file (and the line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read file: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        line = _line_of_byte(path.read_bytes(), exc.start)
        raise error(f"{path}:{line}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x}); "
                    "save the file as UTF-8, as TOML requires") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: malformed TOML: {exc}; fix the syntax at that line") from None


# ------------------------------------------------------------------------------ the field table
class _NoDefault:
    def __repr__(self) -> str:
        return "NO_DEFAULT"


#: The default of a field that has none (optional fields without a default are left out).
NO_DEFAULT: Any = _NoDefault()


@dataclass(frozen=True)
class Field:
    """One key of a table.

    ``type``: ``float`` (a finite number; ints become floats), ``int`` (a whole number), ``str``,
    ``bool``, ``list`` (of ``items``, ``length`` of them when given), a :class:`Table` (a
    sub-table, header or inline), an :class:`Array` (an array of tables), ``object`` (anything),
    or a tuple of these alternatives (the first that fits). ``min``/``max`` bound numbers (and
    the numbers of a list); ``exclusive_min`` makes ``min`` strict; ``finite=False`` lets a
    ``float`` be ``inf`` or ``-inf`` (never ``nan``). ``choices``: the legal
    values. ``check(value) -> message | None`` checks what the table cannot say; a message is
    what follows the field's name (``"must lie below high"``). ``unit`` and ``doc`` are for
    messages and the generated docs.
    """

    name: str
    type: Any = float
    required: bool = False
    default: Any = NO_DEFAULT
    min: float | None = None
    max: float | None = None
    exclusive_min: bool = False
    finite: bool = True
    choices: tuple = ()
    items: Any = None
    length: int | None = None
    unit: str = ""
    doc: str = ""
    check: Callable[[Any], str | None] | None = None


@dataclass(frozen=True)
class Table:
    """The fields of a table. ``what`` names it in messages (``"[reference]"``, ``"a sweep
    file"``). ``values``: a table of free keys (``[parameters] name = value``) whose every value
    is checked against this field (its name is ignored); fields named besides it still apply.
    ``make``: called with the checked values as keywords to give a typed object (else a dict).
    """

    what: str
    fields: tuple[Field, ...] = ()
    values: Field | None = None
    make: Callable[..., Any] | None = None
    doc: str = ""

    def field(self, name: str) -> Field | None:
        """The field called ``name``, or None."""
        return next((f for f in self.fields if f.name == name), None)


@dataclass(frozen=True)
class Array:
    """An array of tables (``[[name]]`` entries or a list of inline tables) of one schema."""

    table: Table


def field_path(path: Sequence) -> str:
    """``('obstacle', 1, 'radius')`` as ``obstacle[1].radius``; keys that are not bare quoted."""
    out = ""
    for k in path:
        if isinstance(k, int):
            out += f"[{k}]"
        else:
            part = k if _BARE.fullmatch(k) else '"' + k.replace('"', '\\"') + '"'
            out += ("." if out else "") + part
    return out


@dataclass
class Document:
    """A checked TOML file: ``values`` (checked, defaults filled in, typed objects where a
    table says ``make``), ``raw`` (as tomllib read it), the text and the key positions."""

    path: Path
    text: str
    raw: dict
    positions: Positions
    error_type: type[Exception] = SchemaError
    values: Any = None

    def line(self, *path) -> int | None:
        """Line of the key path (or of its nearest ancestor with a line)."""
        return self.positions.line(path)

    def where(self, *path) -> str:
        """``file:line`` of the key path, for messages (the file alone if nothing matches)."""
        line = self.positions.line(path)
        return f"{self.path}:{line}" if line else str(self.path)

    def error(self, path: Sequence, message: str) -> Exception:
        """``error_type("file:line: message")`` at the key path ``path`` (to raise)."""
        return self.error_type(f"{self.where(*path)}: {message}")


_TYPE_NAMES = {float: "a number", int: "a whole number", str: "a string", bool: "true or false",
               list: "a list", object: "a value"}


def _describe(kind, items=None, length=None) -> str:
    if isinstance(kind, tuple):
        return " or ".join(_describe(k, items, length) for k in kind)
    if isinstance(kind, Table):
        return f"a table {kind.what}" if kind.what.startswith("[") else "a table"
    if isinstance(kind, Array):
        return f"a list of tables {kind.table.what}" if kind.table.what.startswith("[") \
            else "a list of tables"
    if kind is list and items is not None:
        count = f"{length} " if length else ""
        noun = {float: "numbers", int: "whole numbers", str: "strings", bool: "booleans"}.get(
            items, "values")
        return f"a list of {count}{noun}"
    return _TYPE_NAMES.get(kind, getattr(kind, "__name__", str(kind)))


def _fits(kind, value) -> bool:
    if kind is float or kind is int:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and \
            (kind is float or isinstance(value, int))
    if isinstance(kind, Table):
        return isinstance(value, dict)
    if isinstance(kind, Array):
        return isinstance(value, list) and all(isinstance(v, dict) for v in value)
    return kind is object or isinstance(value, kind)


class _Checker:
    def __init__(self, doc: Document):
        self.doc = doc

    def fail(self, path: Key, message: str):
        raise self.doc.error(path, message)

    def table(self, schema: Table, raw: Mapping, path: Key):
        known = [f.name for f in schema.fields]
        out: dict[str, Any] = {}
        for key, value in raw.items():
            spec = schema.field(key)
            if spec is None and schema.values is None:
                self.fail(path + (key,), f"field '{field_path(path + (key,))}': unknown key in "
                          f"{schema.what}" + did_you_mean(key, known)
                          + f"; known keys: {', '.join(known) or '(none)'}")
            out[key] = self.value(spec or schema.values, value, path + (key,))
        for spec in schema.fields:
            if spec.name in out:
                continue
            if spec.required:
                kind = _describe(spec.type, spec.items, spec.length)
                needs = kind if isinstance(spec.type, (Table, Array)) else \
                    f"{spec.name} = {kind}" + (f" [{spec.unit}]" if spec.unit else "") + \
                    (f" ({spec.doc})" if spec.doc else "")
                self.fail(path, f"field '{field_path(path + (spec.name,))}' is missing: "
                          f"{schema.what} needs {needs}")
            if spec.default is not NO_DEFAULT:
                # a missing sub-table gets the defaults of its own fields
                out[spec.name] = self.value(spec, _copy(spec.default), path + (spec.name,)) \
                    if isinstance(spec.type, Table) else _copy(spec.default)
        return schema.make(**out) if schema.make else out

    def value(self, spec: Field, value, path: Key):
        name = f"field '{field_path(path)}'"
        unit = f" [{spec.unit}]" if spec.unit else ""
        kinds = spec.type if isinstance(spec.type, tuple) else (spec.type,)
        kind = next((k for k in kinds if _fits(k, value)), None)
        if kind is None:
            self.fail(path, f"{name} must be {_describe(spec.type, spec.items, spec.length)}"
                      f"{unit}, got {value!r}")
        if isinstance(kind, Table):
            return self.table(kind, value, path)
        if isinstance(kind, Array):
            return [self.table(kind.table, v, path + (i,)) for i, v in enumerate(value)]
        if kind is list:
            if spec.length is not None and len(value) != spec.length:
                self.fail(path, f"{name} must be {_describe(list, spec.items, spec.length)}"
                          f"{unit}, got {value!r}")
            if spec.items is not None:
                item = Field(spec.name, spec.items, min=spec.min, max=spec.max,
                             exclusive_min=spec.exclusive_min, finite=spec.finite,
                             choices=spec.choices, unit=spec.unit)
                bad = [v for v in value if not _fits(spec.items, v)]
                if bad:
                    self.fail(path, f"{name} must be {_describe(list, spec.items, spec.length)}"
                              f"{unit}, got {value!r}")
                value = [self.value(item, v, path + (i,)) for i, v in enumerate(value)]
        elif kind is float or kind is int:
            if kind is float and (math.isnan(value) if not spec.finite
                                  else not math.isfinite(value)):
                self.fail(path, f"{name} must be a{' finite' if spec.finite else ''} number"
                          f"{unit}, got {value!r}")
            if spec.min is not None and (value <= spec.min if spec.exclusive_min
                                         else value < spec.min):
                self.fail(path, f"{name} must be {'>' if spec.exclusive_min else '>='} "
                          f"{spec.min:g}{unit}, got {value!r}")
            if spec.max is not None and value > spec.max:
                self.fail(path, f"{name} must be <= {spec.max:g}{unit}, got {value!r}")
            value = float(value) if kind is float else value
        if spec.choices and kind is not list and value not in spec.choices:
            self.fail(path, f"{name} = {value!r} is not one of "
                      f"{', '.join(map(str, spec.choices))}"
                      + did_you_mean(str(value), map(str, spec.choices)))
        if spec.check is not None:
            problem = spec.check(value)
            if problem:
                self.fail(path, f"{name} {problem}")
        return value


def _copy(value):
    return list(value) if isinstance(value, list) else dict(value) if isinstance(value, dict) \
        else value


def parse(path: Path | str, error: type[Exception] = SchemaError) -> Document:
    """Read a TOML file with its key positions, unchecked (``values`` is ``raw``)."""
    path = Path(path)
    raw, text = read_text(path, error)
    return Document(path, text, raw, Positions(text), error, raw)


def check(doc: Document, schema: Table) -> Document:
    """Check ``doc.raw`` against ``schema``; sets and returns ``doc`` with ``values``."""
    doc.values = _Checker(doc).table(schema, doc.raw, ())
    return doc


def read(path: Path | str, schema: Table, *, error: type[Exception] = SchemaError) -> Document:
    """Read and check a TOML file against ``schema``: a :class:`Document` (values, positions).

    Every error is ``error("file:line: field 'a.b[2].c' ...: what to do")``.
    """
    return check(parse(path, error), schema)


def load(path: Path | str, schema: Table, *, error: type[Exception] = SchemaError) -> Any:
    """Read and check a TOML file: its checked values (a dict, or ``schema.make(**values)``)."""
    return read(path, schema, error=error).values


# ------------------------------------------------------------------------------ docs
def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace('"', '\\"') + '"'
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, list):
        return "[" + ", ".join(map(_toml, value)) + "]"
    return repr(value)


def _row(spec: Field, name: str, default: str) -> list[str]:
    kinds = spec.type if isinstance(spec.type, tuple) else (spec.type,)
    kind = _describe(spec.type, spec.items, spec.length)
    if spec.choices:
        kind += " (" + ", ".join(map(str, spec.choices)) + ")"
    bounds = []
    if spec.min is not None:
        bounds.append(f"{'>' if spec.exclusive_min else '>='} {spec.min:g}")
    if spec.max is not None:
        bounds.append(f"<= {spec.max:g}")
    if bounds:
        kind += ", " + " and ".join(bounds)
    rows = [f"| `{name}` | {kind} | {default} | {spec.unit} | {spec.doc} |"]
    for k in kinds:
        if isinstance(k, (Table, Array)):
            sub = k.table if isinstance(k, Array) else k
            rows += describe(sub, f"{name}[]." if isinstance(k, Array) else f"{name}.")
    return rows


def describe(schema: Table, prefix: str = "") -> list[str]:
    """Markdown table rows (``| key | type | default | unit | description |``) of a schema,
    nested tables and arrays of tables under their dotted names (``NAME``: a free key)."""
    rows = []
    for f in schema.fields:
        empty = f.default is NO_DEFAULT or isinstance(f.default, (dict, list)) and not f.default
        rows += _row(f, f"{prefix}{f.name}",
                     "required" if f.required else "" if empty else _toml(f.default))
    if schema.values is not None:
        rows += _row(schema.values, f"{prefix}NAME", "")
    return rows


def reference(kinds: Mapping[str, tuple[str, Table]]) -> str:
    """A Markdown page of the field tables ``{title: (what reads it, schema)}``, one section
    each (the page ``docs/toml-files.md`` is this of every reader's table)."""
    out = ["# TOML input files", "",
           "Generated by `toolkit.schema.reference()` from the readers' field tables (a test in "
           "`tests/test_schema.py` keeps this page equal to them; run that file with Python to "
           "regenerate it). Every error names the file, the line and the field "
           "(`obstacle[1].radius`); unknown keys are refused with a suggestion.", ""]
    for title, (reader, schema) in kinds.items():
        out += [f"## {title}", "", f"Read by `{reader}`.", "",
                "| key | type | default | unit | description |", "|---|---|---|---|---|",
                *describe(schema), ""]
    return "\n".join(out)


__all__ = ["SchemaError", "Positions", "Field", "Table", "Array", "Document", "NO_DEFAULT",
           "field_path", "read_text", "parse", "check", "read", "load", "describe", "reference"]
