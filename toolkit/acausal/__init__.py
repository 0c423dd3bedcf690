"""Acausal, equation-based modelling in the manner of Modelica.

Components with connectors (:mod:`toolkit.acausal.component`), a standard library named like the
Modelica Standard Library (:mod:`toolkit.acausal.library`), and the structural pipeline that
compiles a system into an ordinary :class:`toolkit.model.FinalizedModel`
(:mod:`toolkit.acausal.compile`): simulate it, export it as an FMU, linearize, sweep, tune it
like any other model, or put it in a diagram as a :class:`toolkit.blocks.PlantBlock`.
"""

from toolkit.acausal.compile import Structure, compile_component
from toolkit.acausal.component import (TIME, Component, Connector, Discrete, Flow, Parameter,
                                       Potential, RealInput, RealOutput, Start, System, Variable,
                                       When, der, fixed, guess)

time = TIME

__all__ = ["Component", "Connector", "Discrete", "When", "Flow", "Parameter", "Potential", "RealInput", "RealOutput",
           "Start", "System", "Variable", "der", "fixed", "guess", "time", "compile_component",
           "Structure"]
