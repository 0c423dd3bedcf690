"""The cart–pole plant: a cart on a straight track carrying a pole hinged on it.

Coordinates q = (x, θ): cart position [m] and pole angle from the upright [rad], positive when
the pole leans towards +x. The pole is a point mass ``m_pole`` at distance ``l`` from the hinge
on a massless rod; the cart has mass ``m_cart`` and viscous friction ``b_cart`` on the track.
The package states the Lagrangian

    L = ½ (m_cart + m_pole) ẋ² + m_pole l ẋ θ̇ cos θ + ½ m_pole l² θ̇² − m_pole g l cos θ

and the generalised forces Q = (F + F_dist − b_cart ẋ, 0); :func:`toolkit.mechanics.
lagrange_equations` derives the equations of motion from them. :func:`textbook_accelerations`
is the closed form found in textbooks, kept as the independent check.
"""

from __future__ import annotations

import casadi as ca

from toolkit import FinalizedModel, Model
from toolkit.mechanics import EquationsOfMotion, lagrange_equations

#: name, default value, unit, lower bound, description
PARAMETERS = (
    ("m_cart", 1.0, "kg", 1e-6, "mass of the cart"),
    ("m_pole", 0.1, "kg", 1e-6, "mass of the pole (a point mass at distance l from the hinge)"),
    ("l", 0.5, "m", 1e-6, "distance from the hinge to the pole's mass"),
    ("g", 9.81, "m/s2", 0.0, "gravitational acceleration"),
    ("b_cart", 0.1, "N.s/m", 0.0, "viscous friction of the cart on the track"),
)
#: name, unit, description (state order: q, then q̇)
STATES = (
    ("x", "m", "cart position on the track"),
    ("theta", "rad", "pole angle from the upright, positive towards +x"),
    ("v", "m/s", "cart velocity"),
    ("omega", "rad/s", "pole angular velocity"),
)
INPUTS = (
    ("F", "N", "force the actuator applies to the cart"),
    ("F_dist", "N", "disturbance force on the cart (a push)"),
)


def lagrangian(q, qdot, par) -> ca.SX:
    """L = T − V of the cart–pole [J] for q = (x, θ), q̇ = (ẋ, θ̇); ``par`` maps names to SX."""
    theta, v, omega = q[1], qdot[0], qdot[1]
    m_c, m_p, l, g = par["m_cart"], par["m_pole"], par["l"], par["g"]
    kinetic = 0.5 * (m_c + m_p) * v**2 + m_p * l * v * omega * ca.cos(theta) \
        + 0.5 * m_p * l**2 * omega**2
    potential = m_p * g * l * ca.cos(theta)
    return kinetic - potential


def generalised_forces(qdot, force, par) -> ca.SX:
    """Q = (F_total − b_cart ẋ, 0) [N, N·m] for the total horizontal force on the cart [N]."""
    return ca.vertcat(force - par["b_cart"] * qdot[0], 0)


def equations_of_motion(q, qdot, force, par) -> EquationsOfMotion:
    """M(q) q̈ + b(q, q̇) = Q, derived by :func:`toolkit.mechanics.lagrange_equations`."""
    return lagrange_equations(lagrangian(q, qdot, par), q, qdot,
                              generalised_forces(qdot, force, par))


def textbook_accelerations(theta, v, omega, force, par):
    """(ẍ, θ̈) of the cart–pole in closed form (numbers or SX) [m/s², rad/s²].

    With F' = force − b_cart ẋ and s = sin θ, c = cos θ:
    ẍ = (F' + m s (l θ̇² − g c)) / (M + m s²),
    θ̈ = ((M + m) g s − F' c − m l θ̇² s c) / (l (M + m s²)).
    """
    m_c, m_p, l, g = par["m_cart"], par["m_pole"], par["l"], par["g"]
    f = force - par["b_cart"] * v
    s, c = ca.sin(theta), ca.cos(theta)
    den = m_c + m_p * s**2
    xdd = (f + m_p * s * (l * omega**2 - g * c)) / den
    thdd = ((m_c + m_p) * g * s - f * c - m_p * l * omega**2 * s * c) / (l * den)
    return xdd, thdd


def build_model() -> Model:
    """The cart–pole as an unfinalized :class:`Model` (states x, θ, ẋ, θ̇; inputs F, F_dist)."""
    m = Model("CartPole", description="inverted pendulum on a cart, derived from its Lagrangian")
    par = {n: m.parameter(n, value, unit=unit, min=lo, description=desc)
           for n, value, unit, lo, desc in PARAMETERS}
    xs = {n: m.state(n, unit=unit, description=desc) for n, unit, desc in STATES}
    us = {n: m.input(n, unit=unit, description=desc) for n, unit, desc in INPUTS}
    q, qdot = ca.vertcat(xs["x"], xs["theta"]), ca.vertcat(xs["v"], xs["omega"])
    eom = equations_of_motion(q, qdot, us["F"] + us["F_dist"], par)
    qddot = eom.accelerations()
    m.der(xs["x"], xs["v"])
    m.der(xs["theta"], xs["omega"])
    m.der(xs["v"], qddot[0])
    m.der(xs["omega"], qddot[1])
    m.output("tip_x", xs["x"] + par["l"] * ca.sin(xs["theta"]), unit="m",
             description="horizontal position of the pole's mass")
    m.output("tip_y", par["l"] * ca.cos(xs["theta"]), unit="m",
             description="height of the pole's mass above the hinge")
    m.output("energy", eom.energy, unit="J", description="mechanical energy T + V")
    return m


def cart_pole_plant() -> FinalizedModel:
    """The cart–pole plant, finalized, with the default parameters (m_pole = 0.1 kg)."""
    return build_model().finalize()


__all__ = ["PARAMETERS", "STATES", "INPUTS", "lagrangian", "generalised_forces",
           "equations_of_motion", "textbook_accelerations", "build_model", "cart_pole_plant"]
