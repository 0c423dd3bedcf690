"""One-dimensional mechanics, written once for both MSL libraries: translational (position
``s`` [m], force ``f`` [N]) and rotational (angle ``phi`` [rad], torque ``tau`` [N.m]). The
two modules instantiate these templates with their own names, units and docstrings."""

from __future__ import annotations

from dataclasses import dataclass

from toolkit.acausal.component import (Component, Connector, Flow, Parameter, Potential,
                                       RealInput, RealOutput, Variable, der)


@dataclass(frozen=True)
class Names:
    """The spelling of one library: variable names and units."""

    pos: str          # s | phi
    force: str        # f | tau
    vel: str          # v | w
    pos_unit: str
    force_unit: str
    vel_unit: str
    acc_unit: str
    inertia: str      # m | J
    inertia_unit: str
    stiffness_unit: str
    damping_unit: str


def flange_type(n: Names, doc: str) -> type:
    """The flange connector: potential ``pos``, flow ``force`` (positive into the component)."""
    return type("Flange", (Connector,), {
        "__doc__": doc, "__module__": None,
        n.pos: Potential(n.pos_unit, description="absolute position of the flange"),
        n.force: Flow(n.force_unit, description="cut force/torque directed into the flange")})


def templates(n: Names, flange: type, module: str) -> dict[str, type]:
    """The component classes of one library (see the modules for their docstrings)."""
    pos, force, vel = n.pos, n.force, n.vel
    rel, vrel = f"{pos}_rel", f"{vel}_rel"

    def cls(name, bases, ns):
        ns.setdefault("__module__", module)
        ns["__qualname__"] = name
        return type(name, bases, ns)

    def fixed_eqs(self):
        return [getattr(self.flange, pos) == getattr(self, f"{pos}0")]

    fixed = cls("Fixed", (Component,), {
        "flange": flange(description="flange fixed in the housing"),
        f"{pos}0": Parameter(0.0, n.pos_unit, description="fixed offset position"),
        "equations": fixed_eqs})

    def rigid_eqs(self):
        p = getattr(self, pos)
        return [p == getattr(self.flange_a, pos), p == getattr(self.flange_b, pos)]

    def mass_eqs(self):
        p, v, a = getattr(self, pos), getattr(self, vel), self.a
        return rigid_eqs(self) + [
            v == der(p), a == der(v),
            getattr(self, n.inertia) * a == getattr(self.flange_a, force)
            + getattr(self.flange_b, force)]

    mass = cls({"m": "Mass", "J": "Inertia"}[n.inertia], (Component,), {
        "flange_a": flange(description="left flange"),
        "flange_b": flange(description="right flange"),
        n.inertia: Parameter(1.0, n.inertia_unit, min=0.0, description="mass or inertia"),
        pos: Variable(n.pos_unit, description="absolute position"),
        vel: Variable(n.vel_unit, description="absolute velocity"),
        "a": Variable(n.acc_unit, description="absolute acceleration"),
        "equations": mass_eqs})

    def compliant_eqs(self):
        f = getattr(self, force)
        return [getattr(self, rel) == getattr(self.flange_b, pos) - getattr(self.flange_a, pos),
                getattr(self.flange_b, force) == f, getattr(self.flange_a, force) == -f]

    partial = cls("PartialCompliant", (Component,), {
        "flange_a": flange(description="left flange"),
        "flange_b": flange(description="right flange"),
        rel: Variable(n.pos_unit, description=f"relative position flange_b.{pos} - "
                                              f"flange_a.{pos}"),
        force: Variable(n.force_unit, description="force/torque between the flanges "
                                                  "(positive in flange_b)"),
        "equations": compliant_eqs})

    def relative_eqs(self):
        return compliant_eqs(self) + [getattr(self, vrel) == der(getattr(self, rel))]

    # as in the MSL, the relative position and velocity are preferred as states
    partial_rel = cls("PartialCompliantWithRelativeStates", (partial,), {
        rel: Variable(n.pos_unit, state_select="prefer",
                      description=f"relative position flange_b.{pos} - flange_a.{pos}"),
        vrel: Variable(n.vel_unit, state_select="prefer", description="relative velocity"),
        "equations": relative_eqs})

    spring = cls("Spring", (partial,), {
        "c": Parameter(1.0, n.stiffness_unit, min=0.0, description="spring constant"),
        f"{rel}0": Parameter(0.0, n.pos_unit, description="unstretched spring length/angle"),
        "equations": lambda self: compliant_eqs(self) + [
            getattr(self, force) == self.c * (getattr(self, rel) - getattr(self, f"{rel}0"))]})

    damper = cls("Damper", (partial_rel,), {
        "d": Parameter(0.0, n.damping_unit, min=0.0, description="damping constant"),
        "equations": lambda self: relative_eqs(self) + [
            getattr(self, force) == self.d * getattr(self, vrel)]})

    spring_damper = cls("SpringDamper", (partial_rel,), {
        "c": Parameter(1.0, n.stiffness_unit, min=0.0, description="spring constant"),
        "d": Parameter(0.0, n.damping_unit, min=0.0, description="damping constant"),
        f"{rel}0": Parameter(0.0, n.pos_unit, description="unstretched spring length/angle"),
        "equations": lambda self: relative_eqs(self) + [
            getattr(self, force) == self.c * (getattr(self, rel) - getattr(self, f"{rel}0"))
            + self.d * getattr(self, vrel)]})

    source = cls({"f": "Force", "tau": "Torque"}[force], (Component,), {
        "flange": flange(description="flange the force/torque acts on"),
        force: RealInput(n.force_unit, description="accelerating force/torque as input signal"),
        "equations": lambda self: [getattr(self.flange, force) == -getattr(self, force)]})

    position_sensor = cls({"s": "PositionSensor", "phi": "AngleSensor"}[pos], (Component,), {
        "flange": flange(description="measured flange"),
        pos: RealOutput(n.pos_unit, description="absolute position of the flange"),
        "equations": lambda self: [getattr(self.flange, force) == 0,
                                   getattr(self, pos) == getattr(self.flange, pos)]})

    speed_sensor = cls("SpeedSensor", (Component,), {
        "flange": flange(description="measured flange"),
        vel: RealOutput(n.vel_unit, description="absolute velocity of the flange"),
        "equations": lambda self: [getattr(self.flange, force) == 0,
                                   getattr(self, vel) == der(getattr(self.flange, pos))]})

    return {"Fixed": fixed, "Mass": mass, "PartialCompliant": partial,
            "PartialCompliantWithRelativeStates": partial_rel, "Spring": spring,
            "Damper": damper, "SpringDamper": spring_damper, "Source": source,
            "PositionSensor": position_sensor, "SpeedSensor": speed_sensor}


def document(classes: dict[str, type], docs: dict[str, str]) -> None:
    """Give each class its library's docstring."""
    for key, doc in docs.items():
        classes[key].__doc__ = doc
