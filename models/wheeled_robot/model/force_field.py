"""Virtual force field between the robot's task point and circular obstacles (spec §3).

For obstacle i with centre o_i and radius R_i, seen from the task point p:

* clearance ρ_i = ‖o_i − p‖ − R_i [m];
* unit vector u_i = (o_i − p)/‖o_i − p‖ from the robot to the obstacle;
* penetration δ_i = max(0, ρ0 − ρ_i) [m] of the influence zone of width ρ0;
* F_xy = Σ_i k_e δ_i u_i [N]: the force the robot exerts on the obstacle field (same sign
  convention as the load h, so ∂F/∂Z ≈ +K_e along the normal), and F = [F_xy, φ].

Everything is CasADi SX built from fmax/sqrt only, so it compiles into the diagram's step; the
obstacles are a table (3×n), unrolled for a few and looped over (one mapped Function) for many.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import casadi as ca

from toolkit.errors import ScenarioError

#: Up to this many obstacles the field is unrolled into the step (a few flops per obstacle,
#: faster than a loop's calls); beyond it, one loop over the obstacle table keeps the generated
#: C, and the build time, growing no faster than the count (``benchmarks/obstacle_scaling.py``).
INLINE_OBSTACLES = 16
#: Distances below this [m] are treated as this, so that u_i stays finite even when the task
#: point sits exactly on an obstacle centre (the direction is then arbitrary but not NaN).
_MIN_DISTANCE = 1e-12


class ForceField(NamedTuple):
    """The virtual force at one point and the quantities it is made of."""

    force: ca.SX        # F = [F_x, F_y, φ] (3): N, N, rad
    clearance: ca.SX    # ρ_i per obstacle (n) [m]
    penetration: ca.SX  # δ_i per obstacle (n) [m]
    max_penetration: ca.SX  # max_i δ_i (1) [m], 0 outside every influence zone
    in_zone: ca.SX      # 1 inside some influence zone, else 0


def desired_clearance(stiffness: float, influence_width: float, normal_force: float) -> float:
    """ρ_d = ρ0 − f_nd / k_e [m]: the clearance at which the field pushes with f_nd [N].

    ``stiffness`` k_e [N/m], ``influence_width`` ρ0 [m], ``normal_force`` f_nd [N]. With the spec
    defaults (100 N/m, 0.30 m, 2√2 N) this is 0.27172 m.
    """
    rho_d = influence_width - normal_force / stiffness
    if not (stiffness > 0 and 0 < rho_d <= influence_width):
        raise ScenarioError(
            f"desired normal force f_nd = {normal_force:g} N with stiffness "
            f"k_e = {stiffness:g} N/m "
            f"and influence width rho0 = {influence_width:g} m gives a desired clearance "
            f"{rho_d:g} m outside (0, rho0]: choose 0 <= f_nd < k_e*rho0 and k_e > 0")
    return rho_d


def obstacle_rows(obstacles) -> list[tuple[float, float, float]]:
    """Check and normalise obstacles to a list of (o_x [m], o_y [m], R [m]) tuples."""
    rows = []
    for i, obstacle in enumerate(obstacles):
        try:
            ox, oy, radius = (float(v) for v in obstacle)
        except (TypeError, ValueError):
            raise ScenarioError(
                f"obstacle #{i}: expected three numbers (x [m], y [m], radius [m]), "
                f"got {obstacle!r}") from None
        if not all(math.isfinite(v) for v in (ox, oy, radius)) or radius <= 0:
            raise ScenarioError(
                f"obstacle #{i}: centre must be finite and radius > 0, got "
                f"({ox:g}, {oy:g}, {radius:g}); fix the obstacle list")
        rows.append((ox, oy, radius))
    return rows


def virtual_force(pose, obstacles, stiffness, influence_width) -> ForceField:
    """The virtual force field at the task-point pose ``pose`` = [x, y, φ] (m, m, rad).

    ``obstacles`` is a sequence of (o_x, o_y, R) triples [m] (numbers or SX), or an SX/DM column
    of length 3n packed the same way; ``stiffness`` k_e [N/m]; ``influence_width`` ρ0 [m].
    Usable on the measured pose (F) and on the reference pose (F_d(t) = F(Z_d(t)), spec §3).
    Beyond ``INLINE_OBSTACLES`` obstacles they are one mapped Function (a loop in the generated
    C, the forces summed in obstacle order), so the code does not grow with their number beyond
    copying the table; up to it, the same expressions unrolled (the same numbers, bit for bit).
    """
    pose = as_column(pose)
    table = _table(obstacles)
    n = table.size2()
    if n == 0:
        empty = ca.SX(0, 1)
        return ForceField(ca.vertcat(ca.SX.zeros(2, 1), pose[2]), empty, empty, ca.SX(0),
                          ca.SX(0))
    inline = n <= INLINE_OBSTACLES
    force_xy, clearance, penetration = _obstacle_map(n).call(
        [pose[0:2], table, ca.SX(stiffness), ca.SX(influence_width)], inline, not inline)
    max_penetration = ca.mmax(penetration)
    in_zone = ca.if_else(max_penetration > 0, 1, 0)
    return ForceField(ca.vertcat(force_xy, pose[2]), clearance.T, penetration.T,
                      max_penetration, in_zone)


def _one_obstacle() -> ca.Function:
    """Force contribution k_e δ u [N], clearance ρ [m] and penetration δ [m] of one obstacle."""
    p, row = ca.SX.sym("p", 2), ca.SX.sym("obstacle", 3)
    stiffness, influence_width = ca.SX.sym("k_e"), ca.SX.sym("rho0")
    offset = row[0:2] - p
    distance = ca.sqrt(ca.sumsqr(offset))
    clearance = distance - row[2]
    penetration = ca.fmax(0, influence_width - clearance)
    force = stiffness * penetration * offset / ca.fmax(distance, _MIN_DISTANCE)
    return ca.Function("obstacle_force", [p, row, stiffness, influence_width],
                       [force, clearance, penetration])


_OBSTACLE_MAPS: dict[int, ca.Function] = {}


def _obstacle_map(n: int) -> ca.Function:
    """:func:`_one_obstacle` over n obstacle columns, the forces summed (point and field
    constants shared)."""
    if n not in _OBSTACLE_MAPS:
        _OBSTACLE_MAPS[n] = _one_obstacle().map(f"obstacle_field_{n}", "serial", n,
                                                [0, 2, 3], [0])
    return _OBSTACLE_MAPS[n]


def as_column(value) -> ca.SX:
    """An SX column from an SX/DM vector, a number or a sequence of numbers and SX scalars."""
    if isinstance(value, (list, tuple)):
        return ca.SX(ca.vertcat(*value)) if value else ca.SX(0, 1)
    return ca.vec(ca.SX(value))


def _table(obstacles) -> ca.SX:
    """The obstacles as a 3×n SX table, one (o_x, o_y, R) column per obstacle."""
    if isinstance(obstacles, (ca.SX, ca.DM)):
        flat = ca.vec(ca.SX(obstacles))
        return ca.reshape(flat, 3, flat.numel() // 3)
    rows: Sequence = list(obstacles)
    if not rows:
        return ca.SX(3, 0)
    return ca.SX(ca.horzcat(*[ca.vertcat(o[0], o[1], o[2]) for o in rows]))
