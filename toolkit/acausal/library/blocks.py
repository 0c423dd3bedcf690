"""Signal blocks (Modelica.Blocks): causal ``RealInput``/``RealOutput`` signals; a Boolean
signal is a real one, 1 for true and 0 for false."""

from __future__ import annotations

import casadi as ca

from toolkit.acausal.component import (Component, Discrete, Parameter, RealInput, RealOutput,
                                       When)


class Constant(Component):
    """Generate a constant signal (Modelica.Blocks.Sources.Constant): ``y = k``."""

    k = Parameter(1.0, description="constant output value")
    y = RealOutput(description="the constant signal")

    def equations(self):
        return [self.y == self.k]


class Hysteresis(Component):
    """Transform a Real into a Boolean signal with hysteresis
    (Modelica.Blocks.Logical.Hysteresis): ``y`` becomes true (1) when ``u`` rises above
    ``uHigh`` (event ``on``) and false (0) when it falls below ``uLow`` (event ``off``); in
    between it keeps its value, the discrete ``state``, whose start value is MSL's
    ``pre_y_start``: ``y = state``."""

    uLow = Parameter(0.0, description="if y = true and u <= uLow, switch to y = false")
    uHigh = Parameter(1.0, description="if y = false and u >= uHigh, switch to y = true")
    u = RealInput(description="the signal compared with uLow and uHigh")
    y = RealOutput("1", description="1 (true) or 0 (false)")
    state = Discrete("1", start=0.0, min=0.0, max=1.0,
                     description="the relay's state (its start value: pre_y_start)")

    def equations(self):
        return [self.y == self.state]

    def events(self):
        return [When(self.u - self.uHigh, direction="rising", reinit={self.state: 1.0},
                     name="on"),
                When(self.u - self.uLow, direction="falling", reinit={self.state: 0.0},
                     name="off")]


class Switch(Component):
    """Switch between two Real signals (Modelica.Blocks.Logical.Switch):
    ``y = if u2 then u1 else u3`` (``u2`` true: above 0.5)."""

    u1 = RealInput(description="the output while u2 is true")
    u2 = RealInput("1", description="the Boolean selector (1 true, 0 false)")
    u3 = RealInput(description="the output while u2 is false")
    y = RealOutput(description="u1 or u3")

    def equations(self):
        return [self.y == ca.if_else(self.u2 > 0.5, self.u1, self.u3)]


__all__ = ["Constant", "Hysteresis", "Switch"]
