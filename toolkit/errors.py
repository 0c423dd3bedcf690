"""Error families of the toolkit.

Every error a user can cause is a :class:`ToolkitError` subclass whose message names the thing at
fault (variable, port, file and line, field) and says what to do. The CLI prints the message
without a traceback and exits non-zero.
"""


class ToolkitError(Exception):
    """Base class of every error the toolkit raises for bad input or a failed tool."""


class ModelError(ToolkitError):
    """A symbolic model is incomplete or inconsistent (missing derivative, free symbol, bad name)."""


class ParameterError(ModelError):
    """A parameter set is malformed, names an unknown parameter, or violates declared bounds."""


class CodegenError(ToolkitError):
    """C code generation or compilation failed (no compiler, compiler error, bad library)."""


class DiagramError(ToolkitError):
    """A block diagram is mis-wired (unknown port, width mismatch, algebraic loop, ...)."""


class SimulationError(ToolkitError):
    """A simulation failed at run time (non-finite state, bad initial state, ...)."""


class ScenarioError(ToolkitError):
    """A scenario file is malformed or names unknown keys."""


class PackageError(ToolkitError):
    """A model package cannot be found or loaded, or offers something of the wrong kind."""


class ExperimentError(ToolkitError):
    """An experiment file is malformed or names a parameter, state or input its model lacks."""


class FmiError(ToolkitError):
    """FMU export, import or co-simulation failed."""


class RerunError(ToolkitError):
    """A recording cannot be written, streamed, verified or shown (bad target, file, metadata)."""


class ReportError(ToolkitError):
    """A report cannot be built or published (bad output folder, broken link, bad table)."""


class LinearizationError(ToolkitError):
    """A linearization or trim cannot be done (unknown name, no equilibrium, missing extra)."""


class SensitivityError(ToolkitError):
    """A sensitivity or tuning request is malformed (unknown or structural parameter, unknown
    metric, infeasible bounds, an objective that is not finite)."""


class ToolkitWarning(UserWarning):
    """A legal but suspicious input, e.g. an unphysical parameter set loaded on request."""
