"""Lumped heat transfer (Modelica.Thermal.HeatTransfer): heat ports carry the temperature
``T`` [K] and the heat flow rate ``Q_flow`` [W] into the component."""

from __future__ import annotations

from toolkit.acausal.component import (Component, Connector, Flow, Parameter, Potential,
                                       RealInput, RealOutput, Variable, der)


class HeatPort(Connector):
    """Thermal port: temperature ``T`` [K], heat flow rate ``Q_flow`` [W] into the component."""

    T = Potential("K", description="port temperature", start=288.15, nominal=300.0)
    Q_flow = Flow("W", description="heat flow rate into the component")


class HeatCapacitor(Component):
    """Lumped thermal element storing heat: ``T = port.T`` [K], ``C*der(T) = port.Q_flow``
    [W]."""

    port = HeatPort()
    C = Parameter(1.0, "J/K", min=0.0, description="heat capacity")
    T = Variable("K", start=293.15, nominal=300.0, description="temperature of the element")

    def equations(self):
        return [self.T == self.port.T, self.C * der(self.T) == self.port.Q_flow]


class PartialElementaryConductor(Component):
    """Two ports, ``dT = port_a.T - port_b.T`` [K], ``port_a.Q_flow = Q_flow``,
    ``port_b.Q_flow = -Q_flow`` [W]."""

    port_a = HeatPort()
    port_b = HeatPort()
    dT = Variable("K", description="port_a.T - port_b.T")
    Q_flow = Variable("W", description="heat flow rate from port_a to port_b")

    def equations(self):
        return [self.dT == self.port_a.T - self.port_b.T, self.port_a.Q_flow == self.Q_flow,
                self.port_b.Q_flow == -self.Q_flow]


class ThermalConductor(PartialElementaryConductor):
    """Lumped thermal conduction without storage: ``Q_flow = G*dT`` [W]."""

    G = Parameter(1.0, "W/K", min=0.0, description="constant thermal conductance")

    def equations(self):
        return super().equations() + [self.Q_flow == self.G * self.dT]


class Convection(Component):
    """Convection between a solid and a fluid with the input conductance ``Gc`` [W/K]:
    ``dT = solid.T - fluid.T`` [K], ``solid.Q_flow = Q_flow``, ``fluid.Q_flow = -Q_flow``,
    ``Q_flow = Gc*dT`` [W]."""

    solid = HeatPort()
    fluid = HeatPort()
    Gc = RealInput("W/K", description="convective thermal conductance as input signal")
    dT = Variable("K", description="solid.T - fluid.T")
    Q_flow = Variable("W", description="heat flow rate from solid to fluid")

    def equations(self):
        return [self.dT == self.solid.T - self.fluid.T, self.solid.Q_flow == self.Q_flow,
                self.fluid.Q_flow == -self.Q_flow, self.Q_flow == self.Gc * self.dT]


class FixedTemperature(Component):
    """Fixed temperature boundary condition: ``port.T = T`` [K]."""

    port = HeatPort()
    T = Parameter(293.15, "K", min=0.0, description="fixed temperature at the port")

    def equations(self):
        return [self.port.T == self.T]


class PrescribedHeatFlow(Component):
    """Prescribed heat flow boundary condition, driven by the input ``Q_flow`` [W]:
    ``port.Q_flow = -Q_flow*(1 + alpha*(port.T - T_ref))``."""

    port = HeatPort()
    Q_flow = RealInput("W", description="heat flow rate into the port's component")
    T_ref = Parameter(293.15, "K", min=0.0, description="reference temperature")
    alpha = Parameter(0.0, "1/K", description="temperature coefficient of the heat flow")

    def equations(self):
        return [self.port.Q_flow == -self.Q_flow * (1 + self.alpha * (self.port.T - self.T_ref))]


class TemperatureSensor(Component):
    """Absolute temperature sensor: ``T = port.T`` [K] as output, ``port.Q_flow = 0``."""

    port = HeatPort()
    T = RealOutput("K", description="absolute temperature")

    def equations(self):
        return [self.T == self.port.T, self.port.Q_flow == 0]


__all__ = ["HeatPort", "HeatCapacitor", "PartialElementaryConductor", "ThermalConductor",
           "Convection", "FixedTemperature", "PrescribedHeatFlow", "TemperatureSensor"]
