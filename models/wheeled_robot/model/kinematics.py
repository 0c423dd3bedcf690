"""Differential-drive kinematics shared by the plant and the controller blocks (spec §1.4, §2.1).

All functions take CasADi SX (or numbers) and return SX, so they work inside symbolic models and
inside compiled block diagrams alike. Wheel rates are v̇ = [θ̇R, θ̇L]; ``r`` wheel radius, ``l``
wheel distance, ``d`` forward and ``a`` lateral offset of the point from the axle midpoint P0.
"""

from __future__ import annotations

import casadi as ca


def body_axes(phi):
    """Forward t(φ) = [cosφ, sinφ] and left n(φ) = [−sinφ, cosφ] unit vectors."""
    return ca.vertcat(ca.cos(phi), ca.sin(phi)), ca.vertcat(-ca.sin(phi), ca.cos(phi))


def offset_point(x0, y0, phi, d, a=0.0):
    """Position of the point P0 + d·t(φ) + a·n(φ) (the task point P_d for a = 0)."""
    t, n = body_axes(phi)
    return ca.vertcat(x0, y0) + d * t + a * n


def point_jacobian(phi, r, l, d, a=0.0):
    """J(φ) (3×2): [ṗ_x, ṗ_y, φ̇] = J v̇ for the point at body offset (d, a) — rows 1–3 of W.

    d = a = 0 gives the axle midpoint (W_0); d = 0.2 m the paper's point P_d (W_paper, eq. 10
    corrected to (r/2)cosφ and (r/2)sinφ).
    """
    c = r / l
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    lat = c * (d * sphi + a * cphi)
    lon = c * (d * cphi - a * sphi)
    return ca.vertcat(
        ca.horzcat(r / 2 * cphi - lat, r / 2 * cphi + lat),
        ca.horzcat(r / 2 * sphi + lon, r / 2 * sphi - lon),
        ca.horzcat(c, -c),
    )


def null_space_matrix(phi, r, l, d, a=0.0):
    """W(q) (5×2): q̇ = W v̇ with q = [x, y, φ, θR, θL] and (x, y) the point at offset (d, a)."""
    return ca.vertcat(point_jacobian(phi, r, l, d, a), ca.SX.eye(2))


def point_jacobian_dot(phi, phidot, r, l, d, a=0.0):
    """J̇ = (∂J/∂φ)·φ̇ (3×2), by symbolic differentiation of :func:`point_jacobian`.

    Works for numeric and for symbolic geometry (r, l, d, a may be block parameters).
    """
    angle = ca.SX.sym("angle")
    dJ = ca.reshape(ca.jacobian(ca.vec(point_jacobian(angle, r, l, d, a)), angle), 3, 2)
    return ca.substitute(dJ, angle, ca.SX(phi)) * phidot


def pseudo_inverse(J):
    """Unweighted left pseudo-inverse J⁺ = (JᵀJ)⁻¹Jᵀ (2×3), as the paper uses (spec §2.1)."""
    J = ca.SX(J)
    return ca.solve(J.T @ J, J.T)
