"""FMUs made by other tools in the co-simulation master, Model Exchange ones included.

::

    plant = open_fmu("plant", "msd.fmu", start={"k": 5.0, "x": 0.2}, substeps=4)
    # a Co-Simulation FMU steps itself; a Model Exchange-only FMU gets this master's RK4

:func:`open_fmu` picks the interface: Co-Simulation when the FMU has it (its own solver steps it,
:class:`toolkit.fmi.cosim.FmuParticipant`), else Model Exchange (:class:`ModelExchangeParticipant`),
or the one ``interface`` names.

**How a Model Exchange FMU is stepped.** Over each macro step [t_k, t_k + H] the inputs are held
at their t_k values (zero-order hold, as every participant sees them) and the FMU's continuous
states x are integrated by the classic fourth-order Runge–Kutta scheme in ``substeps`` equal
steps of h = H / substeps::

    τ = t_k + i·h,  k1 = f(τ, x),  k2 = f(τ + h/2, x + h/2·k1),  k3 = f(τ + h/2, x + h/2·k2),
    k4 = f(τ + h, x + h·k3),  x ← x + h/6·(k1 + 2·k2 + 2·k3 + k4)

where f is ``fmiSetTime`` + ``fmiSetContinuousStates`` + ``fmiGet(ContinuousState)Derivatives``.
This is the scheme of the toolkit's own diagrams (``Diagram(integrator="rk4", substeps=n)``) and
of its exported Co-Simulation FMUs, so a plant written with the Model API and run monolithically
at sample time H with ``substeps`` n, and the same plant as a foreign Model Exchange FMU stepped
here, agree to floating-point round-off. The local error is O(h⁵) per substep, the global one
O(h⁴) (tested: halving h divides the error against the exact solution by about 16).

Outputs at t_k are read with the states x_k and the inputs of t_k set. Start values of
continuous states are set after initialization with ``fmiSetContinuousStates`` (so they work
whatever ``initial`` the FMU declares for them); every other start value before initialization.

Events: the master takes fixed steps and does not locate events. An FMU that asks for event mode
after a step (``completedIntegratorStep``), whose event indicators change sign within a macro
step, or that schedules a time event inside the run is stopped with an :class:`FmiError` naming
the time: its result would be wrong, not slightly off.
"""

from __future__ import annotations

import ctypes
import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np

from toolkit.errors import FmiError
from toolkit.fmi.cosim import FmuParticipant
from toolkit.names import did_you_mean

#: Interfaces a foreign FMU can be stepped through, as the connection file spells them.
INTERFACES = ("auto", "CS", "ME")


class ModelExchangeParticipant(FmuParticipant):
    """A Model Exchange FMU (FMI 2.0 or 3.0) integrated by this master's fixed-step RK4.

    ``substeps`` RK4 steps per macro step (module docstring); ``start``, ``feedthrough`` and
    ``validate`` as for :class:`~toolkit.fmi.cosim.FmuParticipant`.
    """

    kind = "fmu-me"
    interface = "Model Exchange"

    def __init__(self, name: str, path: Path | str, *, start: Mapping[str, float] | None = None,
                 substeps: int = 1, feedthrough: bool | None = None, validate: bool = False):
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) \
                or substeps < 1:
            raise FmiError(f"participant {name!r}: substeps must be a whole number >= 1, got "
                           f"{substeps!r}")
        super().__init__(name, path, start=start, feedthrough=feedthrough, validate=validate)
        md = self.model_description
        self.substeps = int(substeps)
        # State k is the variable that derivative k is the derivative of (FMI order).
        self.state_names = tuple(d.variable.derivative.name for d in md.derivatives)
        self.nx = len(self.state_names)
        self.n_indicators = int(md.numberOfEventIndicators or 0)
        self._x = np.zeros(self.nx)
        self._dx = np.zeros(self.nx)
        self._z = np.zeros(self.n_indicators)
        self._t = 0.0

    def _interface_of(self, md):
        if md.modelExchange is None:
            raise FmiError(f"participant {self.name!r}: {self.path} has no Model Exchange "
                           "interface; step it as a Co-Simulation FMU (interface = \"CS\")")
        return md.modelExchange

    def _start_before_initialization(self) -> dict[str, float]:
        return {k: v for k, v in self.start.items() if k not in self.state_names}

    @staticmethod
    def _pointer(a: np.ndarray):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def _event_update(self, when: str) -> None:
        """Discrete-state iteration (after initialization); a time event in the run refuses."""
        v2 = self.model_description.fmiMajorVersion == 2
        update = self._fmu.newDiscreteStates if v2 else self._fmu.updateDiscreteStates
        call = "fmi2NewDiscreteStates" if v2 else "fmi3UpdateDiscreteStates"
        for _ in range(100):
            # Both return (again, terminate, nominals changed, values changed, next event
            # time defined, next event time).
            again, terminate, _, _, next_defined, next_time = self._call(
                f"{call} {when}", update)
            if terminate:
                raise FmiError(f"participant {self.name!r}: the FMU asked to terminate {when}")
            if not again:
                break
        if next_defined and next_time < self._t_end:
            raise FmiError(f"participant {self.name!r}: {self.path.name} schedules a time event "
                           f"at t = {next_time:.9g} s; this fixed-step master does not handle "
                           "events (use a Co-Simulation FMU or a tool with an event solver)")

    def open(self, t0: float, t_end: float) -> None:
        self._t_end = t_end
        super().open(t0, t_end)
        self._event_update("after initialization")
        self._call("enterContinuousTimeMode", self._fmu.enterContinuousTimeMode)
        self._call("getContinuousStates", self._fmu.getContinuousStates,
                   self._pointer(self._x), self.nx)
        names = list(self.state_names)
        for key, value in self.start.items():
            if key in names:
                self._x[names.index(key)] = value
        self._t = t0
        self._apply(t0, self._x)
        self._z = self._indicators()

    def _apply(self, t: float, x: np.ndarray) -> None:
        self._call(f"setTime({t:.9g})", self._fmu.setTime, t)
        if self.nx:
            buffer = np.ascontiguousarray(x, dtype=float)
            self._call("setContinuousStates", self._fmu.setContinuousStates,
                       self._pointer(buffer), self.nx)

    def _rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        self._apply(t, x)
        get = (self._fmu.getDerivatives if self.model_description.fmiMajorVersion == 2
               else self._fmu.getContinuousStateDerivatives)
        self._call(f"getting the derivatives at t = {t:.9g} s", get, self._pointer(self._dx),
                   self.nx)
        return self._dx.copy()

    def _indicators(self) -> np.ndarray:
        if not self.n_indicators:
            return self._z
        z = np.zeros(self.n_indicators)
        self._call("getEventIndicators", self._fmu.getEventIndicators, self._pointer(z),
                   self.n_indicators)
        return z

    def step(self, t: float, step_size: float) -> None:
        h = step_size / self.substeps
        x = self._x
        for i in range(self.substeps):
            tau = t + i * h
            k1 = self._rhs(tau, x)
            k2 = self._rhs(tau + h / 2, x + (h / 2) * k1)
            k3 = self._rhs(tau + h / 2, x + (h / 2) * k2)
            k4 = self._rhs(tau + h, x + h * k3)
            x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise FmiError(f"participant {self.name!r}: state {self.state_names[bad[0]]} became "
                           f"{x[bad[0]]} in the step from t = {t:.9g} s; check the inputs and "
                           "start values")
        t_next = t + step_size
        self._x = x
        self._t = t_next
        self._apply(t_next, x)
        enter, terminate = self._call("completedIntegratorStep",
                                      self._fmu.completedIntegratorStep)
        if enter or terminate:
            raise FmiError(f"participant {self.name!r}: {self.path.name} "
                           f"{'asked to terminate' if terminate else 'asked for event mode'} "
                           f"after the step to t = {t_next:.9g} s; this fixed-step master does "
                           "not handle events")
        z = self._indicators()
        crossed = np.flatnonzero(np.sign(z) != np.sign(self._z))
        if crossed.size:
            raise FmiError(f"participant {self.name!r}: event indicator {crossed[0]} of "
                           f"{self.path.name} changed sign between t = {t:.9g} s and "
                           f"{t_next:.9g} s (a state event); this fixed-step master does not "
                           "locate events")
        self._z = z

    def describe(self) -> dict:
        return {**super().describe(), "solver": "rk4", "substeps": self.substeps,
                "states": list(self.state_names)}


def interfaces_of(path: Path | str) -> tuple[str, ...]:
    """The interfaces an FMU offers, as ``("CS", "ME")`` (either may be missing)."""
    from fmpy import read_model_description

    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise FmiError(f"{path} is not an FMU (not a zip archive)")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable descriptions
        raise FmiError(f"{path}: cannot read the model description: {exc}") from None
    return tuple(k for k, present in (("CS", md.coSimulation), ("ME", md.modelExchange))
                 if present is not None)


def open_fmu(name: str, path: Path | str, *, interface: str = "auto",
             start: Mapping[str, float] | None = None, substeps: int = 1,
             feedthrough: bool | None = None, validate: bool = True) -> FmuParticipant:
    """A participant for the FMU at ``path``: Co-Simulation if it has it (``interface="auto"``),
    else Model Exchange stepped by RK4 with ``substeps`` per macro step; or the ``interface``
    (``"CS"`` / ``"ME"``) asked for. Foreign FMUs are checked by fmpy's validator first."""
    if interface not in INTERFACES:
        raise FmiError(f"participant {name!r}: interface {interface!r} is not one of "
                       f"{', '.join(INTERFACES)}" + did_you_mean(str(interface), INTERFACES))
    path = Path(path)
    if not path.is_file():
        raise FmiError(f"participant {name!r}: FMU {path} does not exist")
    offered = interfaces_of(path)
    chosen = ("CS" if "CS" in offered else "ME") if interface == "auto" else interface
    if chosen not in offered:
        raise FmiError(f"participant {name!r}: {path.name} has no "
                       f"{'Co-Simulation' if chosen == 'CS' else 'Model Exchange'} interface; "
                       f"it offers {', '.join(offered) or 'neither'}")
    if chosen == "ME":
        return ModelExchangeParticipant(name, path, start=start, substeps=substeps,
                                        feedthrough=feedthrough, validate=validate)
    if substeps != 1:
        raise FmiError(f"participant {name!r}: substeps applies to Model Exchange FMUs; a "
                       "Co-Simulation FMU integrates with its own solver")
    return FmuParticipant(name, path, start=start, feedthrough=feedthrough, validate=validate)


__all__ = ["ModelExchangeParticipant", "open_fmu", "interfaces_of", "INTERFACES"]
