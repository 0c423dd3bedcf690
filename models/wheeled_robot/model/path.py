"""Shortest path around inflated circular obstacles, its time law and its SX evaluation (§2.6).

Planning is plain geometry at construction time: a tangent line from the start to the first
obstacle's circle (obstacle radius R + desired clearance ρ_d), an arc, a common tangent to the
next circle (external when both are bypassed on the same side, internal otherwise), …, and a
tangent line to the goal. Only obstacles in the way are bypassed: those the straight line (or a
detour already planned) passes closer than ρ_d. They are visited in the order of their
projection on the start→goal line; one whose centre lies left of that line is passed
counter-clockwise (the robot keeps it on its left), any other clockwise. Where that rule finds
no chain clear of every bypassed obstacle (two close obstacles offset to opposite sides leave no
room for a slalom), the shortest chain over all choices of sides is taken. Consecutive segments
share their tangent (C¹).

Evaluation is CasADi SX on the path's numbers (:class:`PathTables`, runtime parameters of a
compiled step): the segment is selected by arc length, and the arc length follows the min-jerk
law s(t) = L·s_mj(t/T_r). The table sizes are a capacity of the obstacle count (room for every
path around up to 8 obstacles, growing in steps beyond, :func:`table_rows`), padded with inert
rows, so moving an obstacle, the start or the goal changes numbers, not the compiled code.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Union

import casadi as ca
import numpy as np

from toolkit.errors import ScenarioError

from .force_field import obstacle_rows

#: Geometric tolerance [m] of the planner's consistency checks.
_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Line:
    """A straight segment from ``start`` to ``end`` (points [m])."""

    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def length(self) -> float:
        """Length [m]."""
        return math.dist(self.start, self.end)

    @property
    def heading(self) -> float:
        """Direction of travel [rad]."""
        return math.atan2(self.end[1] - self.start[1], self.end[0] - self.start[0])

    @property
    def start_heading(self) -> float:
        return self.heading

    @property
    def end_heading(self) -> float:
        return self.heading

    def distance_to(self, point) -> float:
        """Shortest distance [m] from ``point`` to the segment."""
        a, b, q = np.asarray(self.start), np.asarray(self.end), np.asarray(point, dtype=float)
        ab = b - a
        fraction = np.clip(np.dot(q - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        return float(np.linalg.norm(q - (a + fraction * ab)))

    def evaluate(self, sigma):
        """Point, unit tangent and curvature vector (d²p/ds²) at arc length ``sigma`` [m] (SX)."""
        direction = ca.DM([math.cos(self.heading), math.sin(self.heading)])
        return ca.DM(self.start) + sigma * direction, direction, ca.DM.zeros(2)


@dataclass(frozen=True)
class Arc:
    """A circular arc: ``centre`` [m], ``radius`` [m], ``start_angle`` [rad] of the first point
    seen from the centre, and signed ``sweep`` [rad] (positive counter-clockwise)."""

    centre: tuple[float, float]
    radius: float
    start_angle: float
    sweep: float

    @property
    def direction(self) -> int:
        """+1 counter-clockwise, −1 clockwise."""
        return 1 if self.sweep >= 0 else -1

    @property
    def length(self) -> float:
        """Length [m]."""
        return self.radius * abs(self.sweep)

    def point_at_angle(self, angle: float) -> tuple[float, float]:
        return (self.centre[0] + self.radius * math.cos(angle),
                self.centre[1] + self.radius * math.sin(angle))

    @property
    def start(self) -> tuple[float, float]:
        return self.point_at_angle(self.start_angle)

    @property
    def end(self) -> tuple[float, float]:
        return self.point_at_angle(self.start_angle + self.sweep)

    @property
    def start_heading(self) -> float:
        """Direction of travel at the first point [rad]."""
        return _wrap(self.start_angle + self.direction * math.pi / 2)

    @property
    def end_heading(self) -> float:
        """Direction of travel at the last point [rad]."""
        return _wrap(self.start_angle + self.sweep + self.direction * math.pi / 2)

    def distance_to(self, point) -> float:
        """Shortest distance [m] from ``point`` to the arc."""
        qx, qy = point[0] - self.centre[0], point[1] - self.centre[1]
        along = (self.direction * (math.atan2(qy, qx) - self.start_angle)) % (2 * math.pi)
        if along <= abs(self.sweep):
            return abs(math.hypot(qx, qy) - self.radius)
        return min(math.dist(point, self.start), math.dist(point, self.end))

    def evaluate(self, sigma):
        """Point, unit tangent and curvature vector (d²p/ds²) at arc length ``sigma`` [m] (SX)."""
        angle = self.start_angle + self.direction * sigma / self.radius
        radial = ca.vertcat(ca.cos(angle), ca.sin(angle))
        tangent = self.direction * ca.vertcat(-ca.sin(angle), ca.cos(angle))
        return ca.DM(self.centre) + self.radius * radial, tangent, -radial / self.radius


Segment = Union[Line, Arc]


@dataclass(frozen=True)
class PlannedPath:
    """A C¹ chain of lines and arcs for the task point, from start to goal."""

    segments: tuple[Segment, ...]

    @property
    def length(self) -> float:
        """Total length L [m]."""
        return sum(s.length for s in self.segments)

    @property
    def start_heading(self) -> float:
        """Direction of the first segment [rad]: the feasible heading's initial value."""
        return self.segments[0].start_heading

    @property
    def breakpoints(self) -> np.ndarray:
        """Arc length at the start of each segment and at the end, [m] (n_segments + 1)."""
        return np.concatenate([[0.0], np.cumsum([s.length for s in self.segments])])

    def clearance(self, obstacle) -> float:
        """Minimum clearance [m] of the path to the surface of ``obstacle`` = (x, y, R)."""
        ox, oy, radius = obstacle
        return min(s.distance_to((ox, oy)) for s in self.segments) - radius


def plan_path(start, goal, obstacles=(), clearance: float = 0.0) -> PlannedPath:
    """Plan the shortest path of the task point from ``start`` to ``goal`` ((x, y) [m]; a third
    component such as a heading is ignored).

    Each obstacle (x, y, R) [m] in the way is bypassed on a circle of radius R + ``clearance``
    [m] (ρ_d); an obstacle the path clears by ρ_d anyway is left alone. Without obstacles in the
    way the path is the straight line. Raises :class:`ScenarioError` when the start
    or goal lies inside an inflated obstacle or the circles leave no tangent path.
    """
    start = _point(start, "start")
    goal = _point(goal, "goal")
    if math.dist(start, goal) <= _TOLERANCE:
        raise ScenarioError(f"path planner: start {start} and goal {goal} coincide; "
                            "give a goal away from the start")
    rows = obstacle_rows(obstacles)
    if not (math.isfinite(clearance) and clearance >= 0):
        raise ScenarioError(f"path planner: desired clearance {clearance!r} m must be >= 0")
    for i, (ox, oy, radius) in enumerate(rows):
        for name, p in (("start", start), ("goal", goal)):
            if math.dist(p, (ox, oy)) < radius + clearance - _TOLERANCE:
                raise ScenarioError(
                    f"path planner: the {name} {p} lies within {radius + clearance:g} m "
                    f"(radius + desired clearance) of obstacle #{i} at ({ox:g}, {oy:g}); "
                    f"move the {name} or the obstacle")
    # Only obstacles in the way are bypassed: start from the straight line and add every
    # obstacle the current path passes closer than ρ_d, until none is left (a detour can bring
    # another obstacle into the way). An obstacle off the route must not bend the shortest path.
    bypassed: set[int] = set()
    while True:
        path = _keeping_clear(start, goal, rows, bypassed, clearance)
        in_the_way = {i for i, row in enumerate(rows)
                      if i not in bypassed and path.clearance(row) < clearance - 1e-9}
        if not in_the_way:
            break
        bypassed |= in_the_way
    for i, row in enumerate(rows):
        if path.clearance(row) < clearance - 1e-9:
            raise ScenarioError(
                f"path planner: the planned path passes {path.clearance(row):.4g} m from "
                f"obstacle #{i} at ({row[0]:g}, {row[1]:g}), less than the desired clearance "
                f"{clearance:g} m (overlapping or out-of-order obstacles); move the obstacles "
                "apart")
    return path


def _keeping_clear(start, goal, rows, bypassed, clearance: float) -> PlannedPath:
    """The chain around ``bypassed`` by the side rule; if that chain has no tangent or cuts into
    a bypassed obstacle's ρ_d circle (e.g. two close obstacles offset to opposite sides of the
    line, which no slalom fits between), the shortest chain over every choice of sides that
    keeps clear of them all. With no such chain, the side rule's problem is raised."""
    def clear(path: PlannedPath) -> bool:
        return all(path.clearance(rows[i]) >= clearance - 1e-9 for i in bypassed)

    try:
        path = _chain(start, goal, rows, bypassed, clearance)
        if clear(path):
            return path
        problem = None
    except ScenarioError as exc:
        problem = exc
    candidates = []
    for sides in itertools.product((True, False), repeat=len(bypassed)):
        try:
            candidate = _chain(start, goal, rows, bypassed, clearance,
                               dict(zip(sorted(bypassed), sides)))
        except ScenarioError:
            continue
        if clear(candidate):
            candidates.append(candidate)
    if candidates:
        return min(candidates, key=lambda c: c.length)
    if problem is not None:
        raise problem
    return path


def _chain(start, goal, rows, bypassed, clearance: float,
           counter_clockwise: dict[int, bool] | None = None) -> PlannedPath:
    """The C¹ line–arc chain from ``start`` to ``goal`` around the obstacles ``bypassed``
    (indices into ``rows``), visited in the order of their projection on the start→goal line,
    each passed counter-clockwise if ``counter_clockwise[i]``, by default if its centre lies
    left of the line."""
    direction = np.subtract(goal, start)
    order = sorted(bypassed,
                   key=lambda i: float(np.dot(np.subtract(rows[i][:2], start), direction)))
    # A node is a circle with signed radius k = ±(R + ρ_d) (+ counter-clockwise); points have 0.
    nodes = [(start, 0.0, None)]
    for i in order:
        ox, oy, radius = rows[i]
        if counter_clockwise is None:
            left = direction[0] * (oy - start[1]) - direction[1] * (ox - start[0]) > 0
        else:
            left = counter_clockwise[i]
        nodes.append(((ox, oy), (1.0 if left else -1.0) * (radius + clearance), i))
    nodes.append((goal, 0.0, None))

    tangents = [_tangent(a, b) for a, b in zip(nodes[:-1], nodes[1:])]
    segments: list[Segment] = []
    for k, (first, last) in enumerate(tangents):
        if k > 0:
            centre, signed_radius, _ = nodes[k]
            segments.append(_arc(centre, signed_radius, tangents[k - 1][1], first))
        segments.append(Line(first, last))
    return PlannedPath(tuple(s for s in segments if s.length > _TOLERANCE))


def _point(value, name: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in value[:2])
    except (TypeError, ValueError, IndexError):
        raise ScenarioError(
            f"path planner: {name} must be (x, y) in metres, got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ScenarioError(f"path planner: {name} must be finite, got ({x}, {y})")
    return x, y


def _tangent(node_a, node_b) -> tuple[tuple[float, float], tuple[float, float]]:
    """Tangent points of the line leaving oriented circle ``node_a`` and entering ``node_b``.

    With u the line's direction and n its left normal, a circle of signed radius k is touched at
    C − k n; requiring the connecting line to be parallel to u gives sin(θ − β) = (k_a − k_b)/|D|.
    """
    (centre_a, ka, ia), (centre_b, kb, ib) = node_a, node_b
    dx, dy = centre_b[0] - centre_a[0], centre_b[1] - centre_a[1]
    distance = math.hypot(dx, dy)
    ratio = (ka - kb) / distance if distance > 0 else math.inf
    if abs(ratio) > 1:
        names = " and ".join(f"obstacle #{i}" if i is not None else "an end point"
                             for i in (ia, ib))
        raise ScenarioError(f"path planner: no tangent path between {names}: their inflated "
                            "circles overlap; move the obstacles apart or reduce the clearance")
    theta = math.atan2(dy, dx) + math.asin(ratio)
    normal = (-math.sin(theta), math.cos(theta))
    return ((centre_a[0] - ka * normal[0], centre_a[1] - ka * normal[1]),
            (centre_b[0] - kb * normal[0], centre_b[1] - kb * normal[1]))


def _arc(centre, signed_radius: float, entry, leave) -> Arc:
    direction = 1.0 if signed_radius > 0 else -1.0
    a_in = math.atan2(entry[1] - centre[1], entry[0] - centre[0])
    a_out = math.atan2(leave[1] - centre[1], leave[0] - centre[0])
    sweep = direction * ((direction * (a_out - a_in)) % (2 * math.pi))
    return Arc(tuple(centre), abs(signed_radius), a_in, sweep)


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


# ------------------------------------------------------------------------------ path tables
#: Numbers per row of a line table: s_begin, s_end, length, last, x0, y0, u_x, u_y.
LINE_WIDTH = 8
#: Numbers per row of an arc table: s_begin, s_end, length, last, c_x, c_y, R, start angle,
#: direction (+1 counter-clockwise, −1 clockwise).
ARC_WIDTH = 9


#: The path tables have room for every path around up to this many obstacles; beyond, for
#: paths bypassing up to the next of 8, 16, 32, ... of them (see :func:`table_rows`).
CAPACITY_STEP = 8


def segment_slots(n_obstacles: int) -> tuple[int, int]:
    """(line rows, arc rows) of the path tables for ``n_obstacles``: every path the planner can
    return around them fits (n + 1 lines, n arcs), so the table sizes are structure, not data."""
    return n_obstacles + 1, n_obstacles


def table_rows(path: PlannedPath, n_obstacles: int) -> tuple[int, int]:
    """(line rows, arc rows) of the path tables of ``path``, planned around ``n_obstacles``: the
    capacity that makes the table sizes depend on the obstacle count, not on the placement.

    Up to :data:`CAPACITY_STEP` obstacles, room for every path around them
    (:func:`segment_slots`): any placement of them fits the same tables. With more obstacles
    the room grows in steps, so that a path bypassing a few of many obstacles does not evaluate
    a padding row per obstacle: room for paths bypassing up to the next of 8, 16, 32, ...
    obstacles that holds this one (at most all of them). Each bypassed obstacle adds at most one
    arc and one line, so room for b obstacles is b + 1 lines and b arcs.
    """
    lines = sum(isinstance(s, Line) for s in path.segments)
    needed = max(len(path.segments) - lines, lines - 1, 0)
    room = CAPACITY_STEP
    while room < needed:
        room *= 2
    return segment_slots(max(needed, min(room, n_obstacles)))


@dataclass(frozen=True)
class PathTables:
    """A planned path as numbers: a line table and an arc table (one row per segment, padded
    with zero-length rows) and the length L [m] of the time law with the arc length at the end
    of the last segment (equal to L up to round-off).

    Row ``[s_begin, s_end, length, last, geometry...]`` [m]: the segment is active for
    s_begin ≤ s < s_end, the one with ``last`` = 1 also for s ≥ s_end. Padding rows have zero
    length and are never active. The geometry is (x0, y0, u_x, u_y) of a line (start point,
    unit direction) and (c_x, c_y, R, start angle [rad], direction ±1) of an arc.
    """

    lines: np.ndarray   # (n_lines, LINE_WIDTH)
    arcs: np.ndarray    # (n_arcs, ARC_WIDTH)
    span: np.ndarray    # (2,): L [m], s at the end of the last segment [m]


def path_tables(path: PlannedPath, n_lines: int | None = None,
                n_arcs: int | None = None) -> PathTables:
    """The :class:`PathTables` of ``path``, padded to ``n_lines`` and ``n_arcs`` rows (default:
    just enough). Raises :class:`ScenarioError` when the path has more segments than rows."""
    breakpoints = path.breakpoints
    lines, arcs = [], []
    last = len(path.segments) - 1
    for k, segment in enumerate(path.segments):
        head = [breakpoints[k], breakpoints[k + 1], segment.length, 1.0 if k == last else 0.0]
        if isinstance(segment, Line):
            lines.append(head + [*segment.start, math.cos(segment.heading),
                                 math.sin(segment.heading)])
        else:
            arcs.append(head + [*segment.centre, segment.radius, segment.start_angle,
                                float(segment.direction)])
    # At least one line row: the evaluation starts from the line table.
    n_lines = max(len(lines), 1) if n_lines is None else n_lines
    n_arcs = len(arcs) if n_arcs is None else n_arcs
    if len(lines) > n_lines or len(arcs) > n_arcs:
        raise ScenarioError(f"path tables: the path has {len(lines)} lines and {len(arcs)} arcs, "
                            f"more than the {n_lines} and {n_arcs} rows of the structure")
    # Padding rows: zero length at s = 0, never active (s ≥ 0 and s < 0 never both hold); an
    # arc keeps a radius of 1 so that its (unused) evaluation stays finite.
    lines += [[0.0] * 4 + [0.0, 0.0, 1.0, 0.0]] * (n_lines - len(lines))
    arcs += [[0.0] * 4 + [0.0, 0.0, 1.0, 0.0, 1.0]] * (n_arcs - len(arcs))
    return PathTables(np.array(lines, dtype=float).reshape(n_lines, LINE_WIDTH),
                      np.array(arcs, dtype=float).reshape(n_arcs, ARC_WIDTH),
                      np.array([path.length, breakpoints[-1]]))


@functools.lru_cache(maxsize=None)
def _row_selector(width: int) -> ca.Function:
    """(s, row) -> [row; 1] when the row is active at arc length s, else zeros: summed over a
    table's rows this gives the active row (and a flag), one exact copy of its numbers."""
    s, row = ca.SX.sym("s"), ca.SX.sym("row", width)
    begin, end, last = row[0], row[1], row[3]
    active = ca.logic_and(s >= begin, ca.logic_or(s < end, last))
    return ca.Function(f"path_row_{width}", [s, row], [ca.if_else(active, ca.vertcat(row, 1), 0)])


_TABLE_MAPS: dict[tuple[int, int], ca.Function] = {}


#: Up to this many rows a table's selection is unrolled into the step (a few comparisons per
#: row, cheaper than the calls of a loop: 17 % fewer instructions per E4 step); beyond it, one
#: loop over the rows keeps the generated C independent of the count. As for the obstacles
#: (:data:`~.force_field.INLINE_OBSTACLES`).
INLINE_ROWS = 16


def _active_row(table, width: int, rows: int, s):
    """The active row of a table of ``rows`` rows (flat, row after row) and a 0/1 flag:
    unrolled for a few rows, one loop over the rows in the generated C beyond that. Either way
    the sum of one active row and zeros, the same numbers bit for bit."""
    if rows <= INLINE_ROWS:
        select = _row_selector(width)
        flat = ca.reshape(table, width, rows)
        picked = 0
        for k in range(rows):
            picked = picked + select(s, flat[:, k])
        return picked[:width], picked[width]
    key = (width, rows)
    if key not in _TABLE_MAPS:
        _TABLE_MAPS[key] = _row_selector(width).map(f"path_rows_{width}_{rows}", "serial", rows,
                                                    [0], [0])
    picked = _TABLE_MAPS[key].call([s, ca.reshape(table, width, rows)], False, True)[0]
    return picked[:width], picked[width]


def evaluate_tables(lines, arcs, s_end, s, n_lines: int, n_arcs: int):
    """Point p(s), unit tangent p'(s) and curvature vector p''(s) (2×1 each) at arc length s [m]
    of a path given as tables (SX or DM, flat row after row, see :class:`PathTables`).

    ``s`` is clamped to [0, ``s_end``]. The active segment is picked by its arc-length range
    (no Python branching on the numbers) and only that one is evaluated.
    """
    s = ca.fmin(ca.fmax(s, 0), s_end)
    line, on_line = _active_row(lines, LINE_WIDTH, n_lines, s)
    begin, length, g = line[0], line[2], line[4:]
    sigma = ca.fmin(ca.fmax(s - begin, 0), length)
    direction = g[2:4]
    result = ca.vertcat(g[0:2] + sigma * direction, direction, ca.SX.zeros(2))
    if n_arcs:
        arc, _ = _active_row(arcs, ARC_WIDTH, n_arcs, s)
        begin, length, g = arc[0], arc[2], arc[4:]
        # R + 1 where no arc is active, so that the unused arc evaluation stays finite.
        radius, sense = g[2] + on_line, g[4]
        sigma = ca.fmin(ca.fmax(s - begin, 0), length)
        angle = g[3] + sense * sigma / radius
        radial = ca.vertcat(ca.cos(angle), ca.sin(angle))
        tangent = sense * ca.vertcat(-ca.sin(angle), ca.cos(angle))
        on_arc = ca.vertcat(g[0:2] + radius * radial, tangent, -radial / radius)
        result = ca.if_else(on_line, result, on_arc)
    return result[0:2], result[2:4], result[4:6]


def evaluate_path(path: PlannedPath, s):
    """Point p(s), unit tangent p'(s) and curvature vector p''(s) (2×1 each) at arc length s [m].

    ``s`` may be SX; it is clamped to [0, L]. Evaluated from the path's tables
    (:func:`path_tables`), as the compiled reference does.
    """
    tables = path_tables(path)
    return evaluate_tables(ca.DM(tables.lines.ravel()), ca.DM(tables.arcs.ravel()),
                           tables.span[1], s, len(tables.lines), len(tables.arcs))


def min_jerk(t, duration):
    """Min-jerk profile s_mj and its time derivatives at time t [s] over ``duration`` T [s].

    s_mj(τ) = 10τ³ − 15τ⁴ + 6τ⁵ with τ = clamp(t/T, 0, 1); returns (s, ṡ [1/s], s̈ [1/s²]).
    """
    tau = ca.fmin(ca.fmax(t / duration, 0), 1)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    sdot = 30 * tau**2 * (1 - tau) ** 2 / duration
    sddot = 60 * tau * (1 - 3 * tau + 2 * tau**2) / duration**2
    return s, sdot, sddot


def path_reference(path: PlannedPath, t, ramp_time):
    """Position, velocity and acceleration (2×1 each; m, m/s, m/s²) on the path at time t [s].

    The arc length follows s = L·s_mj(t/T_r) with T_r = ``ramp_time`` [s].
    """
    tables = path_tables(path)
    return tables_reference(ca.DM(tables.lines.ravel()), ca.DM(tables.arcs.ravel()),
                            ca.DM(tables.span), t, ramp_time, len(tables.lines),
                            len(tables.arcs))


def tables_reference(lines, arcs, span, t, ramp_time, n_lines: int, n_arcs: int):
    """:func:`path_reference` of a path given as tables (SX or DM; see :class:`PathTables`):
    ``span`` = (L [m], s at the end of the last segment [m])."""
    shape, shape_dot, shape_ddot = min_jerk(t, ramp_time)
    length = span[0]
    point, tangent, curvature = evaluate_tables(lines, arcs, span[1], length * shape,
                                                n_lines, n_arcs)
    speed, accel = length * shape_dot, length * shape_ddot
    return point, tangent * speed, curvature * speed**2 + tangent * accel


def sample_path(path: PlannedPath, spacing: float = 0.005) -> np.ndarray:
    """Points (N×2, [m]) along the path every ``spacing`` [m] or less, both ends included."""
    if not spacing > 0:
        raise ScenarioError(f"sample_path: spacing must be > 0 m, got {spacing!r}")
    count = max(2, int(math.ceil(path.length / spacing)) + 1)
    s = ca.SX.sym("s")
    point = ca.Function("path_point", [s], [evaluate_path(path, s)[0]])
    return np.array(point.map(count)(np.linspace(0.0, path.length, count))).T

