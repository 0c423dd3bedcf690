"""The robot's body in the plane: wheel contact points, a footprint circle, their clearances.

The paper's avoidance (MODEL.md §3) protects one point, the task point P_d d ahead of the axle:
the virtual force, the switch and the planned path all keep *that point* at the desired
clearance ρ_d from the obstacle surfaces. The rest of the robot is not protected, and with a
half-track b = l/2 = 0.25 m against ρ_d ≈ 0.27 m the inner wheel passes very close to an
obstacle (or into it). This module measures what the body does (MODEL.md §3.1):

* the two wheel contact points P0 ± b·n(φ) (n the left normal of the heading; + is the left
  wheel, − the right);
* a footprint circle of radius ``body_radius`` (scenario option, default
  :data:`DEFAULT_BODY_RADIUS`) around the axle midpoint P0: its clearance is
  ‖P0 − o‖ − R − body_radius.

and, for the scenario option ``keep_body_clear``, gives the obstacles inflated by the footprint
radius that the planner, the virtual force and the switch then use (:func:`avoidance_obstacles`).
The clearances are always measured to the real obstacles, from the recorded plant configuration
``q`` (axle midpoint and heading) and the task-point pose ``Z`` of a Fig. 1 run::

    body = body_clearance(result)           # per obstacle: task point, wheels, footprint
    body.minimum("wheel_L"), body.as_json()
    summary(result)                         # rho_min_task, rho_min_wheel, rho_min_body, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from toolkit.errors import ScenarioError
from toolkit.result import SignalInfo, SimResult

#: Default footprint radius [m]: half the track l = 0.5 m of both parameter sets, the smallest
#: circle about the axle midpoint that holds both wheel contact points. The paper gives no body
#: dimensions; a user with a real chassis sets the scenario option ``body_radius``.
DEFAULT_BODY_RADIUS = 0.25

#: The parts of the robot whose clearance is measured, in table order, with display labels.
PARTS = ("task_point", "wheel_R", "wheel_L", "footprint")
PART_LABELS = {"task_point": "task point", "wheel_R": "right wheel", "wheel_L": "left wheel",
               "footprint": "footprint circle"}


def body_radius(options: Mapping[str, object], where: str = "scenario") -> float:
    """The footprint radius [m] of a scenario's ``options``; a :class:`ScenarioError` naming
    ``where`` (e.g. ``file:line``) if it is not a finite number ≥ 0."""
    value = options.get("body_radius", DEFAULT_BODY_RADIUS)
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value) or value < 0):
        raise ScenarioError(f"{where}: option body_radius must be a number >= 0 (the footprint "
                            f"radius about the axle midpoint, m), got {value!r}")
    return float(value)


def avoidance_obstacles(scenario) -> list[tuple[float, float, float]]:
    """Obstacles (x, y, R) [m] as the planner, virtual force and switch of ``scenario`` see them:
    the real ones, or with option ``keep_body_clear`` each radius grown by ``body_radius``.

    With the task point held at ρ_d from the grown surface, the axle midpoint stays at least
    R + body_radius + ρ_d − d from a centre, so the footprint circle keeps ρ_d − d and each wheel
    contact point (body_radius ≥ l/2) at least as much, up to the tracking error.
    """
    grow = (body_radius(scenario.options) if scenario.options.get("keep_body_clear") else 0.0)
    return [(o.x, o.y, o.radius + grow) for o in scenario.obstacles]


# --------------------------------------------------------------------------------- geometry
def wheel_contact_points(q: np.ndarray, track: float) -> tuple[np.ndarray, np.ndarray]:
    """(right, left) wheel contact points, N×2 [m], of configurations ``q`` (N×≥3: axle midpoint
    x, y [m] and heading φ [rad]) for a wheel distance ``track`` l [m]."""
    q = np.asarray(q, dtype=float)
    half = 0.5 * float(track)
    left_normal = np.column_stack([-np.sin(q[:, 2]), np.cos(q[:, 2])])
    axle = q[:, :2]
    return axle - half * left_normal, axle + half * left_normal


def clearances(points: np.ndarray, obstacles: Sequence[Sequence[float]],
               grow: float = 0.0) -> np.ndarray:
    """N×k clearance [m] of N points (N×2) to the surfaces of k obstacles (x, y, R), each
    surface pushed out by ``grow`` [m] (a circle of that radius around each point)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.empty((points.shape[0], len(obstacles)))
    for k, (ox, oy, radius) in enumerate(obstacles):
        out[:, k] = np.hypot(points[:, 0] - ox, points[:, 1] - oy) - radius - grow
    return out


# ---------------------------------------------------------------------------------- metrics
def _run_geometry(result: SimResult, radius: float | None):
    scenario = result.metadata.get("scenario") or {}
    robot = result.metadata.get("robot") or {}
    if "l" not in robot:
        raise ScenarioError("body clearance: the run's metadata has no robot track "
                            "metadata['robot']['l']; it needs a Fig. 1 run")
    obstacles = [tuple(float(v) for v in o) for o in scenario.get("obstacles", ())]
    if radius is None:
        radius = body_radius(scenario.get("options", {}), "run metadata")
    return obstacles, float(robot["l"]), float(radius)


def part_clearances(result: SimResult, radius: float | None = None) -> dict[str, np.ndarray]:
    """Clearance time series (N×k [m], one column per obstacle) of each part in :data:`PARTS`
    to the real obstacles of a Fig. 1 run; ``radius`` [m] defaults to the run's
    ``body_radius`` option."""
    obstacles, track, radius = _run_geometry(result, radius)
    q = result["q"]
    right, left = wheel_contact_points(q, track)
    return {"task_point": clearances(result["Z"][:, :2], obstacles),
            "wheel_R": clearances(right, obstacles), "wheel_L": clearances(left, obstacles),
            "footprint": clearances(q[:, :2], obstacles, radius)}


@dataclass(frozen=True)
class BodyClearance:
    """Minimum clearance [m] over a run, per part and per obstacle (to the real obstacles)."""

    obstacles: tuple[tuple[float, float, float], ...]
    body_radius: float
    track: float
    minima: Mapping[str, tuple[float, ...]]     # part -> per obstacle [m]

    def minimum(self, part: str) -> float:
        """The smallest clearance [m] of ``part`` to any obstacle (inf without obstacles)."""
        return min(self.minima[part], default=math.inf)

    @property
    def wheels(self) -> float:
        """The smallest clearance [m] of either wheel contact point to any obstacle."""
        return min(self.minimum("wheel_R"), self.minimum("wheel_L"))

    def as_json(self) -> dict:
        """JSON-ready: footprint radius, track, and per obstacle the minimum of every part."""
        return {"body_radius": self.body_radius, "track": self.track,
                "obstacles": [{"obstacle": list(o), **{p: self.minima[p][k] for p in PARTS}}
                              for k, o in enumerate(self.obstacles)]}


def body_clearance(result: SimResult, radius: float | None = None) -> BodyClearance:
    """:class:`BodyClearance` of a Fig. 1 run (see :func:`part_clearances`)."""
    obstacles, track, radius = _run_geometry(result, radius)
    series = part_clearances(result, radius)
    minima = {p: tuple(float(v) for v in (series[p].min(axis=0) if len(result) else
                                           np.full(len(obstacles), math.nan)))
              for p in PARTS}
    return BodyClearance(tuple(obstacles), radius, track, minima)


#: The run-level body metrics :func:`summary` adds to a run's metrics, with units.
SUMMARY_UNITS = {"rho_min_task": "m", "rho_min_wheel": "m", "rho_min_body": "m",
                 "body_collision": ""}


def summary(result: SimResult) -> dict[str, float | bool]:
    """Run-level body metrics: ``rho_min_task`` (task point to the real obstacles),
    ``rho_min_wheel`` (nearest wheel contact point), ``rho_min_body`` (footprint circle) [m],
    and ``body_collision`` (a wheel contact point or the footprint touches an obstacle). NaN
    (and False) for a run without obstacles."""
    body = body_clearance(result)
    if not body.obstacles:
        return {"rho_min_task": math.nan, "rho_min_wheel": math.nan, "rho_min_body": math.nan,
                "body_collision": False}
    return {"rho_min_task": body.minimum("task_point"), "rho_min_wheel": body.wheels,
            "rho_min_body": body.minimum("footprint"),
            "body_collision": bool(min(body.wheels, body.minimum("footprint")) <= 0.0)}


def with_body_signals(result: SimResult, radius: float | None = None) -> SimResult:
    """``result`` plus the per-obstacle clearance signals ``clearance_task`` (task point to the
    real obstacles), ``clearance_wheels`` (the nearer wheel contact point) and
    ``clearance_footprint`` [m], for figures; the run's own signals are shared, not copied."""
    series = part_clearances(result, radius)
    components = tuple(f"o{k}" for k in range(series["task_point"].shape[1]))
    units = ("m",) * len(components)
    extra = {
        "clearance_task": (series["task_point"], "clearance of the task point to each obstacle"),
        "clearance_wheels": (np.minimum(series["wheel_R"], series["wheel_L"]),
                             "clearance of the nearer wheel contact point to each obstacle"),
        "clearance_footprint": (series["footprint"],
                                "clearance of the footprint circle to each obstacle"),
    }
    data, info = dict(result.data), dict(result.info)
    for name, (values, description) in extra.items():
        data[name] = values
        info[name] = SignalInfo(name, components, units, description)
    return SimResult(result.time, data, info, dict(result.metadata))
