"""Bulk logging of runs into a recording: time series, the map, events, and the blueprint.

One :class:`RunLog` per run logs it chunk by chunk with ``send_columns`` (a whole finished
run is one chunk); :func:`blueprint` arranges what the runs logged. Entity paths::

    /signals/<panel>/<run>     one Scalars entity per panel and run, one series per column
    /events/<run>              text log: switches, warnings, non-finite values
    /world/...                 the map, when the layout has one (a static y flip shows y up)
"""

from __future__ import annotations

import uuid
from typing import Mapping, NamedTuple, Sequence

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from toolkit.errors import RerunError
from toolkit.result import SimResult

from .layout import (MAX_DISCRETE_VALUES, Body, MapArrows, MapBoxes, MapLayout, MapPoints,
                     MapShape, MapStrips, Panel, RerunLayout, discrete_values)

#: Name of the simulation-time timeline (a duration) and of the sample-index timeline.
SIM_TIME = "sim_time"
STEP = "step"

RUN_COLOURS = ((214, 39, 40), (31, 119, 180), (44, 160, 44), (255, 127, 14), (148, 103, 189),
               (140, 86, 75))
REFERENCE_COLOUR = (150, 150, 150)


def _shade(rgb: tuple[int, int, int], i: int, k: int) -> tuple[int, int, int]:
    """The i-th of k distinguishable shades of a run's colour (first = the colour itself)."""
    if k <= 1:
        return rgb
    mix = 0.55 * i / (k - 1)
    return tuple(int(round(c + (255 - c) * mix)) for c in rgb)


def time_columns(time: np.ndarray, steps: np.ndarray) -> list:
    """The two timelines of some rows: simulation time [s] and sample index."""
    # Rounded here: rerun truncates float seconds to nanoseconds, which would shift 0.007 s to
    # 6 999 999 ns.
    nanos = np.rint(np.asarray(time, dtype=float) * 1e9).astype("timedelta64[ns]")
    return [rr.TimeColumn(SIM_TIME, duration=nanos),
            rr.TimeColumn(STEP, sequence=np.asarray(steps, dtype=np.int64))]


class Extent:
    """Bounding box of what the map shows [m]; ignores non-finite points."""

    def __init__(self):
        self.low = np.full(2, np.inf)
        self.high = np.full(2, -np.inf)

    def add(self, points: np.ndarray, reach=0.0) -> None:
        """Include ``points`` (n, 2) [m], each with a disc of radius ``reach`` [m] around it."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        reach = np.broadcast_to(np.asarray(reach, dtype=float).reshape(-1, 1), (len(pts), 1))
        keep = np.isfinite(pts).all(axis=1)
        pts, reach = pts[keep], reach[keep]
        if pts.size:
            self.low = np.minimum(self.low, (pts - reach).min(axis=0))
            self.high = np.maximum(self.high, (pts + reach).max(axis=0))

    def merge(self, other: "Extent") -> None:
        self.low = np.minimum(self.low, other.low)
        self.high = np.maximum(self.high, other.high)

    @property
    def empty(self) -> bool:
        return not np.isfinite(self.low).all()


def scene_extent(shapes: Sequence[MapShape]) -> Extent:
    """What static map shapes cover [m] (points with their radii, polylines' vertices)."""
    box = Extent()
    for shape in shapes:
        if isinstance(shape, MapPoints):
            box.add(shape.positions, reach=shape.radii if shape.reach is None else shape.reach)
        elif isinstance(shape, MapStrips):
            for strip in shape.strips:
                box.add(strip)
        elif isinstance(shape, MapBoxes):
            c, h = np.asarray(shape.centres), np.asarray(shape.half_sizes)
            box.add(np.vstack([c - h, c + h]))
        elif isinstance(shape, MapArrows):
            o = np.asarray(shape.origins)
            box.add(np.vstack([o, o + np.asarray(shape.vectors)]))
    return box


def log_shapes(rec: rr.RecordingStream, root: str, shapes: Sequence[MapShape],
               colour: tuple[int, int, int]) -> None:
    """Log static map shapes under ``root``; a shape without a colour gets ``colour``."""
    for s in shapes:
        rgb = [s.colour or colour]
        if isinstance(s, MapPoints):
            pts = np.asarray(s.positions, dtype=float).reshape(-1, 2)
            radii = s.radii if isinstance(s.radii, (int, float)) else np.asarray(s.radii)
            arch = rr.Points2D(pts, radii=radii, colors=rgb, draw_order=s.draw_order,
                               labels=list(s.labels) if s.labels is not None else None,
                               show_labels=s.show_labels)
        elif isinstance(s, MapStrips):
            arch = rr.LineStrips2D([np.asarray(st, dtype=float) for st in s.strips], colors=rgb,
                                   radii=s.radius, draw_order=s.draw_order)
        elif isinstance(s, MapBoxes):
            arch = rr.Boxes2D(centers=[list(c) for c in s.centres],
                              half_sizes=[list(h) for h in s.half_sizes], colors=rgb,
                              radii=s.radius)
        elif isinstance(s, MapArrows):
            arch = rr.Arrows2D(origins=[list(o) for o in s.origins],
                               vectors=[list(v) for v in s.vectors], colors=rgb, radii=s.radius)
        else:
            raise RerunError(f"map shape {s!r} under {root}: expected MapPoints, MapStrips, "
                             "MapBoxes or MapArrows")
        rec.log(f"{root}/{s.name}", arch, static=True)


def _segments(start: np.ndarray, end: np.ndarray) -> pa.Array:
    """Line strips of two points each, start[i] -> end[i], as one Arrow array.

    Built here because rerun's own conversion of an (n, 2, 2) array loops over the strips in
    Python (4 ms for an 8 s run, a tenth of the whole bulk logging).
    """
    n = start.shape[0]
    points = np.stack([start, end], axis=1).reshape(-1, 2).astype(np.float32)
    inner = rr.encodings.Vec2DBatch(points).as_arrow_array()
    offsets = pa.array(np.arange(0, 2 * n + 1, 2, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, inner, type=_LINE_STRIP_2D_TYPE)


#: Arrow type of a batch of 2-D line strips, as rerun declares it.
_LINE_STRIP_2D_TYPE = rr.components.LineStrip2DBatch([]).as_arrow_array().type


class _PanelData(NamedTuple):
    names: tuple[str, ...]
    units: tuple[str, ...]
    reference: tuple[bool, ...]
    values: np.ndarray  # (n, k)


def _panel_data(panel: Panel, part: SimResult) -> _PanelData | None:
    """The columns a panel plots from one chunk (None if the chunk has none of its signals)."""
    names, units, refs, cols = [], [], [], []
    for s in panel.series:
        if s.signal not in part or (s.minus and s.minus not in part):
            continue
        info = part.info[s.signal]
        if s.component is None:
            comps = range(info.width)
        elif s.component in info.components:
            comps = (info.components.index(s.component),)
        else:
            continue
        for c in comps:
            col = part[s.signal][:, c]
            if s.minus:
                minus_info = part.info[s.minus]
                if info.components[c] not in minus_info.components:
                    continue
                col = col - part[s.minus][:, minus_info.components.index(info.components[c])]
            # A series over every component names each one (the clearance of obstacle o1, ...).
            label = f"{s.label} {info.components[c]}" \
                if s.component is None and info.components[c] else s.label
            names.append(label)
            units.append(info.units[c])
            refs.append(s.reference)
            cols.append(col)
    if not cols:
        return None
    return _PanelData(tuple(names), tuple(units), tuple(refs), np.column_stack(cols))


def _components(part: SimResult, name: str | None, comps: Sequence[str]) -> np.ndarray | None:
    """Columns ``comps`` of signal ``name`` as an (n, k) array; None if any is missing."""
    if name is None or name not in part:
        return None
    info = part.info[name]
    if not set(comps) <= set(info.components):
        return None
    return part[name][:, [info.components.index(c) for c in comps]]


class RunLog:
    """Logs one run chunk by chunk: keeps what consecutive chunks must agree on or continue."""

    def __init__(self, label: str, slug: str, colour: tuple[int, int, int], layout: RerunLayout):
        self.label, self.slug, self.colour, self.layout = label, slug, colour, layout
        self.rows = 0
        self.start_time = 0.0
        self.panel_names: dict[str, tuple[str, ...]] = {}
        self.panel_units: dict[str, tuple[str, ...]] = {}
        self.panel_refs: dict[str, tuple[bool, ...]] = {}
        self.last_xy: np.ndarray | None = None
        self.last_switch: dict[str, float] = {}
        self.first_value: dict[str, float] = {}
        self.started: set[str] = set()   # switches whose start value is logged
        # discovered switches (layout.switches None): column -> values so far, None once not
        self.discrete: dict[str, set[float] | None] = {}
        self.non_finite_reported: set[str] = set()
        self.has_trajectory = False
        self.extent = Extent()
        self.body_reach = 0.0  # how far the drawn body extends from its origin [m]

    # The first chunk fixes which series exist; later chunks must carry the same ones.
    def _check_panels(self, panels: dict[str, _PanelData]) -> None:
        if self.rows == 0:
            self.panel_names = {p: d.names for p, d in panels.items()}
            self.panel_units = {p: d.units for p, d in panels.items()}
            self.panel_refs = {p: d.reference for p, d in panels.items()}
            return
        now = {p: d.names for p, d in panels.items()}
        if now != self.panel_names:
            missing = sorted(set(self.panel_names) ^ set(now))
            raise RerunError(
                f"run {self.label!r}: a chunk at row {self.rows} carries other signals than the "
                f"first chunk (panels {missing or sorted(now)} differ); every chunk of a run must "
                "hold the same signals")

    def log_static(self, rec: rr.RecordingStream, first: SimResult, events: list) -> None:
        for path, names in self.panel_names.items():
            data_refs = self.panel_refs[path]
            k = len(names)
            colours, widths = [], []
            actual = [i for i in range(k) if not data_refs[i]]
            for i in range(k):
                if data_refs[i]:
                    colours.append(REFERENCE_COLOUR)
                    widths.append(1.0)
                else:
                    colours.append(_shade(self.colour, actual.index(i), len(actual)))
                    widths.append(2.0)
            labels = [f"{self.label}: {n}" + (f" [{u}]" if u else "")
                      for n, u in zip(names, self.panel_units[path])]
            rec.log(f"/signals/{path}/{self.slug}",
                    rr.SeriesLines(names=labels, colors=colours, widths=widths), static=True)
        if self.layout.map is not None:
            self._log_static_map(rec, first, events, self.layout.map)
        for item in first.metadata.get(self.layout.warnings_key) or ():
            if isinstance(item, Mapping):
                events.append((float(item.get("time", first.time[0])), "WARN",
                               str(item.get("text", item))))
            else:
                events.append((first.time[0], "WARN", str(item)))

    def _log_static_map(self, rec: rr.RecordingStream, first: SimResult, events: list,
                        lay: MapLayout) -> None:
        base, rgb = f"/world/{self.slug}", self.colour
        if lay.pose and lay.pose in first and lay.body is not None:
            body = lay.body(first, self.label)
            if not isinstance(body, Body):
                raise RerunError(f"run {self.label!r}: the map's body function returned a "
                                 f"{type(body).__name__}, expected a Body")
            if body.warning:
                events.append((first.time[0], "WARN", body.warning))
            self.body_reach = body.reach
            log_shapes(rec, f"{base}/{lay.body_entity}", body.shapes, rgb)
        if lay.point and lay.point in first:
            rec.log(f"{base}/{lay.point_entity}",
                    rr.Points2D.from_fields(colors=[rgb], radii=0.015), static=True)
            rec.log(f"{base}/{lay.trail_entity}",
                    rr.LineStrips2D.from_fields(colors=[rgb], radii=0.004, draw_order=20.0),
                    static=True)
        if lay.reference and lay.reference in first:
            rec.log(f"{base}/{lay.reference_entity}",
                    rr.Points2D.from_fields(colors=[REFERENCE_COLOUR], radii=0.012), static=True)
        if lay.arrow and lay.arrow in first:
            rec.log(f"{base}/{lay.arrow_entity}", rr.Arrows2D.from_fields(colors=[rgb],
                                                                           radii=0.005),
                    static=True)

    def log_rows(self, rec: rr.RecordingStream, part: SimResult) -> None:
        """Log one chunk (or a whole finished run) with ``send_columns``."""
        n = len(part)
        if n == 0:
            return
        panels = {}
        for panel in self.layout.panels:
            data = _panel_data(panel, part)
            if data is not None:
                panels[panel.path] = data
        self._check_panels(panels)
        events: list[tuple[float, str, str]] = []
        if self.rows == 0:
            self.start_time = float(part.time[0])
            self.log_static(rec, part, events)
        index = time_columns(part.time, np.arange(self.rows, self.rows + n))
        for path, data in panels.items():
            rec.send_columns(f"/signals/{path}/{self.slug}", indexes=index,
                             columns=rr.Scalars.columns(scalars=data.values))
        if self.layout.map is not None:
            self._log_map_rows(rec, part, index, self.layout.map)
        events += self._switch_events(part)
        events += self._non_finite_events(part)
        if events:
            events.sort(key=lambda e: e[0])
            times = np.array([e[0] for e in events])
            # The sample index of an event, also for a warning timed after this chunk.
            dt = part.dt if part.dt > 0 else 1.0
            steps = self.rows + np.maximum(0, np.rint((times - part.time[0]) / dt))
            rec.send_columns(
                f"/events/{self.slug}", indexes=time_columns(times, steps),
                columns=rr.TextLog.columns(text=[f"{self.label}: {e[2]}" for e in events],
                                           level=[e[1] for e in events]))
        self.rows += n

    def _log_map_rows(self, rec: rr.RecordingStream, part: SimResult, index: list,
                      lay: MapLayout) -> None:
        n, base = len(part), f"/world/{self.slug}"
        pose = _components(part, lay.pose, lay.pose_components)
        if pose is not None:
            self.extent.add(pose[:, :2], reach=self.body_reach)
            half = 0.5 * pose[:, 2]
            zeros = np.zeros(n)
            rec.send_columns(
                f"{base}/{lay.body_entity}", indexes=index,
                columns=rr.Transform3D.columns(
                    translation=np.column_stack([pose[:, 0], pose[:, 1], zeros]),
                    quaternion=np.column_stack([zeros, zeros, np.sin(half), np.cos(half)])))
        xy = _components(part, lay.point, ("x", "y"))
        if xy is not None:
            self.extent.add(xy)
            rec.send_columns(f"{base}/{lay.point_entity}", indexes=index,
                             columns=rr.Points2D.columns(positions=xy))
            previous = np.vstack([xy[:1] if self.last_xy is None else self.last_xy, xy[:-1]])
            rec.send_columns(f"{base}/{lay.trail_entity}", indexes=index,
                             columns=rr.LineStrips2D.columns(strips=_segments(previous, xy)))
            self.last_xy = xy[-1:].copy()
            self.has_trajectory = True
        ref = _components(part, lay.reference, ("x", "y"))
        if ref is not None:
            rec.send_columns(f"{base}/{lay.reference_entity}", indexes=index,
                             columns=rr.Points2D.columns(positions=ref))
        arrow = _components(part, lay.arrow, ("x", "y"))
        if arrow is not None and xy is not None:
            rec.send_columns(f"{base}/{lay.arrow_entity}", indexes=index,
                             columns=rr.Arrows2D.columns(origins=xy,
                                                         vectors=arrow * lay.arrow_scale))

    def _switch_events(self, part: SimResult) -> list[tuple[float, str, str]]:
        named = self.layout.switches
        events = []
        for name in (part.names if named is None else named):
            if name not in part:
                continue
            info = part.info[name]
            for c in range(info.width):
                events += self._column_switches(part, info.column(c), part[name][:, c],
                                                discover=named is None)
        return events

    def _column_switches(self, part: SimResult, column: str, s: np.ndarray,
                         discover: bool) -> list[tuple[float, str, str]]:
        """Events where ``s`` changes value. A named switch states its start value at once; a
        discovered one at its first change (a constant flag is no switch)."""
        if discover:
            known = self.discrete.get(column, set())
            values = discrete_values(s) if known is not None else None
            if values is None or len(known | values) > MAX_DISCRETE_VALUES:
                self.discrete[column] = None
                return []
            self.discrete[column] = known | values
        meaning = dict(self.layout.switch_meaning)
        events = []
        if column not in self.last_switch:
            self.first_value[column] = float(s[0])
            before = s[0]
            if not discover:
                events.append(self._start_event(column))
        else:
            before = self.last_switch[column]
        previous = np.concatenate([[before], s[:-1]])
        for i in np.flatnonzero(s != previous):
            if not (np.isfinite(s[i]) and np.isfinite(previous[i])):
                continue
            if discover and column not in self.started:
                events.append(self._start_event(column))
            text = f"{column}: {previous[i]:g} → {s[i]:g}"
            if s[i] in meaning:
                text += f" ({meaning[s[i]]})"
            events.append((part.time[i], "INFO", text))
        self.last_switch[column] = float(s[-1])
        return events

    def _start_event(self, column: str) -> tuple[float, str, str]:
        self.started.add(column)
        first, meaning = self.first_value[column], dict(self.layout.switch_meaning)
        return (self.start_time, "INFO", f"{column} = {first:g} at start"
                + (f" ({meaning[first]})" if first in meaning else ""))

    def _non_finite_events(self, part: SimResult) -> list[tuple[float, str, str]]:
        events = []
        for name in part.names:
            if name in self.non_finite_reported:
                continue
            finite = np.isfinite(part[name])
            if finite.all():
                continue
            i = int(np.argmax(~finite.all(axis=1)))
            events.append((part.time[i], "WARN",
                           f"signal {name!r} is not finite from t = {part.time[i]:g} s"))
            self.non_finite_reported.add(name)
        return events


def _unit_suffix(units: Sequence[str]) -> str:
    distinct = list(dict.fromkeys(u for u in units if u))
    return f" [{', '.join(distinct)}]" if distinct else ""


def blueprint(layout: RerunLayout, runs: Sequence[RunLog],
              scene_box: Extent | None) -> rrb.Blueprint:
    """The map (if any) beside the time-series tabs, every run in the same views."""
    present: dict[str, tuple[str, ...]] = {}
    for run in runs:
        for path, units in run.panel_units.items():
            present.setdefault(path, units)
    tabs = []
    for group in layout.groups:
        views = [rrb.TimeSeriesView(origin=f"/signals/{p.path}",
                                    name=p.title + _unit_suffix(present[p.path]))
                 for p in layout.panels if p.group == group and p.path in present]
        if views:
            tabs.append(rrb.Grid(*views, name=group,
                                 grid_columns=4 if len(views) > 9 else 3 if len(views) > 4 else 2))
    events = rrb.TextLogView(origin="/events", name="Events")
    if layout.map is None:
        root = rrb.Vertical(rrb.Tabs(*tabs, active_tab=0), events, row_shares=[4, 1]) \
            if tabs else events
    else:
        right = rrb.Tabs(*tabs, active_tab=0) if tabs else rrb.TextLogView(origin="/events")
        root = rrb.Horizontal(rrb.Vertical(_map_view(layout.map, runs, scene_box), events,
                                           row_shares=[4, 1]), right, column_shares=[2, 3])
    _stable_ids(root, repr(([(r.slug, tuple(r.panel_units), r.has_trajectory) for r in runs],
                            scene_box is None)))
    return rrb.Blueprint(root, rrb.TimePanel(timeline=SIM_TIME, play_state="following",
                                             state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"))


#: Namespace of the blueprint's view and container ids (:func:`_stable_ids`).
_BLUEPRINT_IDS = uuid.UUID("5b0c1f3e-7d52-4c8e-9a61-2f4e8d0b7a39")


def _stable_ids(item, seed: str, position: str = "root") -> None:
    """Give the views and containers of a blueprint tree ids made from ``seed`` (what the
    blueprint shows) and their position in the tree. Rerun draws random ids, so two
    recordings of the same runs would differ (see :func:`~toolkit.viz.rerun.viewer.
    recording_digest`); a blueprint for other runs gets other ids, so one sent later into the
    same recording leaves nothing of an earlier one in its views."""
    item.id = uuid.uuid5(_BLUEPRINT_IDS, f"{seed}/{position}")
    if isinstance(item, rrb.Container):
        for i, child in enumerate(item.contents):
            _stable_ids(child, seed, f"{position}/{i}")


def _map_view(lay: MapLayout, runs: Sequence[RunLog], scene_box: Extent | None):
    extent = Extent()
    if scene_box is not None:
        extent.merge(scene_box)
    for run in runs:
        extent.merge(run.extent)
    bounds = None
    if not extent.empty:
        pad = max(0.08 * float(np.max(extent.high - extent.low)), 0.1)
        low, high = extent.low - pad, extent.high + pad
        # The view draws /world through its y flip, so its y range is mirrored.
        bounds = rrb.VisualBounds2D(x_range=[low[0], high[0]], y_range=[-high[1], -low[1]])
    trail = rrb.VisibleTimeRanges([
        rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.cursor_relative())
        for tl in (SIM_TIME, STEP)])
    overrides = {f"/world/{run.slug}/{lay.trail_entity}": trail
                 for run in runs if run.has_trajectory}
    return rrb.Spatial2DView(origin="/", contents="/world/**", name=lay.title,
                             overrides=overrides, visual_bounds=bounds)

