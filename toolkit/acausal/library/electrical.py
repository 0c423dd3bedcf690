"""Analog electrical components (Modelica.Electrical.Analog): pins carry the potential ``v``
[V] and the current ``i`` [A] flowing into the component. A two-pin component's voltage is
``v = p.v - n.v`` and its current ``i = p.i`` flows from ``p`` through it to ``n``."""

from __future__ import annotations

from toolkit.acausal.component import (Component, Connector, Flow, Parameter, Potential,
                                       RealInput, RealOutput, Variable, der)
from toolkit.acausal.library.rotational import Flange as RotationalFlange


class Pin(Connector):
    """Electrical pin: potential ``v`` [V], current ``i`` [A] into the component."""

    v = Potential("V", description="electric potential")
    i = Flow("A", description="current into the component")


class PartialTwoPin(Component):
    """Two pins and the voltage between them: ``v = p.v - n.v`` [V]."""

    p = Pin(description="positive pin")
    n = Pin(description="negative pin")
    v = Variable("V", description="voltage drop p.v - n.v")

    def equations(self):
        return [self.v == self.p.v - self.n.v]


class OnePort(PartialTwoPin):
    """A two-pin component whose current enters at ``p`` and leaves at ``n``:
    ``v = p.v - n.v``, ``0 = p.i + n.i``, ``i = p.i`` [A]."""

    i = Variable("A", description="current from p through the component to n")

    def equations(self):
        return super().equations() + [self.p.i + self.n.i == 0, self.i == self.p.i]


class Ground(Component):
    """Ground: ``p.v = 0`` [V]."""

    p = Pin(description="ground pin")

    def equations(self):
        return [self.p.v == 0]


class Resistor(OnePort):
    """Ideal linear resistor: ``v = R*i`` (OnePort: ``v = p.v - n.v``, ``i = p.i = -n.i``)."""

    R = Parameter(1.0, "Ohm", min=0.0, description="resistance")

    def equations(self):
        return super().equations() + [self.v == self.R * self.i]


class Capacitor(OnePort):
    """Ideal linear capacitor: ``i = C*der(v)`` [A]."""

    C = Parameter(1.0, "F", min=0.0, description="capacitance")

    def equations(self):
        return super().equations() + [self.i == self.C * der(self.v)]


class Inductor(OnePort):
    """Ideal linear inductor: ``L*der(i) = v`` [V]."""

    L = Parameter(1.0, "H", min=0.0, description="inductance")

    def equations(self):
        return super().equations() + [self.L * der(self.i) == self.v]


class ConstantVoltage(OnePort):
    """Source of constant voltage: ``v = V`` [V]."""

    V = Parameter(1.0, "V", description="value of the constant voltage")

    def equations(self):
        return super().equations() + [self.v == self.V]


class SignalVoltage(OnePort):
    """Voltage source driven by the input signal ``v`` [V]: ``p.v - n.v = v``."""

    v = RealInput("V", description="voltage between p and n as input signal")


class SignalCurrent(PartialTwoPin):
    """Current source driven by the input signal ``i`` [A]: ``0 = p.i + n.i``, ``i = p.i``."""

    i = RealInput("A", description="current from p through the source to n as input signal")

    def equations(self):
        return super().equations() + [self.p.i + self.n.i == 0, self.i == self.p.i]


class VoltageSensor(Component):
    """Ideal voltmeter: ``v = p.v - n.v`` [V] as output, ``p.i = 0``, ``n.i = 0``."""

    p = Pin(description="positive pin")
    n = Pin(description="negative pin")
    v = RealOutput("V", description="voltage between p and n")

    def equations(self):
        return [self.p.i == 0, self.n.i == 0, self.v == self.p.v - self.n.v]


class CurrentSensor(Component):
    """Ideal ammeter: ``i = p.i`` [A] as output, ``p.v = n.v``, ``0 = p.i + n.i``."""

    p = Pin(description="positive pin")
    n = Pin(description="negative pin")
    i = RealOutput("A", description="current from p to n")

    def equations(self):
        return [self.p.v == self.n.v, self.p.i + self.n.i == 0, self.i == self.p.i]


class EMF(OnePort):
    """Electromotive force, the ideal converter of electrical into rotational energy (a fixed
    support): ``v = k*w`` [V], ``flange.tau = -k*i`` [N.m], ``w = der(phi)`` [rad/s],
    ``phi = flange.phi`` [rad]."""

    k = Parameter(1.0, "N.m/A", description="transformation coefficient")
    flange = RotationalFlange(description="the rotor's flange")
    phi = Variable("rad", description="angle of the flange")
    w = Variable("rad/s", description="angular velocity of the flange")

    def equations(self):
        return super().equations() + [
            self.phi == self.flange.phi, self.w == der(self.phi),
            self.v == self.k * self.w, self.flange.tau == -self.k * self.i]


__all__ = ["Pin", "PartialTwoPin", "OnePort", "Ground", "Resistor", "Capacitor", "Inductor",
           "ConstantVoltage", "SignalVoltage", "SignalCurrent", "VoltageSensor", "CurrentSensor",
           "EMF"]
