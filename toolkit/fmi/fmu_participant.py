"""FMUs as participants of the co-simulation master: a Co-Simulation FMU (FMI 2.0 or 3.0) stepped
through fmpy's low-level API (:class:`FmuParticipant`)."""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np

from toolkit.errors import FmiError
from toolkit.fmi.participants import (_REAL_TYPES, Participant, StopRequest,
                                      _check_participant_name, _components, _finite_value)
from toolkit.names import did_you_mean
from toolkit.paths import build_dir
from toolkit.result import SignalInfo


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


#: FMI types of the integer variables that can be recorded (not exchanged).
_INTEGER_TYPES = ("Integer", "Int32")


class FmuParticipant(Participant):
    """A Co-Simulation FMU (FMI 2.0 or 3.0) stepped through fmpy's low-level API.

    ``start`` sets variables by name before initialization (parameters, states that are
    ``initial="exact"``, inputs, ``fixed_step`` ...). The master exchanges Real (FMI 2.0) /
    Float64 (FMI 3.0) scalars: inputs and outputs of other types are listed in
    :attr:`unexchanged` and refused when connected; Integer (FMI 2.0) / Int32 (FMI 3.0)
    variables can be recorded. A request to terminate (FMI 2.0: ``fmi2DoStep`` returns
    ``fmi2Discard`` and ``fmi2GetBooleanStatus(fmi2Terminated)`` is true; FMI 3.0: the
    ``terminateSimulation`` out-argument of ``fmi3DoStep``) raises
    :class:`~toolkit.fmi.participants.StopRequest` at the FMU's last successful time. ``feedthrough`` overrides the model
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
        self._observed: list[int] = []      # value references of the recorded variables
        self._observed_keys: list[tuple[bool, int]] = []   # (integer?, value reference) of each
        self._observed_integers: list[int] = []            # positions of the integer ones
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
        # Integer variables are recorded (as numbers), not exchanged.
        known = [n for n, v in self.variables.items()
                 if v.type in _REAL_TYPES + _INTEGER_TYPES and v.causality != "independent"]
        names = self._names_of(ref, known, "variable")
        cols = []
        for n in names:
            var = self.variables[n]
            key = (var.type in _INTEGER_TYPES, var.valueReference)
            if key not in self._observed_keys:
                self._observed_keys.append(key)
                if key[0]:
                    self._observed_integers.append(len(self._observed))
                self._observed.append(var.valueReference)
            cols.append(self._observed_keys.index(key))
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
        except (FmiError, StopRequest):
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
        if not self._observed_integers:
            return np.asarray(self._call("reading recorded variables", self._get,
                                         self._observed), float)
        values = np.empty(len(self._observed))
        integer = np.zeros(len(self._observed), dtype=bool)
        integer[self._observed_integers] = True
        for mask, get in ((~integer, self._get), (integer, self._get_integer)):
            if mask.any():
                vrs = [vr for vr, m in zip(self._observed, mask) if m]
                values[mask] = self._call("reading recorded variables", get, vrs)
        return values

    def _get_integer(self, vrs: list[int]) -> list[int]:
        fmu = self._fmu
        return fmu.getInteger(vrs) if self.model_description.fmiMajorVersion == 2 \
            else fmu.getInt32(vrs)

    def step(self, t: float, step_size: float) -> None:
        if self.model_description.fmiMajorVersion == 2:
            self._call(f"doStep from t = {t:.9g} s", self._do_step2, t, step_size)
            return
        result = self._call(f"doStep from t = {t:.9g} s", self._fmu.doStep, t, step_size)
        if result is not None:
            _, terminate, early_return, last = result
            if terminate:
                raise StopRequest(self.name, last, f"{self.path.name}: fmi3DoStep from "
                                  f"t = {t:.9g} s returned terminateSimulation = true")
            if early_return:
                raise FmiError(f"participant {self.name!r}: fmi3DoStep from t = {t:.9g} s "
                               f"returned early at {last:.9g} s; this master takes fixed steps "
                               "only")

    def _do_step2(self, t: float, step_size: float) -> None:
        """fmi2DoStep; a discard with fmi2Terminated true is the FMU's request to terminate."""
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import fmi2Discard, fmi2LastSuccessfulTime, fmi2Terminated

        try:
            self._fmu.doStep(t, step_size)
            return
        except FMICallException as exc:
            failed = exc
        said = list(self._messages)   # why the step failed, not what the status query logs
        if failed.status != fmi2Discard or not self._status(fmi2Terminated, False):
            self._messages[:] = said
            raise failed
        # Where the FMU stopped (the step's start if it cannot say: the results end there).
        last = self._status(fmi2LastSuccessfulTime, t)
        self._messages.clear()
        raise StopRequest(self.name, last, f"{self.path.name}: fmi2DoStep from t = {t:.9g} s "
                          "returned fmi2Discard with fmi2Terminated = true")

    def _status(self, kind: int, default):
        """fmi2GetBooleanStatus / fmi2GetRealStatus of ``kind``, ``default`` if the FMU refuses."""
        from fmpy.fmi2 import fmi2Terminated

        get = self._fmu.getBooleanStatus if kind == fmi2Terminated else self._fmu.getRealStatus
        try:
            return get(kind)
        except Exception:  # fmpy: FMICallException; the status is optional for an FMU
            return default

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


__all__ = ["FmuParticipant"]
