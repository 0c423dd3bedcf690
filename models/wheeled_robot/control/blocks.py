"""Controller blocks of the paper's Fig. 1: reference, virtual force, switch, fuzzy PD, ENN, law.

Each block follows the Block contract of :mod:`toolkit.blocks.base`: ports, parameters and states
declared in ``__init__``, symbolic behaviour in ``output``/``update`` on CasADi SX. Every
assumption of the spec ([A] items) is a constructor option or a parameter whose default is the
spec's. Signal-dependent choices use ``if_else``/``fmin``/``fmax`` only.

Typical wiring (one sample, in dependency order)::

    reference ─ Z_d, Zdot_d, Zddot_d ─┬─ force_reference ─ F_d, Fdot_d, Fddot_d
    plant ─ Z, wheel_rates ─┬─ force_field ─ F, delta ─ switch ─ S, Sel, learn_*
                            └─ errors (Z, v̇, Z_d, F, F_d, …) ─ e_P, edot_P, e_F, edot_F
    e_P, edot_P ─ fuzzy_P ─ Kp_P, Kd_P;   e_P, edot_P, learn_position ─ enn_P ─ Phi_P
    e_F, edot_F ─ fuzzy_F ─ Kp_F, Kd_F;   e_F, edot_F, learn_force ─ enn_F ─ Phi_F
    everything ─ law ─ tau ─ plant
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from toolkit.blocks.base import Block, Context
from toolkit.errors import DiagramError, ModelError

from ..model.force_field import desired_clearance, obstacle_rows, virtual_force
from ..model.kinematics import point_jacobian, point_jacobian_dot, pseudo_inverse
from ..model.path import (PlannedPath, evaluate_tables, min_jerk, path_tables, plan_path,
                          table_rows, tables_reference)
from . import fuzzy
from .elman import distribution_matrix, layout_for

# Spec defaults (Appendix A) ----------------------------------------------------------------
#: Robot geometry of Table I: wheel radius r, wheel distance l, task-point offset d [m].
GEOMETRY = {"r": 0.3, "l": 0.5, "d": 0.2}
#: Table III nominal gains: K_P0 [1/s²], K_D0 [1/s].
KP0 = (3000.0, 2000.0, 1000.0)
KD0 = (80.0, 60.0, 15.0)
#: Normalisation scales of errors and error rates (§4, shared by fuzzy PD and ENN).
POSITION_ERROR_SCALE = (2.0, 2.0, math.pi / 4)   # m, m, rad
POSITION_RATE_SCALE = (2.0, 2.0, math.pi)        # m/s, m/s, rad/s
FORCE_ERROR_SCALE = (2.0, 2.0, math.pi / 4)      # N, N, rad
#: Virtual force field: stiffness k_e [N/m], influence width ρ0 [m], desired normal force [N].
STIFFNESS = 100.0
INFLUENCE_WIDTH = 0.30
DESIRED_NORMAL_FORCE = 2 * math.sqrt(2)
#: Table II force set-point (f_x [N], f_y [N], heading [rad]).
FORCE_SETPOINT = (2.0, 2.0, math.pi / 4)
#: External load h = (f1 [N], f2 [N], u [N.m]) of Table I, the controller's ĥ by default.
LOAD = (9.2, 8.7, 2.0)

_POSE_UNITS = ("m", "m", "rad")
_POSE_RATE_UNITS = ("m/s", "m/s", "rad/s")
_POSE_ACC_UNITS = ("m/s2", "m/s2", "rad/s2")
_FORCE_UNITS = ("N", "N", "rad")
_FORCE_RATE_UNITS = ("N/s", "N/s", "rad/s")
_FORCE_ACC_UNITS = ("N/s2", "N/s2", "rad/s2")
_AXES = ("x", "y", "phi")
_WHEELS = ("R", "L")


def force_rate_scale(stiffness: float = STIFFNESS) -> tuple[float, float, float]:
    """ė_s of the force branch: (2k_e, 2k_e, π) in N/s, N/s, rad/s (§4)."""
    return (2.0 * stiffness, 2.0 * stiffness, math.pi)


def wrap_angle(angle):
    """Angle wrapped to (−π, π] with atan2 [rad] (SX or number)."""
    return ca.atan2(ca.sin(angle), ca.cos(angle))


def pose_error(reference, actual):
    """reference − actual for [x, y, φ]-like 3-vectors, the third component wrapped (§2.2)."""
    difference = reference - actual
    return ca.vertcat(difference[0:2], wrap_angle(difference[2]))


def task_velocity(pose, wheel_rates, r, l, d):
    """Ż = J(φ) v̇ (3×1: m/s, m/s, rad/s) of the task point at offset d [m] (§2.1)."""
    return point_jacobian(pose[2], r, l, d) @ wheel_rates


def _labelled(block: Block, name: str, width: int, units, description: str, *, output=False,
              depends_on=None) -> None:
    labels = _AXES if width == 3 else _WHEELS if width == 2 else ()
    if output:
        block.add_output(name, width, unit=units, description=description, labels=labels,
                         depends_on=depends_on)
    else:
        block.add_input(name, width, unit=units, description=description, labels=labels)


def _add_geometry(block: Block, geometry: dict | None) -> None:
    values = dict(GEOMETRY, **(geometry or {}))
    unknown = set(values) - set(GEOMETRY)
    if unknown:
        raise DiagramError(f"block {block.name!r}: unknown geometry entries {sorted(unknown)}; "
                           f"use {', '.join(GEOMETRY)}")
    descriptions = {"r": "wheel radius", "l": "distance between the wheels",
                    "d": "task-point offset ahead of the axle (0: axle midpoint P0)"}
    for key, value in values.items():
        block.add_param(key, value, unit="m", description=descriptions[key])


def _add_field_params(block: Block, obstacles, stiffness: float, influence_width: float) -> int:
    rows = obstacle_rows(obstacles)
    if rows:
        # Without obstacles there is nothing to tune (and no zero-width parameter to declare).
        block.add_param("obstacles", np.array(rows, dtype=float).ravel(), unit="m",
                        description="obstacles (x, y, R) one after another")
    block.add_param("k_e", stiffness, unit="N/m", description="virtual stiffness k_e")
    block.add_param("rho0", influence_width, unit="m", description="influence-zone width ρ0")
    return len(rows)


def _field(ctx: Context, pose):
    obstacles = ctx.p.get("obstacles", ())
    return virtual_force(pose, obstacles, ctx.p["k_e"], ctx.p["rho0"])


def _checked_choice(block: str, option: str, value, choices: tuple) -> str:
    if value not in choices:
        raise DiagramError(f"block {block!r}: {option} = {value!r} is not one of "
                           f"{', '.join(map(repr, choices))}")
    return value


def _vector(block: str, option: str, value, width: int, *, positive=False) -> np.ndarray:
    array = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
    if array.size != width or not np.all(np.isfinite(array)) or (positive and np.any(array <= 0)):
        rule = "positive finite" if positive else "finite"
        raise DiagramError(f"block {block!r}: {option} must be {width} {rule} numbers, "
                           f"got {value!r}")
    return array


# ------------------------------------------------------------------------------- references
class ReferenceGenerator(Block):
    """Task-point reference Z_d, Ż_d, Z̈_d (§2.6).

    ``kind``:

    * ``"step"``: constant Z_d = ``goal`` (x [m], y [m], φ [rad]); derivatives zero.
    * ``"minjerk"``: Z_d = Z0 + (Z_g − Z0)·s_mj(t/T_r) from ``start`` to ``goal``.
    * ``"path"``: the planned shortest path (:func:`~.path.plan_path`) around ``obstacles``
      inflated by ``clearance`` ρ_d [m], arc length s = L·s_mj(t/T_r), and the feasible heading
      φ_r integrated by RK4 per sample from φ̇_r = (−sinφ_r ẋ_r + cosφ_r ẏ_r)/d, starting at the
      first segment's direction (or ``initial_heading`` [rad]). The goal heading is unused.
      The path's segments are parameters (``path_lines``, ``path_arcs``, ``path_span``: see
      :class:`~.path.PathTables`), padded to the capacity of the obstacle count
      (:func:`~.path.table_rows`), or to ``path_rows`` = (lines, arcs) rows (e.g.
      :func:`~.path.segment_slots` of the obstacle count: room for every path around them).
      Another start, goal, clearance or obstacle placement is then a new parameter vector,
      not a new compiled step.
    """

    kind = "reference"
    KINDS = ("step", "minjerk", "path")

    def __init__(self, name: str, kind: str = "step", *, goal=(2.0, 2.0, math.pi / 4),
                 start=(0.0, 0.0, 0.0), ramp_time: float = 5.0, obstacles=(),
                 clearance: float | None = None, task_offset: float = GEOMETRY["d"],
                 initial_heading: float | None = None,
                 path_rows: tuple[int, int] | None = None):
        super().__init__(name)
        self.reference_kind = _checked_choice(name, "kind", kind, self.KINDS)
        goal = _vector(name, "goal", goal, 3)
        start = _vector(name, "start", start, 3)
        if not ramp_time > 0:
            raise DiagramError(f"block {name!r}: ramp_time must be > 0 s, got {ramp_time!r}")
        self.path: PlannedPath | None = None
        if kind == "step":
            self.add_param("goal", goal, unit=("m", "m", "rad"), description="set-point Z_d")
        elif kind == "minjerk":
            self.add_param("start", start, unit=("m", "m", "rad"), description="start pose Z0")
            self.add_param("goal", goal, unit=("m", "m", "rad"), description="goal pose Z_g")
            self.add_param("ramp_time", ramp_time, unit="s", description="min-jerk duration T_r")
        else:
            if clearance is None:
                clearance = desired_clearance(STIFFNESS, INFLUENCE_WIDTH, DESIRED_NORMAL_FORCE)
            self.path = plan_path(start, goal, obstacles, clearance)
            self._add_path_params(self.path, path_rows or table_rows(
                self.path, len(obstacle_rows(obstacles))))
            if task_offset < 0:
                raise DiagramError(f"block {name!r}: the task-point offset d must be >= 0 m, "
                                   f"got {task_offset!r}")
            self.add_param("ramp_time", ramp_time, unit="s", description="path duration T_r")
            # d = 0 (task point on the axle): a point on the axle can only move along the
            # heading, so the feasible heading is the path tangent itself and needs no state.
            self.tangent_heading = task_offset == 0
            if not self.tangent_heading:
                self.add_param("d", task_offset, unit="m", description="task-point offset d")
                phi0 = (self.path.start_heading if initial_heading is None
                        else float(initial_heading))
                self.add_discrete_state("phi_r", phi0, unit="rad",
                                        description="feasible heading of the reference")
        _labelled(self, "Z_d", 3, _POSE_UNITS, "reference task-point pose", output=True,
                  depends_on=[])
        _labelled(self, "Zdot_d", 3, _POSE_RATE_UNITS, "reference task-point velocity", output=True,
                  depends_on=[])
        _labelled(self, "Zddot_d", 3, _POSE_ACC_UNITS, "reference acceleration", output=True,
                  depends_on=[])

    def _add_path_params(self, path: PlannedPath, rows: tuple[int, int]) -> None:
        """The planned path as parameters: the table sizes (``rows``) are structure, the
        segments' numbers tunable (moving an obstacle or the start compiles nothing while the
        path fits the tables)."""
        tables = path_tables(path, *rows)
        self.path_rows = (len(tables.lines), len(tables.arcs))
        self.add_param("path_span", tables.span, unit="m",
                       description="path length L and arc length at the end of the last segment")
        self.add_param("path_lines", tables.lines.ravel(),
                       unit=("m", "m", "m", "1", "m", "m", "1", "1") * self.path_rows[0],
                       description="line segments, rows (s_begin, s_end, length, last, x0, y0, "
                       "u_x, u_y)")
        if self.path_rows[1]:
            self.add_param("path_arcs", tables.arcs.ravel(),
                           unit=("m", "m", "m", "1", "m", "m", "m", "rad", "1") * self.path_rows[1],
                           description="arc segments, rows (s_begin, s_end, length, last, c_x, "
                           "c_y, R, start angle, direction)")

    def _path_tables(self, ctx: Context) -> tuple:
        """(lines, arcs, span, n_lines, n_arcs) of the path parameters."""
        n_lines, n_arcs = self.path_rows
        arcs = ctx.p["path_arcs"] if n_arcs else ca.SX(0, 1)
        return ctx.p["path_lines"], arcs, ctx.p["path_span"], n_lines, n_arcs

    def _position(self, ctx: Context, t):
        if self.reference_kind == "path":
            lines, arcs, span, n_lines, n_arcs = self._path_tables(ctx)
            return tables_reference(lines, arcs, span, t, ctx.p["ramp_time"], n_lines, n_arcs)
        shape, shape_dot, shape_ddot = min_jerk(t, ctx.p["ramp_time"])
        # The heading turns the short way (350° → 10° is +20°, not −340°), as the wrapped
        # heading error measures it.
        span = pose_error(ctx.p["goal"], ctx.p["start"])
        return ctx.p["start"] + span * shape, span * shape_dot, span * shape_ddot

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        if self.reference_kind == "step":
            zero = ca.SX.zeros(3)
            return {"Z_d": ctx.p["goal"], "Zdot_d": zero, "Zddot_d": zero}
        position, velocity, acceleration = self._position(ctx, ctx.t)
        if self.reference_kind == "minjerk":
            return {"Z_d": position, "Zdot_d": velocity, "Zddot_d": acceleration}
        if self.tangent_heading:
            return self._tangent_reference(ctx, position, acceleration)
        phi_r, d = ctx.xd["phi_r"], ctx.p["d"]
        phi_r_dot = feasible_heading_rate(phi_r, velocity, d)
        # φ̈_r: the time derivative of φ̇_r along the reference (chain rule through φ_r).
        phi_r_ddot = (-(ca.cos(phi_r) * velocity[0] + ca.sin(phi_r) * velocity[1]) * phi_r_dot
                      + (-ca.sin(phi_r) * acceleration[0] + ca.cos(phi_r) * acceleration[1])) / d
        return {"Z_d": ca.vertcat(position, phi_r),
                "Zdot_d": ca.vertcat(velocity, phi_r_dot),
                "Zddot_d": ca.vertcat(acceleration, phi_r_ddot)}

    def _tangent_reference(self, ctx: Context, position, acceleration) -> dict[str, ca.SX]:
        """Heading reference = path tangent direction; its rate is signed curvature × speed
        (the curvature is piecewise constant, so φ̈_r = κ·s̈ between junctions)."""
        shape, shape_dot, shape_ddot = min_jerk(ctx.t, ctx.p["ramp_time"])
        lines, arcs, span, n_lines, n_arcs = self._path_tables(ctx)
        length = span[0]
        _, tangent, curvature = evaluate_tables(lines, arcs, span[1], length * shape, n_lines,
                                                n_arcs)
        kappa = tangent[0] * curvature[1] - tangent[1] * curvature[0]
        speed, accel = length * shape_dot, length * shape_ddot
        return {"Z_d": ca.vertcat(position, ca.atan2(tangent[1], tangent[0])),
                "Zdot_d": ca.vertcat(tangent * speed, kappa * speed),
                "Zddot_d": ca.vertcat(acceleration, kappa * accel)}

    def update(self, ctx: Context) -> dict[str, ca.SX]:
        if self.reference_kind != "path" or self.tangent_heading:
            return {}
        t, h, phi, d = ctx.t, ctx.dt, ctx.xd["phi_r"], ctx.p["d"]
        v_start, v_mid, v_end = (self._position(ctx, t + f * h)[1] for f in (0.0, 0.5, 1.0))
        k1 = feasible_heading_rate(phi, v_start, d)
        k2 = feasible_heading_rate(phi + h / 2 * k1, v_mid, d)
        k3 = feasible_heading_rate(phi + h / 2 * k2, v_mid, d)
        k4 = feasible_heading_rate(phi + h * k3, v_end, d)
        return {"phi_r": phi + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)}


def feasible_heading_rate(heading, point_velocity, offset):
    """φ̇ = (−sinφ ṗ_x + cosφ ṗ_y)/d [rad/s]: the heading rate that lets a point at offset d [m]
    ahead of the axle move with velocity ṗ [m/s] without lateral slip (§2.6)."""
    return (-ca.sin(heading) * point_velocity[0] + ca.cos(heading) * point_velocity[1]) / offset


# ---------------------------------------------------------------------------- virtual force
class VirtualForceField(Block):
    """Virtual force F = [Σ k_e δ_i u_i, φ] of circular obstacles at the task-point pose Z (§3).

    ``obstacles``: (x, y, R) triples [m], their count fixed here (the values stay tunable);
    ``stiffness`` k_e [N/m]; ``influence_width`` ρ0 [m]. Outputs the force F (N, N, rad), the
    clearance of every obstacle [m] (no such port without obstacles), the largest penetration δ
    [m] and an in-zone flag.
    """

    kind = "virtual_force"

    def __init__(self, name: str, obstacles=(), *, stiffness: float = STIFFNESS,
                 influence_width: float = INFLUENCE_WIDTH):
        super().__init__(name)
        _labelled(self, "Z", 3, _POSE_UNITS, "task-point pose")
        self.n_obstacles = _add_field_params(self, obstacles, stiffness, influence_width)
        _labelled(self, "F", 3, _FORCE_UNITS, "virtual contact force (x, y) and heading",
                  output=True)
        if self.n_obstacles:
            self.add_output("clearance", self.n_obstacles, unit="m",
                            labels=tuple(f"o{i}" for i in range(self.n_obstacles)),
                            description="clearance of the task point to each obstacle surface")
        self.add_output("delta", 1, unit="m", description="largest influence-zone penetration")
        self.add_output("in_zone", 1, unit="1", description="1 inside an influence zone, else 0")

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        field = _field(ctx, ctx.u["Z"])
        values = {"F": field.force, "delta": field.max_penetration, "in_zone": field.in_zone}
        if self.n_obstacles:
            values["clearance"] = field.clearance
        return values


class ForceReference(Block):
    """Desired force F_d and its derivatives (§2.3, §3).

    ``kind="field"``: F_d = F(Z_d) (the virtual force the reference pose would feel),
    Ḟ_d = K_e Ż_d and F̈_d = K_e Z̈_d with K_e = diag(k_e, k_e, 1) (E3/E4).
    ``kind="constant"``: F_d = ``setpoint`` (f_x [N], f_y [N], φ [rad]), derivatives zero (E2).
    """

    kind = "force_reference"
    KINDS = ("field", "constant")

    def __init__(self, name: str, kind: str = "field", *, obstacles=(),
                 stiffness: float = STIFFNESS, influence_width: float = INFLUENCE_WIDTH,
                 setpoint=FORCE_SETPOINT):
        super().__init__(name)
        self.reference_kind = _checked_choice(name, "kind", kind, self.KINDS)
        if kind == "field":
            _labelled(self, "Z_d", 3, _POSE_UNITS, "reference pose")
            _labelled(self, "Zdot_d", 3, _POSE_RATE_UNITS, "reference velocity")
            _labelled(self, "Zddot_d", 3, _POSE_ACC_UNITS, "reference acceleration")
            _add_field_params(self, obstacles, stiffness, influence_width)
        else:
            self.add_param("setpoint", _vector(name, "setpoint", setpoint, 3), unit=("N", "N", "rad"),
                           description="constant force set-point")
        deps = {"F_d": ["Z_d"], "Fdot_d": ["Zdot_d"], "Fddot_d": ["Zddot_d"]}
        for port, units, text in (("F_d", _FORCE_UNITS, "desired force (x, y) and heading"),
                                  ("Fdot_d", _FORCE_RATE_UNITS, "desired force rate"),
                                  ("Fddot_d", _FORCE_ACC_UNITS, "desired force acceleration")):
            _labelled(self, port, 3, units, text, output=True,
                      depends_on=deps[port] if kind == "field" else [])

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        if self.reference_kind == "constant":
            zero = ca.SX.zeros(3)
            return {"F_d": ctx.p["setpoint"], "Fdot_d": zero, "Fddot_d": zero}
        k_e = ctx.p["k_e"]
        stiffness = ca.vertcat(k_e, k_e, 1)
        field = _field(ctx, ctx.u["Z_d"])
        return {"F_d": field.force, "Fdot_d": stiffness * ctx.u["Zdot_d"],
                "Fddot_d": stiffness * ctx.u["Zddot_d"]}


# ----------------------------------------------------------------------------------- switch
class SelectionSwitch(Block):
    """Selection between position and force control (§2.4).

    ``mode``: ``"position"`` (S ≡ 1), ``"force"`` (S ≡ 0) or ``"hybrid"``: S = 0 while the
    task point is inside an influence zone (input ``delta`` > 0), else 1; binary, no hysteresis.
    ``selection``: ``"scalar"`` gives the selection matrix Sel = S·I₃; ``"rc"`` (Raibert–Craig,
    hybrid only) gives Sel = I₃ − blkdiag(n̂n̂ᵀ, 0) inside a zone with n̂ = F_xy/‖F_xy‖ (input
    ``F``), I₃ outside. Sel (3×3) is output column-major as 9 numbers. ``learn_position`` and
    ``learn_force`` enable the ENNs: position learns except in force mode, force learns while
    1 − S = 1.
    """

    kind = "switch"
    MODES = ("position", "force", "hybrid")
    SELECTIONS = ("scalar", "rc")

    def __init__(self, name: str, mode: str = "hybrid", selection: str = "scalar"):
        super().__init__(name)
        self.mode = _checked_choice(name, "mode", mode, self.MODES)
        self.selection = _checked_choice(name, "selection", selection, self.SELECTIONS)
        if selection == "rc" and mode != "hybrid":
            raise DiagramError(f"block {name!r}: selection 'rc' applies to mode 'hybrid' only, "
                               f"got mode {mode!r}; use selection 'scalar'")
        s_deps: list[str] = []
        if mode == "hybrid":
            self.add_input("delta", 1, unit="m", description="largest influence-zone penetration")
            s_deps = ["delta"]
        if selection == "rc":
            _labelled(self, "F", 3, _FORCE_UNITS, "virtual force (its xy part is the normal)")
        self.add_output("S", 1, unit="1",
                        description="selection switch: 1 position control, 0 force control",
                        depends_on=s_deps)
        self.add_output("Sel", 9, unit="1", description="selection matrix, column-major",
                        depends_on=s_deps + (["F"] if selection == "rc" else []))
        self.add_output("learn_position", 1, unit="1", depends_on=[],
                        description="1 while the position ENN may learn")
        self.add_output("learn_force", 1, unit="1", depends_on=s_deps,
                        description="1 while the force ENN may learn (1 − S)")

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        if self.mode == "hybrid":
            s = ca.if_else(ctx.u["delta"] > 0, 0, 1)
        else:
            s = ca.SX(1.0 if self.mode == "position" else 0.0)
        if self.selection == "rc":
            force_xy = ctx.u["F"][0:2]
            normal = force_xy / ca.fmax(ca.norm_2(force_xy), 1e-12)
            contact = ca.SX.eye(3)
            contact[0:2, 0:2] = ca.SX.eye(2) - normal @ normal.T
            sel = ca.if_else(s > 0, ca.SX.eye(3), contact)
        else:
            sel = s * ca.SX.eye(3)
        learn_position = ca.SX(0.0 if self.mode == "force" else 1.0)
        return {"S": s, "Sel": ca.vec(sel), "learn_position": learn_position,
                "learn_force": 1 - s}


# ---------------------------------------------------------------------------------- errors
class TaskErrors(Block):
    """Errors of both branches from measurements and references (§2.2, §2.3, §4).

    e_P = Z_d − Z (heading wrapped), ė_P = Ż_d − Ż with Ż = J(φ)v̇; e_F = F_d − F (heading
    wrapped), ė_F = Ḟ_d − Ḟ with Ḟ = K_e Ż, K_e = diag(k_e, k_e, 1). Also outputs Ż.
    """

    kind = "errors"

    def __init__(self, name: str, *, geometry: dict | None = None,
                 stiffness: float = STIFFNESS):
        super().__init__(name)
        _labelled(self, "Z", 3, _POSE_UNITS, "task-point pose")
        _labelled(self, "wheel_rates", 2, ("rad/s", "rad/s"), "wheel rates v̇")
        _labelled(self, "Z_d", 3, _POSE_UNITS, "reference pose")
        _labelled(self, "Zdot_d", 3, _POSE_RATE_UNITS, "reference velocity")
        _labelled(self, "F", 3, _FORCE_UNITS, "virtual force")
        _labelled(self, "F_d", 3, _FORCE_UNITS, "desired force")
        _labelled(self, "Fdot_d", 3, _FORCE_RATE_UNITS, "desired force rate")
        _add_geometry(self, geometry)
        self.add_param("k_e", stiffness, unit="N/m", description="virtual stiffness k_e")
        motion = ["Z", "wheel_rates"]
        _labelled(self, "e_P", 3, _POSE_UNITS, "position error", output=True,
                  depends_on=["Z", "Z_d"])
        _labelled(self, "edot_P", 3, _POSE_RATE_UNITS, "position error rate", output=True,
                  depends_on=motion + ["Zdot_d"])
        _labelled(self, "e_F", 3, _FORCE_UNITS, "force error", output=True,
                  depends_on=["F", "F_d"])
        _labelled(self, "edot_F", 3, _FORCE_RATE_UNITS, "force error rate", output=True,
                  depends_on=motion + ["Fdot_d"])
        _labelled(self, "Zdot", 3, _POSE_RATE_UNITS, "task-point velocity", output=True,
                  depends_on=motion)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        p, u = ctx.p, ctx.u
        zdot = task_velocity(u["Z"], u["wheel_rates"], p["r"], p["l"], p["d"])
        fdot = ca.vertcat(p["k_e"], p["k_e"], 1) * zdot
        return {"e_P": pose_error(u["Z_d"], u["Z"]), "edot_P": u["Zdot_d"] - zdot,
                "e_F": pose_error(u["F_d"], u["F"]), "edot_F": u["Fdot_d"] - fdot,
                "Zdot": zdot}


# ------------------------------------------------------------------------------- fuzzy PD
class FuzzyGainScheduler(Block):
    """Self-tuning fuzzy PD gains per task axis (§5): K = K0 (1 + fuzzy_gain·ΔK(E, EC)).

    E = 3e/e_s, EC = 3ė/ė_s; ΔKp, ΔKd from the 7×7 rule tables of :mod:`.fuzzy`. The parameter
    ``fuzzy_gain`` (default 0.3 = ±30 %) set to 0 gives the fixed Table III gains K0 — the PD
    and ENN_PD configurations use this instead of another code path. ``branch`` (e.g.
    ``"position"``) names the loop it serves in its outputs' descriptions.
    """

    kind = "fuzzy_pd"

    def __init__(self, name: str, *, kp0=KP0, kd0=KD0, error_scale=POSITION_ERROR_SCALE,
                 rate_scale=POSITION_RATE_SCALE, fuzzy_gain: float = 0.3,
                 error_units=_POSE_UNITS, rate_units=_POSE_RATE_UNITS, branch: str = ""):
        super().__init__(name)
        _labelled(self, "e", 3, error_units, "error")
        _labelled(self, "edot", 3, rate_units, "error rate")
        self.add_param("K_P0", _vector(name, "kp0", kp0, 3), unit="1/s2",
                       description="nominal proportional gains")
        self.add_param("K_D0", _vector(name, "kd0", kd0, 3), unit="1/s",
                       description="nominal derivative gains")
        self.add_param("e_scale", _vector(name, "error_scale", error_scale, 3, positive=True),
                       unit=tuple(error_units), description="error normalisation e_s")
        self.add_param("edot_scale", _vector(name, "rate_scale", rate_scale, 3, positive=True),
                       unit=tuple(rate_units), description="error-rate normalisation ė_s")
        self.add_param("fuzzy_gain", fuzzy_gain, unit="1",
                       description="relative gain range (0: fixed K0)")
        of = f"{branch}-branch " if branch else ""
        _labelled(self, "Kp", 3, ("1/s2",) * 3, f"{of}proportional gains", output=True)
        _labelled(self, "Kd", 3, ("1/s",) * 3, f"{of}derivative gains", output=True)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        p = ctx.p
        kp, kd = fuzzy.scheduled_gains(ctx.u["e"], ctx.u["edot"], p["e_scale"], p["edot_scale"],
                                       p["K_P0"], p["K_D0"], p["fuzzy_gain"])
        return {"Kp": kp, "Kd": kd}


# ------------------------------------------------------------------------------------ ENN
@dataclass(frozen=True)
class ElmanSettings:
    """How an :class:`ElmanCompensator` is built (§4): the defaults are the position branch's.

    ``enn_out`` "per_axis" (B = I₃, 147 weights) or "broadcast" (B = [1,1,1]ᵀ, 129);
    ``n_hidden`` neurons; ``seed`` of the U(−0.1, 0.1) start weights; ``learning_rate`` η [1];
    ``phi_max`` the output bound Φ_max [1]; ``filter_time`` τ_Φ [s] of the output filter;
    ``error_scale`` e_s and ``rate_scale`` ė_s, the normalisation of the three error and
    error-rate components, in ``error_units`` and ``rate_units``; ``enable`` 1 on, 0 off;
    ``code_shape`` "auto", "inline" or "called" (see :class:`ElmanCompensator`).
    """

    enn_out: str = "per_axis"
    n_hidden: int = 8
    seed: int = 0
    learning_rate: float = 0.002
    phi_max: float = 0.3
    filter_time: float = 0.1
    error_scale: tuple[float, float, float] = POSITION_ERROR_SCALE
    rate_scale: tuple[float, float, float] = POSITION_RATE_SCALE
    enable: float = 1.0
    error_units: tuple[str, str, str] = _POSE_UNITS
    rate_units: tuple[str, str, str] = _POSE_RATE_UNITS
    code_shape: str = "auto"


class ElmanCompensator(Block):
    """Elman network compensator with online learning (§4), output Φ in physical units.

    Per sample: u = [e⊘e_s; ė⊘ė_s]; (Φ_raw, h) = forward(w, u, c); Φ_k = Φ_f + α(Φ_raw − Φ_f)
    with α = T_s/(τ_Φ + T_s); output enable·diag(e_s)·B·Φ_k. Update: w += learn·enable·
    (η/Φ_max)(∂Φ_raw/∂w)ᵀ Bᵀ(e⊘e_s); c ← h; Φ_f ← Φ_k.

    ``settings`` (:class:`ElmanSettings`): ``enn_out`` "per_axis" (B = I₃, 147 weights) or
    "broadcast" (B = [1,1,1]ᵀ, 129); ``seed`` of the U(−0.1, 0.1) start weights (W2 = b2 = 0,
    so Φ = 0 at the start). Parameter ``enable`` = 0 switches the network off (Φ ≡ 0, no
    learning) without another code path. ``branch`` (e.g. ``"force"``) names the loop it serves
    in the description of Φ.

    ``code_shape``: "inline" (SX, every scalar operation a line of C), "called" (MX matrix
    operations in an MX step: loops in C, see ``Block.called``) or "auto": inline up to
    :attr:`INLINE_MAX_HIDDEN` hidden neurons, called above (``benchmarks/enn_scaling.py``).
    """

    kind = "enn"
    CODE_SHAPES = ("auto", "inline", "called")
    #: Largest network "auto" inlines. Measured (benchmarks/enn_scaling.py, E4 closed loop): at 8
    #: neurons both shapes run alike (13.8 / 13.2 µs per sample inline / called) and inline keeps
    #: the reference results bit for bit; at 32 inline is 1.07 MB of C built in 56 s, called
    #: 84 kB in 5.7 s and faster (71 / 46 µs).
    INLINE_MAX_HIDDEN = 8

    def __init__(self, name: str, settings: ElmanSettings = ElmanSettings(), *,
                 branch: str = ""):
        super().__init__(name)
        s = settings
        try:
            self.layout = layout_for(s.enn_out, s.n_hidden)
        except ModelError as err:
            raise DiagramError(f"block {name!r}: {err}") from None
        shape = _checked_choice(name, "code_shape", s.code_shape, self.CODE_SHAPES)
        if shape == "auto":
            shape = "inline" if s.n_hidden <= self.INLINE_MAX_HIDDEN else "called"
        self.code_shape = shape
        if not (s.phi_max > 0 and s.filter_time >= 0 and s.learning_rate >= 0):
            raise DiagramError(f"block {name!r}: need phi_max > 0, filter_time >= 0 s and "
                               f"learning_rate >= 0, got {s.phi_max!r}, {s.filter_time!r}, "
                               f"{s.learning_rate!r}")
        self.settings = settings
        error_units, rate_units = s.error_units, s.rate_units
        self.B = distribution_matrix(s.enn_out)
        _labelled(self, "e", 3, error_units, "error")
        _labelled(self, "edot", 3, rate_units, "error rate")
        self.add_input("learn", 1, unit="1", description="1 enables learning in this sample")
        self.add_discrete_state("w", self.layout.initial_weights(s.seed), unit="1",
                                description="packed weights [W1, Wc, b1, W2, b2]")
        self.add_discrete_state("c", np.zeros(self.layout.n_hidden), unit="1",
                                description="context (previous hidden activations)")
        self.add_discrete_state("phi_filt", np.zeros(self.layout.n_out), unit="1",
                                description="filtered network output (normalised)")
        self.add_param("eta", s.learning_rate, unit="1", description="learning rate η")
        self.add_param("phi_max", s.phi_max, unit="1", description="output bound Φ_max")
        self.add_param("tau_phi", s.filter_time, unit="s", description="output filter time τ_Φ")
        self.add_param("e_scale", _vector(name, "error_scale", s.error_scale, 3, positive=True),
                       unit=tuple(error_units), description="error normalisation e_s")
        self.add_param("edot_scale", _vector(name, "rate_scale", s.rate_scale, 3, positive=True),
                       unit=tuple(rate_units), description="error-rate normalisation ė_s")
        self.add_param("enable", s.enable, unit="1", description="1 on, 0 off (Φ ≡ 0)")
        _labelled(self, "Phi", 3, error_units,
                  f"{branch} ENN compensation (physical units)" if branch
                  else "compensation in physical units", output=True, depends_on=["e", "edot"])

    def called(self) -> bool:
        return self.code_shape == "called"

    def _evaluate(self, ctx: Context, learn: bool):
        """Filtered output Φ_k, hidden h and (``learn``: else None) next weights, SX or MX."""
        p, xd = ctx.p, ctx.xd
        normalised = ctx.u["e"] / p["e_scale"]
        u = ca.vertcat(normalised, ctx.u["edot"] / p["edot_scale"])
        feedback = ca.DM(self.B).T @ normalised
        gate = ctx.u["learn"] * p["enable"]
        w_next = None
        if isinstance(xd["w"], ca.MX):
            # output() and update() share one forward pass (an MX graph has no CSE)
            if "enn" not in ctx.shared:
                gain = gate * (p["eta"] / p["phi_max"] * feedback)
                ctx.shared["enn"] = self.layout.dense_step(xd["w"], u, xd["c"], p["phi_max"],
                                                           gain)
            phi_raw, hidden, w_next = ctx.shared["enn"]
        else:
            phi_raw, hidden = self.layout.forward(xd["w"], u, xd["c"], p["phi_max"])
            if learn:
                step = self.layout.learning_step(xd["w"], u, xd["c"], p["phi_max"], feedback,
                                                 p["eta"])
                w_next = xd["w"] + gate * step
        alpha = ctx.dt / (p["tau_phi"] + ctx.dt)
        phi = xd["phi_filt"] + alpha * (phi_raw - xd["phi_filt"])
        return phi, hidden, w_next

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        phi, _, _ = self._evaluate(ctx, learn=False)
        return {"Phi": ctx.p["enable"] * ctx.p["e_scale"] * (ca.DM(self.B) @ phi)}

    def update(self, ctx: Context) -> dict[str, ca.SX]:
        phi, hidden, w_next = self._evaluate(ctx, learn=True)
        return {"w": w_next, "c": hidden, "phi_filt": phi}


# ------------------------------------------------------------------------------------ law
class HybridForcePositionLaw(Block):
    """Wheel torques of the hybrid force/position law, eq. (18) as corrected (§2.2–2.5).

    a_P = Z̈_d + K_D,P(Ż_d − Ż) + K_P,P(e_P + Φ_P)                   (eq. 17)
    a_F = F̈_d + K_D,F(Ḟ_d − Ḟ) + K_P,F(e_F + Φ_F)                   (eq. 13)
    τ   = D̂ J⁺(Sel·a_P + (I − Sel)·K_e⁻¹a_F − J̇v̇) + Ĉ + (1 − S)Jᵀĥ  (eqs. 16–18)

    with Ż = Jv̇, Ḟ = K_e Ż, K_e = diag(k_e, k_e, 1), headings wrapped. Sel = S·I₃ reproduces the
    scalar eq. (18) exactly (it is linear in S); the Raibert–Craig matrix gives the RC variant.

    ``D_hat``: the controller's 2×2 inertia [kg·m²] (e.g. the plant module's controller model);
    ``C_hat``: "zero" (eq. 12) or "model": Ĉ = c_n·[θ̇Rθ̇L − θ̇L², θ̇Rθ̇L − θ̇R²] with
    ``C_hat_coefficient`` c_n [kg·m²] (2c³bd(m + m_c) for the paper model); ``h_hat`` ĥ (N, N,
    N.m); ``h_ff`` adds (1 − S)J_hᵀĥ; ``geometry`` overrides r, l, d [m] (d = 0: axle midpoint).
    J_h is the Jacobian of the point the load acts at, ``load_offset`` [m] ahead of the axle
    (default: the task point's d), so the feed-forward stays exact when the task point is moved.
    """

    kind = "hybrid_law"
    C_HAT = ("zero", "model")

    def __init__(self, name: str, D_hat, *, C_hat: str = "zero", C_hat_coefficient: float = 0.0,
                 h_hat=LOAD, h_ff: bool = True, stiffness: float = STIFFNESS,
                 geometry: dict | None = None, load_offset: float | None = None):
        super().__init__(name)
        inertia = np.asarray(D_hat, dtype=float)
        if inertia.shape != (2, 2) or not np.all(np.isfinite(inertia)):
            raise DiagramError(f"block {name!r}: D_hat must be a finite 2×2 matrix [kg·m²], got "
                               f"shape {inertia.shape}")
        self.C_hat = _checked_choice(name, "C_hat", C_hat, self.C_HAT)
        self.h_ff = bool(h_ff)
        inputs = [("Z", _POSE_UNITS, "task-point pose"),
                  ("Z_d", _POSE_UNITS, "reference pose"),
                  ("Zdot_d", _POSE_RATE_UNITS, "reference velocity"),
                  ("Zddot_d", _POSE_ACC_UNITS, "reference acceleration"),
                  ("F", _FORCE_UNITS, "virtual force"),
                  ("F_d", _FORCE_UNITS, "desired force"),
                  ("Fdot_d", _FORCE_RATE_UNITS, "desired force rate"),
                  ("Fddot_d", _FORCE_ACC_UNITS, "desired force acceleration"),
                  ("Kp_P", ("1/s2",) * 3, "position proportional gains"),
                  ("Kd_P", ("1/s",) * 3, "position derivative gains"),
                  ("Kp_F", ("1/s2",) * 3, "force proportional gains"),
                  ("Kd_F", ("1/s",) * 3, "force derivative gains"),
                  ("Phi_P", _POSE_UNITS, "position compensation"),
                  ("Phi_F", _FORCE_UNITS, "force compensation")]
        _labelled(self, "wheel_rates", 2, ("rad/s", "rad/s"), "wheel rates v̇")
        for port, units, text in inputs:
            _labelled(self, port, 3, units, text)
        self.add_input("S", 1, unit="1", description="1 position control, 0 force control")
        self.add_input("Sel", 9, unit="1", description="selection matrix, column-major")
        self.add_param("D_hat", inertia.ravel(order="F"), unit="kg.m2",
                       description="controller inertia D̂ (2×2, column-major)")
        if self.C_hat == "model":
            self.add_param("C_hat_coefficient", C_hat_coefficient, unit="kg.m2",
                           description="Coriolis coefficient of Ĉ")
        if self.h_ff:
            self.add_param("h_hat", _vector(name, "h_hat", h_hat, 3), unit=("N", "N", "N.m"),
                           description="load estimate ĥ in task coordinates")
        self.add_param("k_e", stiffness, unit="N/m", description="virtual stiffness k_e")
        _add_geometry(self, geometry)
        if self.h_ff:
            d_load = self.params["d"].value[0] if load_offset is None else float(load_offset)
            self.add_param("d_load", d_load, unit="m",
                           description="offset ahead of the axle of the point the load acts at")
        used = [n for n in self.inputs if n != "S" or self.h_ff]
        _labelled(self, "tau", 2, ("N.m", "N.m"), "wheel torques", output=True, depends_on=used)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        u, p = ctx.u, ctx.p
        rates, phi = u["wheel_rates"], u["Z"][2]
        J = point_jacobian(phi, p["r"], p["l"], p["d"])
        zdot = J @ rates
        stiffness = ca.vertcat(p["k_e"], p["k_e"], 1)
        a_pos = (u["Zddot_d"] + u["Kd_P"] * (u["Zdot_d"] - zdot)
                 + u["Kp_P"] * (pose_error(u["Z_d"], u["Z"]) + u["Phi_P"]))
        a_force = (u["Fddot_d"] + u["Kd_F"] * (u["Fdot_d"] - stiffness * zdot)
                   + u["Kp_F"] * (pose_error(u["F_d"], u["F"]) + u["Phi_F"]))
        sel = ca.reshape(u["Sel"], 3, 3)
        acceleration = sel @ a_pos + (ca.SX.eye(3) - sel) @ (a_force / stiffness)
        jdot = point_jacobian_dot(phi, zdot[2], p["r"], p["l"], p["d"])
        tau = ca.reshape(p["D_hat"], 2, 2) @ pseudo_inverse(J) @ (acceleration - jdot @ rates)
        if self.C_hat == "model":
            cross = rates[0] * rates[1]
            tau += p["C_hat_coefficient"] * ca.vertcat(cross - rates[1] ** 2,
                                                       cross - rates[0] ** 2)
        if self.h_ff:
            J_load = point_jacobian(phi, p["r"], p["l"], p["d_load"])
            tau += (1 - u["S"]) * (J_load.T @ p["h_hat"])
        return {"tau": tau}
