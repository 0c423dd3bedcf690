"""Analog electrical components (Modelica.Electrical.Analog): pins carry the potential ``v``
[V] and the current ``i`` [A] flowing into the component. A two-pin component's voltage is
``v = p.v - n.v`` and its current ``i = p.i`` flows from ``p`` through it to ``n``."""

from __future__ import annotations

import casadi as ca

from toolkit.acausal.component import (TIME, Component, Connector, Flow, Parameter, Potential,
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


class SineVoltage(OnePort):
    """Sine voltage source (Modelica.Electrical.Analog.Sources.SineVoltage, with the signal
    starting at t = 0): ``v = offset + V*sin(2*pi*f*time + phase)`` [V]."""

    V = Parameter(1.0, "V", description="amplitude of the sine wave")
    phase = Parameter(0.0, "rad", description="phase of the sine wave")
    f = Parameter(1.0, "Hz", min=0.0, description="frequency of the sine wave")
    offset = Parameter(0.0, "V", description="voltage offset")

    def equations(self):
        return super().equations() + [
            self.v == self.offset + self.V * ca.sin(2 * ca.pi * self.f * TIME + self.phase)]


class IdealDiode(OnePort):
    """Ideal diode (Modelica.Electrical.Analog.Ideal.IdealDiode): a piecewise-linear
    characteristic with the auxiliary variable ``s``, ``off = s < 0``,
    ``v = s*(if off then 1 else Ron) + Vknee`` [V], ``i = s*(if off then Goff else 1) +
    Goff*Vknee`` [A]. The relation ``s < 0`` is locked between events: the solver stops where
    the diode starts or stops conducting."""

    Ron = Parameter(1e-5, "Ohm", min=0.0, description="forward state-on differential resistance "
                                                       "(closed resistance)")
    Goff = Parameter(1e-5, "S", min=0.0, description="backward state-off conductance (opened "
                                                      "conductance)")
    Vknee = Parameter(0.0, "V", min=0.0, description="forward threshold voltage")
    s = Variable("1", description="auxiliary variable: v - Vknee when off, i - Goff*Vknee when on")

    def equations(self):
        off = self.s < 0
        return super().equations() + [
            self.v == self.s * ca.if_else(off, 1.0, self.Ron) + self.Vknee,
            self.i == self.s * ca.if_else(off, self.Goff, 1.0) + self.Goff * self.Vknee]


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
           "ConstantVoltage", "SineVoltage", "IdealDiode", "SignalVoltage", "SignalCurrent",
           "VoltageSensor", "CurrentSensor", "EMF"]
