"""Participants of the co-simulation master: what the master needs of one (:class:`Participant`),
tables of sampled values (:class:`SampledSource`) and sampled diagrams evaluated in process
(:class:`DiagramParticipant`)."""

from __future__ import annotations

import abc
import math
from typing import Sequence

import numpy as np

from toolkit.errors import FmiError, ToolkitError
from toolkit.names import IDENTIFIER, did_you_mean
from toolkit.result import SignalInfo


#: Relative tolerance when a step size must equal a participant's sample time.
TIME_TOLERANCE = 1e-9
_REAL_TYPES = ("Real", "Float64")
#: FMI types the master carries through connections, by kind: every value travels as a float
#: (exact for integers up to 2**53) and is set at the input as its own type.
VALUE_KINDS = {"Real": "Real", "Float64": "Real", "Float32": "Real",
               "Integer": "Integer", "Enumeration": "Integer",
               **{f"{s}Int{n}": "Integer" for s in ("", "U") for n in (8, 16, 32, 64)},
               "Boolean": "Boolean"}


def kind_of_type(fmi_type: str) -> str | None:
    """``"Real"``, ``"Integer"`` or ``"Boolean"``: how the master carries a value of
    ``fmi_type`` (None: it does not, e.g. String, Binary, Clock)."""
    return VALUE_KINDS.get(fmi_type)


def connection_mismatch(src: "Participant", output: str, dst: "Participant",
                        input_: str) -> str | None:
    """Why output ``src.output`` cannot feed input ``dst.input_`` (one clause naming both ends
    and their types), or None. The rule: a Real feeds a Real (Float32 and Float64 convert), an
    Integer (any width, or an Enumeration) an Integer, a Boolean a Boolean."""
    a, b = src.type_of(output), dst.type_of(input_)
    if kind_of_type(a) == kind_of_type(b):
        return None
    def shown(t: str) -> str:
        kind = kind_of_type(t)
        article = "an" if kind == "Integer" else "a"
        return t if kind in (t, None) else f"{t} ({article} {kind})"

    return (f"type mismatch: output '{src.name}.{output}' is {shown(a)} but input "
            f"'{dst.name}.{input_}' is {shown(b)}; the master converts neither Real to "
            "Integer or Boolean nor back: connect variables of one kind")


def _check_participant_name(name) -> str:
    if not isinstance(name, str) or not IDENTIFIER.match(name):
        raise FmiError(f"participant name {name!r} must be an identifier (letters, digits and "
                       "'_', starting with a letter): connections are written 'name.variable'")
    return name


def _finite_value(where: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise FmiError(f"{where}: {value!r} is not a number") from None
    if not math.isfinite(number):
        raise FmiError(f"{where}: {number!r} is not finite; give a finite number")
    return number



class StopRequest(Exception):
    """Raised by :meth:`Participant.step` when the participant asks to end the run (an FMU's
    request to terminate): ``participant`` (its name) asked at ``time`` [s] because of
    ``reason``. The master ends the run there with the results so far; it is not an error."""

    def __init__(self, participant: str, time: float, reason: str):
        super().__init__(participant, time, reason)
        self.participant = participant
        self.time = float(time)
        self.reason = reason

    def __str__(self) -> str:
        return (f"participant {self.participant!r} asked to terminate the run at "
                f"t = {self.time:.9g} s ({self.reason})")


# ------------------------------------------------------------------------------- participants
class Participant(abc.ABC):
    """What the master needs of a participant (subclasses implement it).

    ``inputs`` / ``outputs`` are the names of its scalar inputs and outputs; ``feedthrough`` is
    True when some output depends directly on some input. The master calls, in this order:
    :meth:`open`, then per macro step :meth:`set_inputs` / :meth:`read` / :meth:`observe` /
    :meth:`step`, and finally :meth:`close` (always, also after a failure).
    """

    kind = "participant"
    name: str
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    feedthrough: bool = False
    #: ``(time [s], kind)`` of the events located in the run so far ("state", "time", "step").
    events: Sequence[tuple[float, str]] = ()

    @abc.abstractmethod
    def locate(self, ref) -> tuple[np.ndarray, SignalInfo]:
        """Columns of :meth:`observe` and the SignalInfo of the signal ``ref`` names."""

    def type_of(self, name: str) -> str:
        """The FMI type of input or output ``name`` (``"Real"`` unless a subclass says else)."""
        return "Real"

    def check_step(self, step_size: float) -> None:
        """Raise :class:`FmiError` if this participant cannot take macro steps of ``step_size``."""

    def open(self, t0: float, t_end: float) -> None:
        """Prepare a run from ``t0`` to ``t_end`` [s]."""

    def set_inputs(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set inputs ``indices`` (positions in :attr:`inputs`) to ``values`` for time t_k."""
        raise FmiError(f"participant {self.name!r} has no inputs to set")

    @abc.abstractmethod
    def read(self, t: float) -> np.ndarray:
        """The outputs at ``t`` [s] (= t_k) with the inputs set so far."""

    @abc.abstractmethod
    def observe(self) -> np.ndarray:
        """The observation vector at t_k (columns given by :meth:`locate`)."""

    @abc.abstractmethod
    def step(self, t: float, step_size: float) -> None:
        """Advance from ``t`` to ``t + step_size`` [s] with the inputs held (raise
        :class:`StopRequest` when the participant asks to end the run on the way)."""

    def close(self) -> None:
        """Release everything :meth:`open` acquired (must not raise)."""

    def describe(self) -> dict:
        """JSON-ready description for the result metadata."""
        return {"name": self.name, "kind": self.kind}

    def _names_of(self, ref, known: Sequence[str], what: str) -> list[str]:
        """The variable names ``ref`` means: one name, a list of names, or a prefix ``p`` of
        structured names ``p.a``, ``p.b``, ``p[0]``, ... (in the participant's order)."""
        if isinstance(ref, str):
            if ref in known:
                return [ref]
            group = [n for n in known if n.startswith(ref + ".") or n.startswith(ref + "[")]
            if group:
                return group
            raise FmiError(f"participant {self.name!r} has no {what} {ref!r}"
                           + did_you_mean(ref, known)
                           + f"; its {what}s include {', '.join(list(known)[:12])}")
        names = list(ref)
        for n in names:
            if n not in known:
                raise FmiError(f"participant {self.name!r} has no {what} {n!r}"
                               + did_you_mean(str(n), known))
        if not names:
            raise FmiError(f"participant {self.name!r}: an empty list of {what}s to record")
        return names


def _components(names: Sequence[str], ref) -> tuple[str, ...]:
    """Component names of a recorded group: suffixes after the common prefix ``ref``."""
    if isinstance(ref, str):
        if len(names) == 1 and names[0] == ref:
            return ("",)
        return tuple(n[len(ref):].lstrip(".") for n in names)
    return tuple(names)


class SampledSource(Participant):
    """A table of sampled values as a participant: output ``names[j]`` is ``values[k, j]`` at t_k.

    No inputs, no feedthrough; ``units`` are one per column (or one for all). The table must
    have at least as many rows as the run has macro steps.
    """

    kind = "table"

    def __init__(self, name: str, values, names: Sequence[str], *,
                 units: str | Sequence[str] = "", description: str = ""):
        self.name = _check_participant_name(name)
        table = np.asarray(values, dtype=float)
        if table.ndim == 1:
            table = table[:, None]
        names = tuple(str(n) for n in names)
        if table.ndim != 2 or table.shape[1] != len(names):
            raise FmiError(f"participant {name!r}: values have shape {table.shape}, expected "
                           f"(n_steps, {len(names)}) for outputs {', '.join(names)}")
        if not np.all(np.isfinite(table)):
            row = int(np.argwhere(~np.isfinite(table))[0][0])
            raise FmiError(f"participant {name!r}: row {row} of the values is not finite")
        self.table = table
        self.outputs = names
        self.units = (units,) * len(names) if isinstance(units, str) else tuple(units)
        if len(self.units) != len(names):
            raise FmiError(f"participant {name!r}: {len(self.units)} units for "
                           f"{len(names)} outputs")
        self.description = description
        self._k = 0

    def locate(self, ref) -> tuple[np.ndarray, SignalInfo]:
        names = self._names_of(ref, self.outputs, "output")
        cols = np.array([self.outputs.index(n) for n in names], dtype=np.intp)
        label = ref if isinstance(ref, str) else ",".join(names)
        return cols, SignalInfo(label, _components(names, ref),
                                tuple(self.units[c] for c in cols), self.description)

    def open(self, t0: float, t_end: float) -> None:
        self._k = 0

    def read(self, t: float) -> np.ndarray:
        if self._k >= self.table.shape[0]:
            raise FmiError(f"participant {self.name!r}: the table has {self.table.shape[0]} "
                           "rows, fewer than the macro steps of the run; give one row per step")
        return self.table[self._k]

    def observe(self) -> np.ndarray:
        return self.read(0.0)

    def step(self, t: float, step_size: float) -> None:
        self._k += 1

    def describe(self) -> dict:
        return {"name": self.name, "kind": self.kind, "outputs": list(self.outputs)}


class DiagramParticipant(Participant):
    """A sampled diagram evaluated in process: its flattened step, compiled to C by default.

    ``flat`` is a :class:`toolkit.diagram.FlatDiagram`; its Inports are the inputs and its
    Outports the outputs (one name per component, ``block.port.label`` style as in an exported
    FMU: :meth:`toolkit.diagram.Layout.component_names`). ``x0``, ``p`` and ``u`` (values of
    inputs nobody drives, default the Inport defaults) are overrides like
    :func:`toolkit.simulation.simulate` takes. ``compiled=False`` evaluates the step symbolically
    (slow; a cross-check). Signals to record are Outport names or any signal reference of the
    diagram (``"block.port"``, slices, labels).
    """

    kind = "compiled"

    def __init__(self, name: str, flat, *, x0=None, p=None, u=None, compiled: bool = True,
                 cc: str | None = None):
        from toolkit.diagram import FlatDiagram

        self.name = _check_participant_name(name)
        if not isinstance(flat, FlatDiagram):
            raise FmiError(f"participant {name!r}: expected a FlatDiagram (Diagram.flatten()), "
                           f"got {type(flat).__name__}")
        self.flat = flat
        try:
            self.x0 = flat.initial_state(x0)
            self.p = flat.parameter_vector(p)
            self.u0 = flat.input_vector(u)
        except ToolkitError as exc:
            raise FmiError(f"participant {name!r}: {exc}") from None
        self.inputs = tuple(flat.inputs.component_names())
        self.outputs = tuple(flat.outputs.component_names())
        self.feedthrough = bool(flat.nu and flat.ny and flat.step.jac_sparsity(1, 2).nnz())
        self.compiled = compiled
        self._cc = cc
        self._function = None
        self._x = self.x0.copy()
        self._u = self.u0.copy()
        self._t: float | None = None
        self._result: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def locate(self, ref) -> tuple[np.ndarray, SignalInfo]:
        flat = self.flat
        if isinstance(ref, str):
            if ref in flat.outputs:
                _, a, b = flat.outputs.locate(ref)
                return np.arange(a, b), flat.outputs[ref].info()
            if ref in self.outputs:
                i = self.outputs.index(ref)
                return np.array([i]), SignalInfo(ref, ("",), (self._output_unit(i),))
            try:
                cols, info = flat.signal_columns(ref)
            except ToolkitError as exc:
                raise FmiError(f"participant {self.name!r}: {exc}") from None
            return cols + flat.ny, info
        raise FmiError(f"participant {self.name!r}: record a diagram signal by one reference "
                       f"string (an Outport or 'block.port'), got {ref!r}")

    def _output_unit(self, i: int) -> str:
        for slot in self.flat.outputs:
            if slot.start <= i < slot.stop:
                return slot.units[i - slot.start]
        return ""

    def check_step(self, step_size: float) -> None:
        dt = self.flat.sample_time
        if abs(step_size - dt) > TIME_TOLERANCE * max(dt, step_size):
            raise FmiError(f"participant {self.name!r}: the macro step {step_size:g} s differs "
                           f"from the sample time {dt:g} s of diagram {self.flat.name}; use "
                           f"step_size={dt!r}")

    def open(self, t0: float, t_end: float) -> None:
        if self._function is None:
            if self.compiled:
                from toolkit.simulation import compile_step

                try:
                    self._function = compile_step(self.flat, cc=self._cc).external
                except ToolkitError as exc:
                    raise FmiError(f"participant {self.name!r}: {exc}") from None
            else:
                self._function = self.flat.step
        self._x = self.x0.copy()
        self._u = self.u0.copy()
        self._result = None

    def set_inputs(self, indices: np.ndarray, values: np.ndarray) -> None:
        self._u[indices] = values
        self._result = None

    def _evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._result is None or self._t != t:
            out = self._function(t, self._x, self._u, self.p)
            self._result = tuple(np.asarray(v, dtype=float).ravel() for v in out)
            self._t = t
        return self._result

    def read(self, t: float) -> np.ndarray:
        return self._evaluate(t)[1]

    def observe(self) -> np.ndarray:
        _, y, signals = self._evaluate(self._t)
        return np.concatenate([y, signals])

    def step(self, t: float, step_size: float) -> None:
        x_next = self._evaluate(t)[0]
        bad = np.flatnonzero(~np.isfinite(x_next))
        if bad.size:
            state = self.flat.states.component_names()[bad[0]]
            raise FmiError(f"participant {self.name!r}: state {state} became {x_next[bad[0]]} "
                           f"in the step from t = {t:.9g} s; check the inputs and parameters")
        self._x = x_next
        self._result = None

    def describe(self) -> dict:
        return {"name": self.name, "kind": self.kind if self.compiled else "symbolic",
                "diagram": self.flat.name, "sample_time": self.flat.sample_time,
                "inputs": len(self.inputs), "outputs": len(self.outputs),
                "states": self.flat.nx}


__all__ = ["Participant", "StopRequest", "VALUE_KINDS", "kind_of_type", "connection_mismatch",
           "SampledSource", "DiagramParticipant", "TIME_TOLERANCE"]
