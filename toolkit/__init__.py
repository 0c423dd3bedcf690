"""Model-based design toolkit: symbolic CasADi models, compiled block diagrams, FMU export, Rerun.

The public entry points are re-exported here::

    from toolkit import Model, Diagram, simulate, SimResult, ToolkitError
"""

__version__ = "0.1.0"

from toolkit.errors import ToolkitError, ToolkitWarning  # noqa: E402
from toolkit.model import Model, FinalizedModel  # noqa: E402
from toolkit.result import SimResult, SignalInfo  # noqa: E402
from toolkit.diagram import Diagram, FlatDiagram  # noqa: E402
from toolkit.simulate import simulate  # noqa: E402
from toolkit.linearize import linearize, trim, LinearSystem, OperatingPoint  # noqa: E402

__all__ = ["Model", "FinalizedModel", "Diagram", "FlatDiagram", "simulate", "SimResult",
           "SignalInfo", "ToolkitError", "ToolkitWarning", "__version__"]
