"""The wheeled robot's Rerun layout: the map (obstacles, zones, path, robot, trajectory, force)
and the time-series panels of Figs. 2–9 of the paper, then control and adaptation signals.

Declared by the package (``ModelPackage.rerun_layout``) and passed by every robot caller::

    from toolkit.models.wheeled_robot.reproduction.rerun_layout import LAYOUT
    log_results({"PD": res_pd, "ENN+fuzzy": res_enn}, layout=LAYOUT)

It reads the Fig. 1 signal contract: ``q`` (axle midpoint x, y, heading phi) places the robot,
``Z``/``Z_d`` are the task point and its reference, ``F`` the virtual force, ``S`` the selection
switch; the map comes from ``metadata["scenario"]`` (``obstacles`` [[x, y, R]],
``influence_width`` rho0, ``desired_clearance`` rho_d, ``goal``), ``metadata["path"]`` and
``metadata["robot"]`` (``r``, ``l``, ``d`` [m]). Entity paths::

    /world/scene/obstacles          obstacle discs (centre, radius) [m]
    /world/scene/influence_zones    outlines at radius R + rho0 [m]
    /world/scene/desired_clearance  outlines at radius R + rho_d [m]
    /world/scene/path, goal         planned path and goal of the task point [m]
    /world/<run>/robot              axle-midpoint pose over time; body|wheels|heading (static)
    /world/<run>/task_point, reference, trajectory, force (drawn at 0.05 m/N)
    /signals/position/x ...         Fig. 2 (x, x_d), force_error/x (Fig. 5), wheel_angles/...
"""

from __future__ import annotations

import math
import numbers
from typing import Mapping

import numpy as np

from toolkit.errors import RerunError
from toolkit.result import SimResult
from toolkit.viz.rerun.layout import (Body, MapArrows, MapBoxes, MapLayout, MapPoints,
                                      MapStrips, Panel, RerunLayout, Series)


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

SCENARIO_KEY, PATH_KEY, ROBOT_KEY = "scenario", "path", "robot"
SCENE_COLOURS = {"obstacles": (110, 110, 110), "influence_zones": (230, 170, 60),
                 "desired_clearance": (120, 200, 120), "path": (200, 200, 200),
                 "goal": (255, 255, 255)}
WHEEL_COLOUR = (90, 90, 90)
#: Length of the heading arrow of a run whose metadata gives no robot dimensions [m].
HEADING_WITHOUT_ROBOT = 0.2
#: Length of the force arrow per newton of force [m/N].
FORCE_ARROW_SCALE = 0.05


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise RerunError(f"{where} = {value!r} is not a finite number; fix the run's metadata")
    return float(value)


def _circle(cx: float, cy: float, radius: float, n: int = 96) -> np.ndarray:
    ang = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.column_stack([cx + radius * np.cos(ang), cy + radius * np.sin(ang)])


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


def _strips(arrays) -> tuple:
    return tuple(tuple(map(tuple, a.tolist())) for a in arrays)


def scene(result: SimResult, label: str) -> tuple:
    """The static map of a run: obstacles, influence and clearance outlines, path, goal."""
    meta = result.metadata
    scen = meta.get(SCENARIO_KEY) or {}
    where = f"run {label!r}: metadata[{SCENARIO_KEY!r}]"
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
    widths = {key: None if scen.get(key) is None else _number(scen[key], f"{where}[{key!r}]")
              for key in ("influence_width", "desired_clearance")}
    goal = scen.get("goal")
    if goal is not None:
        if not isinstance(goal, (list, tuple)) or len(goal) < 2:
            raise RerunError(f"{where}['goal'] = {goal!r} is not [x, y, phi]")
        goal = (_number(goal[0], f"{where}['goal'][0]"), _number(goal[1], f"{where}['goal'][1]"))
    path = _path_of(meta.get(PATH_KEY) or (), f"run {label!r}: metadata[{PATH_KEY!r}]")
    c, shapes = SCENE_COLOURS, []
    if obstacles:
        shapes.append(MapPoints("obstacles", tuple((ox, oy) for ox, oy, _ in obstacles),
                                tuple(rad for _, _, rad in obstacles), c["obstacles"],
                                labels=tuple(f"obstacle {i}" for i in range(len(obstacles))),
                                show_labels=False, draw_order=5.0))
        for key in ("influence_zones", "desired_clearance"):
            width = widths["influence_width" if key == "influence_zones" else key]
            if width is not None:
                shapes.append(MapStrips(key, _strips(_circle(ox, oy, rad + width)
                                                     for ox, oy, rad in obstacles),
                                        c[key], radius=0.003, draw_order=6.0))
    if path:
        shapes.append(MapStrips("path", (path,), c["path"], radius=0.003, draw_order=8.0))
    if goal:
        shapes.append(MapPoints("goal", (goal,), 0.02, c["goal"], labels=("goal",), reach=0.0))
    return tuple(shapes)


def body(result: SimResult, label: str) -> Body:
    """The robot in its body frame: a box over the axle, the wheels (diameter 2r) at +-l/2,
    and an arrow from the axle midpoint to the task point d ahead; its heading only when the
    metadata gives no dimensions."""
    robot = result.metadata.get(ROBOT_KEY)
    if robot is None:
        return Body((MapArrows("heading", ((0.0, 0.0),), ((HEADING_WITHOUT_ROBOT, 0.0),)),),
                    warning=f"no robot dimensions in metadata[{ROBOT_KEY!r}] (r, l, d): the "
                    "robot is drawn as its heading only")
    where = f"run {label!r}: metadata[{ROBOT_KEY!r}]"
    if not isinstance(robot, Mapping) or not {"r", "l"} <= set(robot):
        raise RerunError(f"{where} = {robot!r} needs the wheel radius 'r' and wheel distance 'l' "
                         "[m] (and 'd', axle to task point)")
    r, l = (_number(robot[k], f"{where}[{k!r}]") for k in ("r", "l"))
    d = _number(robot.get("d", 0.0), f"{where}['d']")
    if r <= 0 or l <= 0:
        raise RerunError(f"{where}: r = {r} m and l = {l} m must be positive")
    return Body((MapBoxes("body", ((0.0, 0.0),), ((0.75 * r, 0.35 * l),)),
                 MapBoxes("wheels", ((0.0, l / 2), (0.0, -l / 2)), ((r, 0.1 * r),) * 2,
                          WHEEL_COLOUR),
                 MapArrows("heading", ((0.0, 0.0),), ((d if d > 0 else r, 0.0),))),
                reach=math.hypot(r, 0.5 * l + 0.1 * r))


#: The robot's map: the task point Z with its trajectory and reference Z_d, the force F.
MAP = MapLayout(pose="q", body=body, point="Z", reference="Z_d", arrow="F",
                arrow_scale=FORCE_ARROW_SCALE, scene=scene, body_entity="robot",
                point_entity="task_point", trail_entity="trajectory",
                reference_entity="reference", arrow_entity="force")

#: The robot's layout; ``S`` switches between position (1) and force (0) control.
LAYOUT = RerunLayout(panels=FIG1_PANELS, map=MAP, switches=("S",),
                     switch_meaning=((1.0, "position control"), (0.0, "force control")),
                     warnings_key="warnings", name_key=SCENARIO_KEY, label_key="controller")
