"""One-dimensional rotational mechanics (Modelica.Mechanics.Rotational): flanges carry the
angle ``phi`` [rad] and the cut torque ``tau`` [N.m] directed into the component. Compliant
elements between ``flange_a`` and ``flange_b`` have ``phi_rel = flange_b.phi - flange_a.phi``
and ``flange_b.tau = tau = -flange_a.tau``."""

from __future__ import annotations

from toolkit.acausal.component import Component, Parameter, Variable
from toolkit.acausal.library._mechanics import Names, document, flange_type, templates

_N = Names("phi", "tau", "w", "rad", "N.m", "rad/s", "rad/s2", "J", "kg.m2", "N.m/rad",
           "N.m.s/rad")
Flange = flange_type(_N, "Rotational flange: angle ``phi`` [rad], cut torque ``tau`` [N.m] "
                         "directed into the component.")
Flange.__module__ = __name__
_T = templates(_N, Flange, __name__)
document(_T, {
    "Fixed": "Flange fixed in the housing at ``phi0``: ``flange.phi = phi0`` [rad].",
    "Mass": "Rotational component with inertia: ``phi = flange_a.phi = flange_b.phi`` [rad], "
            "``w = der(phi)`` [rad/s], ``a = der(w)`` [rad/s2], ``J*a = flange_a.tau + "
            "flange_b.tau`` [N.m].",
    "PartialCompliant": "Compliant connection of two flanges: ``phi_rel = flange_b.phi - "
                        "flange_a.phi`` [rad], ``flange_b.tau = tau``, ``flange_a.tau = -tau`` "
                        "[N.m].",
    "PartialCompliantWithRelativeStates": "PartialCompliant with ``w_rel = der(phi_rel)`` "
                                          "[rad/s].",
    "Spring": "Linear 1D rotational spring: ``tau = c*(phi_rel - phi_rel0)`` [N.m].",
    "Damper": "Linear 1D rotational damper: ``tau = d*w_rel`` [N.m], ``w_rel = der(phi_rel)``.",
    "SpringDamper": "Spring and damper in parallel: ``tau = c*(phi_rel - phi_rel0) + d*w_rel`` "
                    "[N.m].",
    "Source": "Input signal acting as external torque on a flange: ``flange.tau = -tau`` [N.m].",
    "PositionSensor": "Ideal sensor of the absolute angle: ``phi = flange.phi`` [rad], "
                      "``flange.tau = 0``.",
    "SpeedSensor": "Ideal sensor of the absolute angular velocity: ``w = der(flange.phi)`` "
                   "[rad/s], ``flange.tau = 0``.",
})
Fixed, Inertia, Spring, Damper, SpringDamper = (_T[k] for k in (
    "Fixed", "Mass", "Spring", "Damper", "SpringDamper"))
PartialCompliant = _T["PartialCompliant"]
PartialCompliantWithRelativeStates = _T["PartialCompliantWithRelativeStates"]
Torque, AngleSensor, SpeedSensor = _T["Source"], _T["PositionSensor"], _T["SpeedSensor"]


class IdealGear(Component):
    """Ideal gear without inertia (fixed support): ``flange_a.phi = ratio*flange_b.phi``
    [rad], ``0 = ratio*flange_a.tau + flange_b.tau`` [N.m]."""

    flange_a = Flange(description="driving flange")
    flange_b = Flange(description="driven flange")
    ratio = Parameter(1.0, "1", description="transmission ratio flange_a.phi/flange_b.phi")
    phi_a = Variable("rad", description="angle of flange_a")
    phi_b = Variable("rad", description="angle of flange_b")

    def equations(self):
        return [self.phi_a == self.flange_a.phi, self.phi_b == self.flange_b.phi,
                self.phi_a == self.ratio * self.phi_b,
                0 == self.ratio * self.flange_a.tau + self.flange_b.tau]


__all__ = ["Flange", "Fixed", "Inertia", "PartialCompliant", "PartialCompliantWithRelativeStates",
           "Spring", "Damper", "SpringDamper", "IdealGear", "Torque", "AngleSensor",
           "SpeedSensor"]
