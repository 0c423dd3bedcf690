"""One-dimensional translational mechanics (Modelica.Mechanics.Translational): flanges carry
the position ``s`` [m] and the cut force ``f`` [N] directed into the component. Compliant
elements between ``flange_a`` and ``flange_b`` have ``s_rel = flange_b.s - flange_a.s`` and
``flange_b.f = f = -flange_a.f``."""

from __future__ import annotations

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

__all__ = ["Flange", "Fixed", "Mass", "PartialCompliant", "PartialCompliantWithRelativeStates",
           "Spring", "Damper", "SpringDamper", "Force", "PositionSensor", "SpeedSensor"]
