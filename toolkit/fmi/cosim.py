"""Co-simulation: a fixed-step master that steps FMUs (through fmpy) and compiled in-process steps.

::

    plant = FmuParticipant("plant", "build/fmu/WheeledRobot_fmi3.fmu",
                           start={"x": 0.1, "fixed_step": 1e-3})
    controller = DiagramParticipant("controller", flat)      # a sampled diagram, compiled to C
    res = cosimulate([plant, controller],
                     [("plant.x_task", "controller.Z.x"), ...,
                      ("controller.tau.R", "plant.tau_R"), ("controller.tau.L", "plant.tau_L")],
                     step_size=1e-3, duration=2.0,
                     record={"Z": ("plant", ["x_task", "y_task", "phi_task"]),
                             "tau": ("controller", "tau")})

Participants are Co-Simulation FMUs of FMI 2.0 or 3.0 (:class:`FmuParticipant`: fmpy's
``FMU2Slave`` / ``FMU3Slave``, values set and read by value reference), Model Exchange FMUs
integrated by this master's RK4 (:class:`toolkit.fmi.foreign.ModelExchangeParticipant`; FMUs of
other tools are opened with :func:`toolkit.fmi.foreign.open_fmu`, wired by a connection file:
:mod:`toolkit.fmi.connections`), sampled diagrams
evaluated in process (:class:`DiagramParticipant`: the flattened step, compiled to C) and tables
of sampled values (:class:`SampledSource`). A connection ``("a.y", "b.u")`` copies output ``y``
of participant ``a`` to input ``u`` of ``b`` once per macro step; an input nobody drives keeps
its start value.

Ordering of one macro step ``t_k -> t_k+1 = t_k + H`` (``t_k = t0 + k·H``, computed, not
accumulated, exactly as the toolkit's simulator and fmucontainer compute it):

1. **Outputs at t_k.** Participants are visited in *evaluation order*: a participant with direct
   feedthrough (an output depends on an input at the same instant, like a sampled controller
   τ_k = g(x_k, y_k)) comes after every participant that feeds it; its inputs are set from the
   connections and then its outputs read. Participants without feedthrough (a plant, whose
   outputs are functions of its state) are read first. A feedthrough cycle is an algebraic loop
   and is refused.
2. **Propagation.** Every remaining connection is copied, so every input holds its value at t_k;
   the recorded signals are sampled (they are the values at t_k, like the simulator's rows).
3. **Step.** Every participant advances from t_k to t_k+1 with those inputs: an in-process
   sampled participant commits x_k+1 = f(t_k, x_k, u_k) (computed in step 1 or 2, with the same
   inputs), an FMU does ``doStep(t_k, H)``; the plant FMU integrates with its inputs held at
   their t_k values (zero-order hold).

Why this *is* the monolithic simulation, not an approximation of it: one sample of
:mod:`toolkit.diagram` evaluates every block output at t_k in dependency order (the plant's
outputs from x_k, then the controller's τ_k from them), runs every sampled update on those
signals, and integrates the continuous states over [t_k, t_k+1] with the inputs of the plant
held at τ_k. The master performs the same operations on the same values in the same order; the
plant FMU's Co-Simulation step is the same fixed-step RK4 (``fmu/README.md``) when its
``fixed_step`` equals the diagram's ``sample_time / substeps``. No signal is delayed, so the
difference between the two is floating-point round-off of separately generated C (CasADi
orders and shares subexpressions differently in the two Functions), not a sample of lag.

Results are a :class:`toolkit.result.SimResult` (sample k at t_k) whose metadata says it was
co-simulated and with which participants (FMU file, FMI version, model identifier, token).
Long runs show a status line, hand each chunk of new samples to ``on_chunk`` (e.g. a Rerun live
sink) and stop cleanly on Ctrl-C.

:func:`pack_container` packs Co-Simulation FMUs into one container FMU with ``fmucontainer``
(fmu-manipulation-toolbox, a co-simulation master in C) and :func:`simulate_with_fmpy` simulates
any Co-Simulation FMU with fmpy's own driver, returning a SimResult.
"""

from __future__ import annotations

import abc
import ctypes
import hashlib
import math
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from toolkit.errors import FmiError, ToolkitError
from toolkit.names import IDENTIFIER, did_you_mean
from toolkit.paths import atomic_write, build_dir
from toolkit.result import SignalInfo, SimResult

#: One-line statement of the master's ordering, recorded in the result metadata.
ORDERING = ("per macro step t_k -> t_k+1: outputs at t_k in feedthrough order (inputs of a "
            "feedthrough participant set first), then every connection propagated and the "
            "signals recorded, then every participant stepped from t_k with inputs held")
#: Samples per chunk handed to ``on_chunk`` and the progress line (default).
DEFAULT_CHUNK = 250
#: Relative tolerance when a step size must equal a participant's sample time.
TIME_TOLERANCE = 1e-9
_REAL_TYPES = ("Real", "Float64")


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


def _validated(path: Path, name: str) -> None:
    """Raise :class:`FmiError` with the first problem fmpy's validator finds in ``path``."""
    from fmpy.validation import validate_fmu

    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable archives
        problems = [str(exc)]
    if problems:
        first = " ".join(str(problems[0]).strip().splitlines()[0].split())[:300]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise FmiError(f"participant {name!r}: {path} fails fmpy's validator: {first}{more}; "
                       "repair its modelDescription.xml or re-export it (validate = false in its "
                       "[[participant]], or toolkit cosim FILE.fmu --no-validate, runs it anyway)")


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

    @abc.abstractmethod
    def locate(self, ref) -> tuple[np.ndarray, SignalInfo]:
        """Columns of :meth:`observe` and the SignalInfo of the signal ``ref`` names."""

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
        """Advance from ``t`` to ``t + step_size`` [s] with the inputs held."""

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


class FmuParticipant(Participant):
    """A Co-Simulation FMU (FMI 2.0 or 3.0) stepped through fmpy's low-level API.

    ``start`` sets variables by name before initialization (parameters, states that are
    ``initial="exact"``, inputs, ``fixed_step`` ...). The master exchanges Real (FMI 2.0) /
    Float64 (FMI 3.0) scalars: inputs and outputs of other types are listed in
    :attr:`unexchanged` and refused when connected. ``feedthrough`` overrides the model
    structure only where the FMU declares no output dependencies (False: its outputs depend on
    its state alone); ``validate`` runs fmpy's validator on the FMU first (for FMUs of other
    tools). The FMU's log messages are collected and quoted in the error raised when a call
    fails.
    """

    kind = "fmu"
    #: The FMI interface this participant uses (a subclass steps Model Exchange FMUs).
    interface = "Co-Simulation"

    def __init__(self, name: str, path: Path | str, *, start: Mapping[str, float] | None = None,
                 feedthrough: bool | None = None, validate: bool = False):
        from fmpy import read_model_description

        self.name = _check_participant_name(name)
        self.path = Path(path)
        if not self.path.is_file():
            raise FmiError(f"participant {name!r}: FMU {self.path} does not exist; build it "
                           "first (toolkit export-fmu, or toolkit.fmi.export.build_fmu)")
        if not zipfile.is_zipfile(self.path):
            raise FmiError(f"participant {name!r}: {self.path} is not an FMU (not a zip archive)")
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # fmpy raises plain Exceptions for unreadable descriptions
            raise FmiError(f"participant {name!r}: cannot read the model description of "
                           f"{self.path}: {exc}") from None
        self.model_description = md
        self.fmi_version = md.fmiVersion
        if md.fmiMajorVersion not in (2, 3):
            raise FmiError(f"participant {name!r}: {self.path} is an FMI {md.fmiVersion} FMU; "
                           "co-simulation supports FMI 2.0 and 3.0")
        if validate:
            _validated(self.path, name)
        self._interface = self._interface_of(md)
        self.variables = {v.name: v for v in md.modelVariables}
        exchanged = [v for v in md.modelVariables if v.causality in ("input", "output")]
        #: inputs and outputs of a type the master does not exchange: name -> FMI type
        self.unexchanged = {v.name: v.type for v in exchanged if v.type not in _REAL_TYPES}
        real = [v for v in exchanged if v.type in _REAL_TYPES]
        self.inputs = tuple(v.name for v in real if v.causality == "input")
        self.outputs = tuple(v.name for v in real if v.causality == "output")
        self._in_vr = [self.variables[n].valueReference for n in self.inputs]
        self._out_vr = [self.variables[n].valueReference for n in self.outputs]
        self.feedthrough = self._feedthrough(md, feedthrough)
        self.start = {}
        for key, value in (start or {}).items():
            var = self._variable(key, "start value for")
            self.start[var.name] = _finite_value(
                f"participant {name!r}: start value of {key!r}", value)
        self._observed: list[int] = []
        self._fmu = None
        self._unzip: Path | None = None
        self._messages: list[str] = []
        self._keep = []  # ctypes callbacks must outlive the instance

    def _interface_of(self, md):
        if md.coSimulation is None:
            raise FmiError(f"participant {self.name!r}: {self.path} has no Co-Simulation "
                           "interface (Model Exchange only); step it with "
                           "toolkit.fmi.foreign.ModelExchangeParticipant")
        return md.coSimulation

    def _feedthrough(self, md, given: bool | None) -> bool:
        """Whether an output depends directly on an input: from the model structure, or
        ``given`` where the FMU declares no dependencies (FMI: then every output may depend
        on every input)."""
        if not self.inputs:
            return False
        inputs = set(self.inputs)
        declared = [u for u in md.outputs if u.dependencies is not None]
        direct = any(any(d.name in inputs for d in u.dependencies) for u in declared)
        undeclared = [u.variable.name for u in md.outputs if u.dependencies is None]
        if given is None:
            return direct or bool(undeclared)
        given = bool(given)
        if not given and direct:
            output = next(u.variable.name for u in declared
                          if any(d.name in inputs for d in u.dependencies))
            raise FmiError(f"participant {self.name!r}: feedthrough = false, but "
                           f"{self.path.name} declares that output {output!r} depends directly "
                           "on an input; remove the setting")
        return given

    # ------------------------------------------------------------------------ variables
    def _variable(self, key: str, what: str):
        var = self.variables.get(key)
        if var is None:
            raise FmiError(f"participant {self.name!r}: {what} {key!r}: {self.path.name} has "
                           "no such variable" + did_you_mean(str(key), self.variables))
        if var.type not in _REAL_TYPES:
            raise FmiError(f"participant {self.name!r}: {what} {key!r}: variable is a "
                           f"{var.type}; only Real / Float64 variables are supported")
        return var

    def locate(self, ref) -> tuple[np.ndarray, SignalInfo]:
        # Time is the result's own axis; some tools give it a value reference they refuse.
        real = [n for n, v in self.variables.items()
                if v.type in _REAL_TYPES and v.causality != "independent"]
        names = self._names_of(ref, real, "variable")
        cols = []
        for n in names:
            vr = self.variables[n].valueReference
            if vr not in self._observed:
                self._observed.append(vr)
            cols.append(self._observed.index(vr))
        units = tuple(self.variables[n].unit or "" for n in names)
        label = ref if isinstance(ref, str) else ",".join(names)
        description = (self.variables[names[0]].description or "") if len(names) == 1 else ""
        return np.array(cols, dtype=np.intp), SignalInfo(label, _components(names, ref), units,
                                                         description)

    # ---------------------------------------------------------------------------- calls
    def _log(self, message: bytes | str, status: int) -> None:
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        if status >= 2:  # discard, error, fatal: why a call failed
            self._messages.append(text)
            del self._messages[:-5]

    def _call(self, what: str, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except FmiError:
            raise
        except Exception as exc:  # fmpy: FMICallException; ctypes: OSError
            why = "; ".join(self._messages) or str(exc)
            self._messages.clear()
            raise FmiError(f"participant {self.name!r} ({self.path.name}, FMI "
                           f"{self.fmi_version}): {what} failed: {why}") from None

    def open(self, t0: float, t_end: float) -> None:
        from fmpy import extract

        md = self.model_description
        self._messages.clear()
        scratch = build_dir() / "cosim" / "unpacked"
        scratch.mkdir(parents=True, exist_ok=True)
        self._unzip = Path(tempfile.mkdtemp(prefix=f"{self.name}_", dir=scratch))
        self._call("extracting the archive", extract, str(self.path), str(self._unzip))
        kwargs = dict(guid=md.guid, unzipDirectory=str(self._unzip),
                      modelIdentifier=self._interface.modelIdentifier, instanceName=self.name)
        if md.fmiMajorVersion == 2:
            from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                                   fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                                   fmi2CallbackLoggerTYPE)
            from fmpy import calloc, free

            def logger(env, instance, status, category, message):
                self._log(message, status)

            callbacks = fmi2CallbackFunctions()
            callbacks.logger = fmi2CallbackLoggerTYPE(logger)
            callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            try:
                from fmpy.logging import addLoggerProxy

                # The proxy formats the FMU's printf-style message before it reaches Python.
                addLoggerProxy(ctypes.byref(callbacks))
            except Exception:  # without the proxy the raw format string is still useful
                pass
            self._keep = [callbacks, logger]
            from fmpy.fmi2 import FMU2Model

            kind = FMU2Model if self.interface == "Model Exchange" else FMU2Slave
            self._fmu = self._call("loading the binary", kind, **kwargs)
            self._call("fmi2Instantiate", self._fmu.instantiate, False, callbacks)
            self._set = self._fmu.setReal
            self._get = self._fmu.getReal
        else:
            from fmpy.fmi3 import FMU3Model, FMU3Slave

            def log_message(env, status, category, message):
                self._log(message, status)

            self._keep = [log_message]
            if self.interface == "Model Exchange":
                self._fmu = self._call("loading the binary", FMU3Model, **kwargs)
                self._call("fmi3InstantiateModelExchange", self._fmu.instantiate, False, False,
                           log_message)
            else:
                self._fmu = self._call("loading the binary", FMU3Slave, **kwargs)
                self._call("fmi3InstantiateCoSimulation", self._fmu.instantiate, False, False,
                           False, False, log_message)
            self._set = self._fmu.setFloat64
            self._get = self._fmu.getFloat64
        before = self._start_before_initialization()
        if before:
            vrs = [self.variables[n].valueReference for n in before]
            self._call(f"setting start values of {', '.join(before)}", self._set, vrs,
                       list(before.values()))
        if md.fmiMajorVersion == 2:
            self._call("fmi2SetupExperiment", self._fmu.setupExperiment, None, t0, t_end)
            self._call("fmi2EnterInitializationMode", self._fmu.enterInitializationMode)
        else:
            self._call("fmi3EnterInitializationMode", self._fmu.enterInitializationMode, None,
                       t0, t_end)
        self._call("exitInitializationMode", self._fmu.exitInitializationMode)

    def _start_before_initialization(self) -> dict[str, float]:
        """The start values set before initialization (all of them, for Co-Simulation)."""
        return dict(self.start)

    def set_inputs(self, indices: np.ndarray, values: np.ndarray) -> None:
        vrs = [self._in_vr[i] for i in indices]
        self._call(f"setting inputs {', '.join(self.inputs[i] for i in indices)}", self._set,
                   vrs, [float(v) for v in values])

    def read(self, t: float) -> np.ndarray:
        if not self._out_vr:
            return np.zeros(0)
        return np.asarray(self._call("reading the outputs", self._get, self._out_vr), float)

    def observe(self) -> np.ndarray:
        if not self._observed:
            return np.zeros(0)
        return np.asarray(self._call("reading recorded variables", self._get, self._observed),
                          float)

    def step(self, t: float, step_size: float) -> None:
        result = self._call(f"doStep from t = {t:.9g} s", self._fmu.doStep, t, step_size)
        if self.model_description.fmiMajorVersion == 3 and result is not None:
            _, terminate, early_return, last = result
            if terminate or early_return:
                raise FmiError(f"participant {self.name!r}: fmi3DoStep from t = {t:.9g} s "
                               f"{'asked to terminate' if terminate else 'returned early'} at "
                               f"{last:.9g} s; this master takes fixed steps only")

    def close(self) -> None:
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            for method in ("terminate", "freeInstance"):
                try:
                    getattr(fmu, method)()
                except Exception:  # an instance in the error state may refuse; free it anyway
                    pass
        if self._unzip is not None:
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._unzip = None

    def describe(self) -> dict:
        md = self.model_description
        return {"name": self.name, "kind": self.kind, "path": str(self.path),
                "sha256": hashlib.sha256(self.path.read_bytes()).hexdigest(),
                "fmi_version": md.fmiVersion, "model_name": md.modelName,
                "interface": self.interface,
                "model_identifier": self._interface.modelIdentifier,
                "instantiation_token": md.guid, "generation_tool": md.generationTool or "",
                "start_values": len(self.start)}


# ------------------------------------------------------------------------------------ master
@dataclass(frozen=True)
class _Wire:
    """Inputs ``dst_inputs`` of participant ``dst`` take outputs ``src_outputs`` of ``src``."""

    src: int
    src_outputs: np.ndarray
    dst: int
    dst_inputs: np.ndarray


def _endpoint(text, participants: dict[str, int], objects, role: str,
              where: str) -> tuple[int, int]:
    if not isinstance(text, str) or "." not in text:
        raise FmiError(f"{where}: {text!r} is not 'participant.variable'")
    pname, var = text.split(".", 1)
    if pname not in participants:
        raise FmiError(f"{where}: unknown participant {pname!r}" + did_you_mean(pname, participants)
                       + f"; the participants are {', '.join(participants)}")
    p = objects[participants[pname]]
    names = p.outputs if role == "output" else p.inputs
    if var not in names:
        other = p.inputs if role == "output" else p.outputs
        hint = (f"; {var!r} is an {'input' if role == 'output' else 'output'}: a connection goes "
                "from an output to an input") if var in other else ""
        kind = getattr(p, "unexchanged", {}).get(var)
        if kind is not None:
            raise FmiError(f"{where}: {role} {var!r} of participant {pname!r} is of type "
                           f"{kind}; the master exchanges Real / Float64 values only")
        raise FmiError(f"{where}: participant {pname!r} has no {role} {var!r}"
                       + did_you_mean(var, names) + hint
                       + f"; its {role}s are {', '.join(names) or '(none)'}")
    return participants[pname], names.index(var)


def _wires(objects, connections) -> list[_Wire]:
    index = {p.name: i for i, p in enumerate(objects)}
    pairs: dict[tuple[int, int], list[tuple[int, int]]] = {}
    driven: dict[tuple[int, int], str] = {}
    for conn in connections:
        if not (isinstance(conn, (tuple, list)) and len(conn) == 2):
            raise FmiError(f"connection {conn!r}: give a pair ('source.output', 'target.input')")
        src_text, dst_text = conn
        where = f"connection {src_text!r} -> {dst_text!r}"
        src = _endpoint(src_text, index, objects, "output", where)
        dst = _endpoint(dst_text, index, objects, "input", where)
        if dst in driven:
            raise FmiError(f"{where}: input {dst_text!r} is already driven by {driven[dst]!r}; "
                           "an input takes exactly one source")
        if src[0] == dst[0]:
            raise FmiError(f"{where}: connects participant {src_text.split('.')[0]!r} to itself; "
                           "feed a participant's output back inside it, not through the master")
        driven[dst] = src_text
        pairs.setdefault((src[0], dst[0]), []).append((src[1], dst[1]))
    return [_Wire(s, np.array([a for a, _ in io], dtype=np.intp), d,
                  np.array([b for _, b in io], dtype=np.intp))
            for (s, d), io in pairs.items()]


def evaluation_order(participants: Sequence[Participant], wires: Sequence[_Wire]) -> list[int]:
    """Participant indices in an order where each feedthrough participant follows its sources.

    Raises :class:`FmiError` naming the cycle when feedthrough participants feed each other
    (an algebraic loop the fixed-step master cannot resolve).
    """
    preds = {i: sorted({w.src for w in wires if w.dst == i}) if p.feedthrough else []
             for i, p in enumerate(participants)}
    order: list[int] = []
    state: dict[int, int] = {}

    def visit(i: int, path: list[int]) -> None:
        if state.get(i) == 2:
            return
        if state.get(i) == 1:
            cycle = path[path.index(i):] + [i]
            raise FmiError("algebraic loop between participants "
                           + " -> ".join(participants[k].name for k in cycle)
                           + ": each one's outputs depend directly on its inputs; break the loop "
                           "with a participant without feedthrough (a delay or a plant)")
        state[i] = 1
        for j in preds[i]:
            visit(j, path + [i])
        state[i] = 2
        order.append(i)

    # Participants without feedthrough first (their outputs come from their states alone).
    for i in sorted(range(len(participants)), key=lambda k: participants[k].feedthrough):
        visit(i, [])
    return order


def _macro_steps(step_size: float, n_steps, duration) -> int:
    """Macro steps of ``step_size`` [s] in a co-simulation of ``n_steps`` or ``duration`` [s]."""
    from toolkit.simulation import step_count

    return step_count(step_size, n_steps, duration, error=FmiError, step_name="macro step",
                      run_name="a co-simulation")


def cosimulate(participants: Sequence[Participant], connections: Sequence[tuple[str, str]] = (),
               *, step_size: float, n_steps: int | None = None, duration: float | None = None,
               t0: float = 0.0,
               record: Mapping[str, tuple[str, str | Sequence[str]]] | None = None,
               progress: bool | Callable[[int, int], None] = True,
               on_chunk: Callable[[SimResult], None] | None = None, chunk: int | None = None,
               metadata: Mapping | None = None, name: str = "co-simulation") -> SimResult:
    """Co-simulate ``participants`` wired by ``connections`` with macro steps of ``step_size`` s.

    ``connections`` are pairs ``("source.output", "target.input")``. Give ``n_steps`` or
    ``duration`` [s] (a whole number of steps); time starts at ``t0`` [s]. ``record`` maps a
    result signal name to ``(participant, ref)``: a variable name, a list of names or a prefix of
    structured names (FMUs, tables), an Outport or signal reference (diagrams); default: every
    output of every participant as ``"participant.output"``. ``progress`` is True (status line
    on stderr), False or ``fn(done, total)``; ``on_chunk(part)`` receives every ``chunk``
    (default 250) new samples. Ctrl-C stops after the current step and returns the samples so
    far (``metadata["interrupted"]``). The ordering of a step is the module docstring's.

    Raises :class:`FmiError` for bad wiring, an algebraic loop, or a failed participant (with
    ``.partial_result``, the samples before the failure).
    """
    from toolkit.progress import InterruptFlag, Progress

    participants = list(participants)
    if not participants:
        raise FmiError("cosimulate: no participants given")
    names = [p.name for p in participants]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise FmiError(f"participant names must be unique; {', '.join(dup)} appear twice")
    step_size = _finite_value("step_size", step_size)
    t0 = _finite_value("t0", t0)
    if step_size <= 0:
        raise FmiError(f"step_size must be a positive number of seconds, got {step_size!r}")
    n = _macro_steps(step_size, n_steps, duration)
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer))
                              or chunk < 1):
        raise FmiError(f"chunk must be a positive number of samples, got {chunk!r}")
    chunk = int(chunk or DEFAULT_CHUNK)
    for p in participants:
        p.check_step(step_size)
    wires = _wires(participants, connections)
    order = evaluation_order(participants, wires)
    # Feedthrough participants get their inputs before their outputs are read (step 1); the
    # others once every output of t_k is known (step 2).
    early = {i: [w for w in wires if w.dst == i] for i in order if participants[i].feedthrough}
    late = [w for w in wires if w.dst not in early]

    by_name = {p.name: i for i, p in enumerate(participants)}
    if record is None:
        record = {f"{p.name}.{o}": (p.name, o) for p in participants for o in p.outputs}
    columns: list[tuple[int, np.ndarray]] = []
    infos: list[SignalInfo] = []
    for signal, spec in record.items():
        if not (isinstance(spec, (tuple, list)) and len(spec) == 2):
            raise FmiError(f"record[{signal!r}]: give (participant, variable or list), got "
                           f"{spec!r}")
        pname, ref = spec
        if pname not in by_name:
            raise FmiError(f"record[{signal!r}]: unknown participant {pname!r}"
                           + did_you_mean(str(pname), by_name))
        cols, info = participants[by_name[pname]].locate(ref)
        columns.append((by_name[pname], cols))
        infos.append(SignalInfo(signal, info.components, info.units, info.description))
    widths = [info.width for info in infos]
    offsets = np.concatenate([[0], np.cumsum(widths)]).astype(int)
    rec = np.empty((n, int(offsets[-1])))
    observed = sorted({i for i, _ in columns})
    t_end = t0 + n * step_size
    meta = dict(metadata or {})
    meta.update({
        "engine": "cosimulation", "sample_time": step_size, "t0": float(t0), "n_steps": n,
        "cosimulation": {"master": "toolkit.fmi.cosim", "ordering": ORDERING,
                         "step_size": step_size,
                         "evaluation_order": [participants[i].name for i in order],
                         "participants": [p.describe() for p in participants],
                         "connections": [f"{a} -> {b}" for a, b in connections]},
    })

    def result(a: int, b: int, extra: dict) -> SimResult:
        time = t0 + np.arange(a, b, dtype=float) * step_size
        data = {info.name: rec[a:b, offsets[j]:offsets[j + 1]].copy()
                for j, info in enumerate(infos)}
        return SimResult(time, data, {info.name: info for info in infos}, {**meta, **extra})

    outputs: list[np.ndarray] = [np.zeros(len(p.outputs)) for p in participants]

    def propagate(wire: _Wire) -> None:
        participants[wire.dst].set_inputs(wire.dst_inputs, outputs[wire.src][wire.src_outputs])

    report = Progress(progress, name, n)
    done, interrupted, reported = 0, False, 0
    opened: list[Participant] = []
    try:
        for p in participants:
            opened.append(p)
            p.open(t0, t_end)
        with InterruptFlag() as stop:
            for k in range(n):
                t = t0 + k * step_size
                try:
                    for i in order:
                        for wire in early.get(i, ()):
                            propagate(wire)
                        outputs[i] = participants[i].read(t)
                    for wire in late:
                        propagate(wire)
                    seen = {i: participants[i].observe() for i in observed}
                    for j, (i, cols) in enumerate(columns):
                        rec[k, offsets[j]:offsets[j + 1]] = seen[i][cols]
                    for p in participants:
                        p.step(t, step_size)
                except FmiError as exc:
                    done = k
                    report(done, final=True, note="  (stopped: a participant failed)")
                    err = FmiError(f"{name}, macro step {k} (t = {t:.9g} s): {exc}")
                    err.partial_result = result(0, k, {"interrupted": False,
                                                       "n_steps_done": k})
                    raise err from None
                done = k + 1
                if done - reported >= chunk or done == n or stop.set:
                    if on_chunk is not None:
                        on_chunk(result(reported, done, {}))
                    reported = done
                    report(done, final=done == n)
                if stop.set and done < n:
                    interrupted = True
                    report(done, final=True, note="  (interrupted)")
                    break
    finally:
        for p in reversed(opened):
            p.close()
    return result(0, done, {"interrupted": interrupted, "n_steps_done": done})


def compare_results(a: SimResult, b: SimResult, signals: Sequence[str] | None = None
                    ) -> dict[str, float]:
    """Largest absolute difference between ``a`` and ``b`` per signal (over time, components).

    ``signals`` defaults to those both results hold; the times must agree sample by sample.
    Units are the signals' own (a difference of ``Z`` is in m and rad, per component).
    """
    if len(a) != len(b) or not np.allclose(a.time, b.time, rtol=0.0, atol=1e-9):
        raise FmiError(f"results to compare have different time vectors ({len(a)} and {len(b)} "
                       "samples); run them over the same duration and step")
    names = list(signals) if signals is not None else [s for s in a.names if s in b]
    out = {}
    for s in names:
        if a.info[s].width != b.info[s].width:
            raise FmiError(f"signal {s!r} has {a.info[s].width} components in one result and "
                           f"{b.info[s].width} in the other")
        out[s] = float(np.max(np.abs(a[s] - b[s]))) if len(a) else 0.0
    return out


# --------------------------------------------------------------------------------- container
@dataclass(frozen=True)
class ContainerBuild:
    """A container FMU built by fmucontainer: the archive, its description (CSV), its log, the
    step order of its FMUs and whether it steps them in sequence (else in parallel)."""

    path: Path
    description: Path
    log: str
    order: tuple[str, ...]
    sequential: bool


def _fmucontainer_command() -> list[str]:
    try:
        import fmu_manipulation_toolbox  # noqa: F401
    except ImportError:
        raise FmiError("packing a container needs fmu-manipulation-toolbox, the toolkit's "
                       "'container' extra: pip install 'toolkit[container]' (in a checkout: "
                       "pip install -e '.[container]')") from None
    return [sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmucontainer"]


def pack_container(fmus: Sequence[tuple[str, Path | str]], *, links: Sequence[tuple[str, str]],
                   outputs: Mapping[str, str], start: Mapping[str, float] | None = None,
                   step_size: float, fmi_version: int, out: Path | str,
                   sequential: bool = True) -> ContainerBuild:
    """Pack Co-Simulation FMUs into one container FMU with ``fmucontainer``; write it to ``out``.

    ``fmus`` are ``(name, path)`` pairs; in sequential mode the container steps them in this
    order, each after the outputs of the previous ones were propagated (the default, parallel
    mode steps all of them with the outputs of the previous step: a one-step delay on every
    link). ``links`` are ``("a.output", "b.input")`` pairs, ``outputs`` maps an exposed container
    output name to ``"a.variable"``, ``start`` sets ``{"a.variable": value}`` before
    initialization. ``step_size`` [s] is the container's internal step; ``fmi_version`` (2 or 3)
    its interface. Only explicit links, inputs and outputs are created. Any error the tool logs
    fails the build (:class:`FmiError` quoting its log).
    """
    from toolkit.fmi.export import check_fmi_version

    fmi_version = check_fmi_version(fmi_version, "container FMI version")
    step_size = _finite_value("container step_size", step_size)
    known = {}
    for name, path in fmus:
        _check_participant_name(name)
        if name in known:
            raise FmiError(f"container: FMU name {name!r} is given twice")
        if not Path(path).is_file():
            raise FmiError(f"container: FMU {name!r}: {path} does not exist")
        known[name] = Path(path)

    def split(text: str, where: str) -> tuple[str, str]:
        fmu, _, var = str(text).partition(".")
        if fmu not in known or not var:
            raise FmiError(f"container {where} {text!r}: write 'fmu.variable' with fmu one of "
                           f"{', '.join(known)}" + did_you_mean(fmu, known))
        return f"{fmu}.fmu", var

    rows = ["rule;from_fmu;from_port;to_fmu;to_port"]
    rows += [f"FMU;{name}.fmu;;;" for name in known]
    for src, dst in links:
        a, b = split(src, "link"), split(dst, "link")
        rows.append(f"LINK;{a[0]};{a[1]};{b[0]};{b[1]}")
    for exposed, src in outputs.items():
        a = split(src, "output")
        rows.append(f"OUTPUT;{a[0]};{a[1]};;{exposed}")
    for key, value in (start or {}).items():
        a = split(key, "start value")
        rows.append(f"START;{a[0]};{a[1]};{_finite_value(f'start value {key}', value)!r};")
    out = Path(out)
    work = build_dir() / "cosim" / "container" / out.stem
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    for name, path in known.items():
        shutil.copyfile(path, work / f"{name}.fmu")
    description = work / f"{out.stem}.csv"
    description.write_text("\n".join(rows) + "\n", encoding="utf-8")
    argv = _fmucontainer_command() + [
        "-container", f"{description.name}:{step_size!r}", "-fmi", str(fmi_version),
        "-fmu-directory", str(work), "-no-auto-input", "-no-auto-link", "-no-auto-output"]
    if sequential:
        argv.append("-sequential")
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=work)
    log = (proc.stdout + proc.stderr).strip()
    built = work / f"{out.stem}.fmu"
    errors = [line for line in log.splitlines()
              if re.match(r"^\s*(ERROR|CRITICAL|FATAL)\b", line)]
    if proc.returncode != 0 or errors or not built.is_file():
        raise FmiError(f"fmucontainer could not pack {', '.join(known)} (exit {proc.returncode})"
                       f"; description {description}; its log:\n"
                       + "\n".join((errors or log.splitlines())[-20:]))
    atomic_write(out, built.read_bytes())
    kept = out.with_suffix(".csv")
    atomic_write(kept, description.read_bytes())
    return ContainerBuild(out, kept, log, tuple(known), sequential)


def simulate_with_fmpy(path: Path | str, *, step_size: float, n_steps: int | None = None,
                       duration: float | None = None, outputs: Sequence[str],
                       start_values: Mapping[str, float] | None = None, t0: float = 0.0
                       ) -> SimResult:
    """Simulate a Co-Simulation FMU with fmpy's ``simulate_fmu`` (its own master loop).

    Communication step and output interval are ``step_size`` [s]; the result holds one scalar
    signal per name in ``outputs`` at t0, t0 + H, ..., t0 + n·H (n + 1 samples: fmpy records
    the initial values and every step).
    """
    from fmpy import read_model_description, simulate_fmu

    n = _macro_steps(step_size, n_steps, duration)
    try:
        version = read_model_description(str(path), validate=False).fmiMajorVersion
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable archives
        raise FmiError(f"{path}: cannot read the model description: {exc}") from None
    messages: list[str] = []

    def collect(*args) -> None:
        # FMI 2.0 loggers get (component, instance, status, category, message), FMI 3.0
        # (environment, status, category, message): the status is third from the end.
        status, message = args[-3], args[-1]
        if status >= 2:
            messages.append(message.decode("utf-8", "replace")
                            if isinstance(message, bytes) else str(message))

    try:
        rows = simulate_fmu(str(path), start_time=t0, stop_time=t0 + n * step_size,
                            step_size=step_size, output_interval=step_size,
                            fmi_type="CoSimulation", output=list(outputs),
                            start_values=dict(start_values or {}),
                            logger=collect if version in (2, 3) else None)
    except Exception as exc:  # fmpy raises plain Exceptions (validation, failed calls)
        why = "; ".join(messages[-5:])
        raise FmiError(f"fmpy could not simulate {path}: {exc}"
                       + (f" (the FMU says: {why})" if why else "")) from None
    data = {o: np.asarray(rows[o], dtype=float) for o in outputs}
    info = {o: SignalInfo(o, ("",), ("",)) for o in outputs}
    return SimResult(np.asarray(rows["time"], dtype=float), data, info,
                     {"engine": "fmpy.simulate_fmu", "fmu": str(path), "sample_time": step_size})


__all__ = ["Participant", "FmuParticipant", "DiagramParticipant", "SampledSource",
           "cosimulate", "evaluation_order", "compare_results", "pack_container",
           "ContainerBuild", "simulate_with_fmpy", "ORDERING", "DEFAULT_CHUNK"]
