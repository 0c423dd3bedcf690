"""Blocks: the building units of a Diagram (sources, math, discrete, continuous, plant).

The Block contract is in :mod:`toolkit.blocks.base`, the general library in
:mod:`toolkit.blocks.library` and the model wrapper in :mod:`toolkit.blocks.plant`; the usual
names are re-exported here::

    from toolkit.blocks import Block, Constant, Gain, Integrator, PlantBlock
"""

from toolkit.blocks.base import Block, Context, ParamDecl, Port, StateDecl
from toolkit.blocks.library import (Constant, Demux, Gain, Inport, Integrator, Mux, Outport,
                                    Product, RateTransition, Saturation, Step, Sum, Switch,
                                    TimeFunction, UnitDelay)
from toolkit.blocks.plant import PlantBlock, PortSpec

__all__ = ["Block", "Context", "ParamDecl", "Port", "StateDecl", "Constant", "Demux", "Gain",
           "Inport", "Integrator", "Mux", "Outport", "Product", "RateTransition", "Saturation",
           "Step", "Sum", "Switch", "TimeFunction", "UnitDelay", "PlantBlock", "PortSpec"]
