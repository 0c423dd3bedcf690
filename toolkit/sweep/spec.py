"""Sweep files (TOML): which runtime values vary, how they are drawn, what is measured.

::

    description = "cart–pole: pole mass ±20 %, start tilt noise"
    duration = 5.0                # [s] of each run (default: the experiment's)
    runs = 200                    # draws of the [random.*] axes (--runs overrides)
    seed = 1                      # (--seed overrides)
    sampling = "random"           # or "latin_hypercube", for every [random.*] axis
    objective = "max_abs_theta"   # what --keep worst/best ranks by (smaller is better)
    package_metrics = true        # the package's metrics hook (default true, if it has one)
    record = ["plant.tip"]        # further signals a run keeps for the metrics (optional)
    batch_size = 16               # runs per batch (default: about 16 batches per worker)

    [grid]                        # every combination of these
    "plant.l" = [0.4, 0.5, 0.6]
    "plant.m_cart" = { start = 0.5, stop = 1.5, num = 3 }

    [list]                        # explicit runs: lists of equal length, taken together
    "state_feedback.k[0]" = [-1.0, -2.0]

    [random."plant.m_pole"]       # a draw per run: uniform (low, high), normal (mean, std),
    distribution = "uniform"      # truncated_normal (mean, std, low, high)
    low = -0.2
    high = 0.2
    around = "scale"              # value (the draw is the value, default), offset (nominal +
                                  # draw) or scale (nominal × (1 + draw))
    [random."x0:plant.x"]         # a vector: one number for every component, or a list
    distribution = "normal"
    mean = 0.0
    std = [0.0, 0.02, 0.0, 0.0]
    around = "offset"

    [[variant]]                   # the structure axis (diagrams, controllers) to compare
    name = "lqr"
    diagram = "balance"           # default: the command line's DIAGRAM
    set = { "state_feedback.k[0]" = -3.0 }   # fixed runtime values of this variant

    [metrics.peak_theta]          # a reduction of a named signal (component) ...
    reduce = "max_abs"            # max, min, max_abs, final, mean, rms, iae
    signal = "plant.state.theta"
    [metrics.effort]              # ... or a function of toolkit.metrics: f(result, **args)
    function = "control_effort"
    signal = "force_limit.y"

Keys name runtime values of the compiled step: a parameter ``block.param`` (or one component:
``block.param[i]``, ``block.param.label``), a start value ``x0:block.state`` or a constant
external input ``u:inport``. A package's metrics hook is added unless ``package_metrics =
false``. Every error names the file, the line and the key.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist

import numpy as np

from toolkit.errors import ToolkitError
from toolkit.names import did_you_mean
from toolkit.parameters import read_toml

_TOP = ("description", "duration", "runs", "seed", "sampling", "objective", "package_metrics",
        "record",
        "batch_size", "grid", "list", "random", "variant", "metrics")
SAMPLINGS = ("random", "latin_hypercube")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                 "truncated_normal": ("mean", "std", "low", "high")}
AROUND = ("value", "offset", "scale")
REDUCTIONS = ("max", "min", "max_abs", "final", "mean", "rms", "iae")
PREFIXES = {"x0:": "start value", "u:": "input"}


class SweepError(ToolkitError):
    """A sweep file, its options or its execution (scheduler, output folder) is at fault."""


def line_of(text: str, key: str, table: str | None = None) -> int | None:
    """1-based line of ``key`` (quoted or bare) in ``[table]``, of a header naming it, or None."""
    quoted = re.escape(key)
    current = None
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        header = re.match(r"^\[\[?\s*([^\]]+?)\s*\]\]?", s)
        if header:
            current = header.group(1)
            if re.search(rf"(^|\.)\"?{quoted}\"?$", current) and \
                    (table is None or current.startswith(table)):
                return i
            continue
        if (table is None or (current or "").startswith(table)) and \
                re.match(rf"^\"?{quoted}\"?\s*=", s):
            return i
    return None


@dataclass(frozen=True)
class Axis:
    """One swept key: how its values come (``grid``, ``list`` or ``random``)."""

    key: str
    kind: str
    values: tuple = ()                      # grid / list: one entry (number or list) per point
    distribution: str = ""
    bounds: dict = field(default_factory=dict)   # name -> number or list per component
    around: str = "value"
    line: int | None = None


@dataclass(frozen=True)
class Variant:
    """One point of the structure axis: a diagram and fixed runtime values."""

    name: str
    diagram: str | None
    fixed: dict
    line: int | None = None


@dataclass(frozen=True)
class MetricSpec:
    """A metric: ``reduce`` of a signal, or ``function`` of toolkit.metrics with ``args``."""

    name: str
    signal: str
    reduce: str = ""
    function: str = ""
    args: dict = field(default_factory=dict)
    line: int | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see the module doc)."""

    path: Path
    text: str
    description: str
    duration: float | None
    runs: int | None
    seed: int
    sampling: str
    objective: str | None
    package_metrics: bool
    record: tuple[str, ...]
    batch_size: int | None
    axes: tuple[Axis, ...]
    variants: tuple[Variant, ...]
    metrics: tuple[MetricSpec, ...]

    def where(self, key: str | None = None, table: str | None = None) -> str:
        """``file:line`` of ``key`` (in ``table``), or the file."""
        line = line_of(self.text, key, table) if key else None
        return f"{self.path}:{line}" if line else str(self.path)

    def digest(self) -> str:
        """sha256 of the file's text (a resumed sweep must be the same file)."""
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def random_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.kind == "random")


def _err(path: Path, text: str, key: str | None, table: str | None, message: str) -> SweepError:
    line = line_of(text, key, table) if key else None
    return SweepError(f"{path}:{line or '?'}: {message}")


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _numbers(v) -> bool:
    return _is_number(v) or (isinstance(v, list) and bool(v) and all(_is_number(x) for x in v))


def _grid_values(path, text, key, raw) -> tuple:
    if isinstance(raw, dict):
        unknown = set(raw) - {"start", "stop", "num"}
        if unknown or not all(k in raw for k in ("start", "stop", "num")):
            raise _err(path, text, key, "grid", f"[grid] {key!r}: give a list of values or "
                       "{ start = ..., stop = ..., num = ... }")
        num = raw["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise _err(path, text, key, "grid", f"[grid] {key!r}: num = {num!r} gives a grid of "
                       "zero points; give num >= 1")
        if not (_is_number(raw["start"]) and _is_number(raw["stop"])):
            raise _err(path, text, key, "grid", f"[grid] {key!r}: start and stop must be finite "
                       "numbers")
        return tuple(float(v) for v in np.linspace(raw["start"], raw["stop"], num))
    if not isinstance(raw, list) or not raw:
        raise _err(path, text, key, "grid", f"[grid] {key!r} = {raw!r} is a grid of zero points; "
                   "give a non-empty list of values")
    for v in raw:
        if not _numbers(v):
            raise _err(path, text, key, "grid", f"[grid] {key!r}: {v!r} is not a finite number "
                       "(or a list of them, for a vector)")
    return tuple(raw)


def _random_axis(path, text, key, raw) -> Axis:
    table = f'random."{key}"' if f'random."{key}"' in text else f"random.{key}"

    def at(k: str) -> str:
        return f"{path}:{line_of(text, k, table) or line_of(text, key, 'random') or '?'}"

    if not isinstance(raw, dict):
        raise _err(path, text, key, "random", f"[random] {key!r} must be a table "
                   f"[random.\"{key}\"] with distribution = ...")
    dist = raw.get("distribution")
    if dist not in DISTRIBUTIONS:
        raise SweepError(f"{at('distribution')}: [random.\"{key}\"]: distribution "
                         f"{dist!r} is not one of {', '.join(DISTRIBUTIONS)}"
                         + did_you_mean(str(dist), DISTRIBUTIONS))
    needed = DISTRIBUTIONS[dist]
    allowed = set(needed) | {"distribution", "around"}
    for k in raw:
        if k not in allowed:
            raise SweepError(f"{at(k)}: [random.\"{key}\"]: unknown key {k!r} for a "
                             f"{dist} distribution; it takes {', '.join(needed)} and around"
                             + did_you_mean(k, allowed))
    bounds = {}
    for k in needed:
        if k not in raw:
            raise SweepError(f"{at('distribution')}: [random.\"{key}\"]: a {dist} "
                             f"distribution needs {', '.join(needed)}; {k} is missing")
        if not _numbers(raw[k]):
            raise SweepError(f"{at(k)}: [random.\"{key}\"]: {k} = {raw[k]!r} must be "
                             "a finite number or a list of them (one per component)")
        bounds[k] = raw[k]
    arrays = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in bounds.items()}
    sizes = {a.size for a in arrays.values()} - {1}
    if len(sizes) > 1:
        raise SweepError(f"{at(needed[0])}: [random.\"{key}\"]: the lists of "
                         f"{', '.join(needed)} have different lengths")
    if "std" in arrays and np.any(arrays["std"] < 0):
        raise SweepError(f"{at('std')}: [random.\"{key}\"]: std must not be negative, "
                         f"got {bounds['std']}")
    if "low" in arrays and np.any(np.broadcast_arrays(arrays["low"], arrays["high"])[0]
                                  >= np.broadcast_arrays(arrays["low"], arrays["high"])[1]):
        raise SweepError(f"{at('low')}: [random.\"{key}\"]: low {bounds['low']} must "
                         f"be below high {bounds['high']}")
    if dist == "truncated_normal":
        lo, hi = np.broadcast_arrays(arrays["low"], arrays["high"])
        mean = np.broadcast_to(arrays["mean"], lo.shape)
        std = np.broadcast_to(arrays["std"], lo.shape)
        if np.any(std == 0) and np.any((mean < lo) | (mean > hi)):
            raise SweepError(f"{at('mean')}: [random.\"{key}\"]: with std 0 the mean "
                             "must lie within low and high")
        # a window beyond ~37 std holds no double-precision probability mass
        z = np.minimum(np.abs((lo - mean) / np.where(std > 0, std, 1)),
                       np.abs((hi - mean) / np.where(std > 0, std, 1)))
        if np.any((z > 37) & ((mean < lo) | (mean > hi))):
            raise SweepError(f"{at('low')}: [random.\"{key}\"]: the window low..high "
                             "lies too far from the mean for the truncated normal (over 37 std)")
    around = raw.get("around", "value")
    if around not in AROUND:
        raise SweepError(f"{at('around')}: [random.\"{key}\"]: around = {around!r} is "
                         f"not one of {', '.join(AROUND)}" + did_you_mean(str(around), AROUND))
    return Axis(key, "random", (), dist, bounds, around, line_of(text, key, "random"))


def _metric(path, text, name, raw) -> MetricSpec:
    table = f"metrics.{name}"
    if not isinstance(raw, dict):
        raise _err(path, text, name, "metrics", f"[metrics] {name!r} must be a table "
                   f"[metrics.{name}] with signal = ... and reduce = ... or function = ...")
    signal = raw.get("signal")
    if not isinstance(signal, str):
        raise _err(path, text, name, "metrics", f"[metrics.{name}]: give signal = \"block.port\" "
                   "(a signal or one component)")
    reduce, function = raw.get("reduce", ""), raw.get("function", "")
    if bool(reduce) == bool(function):
        raise _err(path, text, name, "metrics", f"[metrics.{name}]: give exactly one of reduce = "
                   f"({', '.join(REDUCTIONS)}) or function = (a function of toolkit.metrics)")
    if reduce and reduce not in REDUCTIONS:
        raise _err(path, text, "reduce", table, f"[metrics.{name}]: reduce = {reduce!r} is not "
                   f"one of {', '.join(REDUCTIONS)}" + did_you_mean(str(reduce), REDUCTIONS))
    if function:
        from toolkit import metrics as library

        if not callable(getattr(library, str(function), None)) or str(function).startswith("_"):
            public = [n for n in dir(library) if not n.startswith("_")
                      and callable(getattr(library, n))]
            raise _err(path, text, "function", table, f"[metrics.{name}]: toolkit.metrics has no "
                       f"function {function!r}" + did_you_mean(str(function), public))
    args = {k: v for k, v in raw.items() if k not in ("signal", "reduce", "function")}
    if reduce and args:
        bad = sorted(args)[0]
        raise _err(path, text, bad, table, f"[metrics.{name}]: unknown key {bad!r}; a reduction "
                   "takes signal and reduce")
    return MetricSpec(name, signal, reduce, function, args, line_of(text, name, "metrics"))


def load_sweep(path: Path | str) -> SweepSpec:
    """Read and check a sweep file (names are checked against the diagram when it runs)."""
    path = Path(path)
    data, text = read_toml(path, SweepError)
    for key in data:
        if key not in _TOP:
            raise _err(path, text, key, None, f"unknown key {key!r} in a sweep file"
                       + did_you_mean(key, _TOP) + f"; known keys: {', '.join(_TOP)}")
    duration = data.get("duration")
    if duration is not None and (not _is_number(duration) or duration <= 0):
        raise _err(path, text, "duration", None, f"duration must be a positive number of "
                   f"seconds, got {duration!r}")
    runs = data.get("runs")
    if runs is not None and (isinstance(runs, bool) or not isinstance(runs, int) or runs < 1):
        raise _err(path, text, "runs", None, f"runs must be a positive whole number, got {runs!r}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(path, text, "seed", None, f"seed must be a whole number >= 0, got {seed!r}")
    sampling = data.get("sampling", "random")
    if sampling not in SAMPLINGS:
        raise _err(path, text, "sampling", None, f"sampling = {sampling!r} is not one of "
                   f"{', '.join(SAMPLINGS)}" + did_you_mean(str(sampling), SAMPLINGS))
    batch = data.get("batch_size")
    if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int) or batch < 1):
        raise _err(path, text, "batch_size", None, f"batch_size must be a positive whole number, "
                   f"got {batch!r}")
    record = data.get("record", [])
    if not isinstance(record, list) or not all(isinstance(r, str) for r in record):
        raise _err(path, text, "record", None, "record must be a list of signal names")
    axes: list[Axis] = []
    for table in ("grid", "list", "random"):
        raw = data.get(table, {})
        if not isinstance(raw, dict):
            raise _err(path, text, table, None, f"{table!r} must be a table [{table}]")
        for key, value in raw.items():
            if any(a.key == key for a in axes):
                raise _err(path, text, key, table, f"[{table}] {key!r} is swept twice")
            if table == "grid":
                axes.append(Axis(key, "grid", _grid_values(path, text, key, value),
                                 line=line_of(text, key, "grid")))
            elif table == "list":
                if not isinstance(value, list) or not value or not all(_numbers(v) for v in value):
                    raise _err(path, text, key, "list", f"[list] {key!r}: give a non-empty list "
                               "of finite numbers (or of lists, for a vector)")
                axes.append(Axis(key, "list", tuple(value), line=line_of(text, key, "list")))
            else:
                axes.append(_random_axis(path, text, key, value))
    lists = [a for a in axes if a.kind == "list"]
    if len({len(a.values) for a in lists}) > 1:
        counts = ", ".join(f"{a.key} has {len(a.values)}" for a in lists)
        raise _err(path, text, lists[1].key, "list", "[list]: every list must have the same "
                   f"length (one entry per run): {counts}")
    variants = []
    for i, raw in enumerate(data.get("variant", [])):
        if not isinstance(raw, dict) or not isinstance(raw.get("name"), str):
            raise _err(path, text, "variant", None, f"[[variant]] number {i + 1} needs a name")
        unknown = set(raw) - {"name", "diagram", "set"}
        if unknown:
            bad = sorted(unknown)[0]
            raise _err(path, text, bad, "variant", f"[[variant]] {raw['name']!r}: unknown key "
                       f"{bad!r}; use name, diagram and set")
        fixed = raw.get("set", {})
        if not isinstance(fixed, dict) or not all(_numbers(v) for v in fixed.values()):
            raise _err(path, text, "set", "variant", f"[[variant]] {raw['name']!r}: set must map "
                       "keys to numbers (or lists, for a vector)")
        if any(v.name == raw["name"] for v in variants):
            raise _err(path, text, "name", "variant", f"[[variant]] name {raw['name']!r} is used "
                       "twice")
        variants.append(Variant(raw["name"], raw.get("diagram"), dict(fixed),
                                line_of(text, "name", "variant")))
    metrics_raw = data.get("metrics", {})
    if not isinstance(metrics_raw, dict):
        raise _err(path, text, "metrics", None, "metrics must be tables [metrics.NAME]")
    metrics = tuple(_metric(path, text, n, v) for n, v in metrics_raw.items())
    package_metrics = data.get("package_metrics", True)
    if not isinstance(package_metrics, bool):
        raise _err(path, text, "package_metrics", None, "package_metrics must be true or false")
    objective = data.get("objective")
    if objective is not None and not isinstance(objective, str):
        raise _err(path, text, "objective", None, "objective must be a metric name")
    return SweepSpec(path, text, str(data.get("description", "")),
                     None if duration is None else float(duration), runs, seed, sampling,
                     objective, package_metrics, tuple(record), batch, tuple(axes),
                     tuple(variants), metrics)


# ------------------------------------------------------------------------------ --keep
_KEEP = re.compile(r"^(worst|best):(\d+)$|^failed$|^run:(\d+)$")
_FILTER = re.compile(r"^([^<>]+?)\s*([<>])\s*([-+0-9.eE]+)$")
#: Columns of every sweep table besides the swept values and the metrics.
FIXED_COLUMNS = ("run", "variant", "seed", "status", "fail_step", "fail_time", "fail_signal",
                 "message", "wall_time")


def keep_spec(text: str) -> list[tuple]:
    """``worst:5,best:5,failed,run:17,x_peak>0.2`` as ``[("worst", 5), ("best", 5),
    ("failed", 0), ("run", 17), ("filter", "x_peak", ">", 0.2)]``."""
    items: list[tuple] = []
    for part in (p.strip() for p in text.split(",")):
        m = _KEEP.match(part)
        f = _FILTER.match(part)
        if f and not m:
            try:
                items.append(("filter", f.group(1), f.group(2), float(f.group(3))))
                continue
            except ValueError:
                pass
        if not m:
            raise SweepError(f"--keep {text}: {part!r} is not worst:N, best:N, failed, run:I or "
                             "METRIC>VALUE / METRIC<VALUE")
        if part == "failed":
            items.append(("failed", 0))
        elif m.group(3):
            items.append(("run", int(m.group(3))))
        else:
            items.append((m.group(1), int(m.group(2))))
    return items


def named_columns(spec: SweepSpec, keep: list[tuple], hook: bool = False
                  ) -> list[tuple[str, str]]:
    """``(name, where)`` of every table column the sweep file's objective and ``keep`` name
    (``where`` says who names it, for messages). A ``worst``/``best`` without an objective is
    refused: it would have nothing to rank by. ``hook``: the package's metrics hook adds
    metrics."""
    named = []
    if spec.objective is not None:
        named.append((spec.objective, f"{spec.where('objective')}: objective"))
    for kind, n, *rest in keep:
        if kind in ("worst", "best") and spec.objective is None:
            raise SweepError(f"--keep {kind}:{n} ranks the runs by the sweep file's objective, "
                             f"and {spec.path} sets none; add objective = \"METRIC\" (one of "
                             f"its metrics: {', '.join(m.name for m in spec.metrics) or 'none'}"
                             + (", or of the package's metrics hook" if hook else "")
                             + ") or keep by failed, run:I or METRIC>VALUE")
        if kind == "filter":
            named.append((n, f"--keep {n}{rest[0]}{rest[1]:g}"))
    return named


def check_columns(named: list[tuple[str, str]], columns: list[str]) -> None:
    """Raise for the first of ``named`` (see :func:`named_columns`) not among ``columns``."""
    metrics = [c for c in columns if c not in FIXED_COLUMNS]
    for name, where in named:
        if name not in columns:
            raise SweepError(f"{where}: {name!r} is not a column of the sweep's table"
                             + did_you_mean(name, columns)
                             + f"; its metrics and swept values: {', '.join(metrics) or 'none'}")


# ------------------------------------------------------------------------------------ drawing
def _unit_draws(rng: np.random.Generator, n: int, width: int, sampling: str) -> np.ndarray:
    """``n x width`` numbers in (0, 1): independent, or a Latin hypercube (one per stratum)."""
    if sampling == "latin_hypercube":
        strata = np.column_stack([rng.permutation(n) for _ in range(width)]) if width else \
            np.zeros((n, 0))
        return (strata + rng.uniform(size=(n, width))) / n
    return rng.uniform(size=(n, width))


_NORMAL = NormalDist()
_inv_cdf = np.vectorize(lambda q: _NORMAL.inv_cdf(min(max(q, 1e-300), 1 - 1e-16)))
_cdf = np.vectorize(_NORMAL.cdf)


def draw(axis: Axis, q: np.ndarray) -> np.ndarray:
    """The axis's distribution at the quantiles ``q`` (``n x width``)."""
    b = {k: np.asarray(v, dtype=float) for k, v in axis.bounds.items()}
    if axis.distribution == "uniform":
        return b["low"] + (b["high"] - b["low"]) * q
    if axis.distribution == "normal":
        return b["mean"] + b["std"] * _inv_cdf(q)
    std = np.where(b["std"] > 0, b["std"], 1.0)
    lo, hi = _cdf((b["low"] - b["mean"]) / std), _cdf((b["high"] - b["mean"]) / std)
    z = b["mean"] + std * _inv_cdf(lo + (hi - lo) * q)
    return np.clip(np.where(b["std"] > 0, z, b["mean"]), b["low"], b["high"])


def random_draws(spec: SweepSpec, widths: dict[str, int], runs: int, seed: int
                 ) -> dict[str, np.ndarray]:
    """``{key: runs x width}`` draws of every random axis (quantiles drawn in file order)."""
    rng = np.random.default_rng(seed)
    axes = spec.random_axes
    total = sum(widths[a.key] for a in axes)
    q = _unit_draws(rng, runs, total, spec.sampling)
    out, col = {}, 0
    for a in axes:
        w = widths[a.key]
        out[a.key] = draw(a, q[:, col:col + w])
        col += w
    return out


__all__ = ["SweepError", "SweepSpec", "keep_spec", "named_columns", "check_columns",
           "FIXED_COLUMNS", "Axis", "Variant", "MetricSpec", "load_sweep", "draw",
           "random_draws", "line_of", "SAMPLINGS", "DISTRIBUTIONS", "REDUCTIONS", "AROUND"]
