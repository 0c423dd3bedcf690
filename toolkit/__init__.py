"""Model-based design toolkit: symbolic CasADi models, compiled block diagrams, FMU export, Rerun.

The public entry points are re-exported here::

    from toolkit import Model, Diagram, simulate, SimResult, ToolkitError

They are imported on first use (PEP 562), so that ``import toolkit`` — and every ``toolkit``
command, which imports this package first — costs nothing beyond what the command itself uses.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Re-exported name -> the module that defines it.
_EXPORTS = {
    "ToolkitError": "toolkit.errors", "ToolkitWarning": "toolkit.errors",
    "Model": "toolkit.model", "FinalizedModel": "toolkit.model",
    "SimResult": "toolkit.result", "SignalInfo": "toolkit.result",
    "Diagram": "toolkit.diagram", "FlatDiagram": "toolkit.diagram",
    "simulate": "toolkit.simulation",
    "linearize": "toolkit.linearization", "trim": "toolkit.linearization",
    "LinearSystem": "toolkit.linearization", "OperatingPoint": "toolkit.linearization",
}


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


#: Every re-exported name, from the one table above (``from toolkit import *`` gives them all).
__all__ = [*_EXPORTS, "__version__"]
