"""Rerun recordings of simulation runs: bulk logging, live streaming, blueprint, viewer, screenshot.

This is the only module of the toolkit that imports ``rerun`` (the Rerun API moves between
releases; every ``rr.`` call lives here). It works on any :class:`~toolkit.result.SimResult`;
which signals it draws, and how, comes from a :class:`RerunLayout` whose defaults follow the
Fig. 1 signal contract (``Z``, ``Z_d``, ``F``, ``F_d``, ``tau``, ``S``, ``Phi_P``, ``q``, ...).

One recording holds one or several runs (e.g. PD and ENN+fuzzy of one scenario), side by side::

    /world                          the map; a static y flip makes the 2-D view show y upward
    /world/scene/obstacles          obstacle discs (centre, radius) [m]
    /world/scene/influence_zones    outlines at radius R + rho0 [m]
    /world/scene/desired_clearance  outlines at radius R + rho_d [m]
    /world/scene/path               planned path of the task point [m]
    /world/scene/goal               goal of the task point [m]
    /world/<run>/robot              axle-midpoint pose over time (translation, rotation about z)
    /world/<run>/robot/body|wheels|heading   robot drawing in the body frame (static)
    /world/<run>/task_point         task point Z (x, y) [m]
    /world/<run>/reference          reference point Z_d (x, y) [m]
    /world/<run>/trajectory         travelled path of the task point, one segment per sample
    /world/<run>/force              virtual force F (x, y), drawn at ``force_arrow_scale`` m/N
    /signals/<panel>/<run>          one Scalars entity per panel and run, one series per column,
                                    grouped like the paper's figures: position/x (Fig. 2, x and
                                    x_d), force_error/x (Fig. 5), wheel_angles/theta_L (Fig. 8),
                                    switch, torque, clearance, fuzzy_gains/position_kp, enn/force
    /events/<run>                   text log: switches of S, warnings, non-finite values

Series names carry the run and the unit (``PD: x [m]``), view titles the figure and the unit.

Timelines: ``sim_time`` (simulation time, a duration) and ``step`` (sample index).

Typical use::

    log_results({"PD": res_pd, "ENN+fuzzy": res_enn})          # -> build/rerun/E4.rrd
    with LiveSink("connect", path=out) as sink:                 # stream a running simulation
        simulate(..., on_chunk=sink.on_chunk)
    screenshot("build/rerun/E4.rrd", "build/rerun/E4.png")      # headless viewer
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import io
import math
import numbers
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, NamedTuple, Sequence
from urllib.parse import urlparse

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from toolkit.errors import RerunError
from toolkit.paths import atomic_write, build_dir, writable_dir
from toolkit.result import SimResult


#: Name of the simulation-time timeline (a duration) and of the sample-index timeline.
SIM_TIME = "sim_time"
STEP = "step"
#: Where a viewer started with ``rerun`` listens by default.
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
#: How long to wait for a viewer to answer the probe [s]; a local viewer answers in microseconds.
PROBE_TIMEOUT = 0.3

# ----------------------------------------------------------------------------------------- layout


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


def _pose_panel(comp: str, fig: str, symbol: str) -> Panel:
    return Panel(f"position/{comp}", f"{fig}: {symbol}",
                 (Series(symbol, "Z", comp), Series(f"{symbol}_d", "Z_d", comp, reference=True)),
                 "Figs. 2–9")


def _force_error_panel(comp: str, fig: str, symbol: str) -> Panel:
    return Panel(f"force_error/{comp}", f"{fig}: {symbol} error",
                 (Series(f"{symbol}_d − {symbol}", "F_d", comp, minus="F"),), "Figs. 2–9")


def _vector_panel(path: str, title: str, signal: str, symbol: str, group: str) -> Panel:
    return Panel(path, title, tuple(Series(f"{symbol} {c}", signal, c) for c in ("x", "y", "phi")),
                 group)


#: Panels of a Fig. 1 run: Figs. 2–9 of the paper first, then control and adaptation signals.
FIG1_PANELS: tuple[Panel, ...] = (
    _pose_panel("x", "Fig. 2", "x"),
    _pose_panel("y", "Fig. 3", "y"),
    _pose_panel("phi", "Fig. 4", "φ"),
    _force_error_panel("x", "Fig. 5", "F_x"),
    _force_error_panel("y", "Fig. 6", "F_y"),
    _force_error_panel("phi", "Fig. 7", "F_φ"),
    Panel("wheel_angles/theta_L", "Fig. 8: θ_L", (Series("θ_L", "q", "theta_L"),), "Figs. 2–9"),
    Panel("wheel_angles/theta_R", "Fig. 9: θ_R", (Series("θ_R", "q", "theta_R"),), "Figs. 2–9"),
    Panel("switch", "S: 1 position, 0 force", (Series("S", "S"),), "Figs. 2–9"),
    Panel("torque", "wheel torques τ", (Series("τ_R", "tau", "R"), Series("τ_L", "tau", "L")),
          "Control"),
    Panel("wheel_rates", "wheel rates", (Series("θ̇_R", "wheel_rates", "R"),
                                         Series("θ̇_L", "wheel_rates", "L")), "Control"),
    Panel("clearance", "clearance to each obstacle", (Series("ρ", "clearance"),), "Control"),
    _vector_panel("fuzzy_gains/position_kp", "fuzzy gains K_P (position)", "Kp_P", "K_P",
                  "Adaptation"),
    _vector_panel("fuzzy_gains/position_kd", "fuzzy gains K_D (position)", "Kd_P", "K_D",
                  "Adaptation"),
    _vector_panel("fuzzy_gains/force_kp", "fuzzy gains K_P (force)", "Kp_F", "K_P", "Adaptation"),
    _vector_panel("fuzzy_gains/force_kd", "fuzzy gains K_D (force)", "Kd_F", "K_D", "Adaptation"),
    _vector_panel("enn/position", "ENN compensation Φ_P (position)", "Phi_P", "Φ_P",
                  "Adaptation"),
    _vector_panel("enn/force", "ENN compensation Φ_F (force)", "Phi_F", "Φ_F", "Adaptation"),
)


@dataclass(frozen=True)
class RerunLayout:
    """Which signals and metadata a recording draws, and how.

    The defaults follow the Fig. 1 contract: ``q`` (axle midpoint x, y, heading phi) places the
    robot body, ``Z``/``Z_d`` are the task point and its reference, ``F`` the virtual force, ``S``
    the selection switch; the map comes from ``metadata["scenario"]`` (``obstacles`` [[x, y, R]],
    ``influence_width`` rho0, ``desired_clearance`` rho_d, ``goal``), ``metadata["path"]`` and
    ``metadata["robot"]`` (``r``, ``l``, ``d`` [m]). A signal a result lacks is simply not drawn.
    """

    panels: tuple[Panel, ...] = FIG1_PANELS
    pose: str = "q"
    pose_components: tuple[str, str, str] = ("x", "y", "phi")
    task_point: str = "Z"
    reference: str = "Z_d"
    force: str = "F"
    switch: str = "S"
    #: Meaning of each value of the switch, written into the event log at every switch.
    switch_meaning: tuple[tuple[float, str], ...] = ((1.0, "position control"),
                                                     (0.0, "force control"))
    #: Length of the force arrow per newton of force [m/N].
    force_arrow_scale: float = 0.05
    scenario_key: str = "scenario"
    path_key: str = "path"
    robot_key: str = "robot"
    #: Metadata list of warnings (strings, or {"time": s, "text": str}) copied to the event log.
    warnings_key: str = "warnings"

    @property
    def groups(self) -> tuple[str, ...]:
        """Tab groups of the time-series panels, in order of first appearance."""
        return tuple(dict.fromkeys(p.group for p in self.panels))

    def drawn_signals(self) -> set[str]:
        """Every signal name the layout draws."""
        names = {self.pose, self.task_point, self.reference, self.force, self.switch}
        for panel in self.panels:
            for s in panel.series:
                names.add(s.signal)
                if s.minus:
                    names.add(s.minus)
        return names


DEFAULT_LAYOUT = RerunLayout()

# ------------------------------------------------------------------------------------ map facts


@dataclass(frozen=True)
class _Scene:
    obstacles: tuple[tuple[float, float, float], ...]
    influence_width: float | None
    desired_clearance: float | None
    path: tuple[tuple[float, float], ...]
    goal: tuple[float, float] | None

    @property
    def empty(self) -> bool:
        return not (self.obstacles or self.path or self.goal)

    def extent(self) -> "_Extent":
        box = _Extent()
        margin = max(self.influence_width or 0.0, self.desired_clearance or 0.0)
        for ox, oy, rad in self.obstacles:
            reach = rad + margin
            box.add([[ox - reach, oy - reach], [ox + reach, oy + reach]])
        if self.path:
            box.add(self.path)
        if self.goal:
            box.add([self.goal])
        return box


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise RerunError(f"{where} = {value!r} is not a finite number; fix the run's metadata")
    return float(value)


def _scene_of(result: SimResult, layout: RerunLayout, label: str) -> _Scene:
    meta = result.metadata
    scen = meta.get(layout.scenario_key) or {}
    where = f"run {label!r}: metadata[{layout.scenario_key!r}]"
    if not isinstance(scen, Mapping):
        raise RerunError(f"{where} is a {type(scen).__name__}, expected a table of scenario facts")
    obstacles = []
    for i, ob in enumerate(scen.get("obstacles") or ()):
        if not isinstance(ob, (list, tuple)) or len(ob) != 3:
            raise RerunError(f"{where}['obstacles'][{i}] = {ob!r} is not [x, y, R] in m")
        ox, oy, rad = (_number(v, f"{where}['obstacles'][{i}]") for v in ob)
        if rad <= 0:
            raise RerunError(f"{where}['obstacles'][{i}]: radius {rad!r} m must be positive")
        obstacles.append((ox, oy, rad))
    widths = {}
    for key in ("influence_width", "desired_clearance"):
        widths[key] = (None if scen.get(key) is None
                       else _number(scen[key], f"{where}[{key!r}]"))
    goal = scen.get("goal")
    if goal is not None:
        if not isinstance(goal, (list, tuple)) or len(goal) < 2:
            raise RerunError(f"{where}['goal'] = {goal!r} is not [x, y, phi]")
        goal = (_number(goal[0], f"{where}['goal'][0]"), _number(goal[1], f"{where}['goal'][1]"))
    return _Scene(tuple(obstacles), widths["influence_width"], widths["desired_clearance"],
                  _path_of(meta.get(layout.path_key) or (), f"run {label!r}: metadata"
                           f"[{layout.path_key!r}]"), goal)


def _path_of(points, where: str) -> tuple[tuple[float, float], ...]:
    """The planned path as (x, y) pairs [m]; checked point by point only if it looks wrong."""
    try:
        path = np.asarray(points, dtype=float)
        ok = path.size == 0 or (path.ndim == 2 and path.shape[1] == 2
                                and bool(np.isfinite(path).all()))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        for i, pt in enumerate(points):
            if not isinstance(pt, (list, tuple)) or len(pt) != 2:
                raise RerunError(f"{where}[{i}] = {pt!r} is not a point [x, y] in m")
            _number(pt[0], f"{where}[{i}][0]")
            _number(pt[1], f"{where}[{i}][1]")
        raise RerunError(f"{where} is not a list of points [x, y] in m")
    return tuple(map(tuple, path.reshape(-1, 2).tolist()))


def _robot_of(result: SimResult, layout: RerunLayout, label: str) -> dict[str, float] | None:
    robot = result.metadata.get(layout.robot_key)
    if robot is None:
        return None
    where = f"run {label!r}: metadata[{layout.robot_key!r}]"
    if not isinstance(robot, Mapping) or not {"r", "l"} <= set(robot):
        raise RerunError(f"{where} = {robot!r} needs the wheel radius 'r' and wheel distance 'l' "
                         "[m] (and 'd', axle to task point)")
    dims = {k: _number(robot[k], f"{where}[{k!r}]") for k in ("r", "l")}
    dims["d"] = _number(robot.get("d", 0.0), f"{where}['d']")
    if dims["r"] <= 0 or dims["l"] <= 0:
        raise RerunError(f"{where}: r = {dims['r']} m and l = {dims['l']} m must be positive")
    return dims


def _circle(cx: float, cy: float, radius: float, n: int = 96) -> np.ndarray:
    ang = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.column_stack([cx + radius * np.cos(ang), cy + radius * np.sin(ang)])


# ----------------------------------------------------------------------------------- colours

RUN_COLOURS = ((214, 39, 40), (31, 119, 180), (44, 160, 44), (255, 127, 14), (148, 103, 189),
                (140, 86, 75))
_REFERENCE_COLOUR = (150, 150, 150)
_SCENE_COLOURS = {"obstacles": (110, 110, 110), "influence_zones": (230, 170, 60),
                  "desired_clearance": (120, 200, 120), "path": (200, 200, 200),
                  "goal": (255, 255, 255)}


def _shade(rgb: tuple[int, int, int], i: int, k: int) -> tuple[int, int, int]:
    """The i-th of k distinguishable shades of a run's colour (first = the colour itself)."""
    if k <= 1:
        return rgb
    mix = 0.55 * i / (k - 1)
    return tuple(int(round(c + (255 - c) * mix)) for c in rgb)


#: Length of the heading arrow of a run whose metadata gives no robot dimensions [m].
_HEADING_WITHOUT_ROBOT = 0.2


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]+", "_", label).strip("_") or "run"


# --------------------------------------------------------------------------------- one run


def _time_columns(time: np.ndarray, steps: np.ndarray) -> list:
    """The two timelines of some rows: simulation time [s] and sample index."""
    # Rounded here: rerun truncates float seconds to nanoseconds, which would shift 0.007 s to
    # 6 999 999 ns.
    nanos = np.rint(np.asarray(time, dtype=float) * 1e9).astype("timedelta64[ns]")
    return [rr.TimeColumn(SIM_TIME, duration=nanos),
            rr.TimeColumn(STEP, sequence=np.asarray(steps, dtype=np.int64))]


class _Extent:
    """Bounding box of what the map shows [m]; ignores non-finite points."""

    def __init__(self):
        self.low = np.full(2, np.inf)
        self.high = np.full(2, -np.inf)

    def add(self, points: np.ndarray, reach: float = 0.0) -> None:
        """Include ``points`` (n, 2) [m], each with a disc of radius ``reach`` [m] around it."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if pts.size:
            self.low = np.minimum(self.low, pts.min(axis=0) - reach)
            self.high = np.maximum(self.high, pts.max(axis=0) + reach)

    def merge(self, other: "_Extent") -> None:
        self.low = np.minimum(self.low, other.low)
        self.high = np.maximum(self.high, other.high)

    @property
    def empty(self) -> bool:
        return not np.isfinite(self.low).all()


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


def _components(part: SimResult, name: str, comps: Sequence[str]) -> np.ndarray | None:
    """Columns ``comps`` of signal ``name`` as an (n, k) array; None if any is missing."""
    if name not in part:
        return None
    info = part.info[name]
    if not set(comps) <= set(info.components):
        return None
    return part[name][:, [info.components.index(c) for c in comps]]


class _RunLog:
    """Logs one run chunk by chunk: keeps what consecutive chunks must agree on or continue."""

    def __init__(self, label: str, slug: str, colour: tuple[int, int, int], layout: RerunLayout):
        self.label, self.slug, self.colour, self.layout = label, slug, colour, layout
        self.rows = 0
        self.panel_names: dict[str, tuple[str, ...]] = {}
        self.panel_units: dict[str, tuple[str, ...]] = {}
        self.panel_refs: dict[str, tuple[bool, ...]] = {}
        self.last_xy: np.ndarray | None = None
        self.last_switch: float | None = None
        self.non_finite_reported: set[str] = set()
        self.has_trajectory = False
        self.extent = _Extent()
        self.robot_reach = 0.0  # how far the drawn robot extends from its axle midpoint [m]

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
        lay, base = self.layout, f"/world/{self.slug}"
        for path, names in self.panel_names.items():
            data_refs = self.panel_refs[path]
            k = len(names)
            colours, widths = [], []
            actual = [i for i in range(k) if not data_refs[i]]
            for i in range(k):
                if data_refs[i]:
                    colours.append(_REFERENCE_COLOUR)
                    widths.append(1.0)
                else:
                    colours.append(_shade(self.colour, actual.index(i), len(actual)))
                    widths.append(2.0)
            labels = [f"{self.label}: {n}" + (f" [{u}]" if u else "")
                      for n, u in zip(names, self.panel_units[path])]
            rec.log(f"/signals/{path}/{self.slug}",
                    rr.SeriesLines(names=labels, colors=colours, widths=widths), static=True)
        rgb = self.colour
        if lay.pose in first:
            robot = _robot_of(first, lay, self.label)
            if robot is None:
                events.append((first.time[0], "WARN",
                               f"no robot dimensions in metadata[{lay.robot_key!r}] (r, l, d): "
                               "the robot is drawn as its heading only"))
                heading = _HEADING_WITHOUT_ROBOT
            else:
                # A schematic body: a box over the axle, the wheels (diameter 2r) at +-l/2 and
                # an arrow from the axle midpoint to the task point d ahead.
                r, l, d = robot["r"], robot["l"], robot["d"]
                heading = d if d > 0 else r
                self.robot_reach = math.hypot(r, 0.5 * l + 0.1 * r)
                rec.log(f"{base}/robot/body",
                        rr.Boxes2D(centers=[[0.0, 0.0]], half_sizes=[[0.75 * r, 0.35 * l]],
                                   colors=[rgb], radii=0.004),
                        static=True)
                rec.log(f"{base}/robot/wheels",
                        rr.Boxes2D(centers=[[0.0, l / 2], [0.0, -l / 2]],
                                   half_sizes=[[r, 0.1 * r]] * 2, colors=[(90, 90, 90)],
                                   radii=0.004),
                        static=True)
            rec.log(f"{base}/robot/heading",
                    rr.Arrows2D(origins=[[0.0, 0.0]], vectors=[[heading, 0.0]], colors=[rgb],
                                radii=0.006),
                    static=True)
        if lay.task_point in first:
            rec.log(f"{base}/task_point", rr.Points2D.from_fields(colors=[rgb], radii=0.015),
                    static=True)
            rec.log(f"{base}/trajectory", rr.LineStrips2D.from_fields(colors=[rgb], radii=0.004,
                                                        draw_order=20.0),
                    static=True)
        if lay.reference in first:
            rec.log(f"{base}/reference",
                    rr.Points2D.from_fields(colors=[_REFERENCE_COLOUR], radii=0.012), static=True)
        if lay.force in first:
            rec.log(f"{base}/force", rr.Arrows2D.from_fields(colors=[rgb], radii=0.005),
                    static=True)
        for item in first.metadata.get(lay.warnings_key) or ():
            if isinstance(item, Mapping):
                events.append((float(item.get("time", first.time[0])), "WARN",
                               str(item.get("text", item))))
            else:
                events.append((first.time[0], "WARN", str(item)))

    def log_rows(self, rec: rr.RecordingStream, part: SimResult) -> None:
        """Log one chunk (or a whole finished run) with ``send_columns``."""
        n = len(part)
        if n == 0:
            return
        lay, base = self.layout, f"/world/{self.slug}"
        panels = {}
        for panel in lay.panels:
            data = _panel_data(panel, part)
            if data is not None:
                panels[panel.path] = data
        self._check_panels(panels)
        events: list[tuple[float, str, str]] = []
        if self.rows == 0:
            self.log_static(rec, part, events)
        index = _time_columns(part.time, np.arange(self.rows, self.rows + n))
        for path, data in panels.items():
            rec.send_columns(f"/signals/{path}/{self.slug}", indexes=index,
                             columns=rr.Scalars.columns(scalars=data.values))
        pose = _components(part, lay.pose, lay.pose_components)
        if pose is not None:
            self.extent.add(pose[:, :2], reach=self.robot_reach)
            half = 0.5 * pose[:, 2]
            zeros = np.zeros(n)
            rec.send_columns(
                f"{base}/robot", indexes=index,
                columns=rr.Transform3D.columns(
                    translation=np.column_stack([pose[:, 0], pose[:, 1], zeros]),
                    quaternion=np.column_stack([zeros, zeros, np.sin(half), np.cos(half)])))
        xy = _components(part, lay.task_point, ("x", "y"))
        if xy is not None:
            self.extent.add(xy)
            rec.send_columns(f"{base}/task_point", indexes=index,
                             columns=rr.Points2D.columns(positions=xy))
            previous = np.vstack([xy[:1] if self.last_xy is None else self.last_xy, xy[:-1]])
            rec.send_columns(f"{base}/trajectory", indexes=index,
                             columns=rr.LineStrips2D.columns(strips=_segments(previous, xy)))
            self.last_xy = xy[-1:].copy()
            self.has_trajectory = True
        ref = _components(part, lay.reference, ("x", "y"))
        if ref is not None:
            rec.send_columns(f"{base}/reference", indexes=index,
                             columns=rr.Points2D.columns(positions=ref))
        force = _components(part, lay.force, ("x", "y"))
        if force is not None and xy is not None:
            rec.send_columns(f"{base}/force", indexes=index,
                             columns=rr.Arrows2D.columns(origins=xy,
                                                         vectors=force * lay.force_arrow_scale))
        events += self._switch_events(part)
        events += self._non_finite_events(part)
        if events:
            events.sort(key=lambda e: e[0])
            times = np.array([e[0] for e in events])
            # The sample index of an event, also for a warning timed after this chunk.
            dt = part.dt if part.dt > 0 else 1.0
            steps = self.rows + np.maximum(0, np.rint((times - part.time[0]) / dt))
            rec.send_columns(
                f"/events/{self.slug}", indexes=_time_columns(times, steps),
                columns=rr.TextLog.columns(text=[f"{self.label}: {e[2]}" for e in events],
                                           level=[e[1] for e in events]))
        self.rows += n

    def _switch_events(self, part: SimResult) -> list[tuple[float, str, str]]:
        lay = self.layout
        if lay.switch not in part:
            return []
        s = part[lay.switch][:, 0]
        meaning = dict(lay.switch_meaning)
        events = []
        if self.last_switch is None:
            events.append((part.time[0], "INFO", f"{lay.switch} = {s[0]:g} at start"
                           + (f" ({meaning[s[0]]})" if s[0] in meaning else "")))
            before = s[0]
        else:
            before = self.last_switch
        previous = np.concatenate([[before], s[:-1]])
        for i in np.flatnonzero(s != previous):
            if not (np.isfinite(s[i]) and np.isfinite(previous[i])):
                continue
            text = f"{lay.switch}: {previous[i]:g} → {s[i]:g}"
            if s[i] in meaning:
                text += f" ({meaning[s[i]]})"
            events.append((part.time[i], "INFO", text))
        self.last_switch = float(s[-1])
        return events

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


# ------------------------------------------------------------------------------------ blueprint


def _unit_suffix(units: Sequence[str]) -> str:
    distinct = list(dict.fromkeys(u for u in units if u))
    return f" [{', '.join(distinct)}]" if distinct else ""


def _blueprint(layout: RerunLayout, runs: Sequence[_RunLog], scene: _Scene | None) -> rrb.Blueprint:
    """The map beside the time-series panels (Figs. 2–9 first), every run in the same views."""
    extent = scene.extent() if scene is not None else _Extent()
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
    overrides = {f"/world/{run.slug}/trajectory": trail for run in runs if run.has_trajectory}
    world = rrb.Spatial2DView(origin="/", contents="/world/**", name="Map (x right, y up) [m]",
                              overrides=overrides, visual_bounds=bounds)
    events = rrb.TextLogView(origin="/events", name="Events")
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
            tabs.append(rrb.Grid(*views, name=group, grid_columns=3 if len(views) > 4 else 2))
    right = rrb.Tabs(*tabs, active_tab=0) if tabs else rrb.TextLogView(origin="/events")
    root = rrb.Horizontal(rrb.Vertical(world, events, row_shares=[4, 1]), right,
                          column_shares=[2, 3])
    return rrb.Blueprint(root, rrb.TimePanel(timeline=SIM_TIME, play_state="following",
                                             state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"))


# --------------------------------------------------------------------------------- the scene


def _log_scene(rec: rr.RecordingStream, scene: _Scene, root: str) -> None:
    c = _SCENE_COLOURS
    if scene.obstacles:
        obs = np.array(scene.obstacles)
        rec.log(f"{root}/obstacles",
                rr.Points2D(obs[:, :2], radii=obs[:, 2], colors=[c["obstacles"]], draw_order=5.0,
                            labels=[f"obstacle {i}" for i in range(len(obs))], show_labels=False),
                static=True)
        for key, width in (("influence_zones", scene.influence_width),
                           ("desired_clearance", scene.desired_clearance)):
            if width is not None:
                rec.log(f"{root}/{key}",
                        rr.LineStrips2D([_circle(ox, oy, rad + width) for ox, oy, rad in obs],
                                        colors=[c[key]], radii=0.003, draw_order=6.0),
                        static=True)
    if scene.path:
        rec.log(f"{root}/path", rr.LineStrips2D([np.array(scene.path)], colors=[c["path"]],
                                                radii=0.003, draw_order=8.0), static=True)
    if scene.goal:
        rec.log(f"{root}/goal", rr.Points2D([scene.goal], radii=0.02, colors=[c["goal"]],
                                            labels=["goal"]), static=True)


# -------------------------------------------------------------------------------------- sinks


class RerunTarget(NamedTuple):
    """Where a recording goes besides its file: ``save`` (file only), ``spawn`` or ``connect``."""

    mode: str
    url: str | None = None


MODES = ("save", "spawn", "connect")


def normalise_url(url: str | int) -> str:
    """A viewer URL (``rerun+http://host:port/proxy``) from a URL, ``host:port`` or a port."""
    text = str(url).strip()
    if re.fullmatch(r"\d+", text):
        text = f"127.0.0.1:{text}"
    if "://" not in text:
        text = f"rerun+http://{text}/proxy"
    parsed = urlparse(text)
    if parsed.scheme not in ("rerun", "rerun+http", "rerun+https") or not parsed.hostname:
        raise RerunError(f"viewer URL {url!r}: expected rerun+http://HOST:PORT/proxy, "
                         "HOST:PORT or PORT")
    try:
        parsed.port
    except ValueError:
        raise RerunError(f"viewer URL {url!r}: the port is not a number in 0-65535") from None
    if parsed.path.rstrip("/") != "/proxy":
        raise RerunError(f"viewer URL {url!r}: the path must be /proxy (e.g. "
                         f"rerun+http://{parsed.netloc}/proxy)")
    return text


def parse_target(text: str) -> RerunTarget:
    """Parse ``save``, ``spawn``, ``connect`` or ``connect=URL`` (the ``--rerun`` option)."""
    mode, _, url = str(text).partition("=")
    mode = mode.strip().lower()
    if mode not in MODES:
        raise RerunError(f"--rerun {text!r}: choose one of save, spawn, connect, connect=URL")
    if url and mode != "connect":
        raise RerunError(f"--rerun {text!r}: only connect takes a URL (connect=URL)")
    if mode == "connect":
        return RerunTarget("connect", normalise_url(url) if url else DEFAULT_URL)
    return RerunTarget(mode)


def viewer_listening(url: str, timeout: float = PROBE_TIMEOUT) -> bool:
    """True if something accepts TCP connections at the viewer URL's host and port.

    A gRPC sink to a port where nobody listens blocks for seconds and then drops the data
    silently, so every connection is probed first.
    """
    parsed = urlparse(normalise_url(url))
    port = parsed.port or (443 if parsed.scheme == "rerun+https" else 9876)
    try:
        with socket.create_connection((parsed.hostname, port), timeout=timeout):
            return True
    except OSError:
        return False


def has_display() -> bool:
    """True if a native viewer window can open here (an X11 or Wayland display is set)."""
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> Path:
    """The ``rerun`` viewer/CLI binary shipped with rerun-sdk."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec and spec.origin:
        exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file():
            return exe
    found = shutil.which("rerun")
    if found:
        return Path(found)
    raise RerunError("the rerun executable is missing; reinstall rerun-sdk "
                     "(pip install 'rerun-sdk>=0.41,<0.42')")


def _stderr(message: str) -> None:
    print(f"toolkit: {message}", file=sys.stderr)


def _rrd_path(path: Path | str) -> Path:
    path = Path(path)
    return path if path.suffix == ".rrd" else path.with_name(path.name + ".rrd")


def _scenario_name(result: SimResult, layout: RerunLayout) -> str | None:
    scen = result.metadata.get(layout.scenario_key)
    name = scen.get("name") if isinstance(scen, Mapping) else None
    return str(name) if name else None


class LiveSink:
    """A recording that grows chunk by chunk as runs are computed; written to ``path`` always.

    ``target`` is ``"save"`` (file only), ``"spawn"`` (start a viewer listening at ``url`` and
    stream to it) or ``"connect"`` (stream to a running viewer at ``url``); ``url`` defaults to
    :data:`DEFAULT_URL` and may be a bare port or ``host:port``. The
    viewer is probed before connecting: if none listens (or no display can show a spawned
    one) the sink says so once through ``notify`` and keeps writing the file. The file is
    written under a temporary name and renamed on :meth:`close`; after a failed run (an
    exception or a Ctrl-C inside ``with``) what was streamed is kept as ``<name>.partial.rrd``,
    a complete recording of the part that ran, and ``notify`` says so.

    Pass :meth:`on_chunk` (or the sink itself) as ``simulate(..., on_chunk=...)``: it takes a
    SimResult holding the new rows of a chunk. Several runs go into one recording with
    ``on_chunk(part, label=...)`` or ``for_run(label)``; without a label the run is named after
    ``metadata["controller"]``. The blueprint is sent whenever a run appears, so a live viewer
    shows the layout at once; ``blueprint_on_close=True`` sends it once, at :meth:`close` (each
    blueprint sent is one more blueprint store in the file).
    """

    def __init__(self, target: str | RerunTarget = "save", *, path: Path | str | None = None,
                 url: str | None = None, layout: RerunLayout | None = None,
                 application_id: str | None = None, recording_name: str | None = None,
                 notify: Callable[[str], None] | None = None, blueprint_on_close: bool = False):
        if isinstance(target, str):
            target = parse_target(target)
        elif target.mode not in MODES:
            raise RerunError(f"rerun target {target.mode!r}: choose one of {', '.join(MODES)}")
        if url is not None:
            if target.mode == "save":
                raise RerunError(f"viewer URL {url!r} given with target 'save' (file only); use "
                                 "'connect' or 'spawn'")
            target = RerunTarget(target.mode, normalise_url(url))
        self.target = target
        self.layout = layout or DEFAULT_LAYOUT
        self.path = _rrd_path(path) if path is not None else None
        self.application_id = application_id
        self.recording_name = recording_name
        self.notify = notify or _stderr
        self.viewer_url: str | None = None
        self._rec: rr.RecordingStream | None = None
        self._tmp: Path | None = None
        self._runs: dict[str, _RunLog] = {}
        self._scene: _Scene | None = None
        self._blueprint_key: tuple | None = None
        self.blueprint_on_close = blueprint_on_close
        self._closed = False
        self._prepare_viewer()

    # -------------------------------------------------------------------------- viewer side
    def _prepare_viewer(self) -> None:
        mode = self.target.mode
        if mode == "connect":
            url = self.target.url or DEFAULT_URL
            if viewer_listening(url):
                self.viewer_url = url
            else:
                self.notify(f"no Rerun viewer listens at {url}; writing the recording to the "
                            "file only (open it later with `toolkit view FILE.rrd`)")
        elif mode == "spawn":
            url = self.target.url or DEFAULT_URL
            if viewer_listening(url):
                self.viewer_url = url  # a viewer already runs there: reuse it
            elif not has_display():
                self.notify("no display to show a Rerun viewer on (DISPLAY/WAYLAND_DISPLAY "
                            "unset); writing the recording to the file only")
            else:
                try:
                    rr.spawn(port=urlparse(url).port, connect=False, hide_welcome_screen=True,
                             executable_path=str(rerun_executable()))
                except Exception as exc:  # the viewer is optional; the file is not
                    self.notify(f"could not start a Rerun viewer ({exc}); writing the file only")
                    return
                if viewer_listening(url, timeout=2.0):
                    self.viewer_url = url
                else:
                    self.notify("the spawned Rerun viewer does not listen; writing the "
                                "recording to the file only")

    def _open(self, first: SimResult) -> rr.RecordingStream:
        if self._closed:
            raise RerunError("this Rerun sink is closed; create a new LiveSink for another run")
        if self._rec is not None:
            return self._rec
        stem = _slug(_scenario_name(first, self.layout) or "run")
        if self.path is None:
            self.path = build_dir() / "rerun" / f"{stem}.rrd"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A fresh name the file sink creates itself, so the file gets the usual permissions
        # (mkstemp would make it private to its owner).
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
        rec = rr.RecordingStream(self.application_id or f"toolkit_{stem}")
        sinks = [rr.FileSink(str(self._tmp))]
        if self.viewer_url:
            sinks.append(rr.GrpcSink(self.viewer_url))
        rec.set_sinks(*sinks)
        rec.send_recording_name(self.recording_name or _scenario_name(first, self.layout) or "run")
        rec.log("/world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        self._rec = rec
        return rec

    # ---------------------------------------------------------------------------- logging
    def for_run(self, label: str) -> Callable[[SimResult], None]:
        """An ``on_chunk`` callback that logs into the run called ``label``."""
        return lambda part: self.on_chunk(part, label=label)

    def on_chunk(self, part: SimResult, label: str | None = None) -> None:
        """Log the new rows of one chunk of a run (or a whole finished run) in bulk."""
        if not isinstance(part, SimResult):
            raise RerunError(f"on_chunk expects a SimResult, got {type(part).__name__}")
        label = label or str(part.metadata.get("controller") or "run")
        rec = self._open(part)
        run = self._runs.get(label)
        if run is None:
            if not self.layout.drawn_signals() & set(part.names):
                raise RerunError(
                    f"run {label!r} has none of the signals the Rerun layout draws "
                    f"({', '.join(sorted(self.layout.drawn_signals()))}); it has "
                    f"{', '.join(part.names)}: pass a RerunLayout that names them")
            slug = _slug(label)
            if any(r.slug == slug for r in self._runs.values()):
                raise RerunError(f"run labels {label!r} and "
                                 f"{[r.label for r in self._runs.values() if r.slug == slug][0]!r}"
                                 f" map to the same entity path /world/{slug}; rename one")
            run = _RunLog(label, slug, RUN_COLOURS[len(self._runs) % len(RUN_COLOURS)],
                          self.layout)
            self._runs[label] = run
            self._log_scene_of(rec, part, run)
        run.log_rows(rec, part)
        if not self.blueprint_on_close:
            self._send_blueprint_if_changed(rec)

    __call__ = on_chunk

    def _log_scene_of(self, rec: rr.RecordingStream, part: SimResult, run: _RunLog) -> None:
        scene = _scene_of(part, self.layout, run.label)
        if scene.empty:
            return
        if self._scene is None:
            self._scene = scene
            _log_scene(rec, scene, "/world/scene")
        elif scene != self._scene:
            # A run of another scenario keeps its own map under its own path.
            _log_scene(rec, scene, f"/world/{run.slug}/scene")

    def _send_blueprint_if_changed(self, rec: rr.RecordingStream) -> None:
        key = tuple((r.slug, tuple(r.panel_units), r.has_trajectory) for r in self._runs.values())
        if key != self._blueprint_key:
            rec.send_blueprint(_blueprint(self.layout, list(self._runs.values()), self._scene))
            self._blueprint_key = key

    # ------------------------------------------------------------------------------ closing
    def close(self) -> Path:
        """Finish the recording: flush every sink and move the file into place. Returns it."""
        return self._finish(failed=None)

    def _finish(self, failed: str | None) -> Path:
        """Close the recording; ``failed`` says how the run ended early ("interrupted", ...)."""
        if self._closed:
            return self.path
        if self._rec is None:
            if failed:   # nothing was recorded: no file, nothing to say
                self._closed = True
                return self.path
            self._open(SimResult(np.zeros(0), {}, {}, {}))
        rec = self._rec
        if self._runs:
            self._send_blueprint_if_changed(rec)
        try:
            rec.flush(timeout_sec=10.0)
        except Exception as exc:  # a viewer that vanished must not cost the file
            self.notify(f"the Rerun viewer did not take all data ({exc}); the file has it")
        rec.disconnect()
        self._closed = True
        target = self.path.with_name(self.path.stem + ".partial.rrd") if failed else self.path
        os.replace(self._tmp, target)
        if failed:
            self.notify(f"{failed}; what was recorded so far is kept in {target}")
        self.path = target
        return target

    def __enter__(self) -> "LiveSink":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self._finish(failed=None)
        else:
            self._finish(failed="interrupted" if issubclass(exc_type, KeyboardInterrupt)
                         else "run failed")


def log_results(results: Mapping[str, SimResult] | SimResult, path: Path | str | None = None, *,
                spawn: bool = False, connect: str | bool | None = None,
                layout: RerunLayout | None = None, application_id: str | None = None,
                recording_name: str | None = None,
                notify: Callable[[str], None] | None = None) -> Path:
    """Log finished runs in bulk into one recording; returns the ``.rrd`` path.

    ``results`` maps a run label (e.g. ``"PD"``, ``"ENN+fuzzy"``) to its SimResult; all runs
    share the map and the time-series views so they compare side by side. The file defaults to
    ``build/rerun/<scenario>.rrd``. ``spawn=True`` also streams to a spawned viewer;
    ``connect=True`` or ``connect=URL`` to a running one (probed first, see :class:`LiveSink`).
    """
    if isinstance(results, SimResult):
        results = {str(results.metadata.get("controller") or "run"): results}
    if not results:
        raise RerunError("log_results: no results to log; pass {label: SimResult, ...}")
    if spawn and connect:
        raise RerunError("log_results: choose spawn=True or connect=URL, not both")
    if connect:
        target = RerunTarget("connect", DEFAULT_URL if connect is True else normalise_url(connect))
    else:
        target = RerunTarget("spawn" if spawn else "save")
    sink = LiveSink(target, path=path, layout=layout, application_id=application_id,
                    recording_name=recording_name, notify=notify, blueprint_on_close=True)
    with sink:
        for label, result in results.items():
            sink.on_chunk(result, label=str(label))
    return sink.path


# -------------------------------------------------------------------------------- command line


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--rerun save|spawn|connect[=URL]`` to a command (``args.rerun``: RerunTarget)."""

    def parse(text: str) -> RerunTarget:
        try:
            return parse_target(text)
        except RerunError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parser.add_argument(
        "--rerun", type=parse, default=None, metavar="save|spawn|connect[=URL]",
        help="stream the run to a Rerun recording as it is computed: save (file only), spawn "
        "(start a viewer), connect[=URL] (running viewer, default " + DEFAULT_URL + "); the "
        ".rrd file is always written")


def sink_from_args(args: argparse.Namespace, path: Path | str,
                   layout: RerunLayout | None = None) -> LiveSink | None:
    """The LiveSink the ``--rerun`` option asks for (None without ``--rerun``)."""
    target = getattr(args, "rerun", None)
    if target is None:
        return None
    return LiveSink(target, path=path, layout=layout)


# ---------------------------------------------------------------------------- viewer and files


class NoRendererError(RerunError):
    """The headless viewer cannot render on this machine: a missing system package, not a bug.

    ``problem`` is the reason in one line, with what to install.
    """

    def __init__(self, message: str, problem: str):
        super().__init__(message)
        self.problem = problem


#: The Debian/Ubuntu package with a Vulkan driver that needs no GPU (Mesa's software renderer).
VULKAN_PACKAGE = "mesa-vulkan-drivers"


def _existing_rrd(rrd: Path | str) -> Path:
    rrd = Path(rrd)
    if not rrd.is_file():
        raise RerunError(f"{rrd}: no such recording; write one with `toolkit simulate --rerun "
                         "save` or `toolkit report`")
    if rrd.suffix != ".rrd":
        raise RerunError(f"{rrd}: not a Rerun recording (expected a .rrd file)")
    return rrd


def check_complete(rrd: Path | str) -> Path:
    """``rrd`` if it is a whole Rerun recording; RerunError ("not a complete recording") if not.

    Reads the header and the closing footer only (milliseconds at any size). A foreign file has
    no Rerun header; a file cut short (copied in part, its writer killed) has no footer, and
    the viewer would wait for the rest of it forever.
    """
    rrd = _existing_rrd(rrd)
    again = "write it again (`toolkit simulate --rerun save`, `toolkit report`)"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            RrdReader(rrd)
        except Exception as exc:   # rerun raises a bare RuntimeError for a file it cannot read
            reason = (str(exc).splitlines() or [type(exc).__name__])[0]
            reason = reason.replace(f"Failed to read RRD file at {rrd}: ", "")
            raise RerunError(f"{rrd}: not a complete recording ({reason}); {again}") from None
    if any("no footer" in str(w.message) for w in caught):
        raise RerunError(f"{rrd}: not a complete recording (it ends without the footer a "
                         f"finished recording has: cut short, or its writer did not finish); "
                         f"{again}")
    return rrd


def verify(rrd: Path | str, timeout: float = 60.0) -> None:
    """Check a recording with ``rerun rrd verify``; raise RerunError with its output if it fails."""
    rrd = _existing_rrd(rrd)
    proc = subprocess.run([str(rerun_executable()), "rrd", "verify", str(rrd)],
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RerunError(f"{rrd}: rerun rrd verify rejects the file: "
                         f"{(proc.stderr or proc.stdout).strip()[-2000:]}")


def open_viewer(rrd: Path | str) -> int:
    """Open a recording in the native viewer and wait until it is closed; its exit code."""
    rrd = _existing_rrd(rrd)
    if not has_display():
        raise RerunError(f"no display to open the viewer on (DISPLAY/WAYLAND_DISPLAY unset): "
                         f"copy {rrd} to a machine with a display, or take a headless "
                         "screenshot with `toolkit view FILE.rrd --screenshot OUT.png`")
    return subprocess.call([str(rerun_executable()), str(rrd)])


# Run in a child process, so that a driver (Mesa's loads LLVM) never enters this one. Exit 0:
# Vulkan has a device; otherwise the reason on stdout.
_VULKAN_PROBE = r"""
import ctypes, sys
try:
    vk = ctypes.CDLL("libvulkan.so.1")
except OSError:
    sys.exit("the Vulkan loader libvulkan.so.1 is not installed")
class InstanceCreateInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p), ("flags", ctypes.c_uint32),
                ("pApplicationInfo", ctypes.c_void_p), ("enabledLayerCount", ctypes.c_uint32),
                ("ppEnabledLayerNames", ctypes.c_void_p),
                ("enabledExtensionCount", ctypes.c_uint32),
                ("ppEnabledExtensionNames", ctypes.c_void_p)]
instance = ctypes.c_void_p()
code = vk.vkCreateInstance(ctypes.byref(InstanceCreateInfo(1)), None, ctypes.byref(instance))
if code != 0:
    name = {-9: "VK_ERROR_INCOMPATIBLE_DRIVER", -3: "VK_ERROR_INITIALIZATION_FAILED"}
    sys.exit(f"the Vulkan loader finds no driver, {name.get(code, code)}")
count = ctypes.c_uint32(0)
code = vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), None)
vk.vkDestroyInstance(instance, None)
if code != 0 or count.value == 0:
    sys.exit("the Vulkan driver finds no device")
"""

#: Environment variables that change which Vulkan driver the loader finds.
_VULKAN_ENV = ("VK_ICD_FILENAMES", "VK_DRIVER_FILES", "VK_ADD_DRIVER_FILES", "LD_LIBRARY_PATH")


def renderer_problem() -> str | None:
    """Why the headless viewer cannot render here (one line, with what to install), or None.

    On Linux the viewer renders with Vulkan: the check creates a Vulkan instance and counts
    its devices, in a child process and with the environment the viewer gets (so
    ``VK_ICD_FILENAMES=/nonexistent`` hides a driver from both). About 0.1 s; remembered per
    environment. Other systems render with their own API and are not checked.
    """
    if sys.platform != "linux":
        return None
    return _vulkan_problem(tuple(os.environ.get(k) for k in _VULKAN_ENV))


@functools.lru_cache(maxsize=8)
def _vulkan_problem(environment: tuple) -> str | None:
    try:
        probe = subprocess.run([sys.executable, "-c", _VULKAN_PROBE], capture_output=True,
                               text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return None   # a slow driver is still a driver: let the viewer try
    if probe.returncode == 0:
        return None
    lines = (probe.stderr or probe.stdout).strip().splitlines()
    detail = lines[-1] if lines else f"the check exits with code {probe.returncode}"
    return (f"no Vulkan driver for the headless viewer ({detail}); install one, e.g. "
            f"`apt-get install {VULKAN_PACKAGE}`")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


#: How long the headless viewer's start-up notice stays on screen [s] (measured: ~3 s).
STARTUP_NOTICE_SECONDS = 5.0

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _viewer_says(log_file: Path) -> str:
    """What the viewer logged that explains a failure: its panic or errors, else its last lines."""
    try:
        lines = [_ANSI.sub("", line).strip()
                 for line in log_file.read_text(errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [line for line in lines if line]
    telling = [line for line in lines if "panicked at" in line or " ERROR " in line]
    shown = " | ".join(telling or lines[-3:])
    return f"; the viewer says: {shown[:600]}" if shown else ""


def _loading_failed(log_file: Path) -> bool:
    try:
        return "Failed to load" in log_file.read_text(errors="replace")
    except OSError:
        return False


#: Two screenshots show the same picture when they have the same size, at most this fraction of
#: their pixels differs by more than SAME_PICTURE_LEVELS (of 255) in a channel, and the mean
#: difference is below one level. Software renderers differ between machines by single pixels
#: at edges; a changed curve, layout or text changes thousands.
SAME_PICTURE_PIXELS = 1e-3
SAME_PICTURE_LEVELS = 24


def same_picture(a: bytes, b: bytes) -> bool:
    """True if the PNG images ``a`` and ``b`` show the same picture up to renderer noise."""
    from PIL import Image, UnidentifiedImageError

    try:
        pa_, pb_ = (np.asarray(Image.open(io.BytesIO(x)).convert("RGB"), dtype=np.int16)
                    for x in (a, b))
    except (UnidentifiedImageError, OSError, ValueError):
        return False
    if pa_.shape != pb_.shape:
        return False
    diff = np.abs(pa_ - pb_)
    return bool((diff.max(axis=2) > SAME_PICTURE_LEVELS).mean() <= SAME_PICTURE_PIXELS
                and diff.mean() < 1.0)


def screenshot(rrd: Path | str, png: Path | str, *, size: tuple[int, int] = (1600, 900),
               timeout: float = 120.0, like: Path | str | None = None) -> Path:
    """Render a recording in the real viewer, headless, and save a PNG (atomic). Returns it.

    Checks first that the file is a complete recording (:func:`check_complete`) and that the
    viewer can render here (:func:`renderer_problem`; :class:`NoRendererError` if not). Then
    starts ``rerun --headless`` on a free port with the file, waits until the viewer reports
    the recording loaded, and asks it for a screenshot. (``rerun --screenshot-to`` alone fires
    before the chunks of a multi-megabyte recording have arrived and shows empty plots.) Needs
    a Vulkan driver; without a GPU, Mesa's software one (Debian: ``mesa-vulkan-drivers``).
    ``size`` is the window size in logical points; ``timeout`` bounds the whole job [s]. If
    ``like`` is a PNG showing the same picture (:func:`same_picture`), its bytes are written,
    so a regenerated picture changes only when what it shows changes, not with the renderer's
    last bits on another machine.
    """
    # The viewer-control client is experimental in rerun 0.41: loaded only for screenshots.
    from rerun.experimental import ViewerClient

    rrd = check_complete(rrd).resolve()
    png = Path(png)
    writable_dir(png.parent, RerunError, "--screenshot")   # before the viewer renders, not after
    problem = renderer_problem()
    if problem:
        raise NoRendererError(f"{rrd}: no screenshot: {problem}", problem)
    port = _free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with tempfile.TemporaryDirectory(prefix="toolkit-viewer-") as tmp:
        log_file = Path(tmp) / "viewer.log"
        with open(log_file, "w") as log:
            viewer = subprocess.Popen(
                [str(rerun_executable()), "--headless", "--port", str(port),
                 "--hide-welcome-screen", "--window-size", f"{size[0]}x{size[1]}", str(rrd)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        try:
            frame = _capture(viewer, ViewerClient, url, rrd, log_file, timeout)
        finally:
            viewer.terminate()
            try:
                viewer.wait(timeout=10)
            except subprocess.TimeoutExpired:
                viewer.kill()
                viewer.wait()
    if like is not None and Path(like).is_file():
        previous = Path(like).read_bytes()
        if same_picture(frame, previous):
            frame = previous
    atomic_write(png, frame)
    return png


def _capture(viewer: subprocess.Popen, client_type, url: str, rrd: Path, log_file: Path,
             timeout: float) -> bytes:
    """The PNG bytes of the loaded, fully painted viewer; RerunError naming what went wrong."""
    deadline = time.monotonic() + timeout

    def fail(why: str) -> RerunError:
        return RerunError(f"{rrd}: no screenshot: {why}{_viewer_says(log_file)}")

    def stopped() -> RerunError | None:
        try:
            code = viewer.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            return None
        return fail(f"the headless viewer stopped (exit code {code})")

    while not viewer_listening(url):
        if viewer.poll() is not None:
            raise fail(f"the headless viewer stopped (exit code {viewer.returncode})")
        if time.monotonic() > deadline:
            raise fail(f"the headless viewer did not start within {timeout:g} s")
        time.sleep(0.05)
    try:
        client = client_type(url)
        while True:
            state = client.get_state()
            if state.recordings and all(r.timelines for r in state.recordings) \
                    and not state.loading:
                break
            if _loading_failed(log_file):
                raise fail("the viewer cannot load the recording")
            if time.monotonic() > deadline:
                raise fail(f"the recording did not finish loading within {timeout:g} s")
            time.sleep(0.1)
        # The viewer paints progressively (plots fill in) and shows a start-up notice that
        # stays a few seconds before it fades: wait out the notice, then until two consecutive
        # frames agree, so the picture is the same from run to run. The notice is counted from
        # the first painted frame: on a busy machine that comes seconds after the recording
        # is loaded (seen: a notice still in the picture when counted from the loading).
        frame, previous = client.take_screenshot(), None
        notice_gone = time.monotonic() + STARTUP_NOTICE_SECONDS
        while (frame != previous or time.monotonic() < notice_gone) \
                and time.monotonic() < deadline:
            time.sleep(0.3)
            frame, previous = client.take_screenshot(), frame
        broken = [f"{view.name}: {r.summary}" for view in client.get_state().views
                  for r in view.reports if r.severity == "error"]
    except (OSError, RuntimeError) as exc:
        # The control connection broke: the viewer died under it (a panic while rendering),
        # which is a viewer failure, never a disk problem.
        raise (stopped() or fail(f"the viewer's control connection failed ({exc})")) from None
    if not frame:
        raise fail("the viewer returned an empty image")
    if broken:
        raise RerunError(f"{rrd}: the viewer cannot draw {'; '.join(broken)}")
    return frame
