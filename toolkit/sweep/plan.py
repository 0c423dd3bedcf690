"""From a sweep file to runs: compile each variant once, resolve keys, draw every run's values.

Each variant's diagram is built from its package (with the experiment), flattened and compiled
into a batch library once; a run is then only numbers: its start vector, parameter vector and
constant inputs. A key that is not a runtime value of the compiled step is refused here, named,
with the runtime values it could have meant.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from toolkit.batch import BatchLibrary, compile_batch
from toolkit.diagram import FlatDiagram
from toolkit.errors import SimulationError, ToolkitError
from toolkit.experiment import ExperimentProtocol
from toolkit.names import did_you_mean
from toolkit.result import SignalInfo
from toolkit.sweep.spec import PREFIXES, MetricSpec, SweepError, SweepSpec, random_draws
from toolkit.system import System, as_system

#: Keys that fix the compiled structure, with what to do instead.
STRUCTURAL = {"sample_time": "a [[variant]] with "
              "another experiment", "integrator": "a [[variant]]", "substeps": "a [[variant]]"}


@dataclass(frozen=True)
class Slice:
    """Where a key's values go: vector ``"x0"``, ``"p"`` or ``"u"``, elements ``a:b``."""

    vector: str
    a: int
    b: int

    @property
    def width(self) -> int:
        return self.b - self.a


@dataclass
class Target:
    """One variant, compiled: its flat diagram, batch library, recorded columns and run length."""

    variant: str
    diagram: str
    flat: FlatDiagram
    library: BatchLibrary
    n_steps: int
    t0: float
    columns: np.ndarray                      # signal columns the batch keeps
    record: dict[str, tuple[np.ndarray, SignalInfo]]   # name -> (columns of the kept array, info)
    metrics: tuple[tuple[MetricSpec, np.ndarray], ...]  # spec, columns of the kept array
    slices: dict[str, Slice] = field(default_factory=dict)
    fixed: dict[str, np.ndarray] = field(default_factory=dict)
    package_hook: bool = False   # record every signal for the package's metrics hook

    def vectors(self) -> dict[str, np.ndarray]:
        """The nominal x0, p, u with the variant's fixed values applied (copies)."""
        out = {"x0": self.flat.x0.copy(), "p": self.flat.p0.copy(), "u": self.flat.u0.copy()}
        for key, value in self.fixed.items():
            s = self.slices[key]
            out[s.vector][s.a:s.b] = value
        return out


def resolve_key(system: System, key: str, where: str) -> Slice:
    """The runtime slot ``key`` names in ``system`` (:func:`toolkit.system.as_system` of the
    flattened diagram): ``x0:`` a start value, ``u:`` an input, else a parameter."""
    prefix = next((p for p in PREFIXES if key.startswith(p)), "")
    name = key[len(prefix):]
    layout = {"x0:": system.states, "u:": system.inputs, "": system.parameters}[prefix].layout
    vector = {"x0:": "x0", "u:": "u", "": "p"}[prefix]
    what = PREFIXES.get(prefix, "parameter")
    if name in STRUCTURAL:
        raise SweepError(f"{where}: {key!r} is structural: it fixes the compiled step of diagram "
                         f"{system.name}, so it cannot vary between runs of one batch; use "
                         f"{STRUCTURAL[name]}")
    try:
        _, a, b = layout.locate(name)
    except SimulationError:
        names = layout.names()
        close = [n for n in names if n.endswith("." + name)]
        hint = f" (did you mean '{prefix}{close[0]}'?)" if close else did_you_mean(name, names)
        others = {"x0:": "start values (x0:)", "u:": "inputs (u:)", "": "parameters"}
        raise SweepError(
            f"{where}: {key!r} is not a runtime {what} of the compiled diagram "
            f"{system.name}{hint}; "
            "only runtime values can be swept (a value fixed when the diagram is built is "
            f"structural: make it a [[variant]]); its {others[prefix]}: "
            f"{', '.join(prefix + n for n in names) or '(none)'}") from None
    return Slice(vector, a, b)


def _metric_columns(flat: FlatDiagram, metric: MetricSpec, where: str) -> tuple[np.ndarray,
                                                                                 SignalInfo]:
    try:
        return flat.signal_columns(metric.signal)
    except ToolkitError as exc:
        raise SweepError(f"{where}: [metrics.{metric.name}] signal {metric.signal!r}: {exc}") \
            from None


def build_target(found, experiment: ExperimentProtocol | None, variant, spec: SweepSpec,
                 use_package_metrics: bool, diagram_name: str,
                 flats: dict | None = None) -> Target:
    """Build, flatten and compile ``variant`` (a :class:`Variant` or None for the default) for
    ``experiment`` (None: the diagram's default). ``flats`` (diagram name -> FlatDiagram) lets
    variants of one diagram share one flattening."""
    from toolkit.diagram import Diagram
    from toolkit.simulation import step_count

    package = found.package
    name = variant.diagram if variant is not None and variant.diagram else diagram_name
    flat = (flats or {}).get(name)
    if flat is None:
        diagram = found.runnable(experiment) if name == found.name else \
            package.diagram(name, experiment)
        flat = diagram.flatten() if isinstance(diagram, Diagram) else diagram
        if flats is not None:
            flats[name] = flat
    duration = spec.duration or (experiment.duration if experiment is not None else None)
    if duration is None:
        raise SweepError(f"{spec.path}: how long is a run? give duration = SECONDS in the sweep "
                         "file, or an experiment")
    n_steps = step_count(flat.sample_time, duration=duration, error=SweepError)
    wanted: dict[str, tuple[np.ndarray, SignalInfo]] = {}
    if use_package_metrics:
        for ref in flat.signals.names() + list(flat.outport_sources):
            wanted[ref] = flat.signal_columns(ref)
    for ref in spec.record:
        try:
            wanted[ref] = flat.signal_columns(ref)
        except ToolkitError as exc:
            raise SweepError(f"{spec.where('record')}: record {ref!r}: {exc}") from None
    metric_cols = []
    for m in spec.metrics:
        cols, info = _metric_columns(flat, m, spec.where(m.name, "metrics"))
        wanted.setdefault(m.signal, (cols, info))
        metric_cols.append((m, cols))
    union = np.unique(np.concatenate([c for c, _ in wanted.values()] or [np.zeros(0, int)]))
    position = {int(c): i for i, c in enumerate(union)}
    record = {n: (np.array([position[int(c)] for c in cols], dtype=np.intp), info)
              for n, (cols, info) in wanted.items()}
    metrics = tuple((m, np.array([position[int(c)] for c in cols], dtype=np.intp))
                    for m, cols in metric_cols)
    target = Target(variant.name if variant is not None else name, name, flat,
                    compile_batch(flat), n_steps, 0.0, union.astype(np.intp), record, metrics,
                    package_hook=use_package_metrics)
    system = as_system(flat, error=SweepError, purpose="sweep")
    for axis in spec.axes:
        target.slices[axis.key] = resolve_key(system, axis.key, spec.where(axis.key, axis.kind))
    if variant is not None:
        for key, value in variant.fixed.items():
            target.slices[key] = s = resolve_key(system, key, spec.where(key, "variant"))
            v = np.atleast_1d(np.asarray(value, dtype=float))
            if v.size != s.width:
                raise SweepError(f"{spec.where(key, 'variant')}: [[variant]] {variant.name!r}: "
                                 f"{key!r} is {s.width} wide, got {v.size} value(s)")
            target.fixed[key] = v
    return target


def random_count(spec: SweepSpec, runs: int | None) -> int:
    """Draws of the [random.*] axes per grid and list point (1 without random axes)."""
    if runs is not None and not spec.random_axes:
        raise SweepError(f"{spec.path}: --runs / runs = {runs} only applies to [random.*] axes, "
                         "and this sweep has none (its grid and lists fix the runs)")
    n_random = (runs or spec.runs or 0) if spec.random_axes else 1
    if n_random < 1:
        raise SweepError(f"{spec.where('random')}: [random.*] axes need runs = N in the file or "
                         "--runs N")
    return n_random


def design_count(spec: SweepSpec, runs: int | None) -> int:
    """How many design points :func:`design` draws (runs of each variant)."""
    lists = [a for a in spec.axes if a.kind == "list"]
    return math.prod(len(a.values) for a in spec.axes if a.kind == "grid") \
        * (len(lists[0].values) if lists else 1) * random_count(spec, runs)


#: Bytes a sweep holds per run besides its vectors: the run's id (a Python int in a list and
#: an array), and per table column a Python float in a dict of the table's rows.
RUN_BYTES = 48
CELL_BYTES = 150


def sweep_memory(n_design: int, widths: dict[str, int], targets: dict[str, Target],
                 n_metrics: int) -> int:
    """Bytes a sweep of ``n_design`` points for each of ``targets`` plans to hold at once: the
    draws (quantiles, values and a temporary of each, 8 bytes a component), every run's start,
    parameter and input vectors, its id, and its row of the table (the swept values, the fixed
    columns and ``n_metrics`` metrics) as Python objects. Measured: 100,000 runs of a
    two-state loop with one swept value and one metric (1.8 KiB a run estimated) took 2.0 KiB
    a run of peak resident memory above a 10-run sweep's."""
    width = sum(widths.values())
    total = n_design * len(targets)
    vectors = sum(8 * (t.flat.nx + t.flat.n_params + t.flat.nu) for t in targets.values())
    columns = 9 + width + n_metrics
    return 4 * 8 * n_design * width + n_design * vectors \
        + total * (RUN_BYTES + CELL_BYTES * columns)


def design(spec: SweepSpec, widths: dict[str, int], runs: int | None, seed: int
           ) -> tuple[int, dict[str, np.ndarray], dict[str, str]]:
    """The design points shared by every variant: ``(count, {key: count x width draws},
    {key: how the draw combines with the nominal})``. Grid axes combine in every way, list
    axes go together, random axes are drawn ``runs`` times for each of those points."""
    grid = [a for a in spec.axes if a.kind == "grid"]
    lists = [a for a in spec.axes if a.kind == "list"]
    randoms = spec.random_axes
    n_random = random_count(spec, runs)
    points: list[dict[str, np.ndarray]] = []
    list_len = len(lists[0].values) if lists else 1
    for combo in itertools.product(*[a.values for a in grid]):
        for i in range(list_len):
            point = {a.key: np.atleast_1d(np.asarray(v, dtype=float))
                     for a, v in zip(grid, combo)}
            point.update({a.key: np.atleast_1d(np.asarray(a.values[i], dtype=float))
                          for a in lists})
            points.append(point)
    for a in grid + lists:
        for p in points:
            if p[a.key].size != widths[a.key]:
                raise SweepError(f"{spec.where(a.key, a.kind)}: [{a.kind}] {a.key!r} is "
                                 f"{widths[a.key]} wide, got a value of {p[a.key].size}")
    for a in randoms:
        for k, v in a.bounds.items():
            size = np.atleast_1d(np.asarray(v)).size
            if size not in (1, widths[a.key]):
                raise SweepError(f"{spec.where(k, 'random')}: [random.\"{a.key}\"]: {k} has "
                                 f"{size} values for a key {widths[a.key]} wide")
    draws = random_draws(spec, widths, n_random, seed) if randoms else {}
    count = len(points) * n_random
    values = {a.key: np.zeros((count, widths[a.key])) for a in spec.axes}
    for i, point in enumerate(points):
        rows = slice(i * n_random, (i + 1) * n_random)
        for key, v in point.items():
            values[key][rows] = v
        for key, d in draws.items():
            values[key][rows] = d
    around = {a.key: a.around if a.kind == "random" else "value" for a in spec.axes}
    return count, values, around


def value_columns(key: str, width: int) -> list[str]:
    """Table column names of a swept key: the key, or ``key[i]`` per component."""
    return [key] if width == 1 else [f"{key}[{i}]" for i in range(width)]


def run_vectors(target: Target, values: dict[str, np.ndarray], around: dict[str, str],
                rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                           dict[str, np.ndarray]]:
    """x0, p, u matrices of the design ``rows`` for ``target``, and the values actually used
    per table column (after ``offset``/``scale`` around the nominal)."""
    base = target.vectors()
    mats = {v: np.tile(base[v], (rows.size, 1)) for v in ("x0", "p", "u")}
    used = {}
    for key, draws in values.items():
        s = target.slices[key]
        nominal = base[s.vector][s.a:s.b]
        d = draws[rows]
        v = {"value": d, "offset": nominal + d, "scale": nominal * (1.0 + d)}[around[key]]
        mats[s.vector][:, s.a:s.b] = v
        for i, col in enumerate(value_columns(key, s.width)):
            used[col] = v[:, i]
    return mats["x0"], mats["p"], mats["u"], used


__all__ = ["Target", "Slice", "resolve_key", "build_target", "design", "design_count",
           "random_count", "sweep_memory", "value_columns",
           "run_vectors", "STRUCTURAL"]
