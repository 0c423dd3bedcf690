"""One-dimensional translational mechanics (Modelica.Mechanics.Translational): flanges carry
the position ``s`` [m] and the cut force ``f`` [N] directed into the component. Compliant
elements between ``flange_a`` and ``flange_b`` have ``s_rel = flange_b.s - flange_a.s`` and
``flange_b.f = f = -flange_a.f``."""

from __future__ import annotations

import casadi as ca

from toolkit.acausal.component import Parameter, Variable, When, der
from toolkit.acausal.library._mechanics import Names, document, flange_type, templates

_N = Names("s", "f", "v", "m", "N", "m/s", "m/s2", "m", "kg", "N/m", "N.s/m")
Flange = flange_type(_N, "Translational flange: position ``s`` [m], cut force ``f`` [N] "
                         "directed into the component.")
Flange.__module__ = __name__
_T = templates(_N, Flange, __name__)
document(_T, {
    "Fixed": "Flange fixed in the housing at ``s0``: ``flange.s = s0`` [m].",
    "Mass": "Sliding mass with inertia: ``s = flange_a.s = flange_b.s`` [m], ``v = der(s)`` "
            "[m/s], ``a = der(v)`` [m/s2], ``m*a = flange_a.f + flange_b.f`` [N].",
    "PartialCompliant": "Compliant connection of two flanges: ``s_rel = flange_b.s - "
                        "flange_a.s`` [m], ``flange_b.f = f``, ``flange_a.f = -f`` [N].",
    "PartialCompliantWithRelativeStates": "PartialCompliant with ``v_rel = der(s_rel)`` [m/s].",
    "Spring": "Linear 1D translational spring: ``f = c*(s_rel - s_rel0)`` [N].",
    "Damper": "Linear 1D translational damper: ``f = d*v_rel`` [N], ``v_rel = der(s_rel)``.",
    "SpringDamper": "Spring and damper in parallel: ``f = c*(s_rel - s_rel0) + d*v_rel`` [N].",
    "Source": "External force driven by the input signal ``f`` [N]: ``flange.f = -f`` (a "
              "positive f accelerates the flange in positive s).",
    "PositionSensor": "Ideal sensor of the absolute position: ``s = flange.s`` [m], "
                      "``flange.f = 0``.",
    "SpeedSensor": "Ideal sensor of the absolute velocity: ``v = der(flange.s)`` [m/s], "
                   "``flange.f = 0``.",
})
Fixed, Mass, Spring, Damper, SpringDamper = (_T[k] for k in (
    "Fixed", "Mass", "Spring", "Damper", "SpringDamper"))
PartialCompliant = _T["PartialCompliant"]
PartialCompliantWithRelativeStates = _T["PartialCompliantWithRelativeStates"]
Force, PositionSensor, SpeedSensor = _T["Source"], _T["PositionSensor"], _T["SpeedSensor"]


class ElastoGap(PartialCompliantWithRelativeStates):
    """1D translational spring-damper combination with a gap
    (Modelica.Mechanics.Translational.Components.ElastoGap): in contact
    (``contact = s_rel < s_rel0``) ``f_c = -c*|s_rel - s_rel0|^n``, ``f_d2 = d*v_rel``, the
    damping force limited so that the contact never pulls, ``f_d = min(max(f_d2, f_c), -f_c)``,
    and ``f = f_c + f_d`` [N]; out of contact all are 0. The relation ``contact`` is locked
    between events (the solver stops at the impact and at the release); the limit of ``f_d``
    is, as MSL's ``noEvent``, evaluated without events."""

    c = Parameter(1.0, "N/m", min=0.0, description="spring constant")
    d = Parameter(1.0, "N.s/m", min=0.0, description="damping constant")
    s_rel0 = Parameter(0.0, "m", description="unstretched spring length")
    n = Parameter(1.0, "1", min=1.0, description="exponent of the spring force "
                                                 "(f_c = -c*|s_rel - s_rel0|^n)")
    f_c = Variable("N", description="spring force")
    f_d2 = Variable("N", description="linear damping force")
    f_d = Variable("N", description="damping force, limited so the contact never pulls")

    def equations(self):
        contact = self.s_rel < self.s_rel0
        return super().equations() + [
            self.f_c == ca.if_else(contact, -self.c * ca.fabs(self.s_rel - self.s_rel0)
                                   ** self.n, 0.0),
            self.f_d2 == ca.if_else(contact, self.d * self.v_rel, 0.0),
            self.f_d == ca.fmin(ca.fmax(self.f_d2, self.f_c), -self.f_c),
            self.f == ca.if_else(contact, self.f_c + self.f_d, 0.0)]


class BouncingBall(Mass):
    """A Mass (Modelica.Mechanics.Translational.Components.Mass) in gravity above a floor at
    ``s = 0``, bouncing with the restitution coefficient ``e`` (the bouncing ball of the Modelica
    Language Specification's ``reinit``): ``v = der(s)`` [m/s], ``a = der(v)``
    [m/s2], ``m*a = flange_a.f + flange_b.f - m*g`` [N]; when ``s`` falls through 0,
    ``reinit(v, -e*pre(v))`` (event ``bounce``)."""

    g = Parameter(9.81, "m/s2", min=0.0, description="gravitational acceleration")
    e = Parameter(0.7, "1", min=0.0, max=1.0, description="coefficient of restitution")
    s = Variable("m", start=1.0, fixed=True, description="height above the floor")

    def equations(self):
        return [self.s == self.flange_a.s, self.s == self.flange_b.s, self.v == der(self.s),
                self.a == der(self.v),
                self.m * self.a == self.flange_a.f + self.flange_b.f - self.m * self.g]

    def events(self):
        return [When(self.s, direction="falling", reinit={self.v: -self.e * self.v},
                     name="bounce")]


__all__ = ["Flange", "Fixed", "Mass", "PartialCompliant", "PartialCompliantWithRelativeStates",
           "Spring", "Damper", "SpringDamper", "ElastoGap", "Force", "PositionSensor",
           "SpeedSensor", "BouncingBall"]
