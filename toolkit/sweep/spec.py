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
false``. Every error names the file, the line and the key (the fields: :data:`SWEEP_FILE`).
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
from toolkit.schema import Array, Document, Field, Positions, Table, read

SAMPLINGS = ("random", "latin_hypercube")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                 "truncated_normal": ("mean", "std", "low", "high")}
AROUND = ("value", "offset", "scale")
REDUCTIONS = ("max", "min", "max_abs", "final", "mean", "rms", "iae")
PREFIXES = {"x0:": "start value", "u:": "input"}


class SweepError(ToolkitError):
    """A sweep file, its options or its execution (scheduler, output folder) is at fault."""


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
        """``file:line`` of ``key``: the top-level key, or the first ``key`` at any depth
        under the table ``table`` (``grid``, ``random``, ``variant``, ``metrics``, ...), or the
        file."""
        line = None
        if key:
            lines = Positions(self.text).lines
            line = lines.get((key,)) if table is None else None
            line = line or next((n for path, n in lines.items() if path[-1] == key
                                 and (table is None or path[0] == table)), None)
        return f"{self.path}:{line}" if line else str(self.path)

    def digest(self) -> str:
        """sha256 of the file's text (a resumed sweep must be the same file)."""
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def random_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.kind == "random")


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _numbers(v) -> bool:
    return _is_number(v) or (isinstance(v, list) and bool(v) and all(_is_number(x) for x in v))


def _bound(name: str) -> Field:
    return Field(name, (float, list), items=float, doc="a number, or one per component")


def _zero_points(num: int) -> str | None:
    return f"= {num} gives a grid of zero points; give num >= 1" if num < 1 else None


#: The field tables of a sweep file (the rules across fields are in :func:`load_sweep`).
GRID_RANGE = Table("a grid range", (
    Field("start", float, required=True), Field("stop", float, required=True),
    Field("num", int, required=True, check=_zero_points, doc="points, start and stop included"),
))
RANDOM_AXIS = Table('[random."KEY"]', (
    Field("distribution", str, required=True, choices=tuple(DISTRIBUTIONS),
          doc="uniform (low, high), normal (mean, std), truncated_normal (mean, std, low, high)"),
    *(_bound(name) for name in ("mean", "std", "low", "high")),
    Field("around", str, default="value", choices=AROUND,
          doc="value (the draw), offset (nominal + draw) or scale (nominal x (1 + draw))"),
))
METRIC = Table("[metrics.NAME]", (
    Field("signal", str, required=True, doc="a signal or one component, block.port"),
    Field("reduce", str, choices=REDUCTIONS),
    Field("function", str, doc="a function of toolkit.metrics, f(result, **args)"),
), values=Field("", object, doc="an argument of the function"))
VARIANT = Table("[[variant]]", (
    Field("name", str, required=True),
    Field("diagram", str, doc="default: the command line's DIAGRAM"),
    Field("set", Table("a table of fixed values", values=Field("", (float, list))), default={},
          doc="fixed runtime values of this variant"),
))
SWEEP_FILE = Table("a sweep file", (
    Field("description", str, default=""),
    Field("duration", float, min=0.0, exclusive_min=True, unit="s",
          doc="of each run (default: the experiment's)"),
    Field("runs", int, min=1, doc="draws of the [random.*] axes (--runs overrides)"),
    Field("seed", int, default=0, min=0, doc="--seed overrides"),
    Field("sampling", str, default="random", choices=SAMPLINGS),
    Field("objective", str, doc="the metric --keep worst/best ranks by (smaller is better)"),
    Field("package_metrics", bool, default=True, doc="the package's metrics hook"),
    Field("record", list, items=str, default=[], doc="further signals a run keeps"),
    Field("batch_size", int, min=1, doc="runs per batch"),
    Field("grid", Table("[grid]", values=Field("", (list, GRID_RANGE))), default={},
          doc="every combination of these"),
    Field("list", Table("[list]", values=Field("", list)), default={},
          doc="explicit runs: lists of equal length, taken together"),
    Field("random", Table("[random]", values=Field("", RANDOM_AXIS)), default={},
          doc="a draw per run"),
    Field("variant", Array(VARIANT), default=[], doc="the structure axis"),
    Field("metrics", Table("[metrics]", values=Field("", METRIC)), default={}),
))


def _grid_values(doc: Document, key: str, raw) -> tuple:
    at = ("grid", key)
    if isinstance(raw, dict):
        return tuple(float(v) for v in np.linspace(raw["start"], raw["stop"], raw["num"]))
    if not raw:
        raise doc.error(at, f"[grid] {key!r} = {raw!r} is a grid of zero points; give a "
                        "non-empty list of values")
    for v in raw:
        if not _numbers(v):
            raise doc.error(at, f"[grid] {key!r}: {v!r} is not a finite number (or a list of "
                            "them, for a vector)")
    return tuple(raw)


def _random_axis(doc: Document, key: str, raw: dict) -> Axis:
    def err(k: str, message: str) -> SweepError:
        return doc.error(("random", key, k), f"[random.\"{key}\"]: {message}")

    dist = raw["distribution"]
    needed = DISTRIBUTIONS[dist]
    for k in doc.raw["random"][key]:
        if k not in needed and k not in ("distribution", "around"):
            raise err(k, f"unknown key {k!r} for a {dist} distribution; it takes "
                      f"{', '.join(needed)} and around")
    bounds = {}
    for k in needed:
        if k not in raw:
            raise err("distribution", f"a {dist} distribution needs {', '.join(needed)}; {k} is "
                      "missing")
        if not _numbers(raw[k]):
            raise err(k, f"{k} = {raw[k]!r} must be a finite number or a list of them (one per "
                      "component)")
        bounds[k] = raw[k]
    arrays = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in bounds.items()}
    sizes = {a.size for a in arrays.values()} - {1}
    if len(sizes) > 1:
        raise err(needed[0], f"the lists of {', '.join(needed)} have different lengths")
    if "std" in arrays and np.any(arrays["std"] < 0):
        raise err("std", f"std must not be negative, got {bounds['std']}")
    if "low" in arrays and np.any(np.broadcast_arrays(arrays["low"], arrays["high"])[0]
                                  >= np.broadcast_arrays(arrays["low"], arrays["high"])[1]):
        raise err("low", f"low {bounds['low']} must be below high {bounds['high']}")
    if dist == "truncated_normal":
        lo, hi = np.broadcast_arrays(arrays["low"], arrays["high"])
        mean = np.broadcast_to(arrays["mean"], lo.shape)
        std = np.broadcast_to(arrays["std"], lo.shape)
        if np.any(std == 0) and np.any((mean < lo) | (mean > hi)):
            raise err("mean", "with std 0 the mean must lie within low and high")
        # a window beyond ~37 std holds no double-precision probability mass
        z = np.minimum(np.abs((lo - mean) / np.where(std > 0, std, 1)),
                       np.abs((hi - mean) / np.where(std > 0, std, 1)))
        if np.any((z > 37) & ((mean < lo) | (mean > hi))):
            raise err("low", "the window low..high lies too far from the mean for the "
                      "truncated normal (over 37 std)")
    return Axis(key, "random", (), dist, bounds, raw["around"], doc.line("random", key))


def _metric(doc: Document, name: str, raw: dict) -> MetricSpec:
    at = ("metrics", name)
    reduce, function = raw.get("reduce", ""), raw.get("function", "")
    if bool(reduce) == bool(function):
        raise doc.error(at, f"[metrics.{name}]: give exactly one of reduce = "
                        f"({', '.join(REDUCTIONS)}) or function = (a function of toolkit.metrics)")
    if function:
        from toolkit import metrics as library

        if not callable(getattr(library, function, None)) or function.startswith("_"):
            public = [n for n in dir(library) if not n.startswith("_")
                      and callable(getattr(library, n))]
            raise doc.error(at + ("function",), f"[metrics.{name}]: toolkit.metrics has no "
                            f"function {function!r}" + did_you_mean(function, public))
    args = {k: v for k, v in raw.items() if k not in ("signal", "reduce", "function")}
    if reduce and args:
        bad = sorted(args)[0]
        raise doc.error(at + (bad,), f"[metrics.{name}]: unknown key {bad!r}; a reduction takes "
                        "signal and reduce")
    return MetricSpec(name, raw["signal"], reduce, function, args, doc.line(*at))


def load_sweep(path: Path | str) -> SweepSpec:
    """Read and check a sweep file (fields: :data:`SWEEP_FILE`; names are checked against the
    diagram when it runs)."""
    path = Path(path)
    doc = read(path, SWEEP_FILE, error=SweepError)
    data = doc.values
    axes: list[Axis] = []
    for table in ("grid", "list", "random"):
        for key, value in data[table].items():
            if any(a.key == key for a in axes):
                raise doc.error((table, key), f"[{table}] {key!r} is swept twice")
            if table == "grid":
                axes.append(Axis(key, "grid", _grid_values(doc, key, value),
                                 line=doc.line("grid", key)))
            elif table == "list":
                if not value or not all(_numbers(v) for v in value):
                    raise doc.error((table, key), f"[list] {key!r}: give a non-empty list of "
                                    "finite numbers (or of lists, for a vector)")
                axes.append(Axis(key, "list", tuple(value), line=doc.line("list", key)))
            else:
                axes.append(_random_axis(doc, key, value))
    lists = [a for a in axes if a.kind == "list"]
    if len({len(a.values) for a in lists}) > 1:
        counts = ", ".join(f"{a.key} has {len(a.values)}" for a in lists)
        raise doc.error(("list", lists[1].key), "[list]: every list must have the same length "
                        f"(one entry per run): {counts}")
    variants = []
    for i, raw in enumerate(data["variant"]):
        if not all(_numbers(v) for v in raw["set"].values()):
            raise doc.error(("variant", i, "set"), f"[[variant]] {raw['name']!r}: set must map "
                            "keys to numbers (or lists, for a vector)")
        if any(v.name == raw["name"] for v in variants):
            raise doc.error(("variant", i, "name"), f"[[variant]] name {raw['name']!r} is used "
                            "twice")
        variants.append(Variant(raw["name"], raw.get("diagram"), dict(raw["set"]),
                                doc.line("variant", i, "name")))
    metrics = tuple(_metric(doc, n, v) for n, v in data["metrics"].items())
    return SweepSpec(path, doc.text, data["description"], data.get("duration"), data.get("runs"),
                     data["seed"], data["sampling"], data.get("objective"),
                     data["package_metrics"], tuple(data["record"]), data.get("batch_size"),
                     tuple(axes), tuple(variants), metrics)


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
           "random_draws", "SWEEP_FILE", "SAMPLINGS", "DISTRIBUTIONS", "REDUCTIONS", "AROUND"]
