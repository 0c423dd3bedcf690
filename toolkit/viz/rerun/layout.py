"""What a recording draws: time-series panels, an optional 2-D map, switch events; the default.

A :class:`RerunLayout` names signals only; it never calls rerun. A model package states its
own layout (panels like its paper's figures, a map drawn from its run metadata with the
shapes below); any other result gets :func:`default_layout`: one panel per block and unit,
one series per signal component (named and united from its :class:`SignalInfo`), and events
wherever a discrete-valued signal (a Switch's selector, a mode flag) changes its value.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from toolkit.errors import RerunError
from toolkit.result import SimResult

#: RGB colour; ``None`` where a shape allows it means "the run's own colour".
Colour = tuple[int, int, int]


@dataclass(frozen=True)
class Series:
    """One plotted line: ``signal.component`` (minus ``minus.component`` when given).

    ``component=None`` plots every component of the signal (e.g. one clearance per obstacle).
    A ``reference`` series is drawn thin and grey, so the runs' own lines stand out.
    """

    label: str
    signal: str
    component: str | None = None
    minus: str | None = None
    reference: bool = False


@dataclass(frozen=True)
class Panel:
    """One time-series view: its entity path under ``/signals``, title, series and tab group."""

    path: str
    title: str
    series: tuple[Series, ...]
    group: str


# ------------------------------------------------------------------------------- map shapes
# Static drawings, in map coordinates (a scene) or in the body frame (a body) [m].


@dataclass(frozen=True)
class MapPoints:
    """Points or discs: ``positions`` ((x, y), ...), ``radii`` (one, or one per point) [m].

    ``reach`` is how far each point extends for the map's bounds [m] (None: its radius; 0 for
    a marker whose size should not widen the view).
    """

    name: str
    positions: tuple[tuple[float, float], ...]
    radii: float | tuple[float, ...]
    colour: Colour | None = None
    labels: tuple[str, ...] | None = None
    show_labels: bool | None = None
    draw_order: float | None = None
    reach: float | None = None


@dataclass(frozen=True)
class MapStrips:
    """Polylines: ``strips`` (((x, y), ...), ...), drawn ``radius`` [m] thick."""

    name: str
    strips: tuple[tuple[tuple[float, float], ...], ...]
    colour: Colour | None = None
    radius: float = 0.003
    draw_order: float | None = None


@dataclass(frozen=True)
class MapBoxes:
    """Axis-aligned boxes: ``centres`` and ``half_sizes`` ((x, y), ...) [m]."""

    name: str
    centres: tuple[tuple[float, float], ...]
    half_sizes: tuple[tuple[float, float], ...]
    colour: Colour | None = None
    radius: float = 0.004


@dataclass(frozen=True)
class MapArrows:
    """Arrows from ``origins`` along ``vectors`` ((x, y), ...) [m]."""

    name: str
    origins: tuple[tuple[float, float], ...]
    vectors: tuple[tuple[float, float], ...]
    colour: Colour | None = None
    radius: float = 0.006


MapShape = MapPoints | MapStrips | MapBoxes | MapArrows


@dataclass(frozen=True)
class Body:
    """How a moving body is drawn in its own frame; ``reach`` [m] bounds it from its origin.

    ``warning`` (if any) goes to the run's event log, e.g. that the run's metadata lacks the
    body's dimensions and only a placeholder is drawn.
    """

    shapes: tuple[MapShape, ...]
    reach: float = 0.0
    warning: str | None = None


@dataclass(frozen=True)
class MapLayout:
    """A 2-D map (x right, y up) beside the time series; every signal name is optional.

    * ``pose``: a signal whose ``pose_components`` (x [m], y [m], heading [rad]) place the
      body drawn by ``body(result, label) -> Body``, logged under ``<run>/<body_entity>``;
    * ``point``: a signal whose x, y components are a point with its travelled trail;
      ``reference`` another point (its set-point); ``arrow`` a vector drawn from ``point`` at
      ``arrow_scale`` metres per signal unit;
    * ``scene(result, label) -> tuple[MapShape, ...]``: static drawings from the run's
      metadata (checked there: a bad field raises RerunError naming it).
    """

    pose: str | None = None
    pose_components: tuple[str, str, str] = ("x", "y", "phi")
    body: Callable[[SimResult, str], Body] | None = None
    point: str | None = None
    reference: str | None = None
    arrow: str | None = None
    arrow_scale: float = 1.0
    scene: Callable[[SimResult, str], tuple[MapShape, ...]] | None = None
    body_entity: str = "body"
    point_entity: str = "point"
    trail_entity: str = "trail"
    reference_entity: str = "reference"
    arrow_entity: str = "arrow"
    title: str = "Map (x right, y up) [m]"

    def signals(self) -> set[str]:
        """The signal names the map draws."""
        return {s for s in (self.pose, self.point, self.reference, self.arrow) if s}


#: At most this many distinct values make an integer-valued signal discrete (a switch).
MAX_DISCRETE_VALUES = 8


@dataclass(frozen=True)
class RerunLayout:
    """Which signals and metadata a recording draws, and how.

    ``panels`` are the time-series views (in tab ``group``s); ``map`` an optional 2-D map;
    ``switches`` the signals whose changes go to the event log (``None``: every signal whose
    finite values are integers taking at most :data:`MAX_DISCRETE_VALUES` values, found as the
    run goes), with ``switch_meaning`` ((value, meaning), ...) written beside a switch;
    ``warnings_key`` a metadata list of warnings (strings, or {"time": s, "text": str}) copied
    to the event log; ``name_key`` the metadata entry naming the recording (a string, or a
    table with a ``name``; None: the recording is named by its file); ``label_key`` the
    metadata entry naming a run logged without a label (None: ``run``). The package declares
    its runs' keys here; the toolkit reads no key of its own choosing. A signal a result lacks
    is simply not drawn.
    """

    panels: tuple[Panel, ...] = ()
    map: MapLayout | None = None
    switches: tuple[str, ...] | None = None
    switch_meaning: tuple[tuple[float, str], ...] = ()
    warnings_key: str = "warnings"
    name_key: str | None = None
    label_key: str | None = None

    @property
    def groups(self) -> tuple[str, ...]:
        """Tab groups of the time-series panels, in order of first appearance."""
        return tuple(dict.fromkeys(p.group for p in self.panels))

    def drawn_signals(self) -> set[str]:
        """Every signal name the layout draws."""
        names = set(self.map.signals()) if self.map else set()
        names |= set(self.switches or ())
        for panel in self.panels:
            for s in panel.series:
                names.add(s.signal)
                if s.minus:
                    names.add(s.minus)
        return names


def slug(text: str) -> str:
    """``text`` as one entity-path part (letters, digits, ``_`` and ``-``)."""
    return re.sub(r"[^A-Za-z0-9_\-]+", "_", text).strip("_")


#: Tab of the signals that belong to no block (a diagram's Outports, a plain model's outputs).
NO_BLOCK = "outputs"
#: Up to this many views share one tab (:data:`ALL_SIGNALS`); more get one tab per block.
ONE_TAB_PANELS = 16
ALL_SIGNALS = "Signals"


def default_layout(results: SimResult | Iterable[SimResult]) -> RerunLayout:
    """The layout of any result: per block (``block.port`` names) one panel per unit.

    Each block and unit is one view, titled with the block and its ports (in one tab up to
    :data:`ONE_TAB_PANELS` views, else one tab per block);
    each signal component one series, labelled ``port.component`` (the unit is added to the
    series name when it is logged). Signals of every given result appear, in order of first
    appearance. Discrete signals are found as the runs are logged (``switches=None``); the
    recording is named after ``metadata["diagram"]`` (what :func:`~toolkit.simulation.simulate`
    writes).
    """
    results = [results] if isinstance(results, SimResult) else list(results)
    if not results:
        raise RerunError("default_layout: no results; pass one SimResult or several")
    infos = {}
    for res in results:
        for name in res.names:
            infos.setdefault(name, res.info[name])
    # block -> unit -> [(signal, component index)], in order of first appearance
    groups: dict[str, dict[str, list]] = {}
    for name, info in infos.items():
        block, _, port = name.rpartition(".")
        block = block or NO_BLOCK
        for i, unit in enumerate(info.units):
            groups.setdefault(block, {}).setdefault(unit, []).append((name, port, info, i))
    panels, used = [], set()
    for block, by_unit in groups.items():
        for unit, members in by_unit.items():
            path = f"{slug(block) or 'block'}/{slug(unit) or 'unitless'}"
            base, k = path, 2
            while path in used:   # two units that slug alike ("m/s", "m s")
                path, k = f"{base}_{k}", k + 1
            used.add(path)
            ports = tuple(dict.fromkeys(port for _, port, _, _ in members))
            series = tuple(
                Series(f"{port}.{info.components[i]}" if info.components[i] else port, name,
                       info.components[i])
                for name, port, info, i in members)
            panels.append(Panel(path, f"{block}: {', '.join(ports)}", series, block))
    if len(panels) <= ONE_TAB_PANELS:   # a small diagram reads best at one glance
        panels = [Panel(p.path, p.title, p.series, ALL_SIGNALS) for p in panels]
    return RerunLayout(panels=tuple(panels), switches=None, name_key="diagram")


def discrete_values(column: np.ndarray) -> set[float] | None:
    """The distinct finite values of a column if they are integers and few, else None."""
    values = column[np.isfinite(column)]
    if values.size and not np.array_equal(values, np.rint(values)):
        return None
    distinct = set(np.unique(values).tolist())
    return distinct if len(distinct) <= MAX_DISCRETE_VALUES else None

