"""Model-based design toolkit: symbolic CasADi models, compiled block diagrams, FMU export, Rerun.

The public entry points are re-exported here::

    from toolkit import Model, Diagram, simulate, SimResult, ToolkitError

They are imported on first use (PEP 562), so that ``import toolkit`` — and every ``toolkit``
command, which imports this package first — costs nothing beyond what the command itself uses.
"""

from __future__ import annotations

import importlib
import sys
import types

__version__ = "0.1.0"

#: Re-exported name -> the module that defines it.
_EXPORTS = {
    "ToolkitError": "toolkit.errors", "ToolkitWarning": "toolkit.errors",
    "Model": "toolkit.model", "FinalizedModel": "toolkit.model",
    "SimResult": "toolkit.result", "SignalInfo": "toolkit.result",
    "Diagram": "toolkit.diagram", "FlatDiagram": "toolkit.diagram",
    "simulate": "toolkit.simulation",
    "linearize": "toolkit.linearize", "trim": "toolkit.linearize",
    "LinearSystem": "toolkit.linearize", "OperatingPoint": "toolkit.linearize",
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


class _Package(types.ModuleType):
    """``toolkit.linearize`` is a function named like its module (until that module is renamed,
    as ``toolkit/simulate.py`` became ``toolkit/simulation.py``). Importing such a module binds
    it as an attribute of this package; the attribute stays the function, as the re-export
    promises."""

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, types.ModuleType) and value.__name__ == f"{__name__}.{name}" \
                and _EXPORTS.get(name) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

#: Every re-exported name, from the one table above (``from toolkit import *`` gives them all).
__all__ = [*_EXPORTS, "__version__"]
