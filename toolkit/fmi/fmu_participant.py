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
                                      _check_participant_name, _components, _finite_value,
                                      kind_of_type)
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


def unit_of(var) -> str:
    """The unit of ``var``: its own, else its declared type's (FMI 2 TypeDefinitions, FMI 3
    type definitions); ``""`` if neither says."""
    declared = getattr(var, "declaredType", None)
    return var.unit or (getattr(declared, "unit", None) if declared is not None else None) or ""


def display_unit_of(var) -> str:
    """The display unit of ``var`` (its own, an alias's, or its declared type's), or ``""``."""
    declared = getattr(var, "declaredType", None)
    return (var.displayUnit or (getattr(declared, "displayUnit", None)
                                if declared is not None else None) or "")


def display_rule(md, unit: str, shown: str) -> str:
    """``"ft (x[ft] = 3.28084 * x[m])"``: display unit ``shown`` of ``unit`` with its rule from
    the FMU's UnitDefinitions (value in ``shown`` = factor * value in ``unit`` + offset), or
    ``shown`` alone where they define none."""
    for u in md.unitDefinitions or ():
        if u.name == unit:
            for d in u.displayUnits:
                if d.name == shown:
                    offset = float(d.offset or 0.0)
                    tail = (f" {'+' if offset >= 0 else '-'} {abs(offset):.6g}"
                            if offset else "")
                    return (f"{shown} (x[{shown}] = {float(d.factor or 1.0):.6g} * x[{unit}]"
                            f"{tail})")
    return shown


def alias_map(md) -> dict[str, str]:
    """``alias name -> name of the variable it stands for``: FMI 3 ``<Alias>`` elements, and in
    FMI 2 the variables sharing one value reference and type: the first input or output of
    them (else the first) stands for the others."""
    aliases, groups = {}, {}
    for v in md.modelVariables:
        base = getattr(v, "alias", None)
        if base is not None:
            aliases[v.name] = base.name
        elif md.fmiMajorVersion == 2 and v.causality != "independent":
            groups.setdefault((v.type, v.valueReference), []).append(v)
    for group in groups.values():
        base = next((v for v in group if v.causality in ("input", "output")), group[0])
        aliases.update({v.name: base.name for v in group if v is not base})
    return aliases


def _start_array(var) -> np.ndarray:
    """The start value(s) of ``var`` as floats, one per element (zeros where none is given)."""
    size = int(np.prod(getattr(var, "shape", ()) or (), dtype=int))
    text = (var.start or "").split()
    if not text:
        return np.zeros(size)
    values = [1.0 if t in ("true", "1") and var.type == "Boolean" else
              0.0 if t == "false" else float(t) for t in text]
    return np.resize(np.asarray(values, float), size) if len(values) != size else \
        np.asarray(values, float)


def scalars_of(md) -> list[tuple[str, object, int]]:
    """Every scalar the master can carry or record, as ``(name, variable, element)``: the
    variables of a :func:`~toolkit.fmi.participants.kind_of_type` kind that are no alias, an
    FMI 3 array ``y`` of shape (3,) as ``y[1]``, ``y[2]``, ``y[3]`` (a matrix ``A[1,2]``, row
    major as FMI 3 stores it)."""
    aliases = alias_map(md)
    out = []
    for v in md.modelVariables:
        if v.name in aliases or kind_of_type(v.type) is None or v.causality == "independent":
            continue
        shape = tuple(getattr(v, "shape", ()) or ())
        if not shape:
            out.append((v.name, v, 0))
            continue
        for k, index in enumerate(np.ndindex(*shape)):
            out.append((f"{v.name}[{','.join(str(i + 1) for i in index)}]", v, k))
    return out


def input_starts(md) -> dict[str, float]:
    """The start values of every input element the master carries (``name -> value``)."""
    starts = {}
    for name, var, k in scalars_of(md):
        if var.causality == "input":
            starts[name] = float(_start_array(var)[k]) if var.start else 0.0
    return starts


class FmuParticipant(Participant):
    """A Co-Simulation FMU (FMI 2.0 or 3.0) stepped through fmpy's low-level API.

    ``start`` sets variables by name before initialization (parameters, states that are
    ``initial="exact"``, inputs, ``fixed_step`` ...). The master carries Real (FMI 3.0: Float32,
    Float64), Integer (FMI 3.0: Int8 ... UInt64), Enumeration and Boolean values (as floats,
    set at the input as its own type; :func:`~toolkit.fmi.participants.connection_mismatch`
    says which kinds connect); an FMI 3.0 array ``y`` is one scalar per element, ``y[1]``,
    ``y[2]``, ... (:attr:`scalars`), connected element-wise or as a whole by its name. An
    alias (FMI 3.0 ``<Alias>``, FMI 2.0 a second variable on one value reference) is its
    variable (:attr:`aliases`): never an input or output of its own, recorded and connected
    under either name, its name, description and display unit in the variable's
    description. Units come from the variable or its declared type. Inputs and outputs of
    other types (String, Binary, Clock) are listed in :attr:`unexchanged` and refused when
    connected. A request to terminate (FMI 2.0: ``fmi2DoStep`` returns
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
        #: alias name -> the variable it stands for (never an input or output of its own)
        self.aliases = alias_map(md)
        #: every scalar element the master can carry or record: name -> (variable, element)
        self.scalars = {n: (v, k) for n, v, k in scalars_of(md)}
        exchanged = [v for v in md.modelVariables
                     if v.causality in ("input", "output") and v.name not in self.aliases]
        #: inputs and outputs of a type the master does not exchange: name -> FMI type
        self.unexchanged = {v.name: v.type for v in exchanged if kind_of_type(v.type) is None}
        self.inputs = tuple(n for n, (v, _) in self.scalars.items() if v.causality == "input")
        self.outputs = tuple(n for n, (v, _) in self.scalars.items() if v.causality == "output")
        self._in_vr = [self.scalars[n][0].valueReference for n in self.inputs]
        self._out_vr = [self.scalars[n][0].valueReference for n in self.outputs]
        self.feedthrough = self._feedthrough(md, feedthrough)
        self.start = {}
        for key, value in (start or {}).items():
            self.start[self._scalar(key, "start value for")] = _finite_value(
                f"participant {name!r}: start value of {key!r}", value)
        self._observed: list[str] = []      # scalar names of the recorded variables
        self._in_values: dict[int, np.ndarray] = {}   # value reference -> an array input's values
        self._plans: dict[tuple[str, ...], list[int] | None] = {}   # see _plain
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
        inputs = {self.scalars[n][0].name for n in self.inputs}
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
    def type_of(self, name: str) -> str:
        return self.scalars[self.aliases.get(name, name)][0].type

    def _scalar(self, key: str, what: str) -> str:
        """The scalar name ``key`` means (an alias resolved to its variable); raises
        :class:`FmiError` naming ``key`` when the master cannot carry it."""
        name = self.aliases.get(key, key)
        if name in self.scalars:
            return name
        var = self.variables.get(key)
        if var is None:
            raise FmiError(f"participant {self.name!r}: {what} {key!r}: {self.path.name} has "
                           "no such variable" + did_you_mean(str(key), list(self.scalars)))
        if kind_of_type(var.type) is None:
            raise FmiError(f"participant {self.name!r}: {what} {key!r}: variable is a "
                           f"{var.type}; only Real, Integer and Boolean variables are supported")
        raise FmiError(f"participant {self.name!r}: {what} {key!r}: it is an array of shape "
                       f"{tuple(var.shape)}; name its elements, e.g. {key}[1]")

    def _variable(self, key: str, what: str):
        """The variable ``key`` names (an alias resolved), if the master can carry it."""
        return self.scalars[self._scalar(key, what)][0]

    def locate(self, ref) -> tuple[np.ndarray, SignalInfo]:
        # Time is the result's own axis; some tools give it a value reference they refuse.
        known = list(self.scalars) + list(self.aliases)
        names = self._names_of(ref, known, "variable")
        cols = []
        for n in names:
            base = self.aliases.get(n, n)
            if base not in self._observed:
                self._observed.append(base)
            cols.append(self._observed.index(base))
        units = tuple(unit_of(self.scalars[self.aliases.get(n, n)][0]) for n in names)
        label = ref if isinstance(ref, str) else ",".join(names)
        description = self._description(names[0]) if len(names) == 1 else ""
        return np.array(cols, dtype=np.intp), SignalInfo(label, _components(names, ref), units,
                                                         description)

    def _description(self, name: str) -> str:
        """What the scalar ``name`` is: its description, its display unit, its aliases (their
        names, descriptions and display units) or, for an alias, what it stands for."""
        var = self.variables.get(name) or self.scalars[name][0]
        md, base = self.model_description, self.aliases.get(name)

        def shown(v) -> str:
            d, unit = display_unit_of(v), unit_of(v)
            return f"display unit {display_rule(md, unit, d)}" if d and d != unit else ""

        parts = [var.description or ""]
        if base is not None:
            parts.append(", ".join(x for x in (f"alias of {base}", shown(var)) if x))
            return "; ".join(p for p in parts if p)
        parts.append(shown(var))
        for alias, of in self.aliases.items():
            a = self.variables.get(alias)
            if of == var.name and a is not None:
                more = ", ".join(x for x in (a.description or "", shown(a)) if x)
                parts.append(f"alias {alias}" + (f" ({more})" if more else ""))
        return "; ".join(p for p in parts if p)

    # ------------------------------------------------------------------------- values
    def _plain(self, names) -> list[int] | None:
        """The value references of ``names`` if every one is a Real / Float64 scalar (one
        get/set call does), else None; remembered per tuple of names (every step asks)."""
        key = tuple(names)
        plan = self._plans.get(key, False)
        if plan is False:
            plain = all(self.scalars[n][0].type in _REAL_TYPES and not self.scalars[n][0].shape
                        for n in key)
            plan = [self.scalars[n][0].valueReference for n in key] if plain else None
            self._plans[key] = plan
        return plan

    def _accessor(self, fmi_type: str, setter: bool):
        fmu, v2 = self._fmu, self.model_description.fmiMajorVersion == 2
        if v2:
            kind = {"Real": "Real", "Boolean": "Boolean"}.get(fmi_type, "Integer")
        else:
            kind = "Int64" if fmi_type == "Enumeration" else fmi_type
        return getattr(fmu, ("set" if setter else "get") + kind)

    def _get_values(self, names, what: str) -> np.ndarray:
        """The values of the scalars ``names`` as floats (one call per FMI type)."""
        vrs = self._plain(names)
        if vrs is not None:
            return np.asarray(self._call(what, self._get, vrs), float)
        values = np.empty(len(names))
        groups: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            groups.setdefault(self.scalars[n][0].type, []).append(i)
        for fmi_type, rows in groups.items():
            variables = list({id(self.scalars[names[i]][0]): self.scalars[names[i]][0]
                              for i in rows}.values())
            start, offset = 0, {}
            for v in variables:
                offset[id(v)] = start
                start += int(np.prod(v.shape or (), dtype=int))
            get = self._accessor(fmi_type, False)
            vrs = [v.valueReference for v in variables]
            got = (self._call(what, get, vrs) if self.model_description.fmiMajorVersion == 2
                   else self._call(what, get, vrs, start))
            for i in rows:
                v, k = self.scalars[names[i]]
                values[i] = float(got[offset[id(v)] + k])
        return values

    def _set_values(self, names, values, what: str) -> None:
        """Set the scalars ``names`` to ``values`` (an array element sets its whole array)."""
        vrs = self._plain(names)
        if vrs is not None:
            self._call(what, self._set, vrs, [float(v) for v in values])
            return
        touched: dict[int, object] = {}
        scalar: dict[int, float] = {}
        for n, value in zip(names, values):
            v, k = self.scalars[n]
            if v.shape:
                buffer = self._in_values.setdefault(v.valueReference, _start_array(v))
                buffer[k] = value
            else:
                scalar[v.valueReference] = float(value)
            touched[v.valueReference] = v
        groups: dict[str, list] = {}
        for v in touched.values():
            groups.setdefault(v.type, []).append(v)
        for fmi_type, variables in groups.items():
            flat = np.concatenate([self._in_values[v.valueReference] if v.shape else
                                   [scalar[v.valueReference]] for v in variables])
            kind = kind_of_type(fmi_type)
            cast = (lambda x: bool(x != 0)) if kind == "Boolean" else \
                (lambda x: int(round(x))) if kind == "Integer" else float
            self._call(what, self._accessor(fmi_type, True), [v.valueReference for v in variables],
                       [cast(x) for x in flat])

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
        self._in_values = {}
        before = self._start_before_initialization()
        if before:
            self._set_values(list(before), list(before.values()),
                             f"setting start values of {', '.join(before)}")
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
        names = [self.inputs[i] for i in indices]
        self._set_values(names, values, f"setting inputs {', '.join(names)}")

    def read(self, t: float) -> np.ndarray:
        if not self._out_vr:
            return np.zeros(0)
        return self._get_values(self.outputs, "reading the outputs")

    def observe(self) -> np.ndarray:
        if not self._observed:
            return np.zeros(0)
        return self._get_values(self._observed, "reading recorded variables")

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


__all__ = ["FmuParticipant", "scalars_of", "input_starts", "alias_map", "unit_of",
           "display_unit_of", "display_rule"]
