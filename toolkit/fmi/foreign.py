"""FMUs made by other tools in the co-simulation master, Model Exchange ones included.

::

    plant = open_fmu("plant", "msd.fmu", start={"k": 5.0, "x": 0.2}, substeps=4)
    # a Co-Simulation FMU steps itself; a Model Exchange-only FMU gets this master's RK4

:func:`open_fmu` picks the interface: Co-Simulation when the FMU has it (its own solver steps it,
:class:`toolkit.fmi.fmu_participant.FmuParticipant`), else Model Exchange (:class:`ModelExchangeParticipant`),
or the one ``interface`` names. An FMI 3.0 FMU that offers Scheduled Execution only, or has
clocks (``<Clock>`` variables, variables ticked by one), is refused in one line saying so: this
fixed-step master activates no clocks.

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

**Events** (as fmpy's Model Exchange loop and FMI 2.0 sec. 3.2 / FMI 3.0 sec. 3.2 describe).
After every RK4 (sub)step the event indicators z are read; when one leaves its domain (z > 0 or
z <= 0) the first crossing inside the step is located by root finding on the re-integrated
step: one RK4 step of trial length θ from the step's start, θ by the Illinois variant of
regula falsi on the crossing indicator (with a bisection every fourth trial), to two units in
the last place of the time. The states there (on the crossed side) are set and the FMU enters
event mode. A time event (``nextEventTime``) inside a substep ends the integration exactly at
that time; one within 1e-12 (relative) of the substep's end is taken at the end. A step event
(``completedIntegratorStep`` asking for event mode) is handled at the end of its step. In event
mode the discrete states are updated (``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates``)
until they settle, at most :data:`MAX_EVENT_ITERATIONS` times (more: an :class:`FmiError`
saying they chatter), the continuous states re-read if the FMU changed them, and the
integration goes on from the event to the end of the substep (the substep grid is kept). More
than :data:`MAX_EVENTS_PER_STEP` events in one macro step stop the run with an
:class:`FmiError` (chattering or Zeno behaviour), never a hang. A request to terminate (from the
event update or ``completedIntegratorStep``) raises
:class:`~toolkit.fmi.participants.StopRequest`: the master ends the run there. The events of a
run are in :attr:`ModelExchangeParticipant.events` and the result's metadata. An FMU without
event indicators and time events (every FMU the toolkit exports) is stepped exactly as before:
the same RK4 operations on the same values.
"""

from __future__ import annotations

import ctypes
import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np

from toolkit.errors import FmiError
from toolkit.fmi.fmu_participant import FmuParticipant
from toolkit.fmi.participants import StopRequest
from toolkit.names import did_you_mean

#: Interfaces a foreign FMU can be stepped through, as the connection file spells them.
INTERFACES = ("auto", "CS", "ME")
#: Width of the bracket a state event's time is located to, in units in the last place of
#: the time: two (about 4e-16 s near t = 1 s, 3e-14 s near t = 100 s).
EVENT_TIME_ULPS = 2
#: A time event this close to a substep's end (relative, at least 1 s) is taken at that end.
TIME_EVENT_SLACK = 1e-12
#: Discrete-state iterations at one event instant before the master calls it chattering.
MAX_EVENT_ITERATIONS = 100
#: Events within one macro step before the master calls it chattering or Zeno behaviour.
MAX_EVENTS_PER_STEP = 1000
#: Trial steps of the root finder per state event (it needs about 10; a bound, not a setting).
MAX_LOCATE_ITERATIONS = 200


class ModelExchangeParticipant(FmuParticipant):
    """A Model Exchange FMU (FMI 2.0 or 3.0) integrated by this master's fixed-step RK4, with
    state, time and step events (module docstring).

    ``substeps`` RK4 steps per macro step; ``start``, ``feedthrough`` and ``validate`` as for
    :class:`~toolkit.fmi.fmu_participant.FmuParticipant`. :attr:`events` lists the
    ``(time [s], kind)`` of the events of the run so far.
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
        # State k is the variable that derivative k is the derivative of (FMI order), an
        # FMI 3 array state one name per element (as in :attr:`scalars`).
        by_variable: dict[str, list[str]] = {}
        for n, (v, _) in self.scalars.items():
            by_variable.setdefault(v.name, []).append(n)
        self.state_names = tuple(
            n for d in md.derivatives
            for n in by_variable.get(self.aliases.get(d.variable.derivative.name,
                                                      d.variable.derivative.name),
                                     [d.variable.derivative.name]))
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

    def _event_iteration(self, when: str) -> bool:
        """Update the discrete states until they settle (at most :data:`MAX_EVENT_ITERATIONS`
        rounds) and note the next time event; True if the continuous states changed.

        Raises :class:`StopRequest` when the FMU asks to terminate, :class:`FmiError` when
        the discrete states keep changing (chattering)."""
        v2 = self.model_description.fmiMajorVersion == 2
        update = self._fmu.newDiscreteStates if v2 else self._fmu.updateDiscreteStates
        call = "fmi2NewDiscreteStates" if v2 else "fmi3UpdateDiscreteStates"
        changed = False
        for _ in range(MAX_EVENT_ITERATIONS):
            # Both return (again, terminate, nominals changed, values changed, next event
            # time defined, next event time).
            again, terminate, _, values_changed, next_defined, next_time = self._call(
                f"{call} {when}", update)
            changed = changed or bool(values_changed)
            self._next_event = float(next_time) if next_defined else None
            if terminate:
                raise StopRequest(self.name, self._t, f"{self.path.name}: {call} returned "
                                  "terminateSimulation = true")
            if not again:
                return changed
        raise FmiError(f"participant {self.name!r}: the discrete states of {self.path.name} "
                       f"did not settle in {MAX_EVENT_ITERATIONS} event iterations {when} "
                       "(chattering); check the FMU's event logic")

    def open(self, t0: float, t_end: float) -> None:
        self._next_event = None
        self.events = []
        super().open(t0, t_end)
        self._t = t0
        try:
            self._event_iteration("after initialization")
        except StopRequest:
            raise FmiError(f"participant {self.name!r}: the FMU asked to terminate after "
                           "initialization") from None
        self._call("enterContinuousTimeMode", self._fmu.enterContinuousTimeMode)
        if self.nx:   # an FMU without states may refuse the call (FMI 3.0 Reference FMUs do)
            self._call("getContinuousStates", self._fmu.getContinuousStates,
                       self._pointer(self._x), self.nx)
        names = list(self.state_names)
        for key, value in self.start.items():
            if key in names:
                self._x[names.index(key)] = value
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

    def _rk4(self, tau: float, x: np.ndarray, h: float) -> np.ndarray:
        """One classic RK4 step of length ``h`` [s] from (``tau``, ``x``)."""
        if not self.nx:
            return x
        k1 = self._rhs(tau, x)
        k2 = self._rhs(tau + h / 2, x + (h / 2) * k1)
        k3 = self._rhs(tau + h / 2, x + (h / 2) * k2)
        k4 = self._rhs(tau + h, x + h * k3)
        return x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)

    def _indicators(self) -> np.ndarray:
        if not self.n_indicators:
            return self._z
        z = np.zeros(self.n_indicators)
        self._call("getEventIndicators", self._fmu.getEventIndicators, self._pointer(z),
                   self.n_indicators)
        return z

    def _indicators_at(self, t: float, x: np.ndarray) -> np.ndarray:
        self._apply(t, x)
        return self._indicators()

    @staticmethod
    def _crossed(before: np.ndarray, after: np.ndarray) -> np.ndarray:
        """Indicators that left their domain (z > 0 or z <= 0) between the two vectors."""
        return np.flatnonzero((before > 0) != (after > 0))

    def _locate(self, a: float, x: np.ndarray, z: np.ndarray, length: float,
                x_end: np.ndarray, z_end: np.ndarray) -> tuple[float, np.ndarray]:
        """The first state event in (a, a + length]: its time (to :data:`EVENT_TIME_ULPS` units
        in the last place) and the states there, on the side where the indicator has crossed.

        The step from ``a`` is re-integrated with RK4 to each trial length θ; θ is found by
        the Illinois variant of regula falsi on the crossing indicator, with bisection where it
        does not shrink the bracket fast enough."""
        lo, hi = 0.0, length
        z_lo, x_hi, z_hi = z, x_end, z_end
        j = int(self._crossed(z, z_end)[0])
        w_lo = w_hi = 1.0   # Illinois weights of the bracket's ends
        side = 0
        width = EVENT_TIME_ULPS * float(np.spacing(max(abs(a) + length, 1.0)))
        for i in range(MAX_LOCATE_ITERATIONS):
            if hi - lo <= width:
                break
            f_lo, f_hi = w_lo * z_lo[j], w_hi * z_hi[j]
            theta = (lo + hi) / 2
            if i % 4 != 3 and f_hi != f_lo:   # every fourth trial bisects
                guess = hi - f_hi * (hi - lo) / (f_hi - f_lo)
                if lo + width / 4 < guess < hi - width / 4:
                    theta = guess
            if not lo < theta < hi:
                break   # no double left between the ends
            x_t = self._rk4(a, x, theta)
            z_t = self._indicators_at(a + theta, x_t)
            crossed = self._crossed(z, z_t)
            if crossed.size:
                hi, x_hi, z_hi = theta, x_t, z_t
                if j not in crossed:
                    j, w_lo, w_hi, side = int(crossed[0]), 1.0, 1.0, 0
                    continue
                w_hi = 1.0
                w_lo = w_lo / 2 if side == 1 else 1.0
                side = 1
            else:
                lo, z_lo = theta, z_t
                w_lo = 1.0
                w_hi = w_hi / 2 if side == -1 else 1.0
                side = -1
        return a + hi, x_hi

    def _event(self, t: float, x: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """Event mode at ``t`` with states ``x``: the discrete states settle, the continuous
        ones are re-read if the FMU changed them; returns (states, indicators) after it."""
        self._t = t
        self._apply(t, x)
        self._call(f"enterEventMode at t = {t:.9g} s", self._fmu.enterEventMode)
        self.events.append((t, kind))
        changed = self._event_iteration(f"at t = {t:.9g} s ({kind} event)")
        self._call("enterContinuousTimeMode", self._fmu.enterContinuousTimeMode)
        if changed and self.nx:
            x = np.zeros(self.nx)
            self._call("getContinuousStates", self._fmu.getContinuousStates, self._pointer(x),
                       self.nx)
        return x, self._indicators()

    def _segment(self, a: float, x: np.ndarray, z: np.ndarray, length: float, end: float
                 ) -> tuple[float, np.ndarray, np.ndarray, bool]:
        """Integrate from ``a`` over ``length`` [s] towards the substep's ``end``, stopping at
        the first event; returns (time reached, states, indicators, substep finished)."""
        te = self._next_event
        slack = TIME_EVENT_SLACK * max(1.0, abs(end))
        timed = te is not None and te <= end + slack
        if timed and te < end - slack:
            b = max(te, a)   # a time event inside the substep: stop there
            length = b - a
        else:
            b = end   # no time event, or one at the substep's end
        x1 = self._rk4(a, x, length) if length > 0 else x
        z1 = self._indicators_at(b, x1)
        if self.n_indicators and self._crossed(z, z1).size:
            ts, xs = self._locate(a, x, z, length, x1, z1)
            xs, zs = self._event(ts, xs, "state")
            return ts, xs, zs, False
        enter, terminate = self._call("completedIntegratorStep",
                                      self._fmu.completedIntegratorStep)
        if terminate:
            self._t = b
            raise StopRequest(self.name, b, f"{self.path.name}: completedIntegratorStep at "
                              f"t = {b:.9g} s returned terminateSimulation = true")
        if timed or enter:
            x1, z1 = self._event(b, x1, "time" if timed else "step")
        return b, x1, z1, b == end

    def step(self, t: float, step_size: float) -> None:
        """RK4 in ``substeps`` steps of h = H / substeps; an event splits the substep it falls
        in (module docstring): state events located by root finding, time events hit."""
        h = step_size / self.substeps
        t_next = t + step_size
        x, z = self._x, self._z
        before = len(self.events)
        for i in range(self.substeps):
            tau = t + i * h
            end = t_next if i == self.substeps - 1 else tau + h
            a, length = tau, h
            while True:
                a, x, z, finished = self._segment(a, x, z, length, end)
                if finished:
                    break
                if len(self.events) - before > MAX_EVENTS_PER_STEP:
                    raise FmiError(f"participant {self.name!r}: more than "
                                   f"{MAX_EVENTS_PER_STEP} events between t = {t:.9g} s and "
                                   f"{t_next:.9g} s (chattering or Zeno behaviour); the last "
                                   f"at t = {a:.17g} s")
                length = end - a
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise FmiError(f"participant {self.name!r}: state {self.state_names[bad[0]]} became "
                           f"{x[bad[0]]} in the step from t = {t:.9g} s; check the inputs and "
                           "start values")
        self._x = x
        self._t = t_next
        self._apply(t_next, x)
        self._z = z

    def describe(self) -> dict:
        return {**super().describe(), "solver": "rk4", "substeps": self.substeps,
                "states": list(self.state_names)}


def interfaces_of(path: Path | str) -> tuple[str, ...]:
    """The interfaces an FMU offers, as ``("CS", "ME", "SE")`` (any may be missing; "SE":
    FMI 3.0 Scheduled Execution, which the master refuses)."""
    from fmpy import read_model_description

    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise FmiError(f"{path} is not an FMU (not a zip archive)")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable descriptions
        raise FmiError(f"{path}: cannot read the model description: {exc}") from None
    return tuple(k for k, present in (("CS", md.coSimulation), ("ME", md.modelExchange),
                                       ("SE", getattr(md, "scheduledExecution", None)))
                 if present is not None)


def _clocked(path: Path) -> str | None:
    """The first Clock variable (or variable ticked by a clock) of the FMU at ``path``, or
    None: the master has no clocks to activate them."""
    from fmpy import read_model_description

    md = read_model_description(str(path), validate=False)
    for v in md.modelVariables:
        if v.type == "Clock" or (v.clocks and v.causality in ("input", "output")):
            return v.name
    return None


def open_fmu(name: str, path: Path | str, *, interface: str = "auto",
             start: Mapping[str, float] | None = None, substeps: int = 1,
             feedthrough: bool | None = None, validate: bool = True) -> FmuParticipant:
    """A participant for the FMU at ``path``: Co-Simulation if it has it (``interface="auto"``),
    else Model Exchange stepped by RK4 with ``substeps`` per macro step (its events located);
    or the ``interface`` (``"CS"`` / ``"ME"``) asked for. Foreign FMUs are checked by fmpy's
    validator first."""
    if interface not in INTERFACES:
        raise FmiError(f"participant {name!r}: interface {interface!r} is not one of "
                       f"{', '.join(INTERFACES)}" + did_you_mean(str(interface), INTERFACES))
    path = Path(path)
    if not path.is_file():
        raise FmiError(f"participant {name!r}: FMU {path} does not exist")
    offered = interfaces_of(path)
    if not {"CS", "ME"} & set(offered):
        raise FmiError(f"participant {name!r}: {path.name} offers FMI 3.0 Scheduled Execution "
                       "only, which this fixed-step master does not run (it has no clocks to "
                       "activate its model partitions); export it with a Co-Simulation or Model "
                       "Exchange interface")
    clock = _clocked(path)
    if clock is not None:
        raise FmiError(f"participant {name!r}: {path.name} has the clocked variable {clock!r}; "
                       "this fixed-step master does not activate FMI 3.0 clocks; remove the "
                       "clocks or run it in a master that schedules them")
    chosen = ("CS" if "CS" in offered else "ME") if interface == "auto" else interface
    if chosen not in offered:
        raise FmiError(f"participant {name!r}: {path.name} has no "
                       f"{'Co-Simulation' if chosen == 'CS' else 'Model Exchange'} interface; "
                       f"it offers {', '.join(o for o in offered if o != 'SE')}")
    if chosen == "ME":
        return ModelExchangeParticipant(name, path, start=start, substeps=substeps,
                                        feedthrough=feedthrough, validate=validate)
    if substeps != 1:
        raise FmiError(f"participant {name!r}: substeps applies to Model Exchange FMUs; a "
                       "Co-Simulation FMU integrates with its own solver")
    return FmuParticipant(name, path, start=start, feedthrough=feedthrough, validate=validate)


__all__ = ["ModelExchangeParticipant", "open_fmu", "interfaces_of", "INTERFACES"]
