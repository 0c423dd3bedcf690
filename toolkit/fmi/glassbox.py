"""Glass-box FMUs: every FMU the toolkit exports also carries the casadi Functions it was built from.

::

    is_glassbox("build/fmu/Pendulum_fmi3.fmu")     # True: a cheap look at the zip directory
    model = load_glassbox("build/fmu/Pendulum_fmi3.fmu")   # a FinalizedModel again

Inside the archive, in a folder other tools leave alone (FMI 3.0: ``extra/``, FMI 2.0:
``resources/``, see :data:`FOLDER`):

* ``manifest.json``: what the folder holds (format and its version), the toolkit and casadi
  versions that wrote it, the FMU's identifier, instantiation token and FMI version, which file
  holds which Function (slot ``dynamics``: ``(t, x, u, p) -> xdot``, or ``-> (x_next, y)`` for a
  sampled system; slot ``output``: ``(t, x, u, p) -> y``), and the variables of each role in
  vector order with their value references, units, descriptions, start values, parameter values
  and bounds (``null`` for an infinite bound);
* one ``<slot>.casadi`` file per Function, written by ``casadi.Function.serialize``.

:func:`load_glassbox` reads them back as the model the FMU came from, with the exact
Functions: a continuous-time FMU gives a :class:`~toolkit.model.FinalizedModel` (outputs and
Jacobians equal the original's to the last bit, so ``toolkit.linearize`` needs no finite
differences); the FMU of a diagram its :class:`~toolkit.diagram.FlatDiagram` (the manifest's
``diagram`` entry keeps its layouts and ``diagram_step.casadi`` its whole step, signals
included). An FMU without the folder, a manifest that does not
match the model description, a missing file or Functions serialized by a newer casadi are
refused with one :class:`~toolkit.errors.FmiError` line naming the file.
"""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np

from toolkit import __version__
from toolkit.errors import DiagramError, FmiError, ToolkitError
from toolkit.fmi.description import FmuSystem, ModelDescription, sampled_system
from toolkit.model import FinalizedModel, Model, Variable

#: The folder of the glass-box files in the archive, by FMI version (FMI 3.0 reserves
#: ``extra/`` for such additions, named in reverse domain notation; FMI 2.0 has only
#: ``resources/``).
FOLDER = {3: "extra/org.toolkit.glassbox", 2: "resources/org.toolkit.glassbox"}
MANIFEST = "manifest.json"
FORMAT = "toolkit glass-box FMU"
FORMAT_VERSION = 1
#: Function slots by kind of system, and what each one computes.
SLOTS = {False: {"dynamics": "(t, x, u, p) -> xdot", "output": "(t, x, u, p) -> y"},
         True: {"dynamics": "(t, x, u, p) -> (x_next, y)"}}
#: The step of the flat diagram a sampled FMU was exported from (when it was a diagram).
DIAGRAM_STEP = "(t, x, u, p) -> (x_next, y, signals)"
#: The layouts of a FlatDiagram, by field name.
_LAYOUTS = ("states", "params", "inputs", "outputs", "signals")
#: Roles of the variable tables, in the FmuSystem's field names.
_TABLES = {"state": "states", "input": "inputs", "output": "outputs", "parameter": "parameters"}


def _bound(value: float) -> float | None:
    return None if math.isinf(value) else float(value)


def _layout_json(layout) -> dict:
    return {"what": layout.what, "slots": [
        {"name": s.name, "start": s.start, "width": s.width, "units": list(s.units),
         "labels": list(s.labels), "description": s.description, "kind": s.kind}
        for s in layout]}


def _diagram_json(flat) -> dict:
    """What a :class:`~toolkit.diagram.FlatDiagram` is besides its step: names and layouts."""
    return {
        "name": flat.name, "description": flat.description, "sample_time": flat.sample_time,
        "integrator": flat.integrator, "substeps": flat.substeps, "code_name": flat.code_name,
        "layouts": {key: _layout_json(getattr(flat, key)) for key in _LAYOUTS},
        "x0": [float(v) for v in flat.x0], "p0": [float(v) for v in flat.p0],
        "u0": [float(v) for v in flat.u0],
        "outport_sources": {k: [list(r) for r in v] for k, v in flat.outport_sources.items()},
        "recorded": dict(flat.recorded)}


def glassbox_entries(system: FmuSystem, md: ModelDescription, fmi_version: int,
                     flat=None) -> dict[str, bytes]:
    """The archive entries (path -> bytes) that make the FMU of ``system`` a glass-box FMU;
    ``flat``, the :class:`~toolkit.diagram.FlatDiagram` a sampled ``system`` was made from (if
    any), adds its step and layouts, so the FMU loads back as that diagram."""
    folder = FOLDER[fmi_version]
    functions = {"dynamics": system.dynamics, "output": system.output,
                 "diagram_step": flat.step if flat is not None else None}
    entries, listed = {}, {}
    slots = dict(SLOTS[system.sampled], **({"diagram_step": DIAGRAM_STEP}
                                           if flat is not None else {}))
    for slot, computes in slots.items():
        fn = functions[slot]
        entries[f"{folder}/{slot}.casadi"] = fn.serialize().encode()
        listed[slot] = {"file": f"{slot}.casadi", "name": fn.name(), "computes": computes}
    variables = {}
    for role, field in _TABLES.items():
        described = md.by_role(role)
        table = getattr(system, field)
        values = system.parameter_values if role == "parameter" else [None] * len(table)
        variables[role] = [{
            "name": v.name, "value_reference": described[i].value_reference, "unit": v.unit,
            "description": v.description, "start": float(v.start),
            **({"value": float(value)} if role == "parameter" else {}),
            "min": _bound(v.min), "max": _bound(v.max)} for i, (v, value) in enumerate(
                zip(table, values))]
    manifest = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "toolkit_version": __version__,
        "casadi_version": ca.__version__, "fmi_version": fmi_version,
        "model_identifier": md.model_identifier, "instantiation_token": md.instantiation_token,
        "model_name": system.name, "description": system.description,
        "code_name": system.code_name, "sampled": system.sampled,
        "sample_time": system.sample_time, "functions": listed, "variables": variables,
    }
    if flat is not None:
        manifest["diagram"] = _diagram_json(flat)
    events = [e.name for e in getattr(system.source, "events", ())]
    if events:   # the Functions above are the continuous part only: say so, loading refuses
        manifest["events"] = events
    entries[f"{folder}/{MANIFEST}"] = (json.dumps(manifest, indent=1, sort_keys=True)
                                       + "\n").encode()
    return entries


def _manifest_path(names) -> str | None:
    for folder in FOLDER.values():
        if f"{folder}/{MANIFEST}" in names:
            return f"{folder}/{MANIFEST}"
    return None


def is_glassbox(path: Path | str) -> bool:
    """Whether ``path`` is an FMU archive with a glass-box manifest (reads only the zip's
    directory, not the Functions; says nothing of whether the manifest is sound, which
    :func:`load_glassbox` checks)."""
    try:
        with zipfile.ZipFile(path) as zf:
            return _manifest_path(zf.namelist()) is not None
    except (OSError, zipfile.BadZipFile):
        return False


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(n) for n in re.findall(r"\d+", str(text))[:3])


def _model_description_token(zf: zipfile.ZipFile, path: Path) -> tuple[str | None, dict]:
    """The instantiation token and the value references by name of modelDescription.xml."""
    try:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    except (KeyError, ET.ParseError) as exc:
        raise FmiError(f"{path}: cannot read modelDescription.xml ({exc}); the FMU is "
                       "damaged, export it again") from None
    token = root.get("instantiationToken") or root.get("guid")
    refs = {v.get("name"): int(v.get("valueReference")) for v in root.iter()
            if v.get("valueReference") is not None and v.get("name") is not None}
    return token, refs


def read_glassbox(path: Path | str) -> tuple[dict, dict[str, ca.Function]]:
    """The manifest and the Functions by slot of the glass-box FMU at ``path``, checked
    against each other and against the FMU's model description."""
    path = Path(path)
    if not path.is_file():
        raise FmiError(f"{path}: no such FMU file")
    if not zipfile.is_zipfile(path):
        raise FmiError(f"{path} is not an FMU (not a zip archive)")
    with zipfile.ZipFile(path) as zf:
        where = _manifest_path(zf.namelist())
        if where is None:
            raise FmiError(f"{path} is not a glass-box FMU: it carries no {FOLDER[3]}/{MANIFEST} "
                           f"or {FOLDER[2]}/{MANIFEST} with its casadi Functions; export the "
                           "model again with the toolkit, or use the FMU as an ordinary one "
                           "(toolkit cosim)")
        folder = where.rsplit("/", 1)[0]
        try:
            manifest = json.loads(zf.read(where))
        except ValueError as exc:
            raise FmiError(f"{path}: {where} is not valid JSON ({exc}); export the FMU "
                           "again") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise FmiError(f"{path}: {where} is not a manifest of a {FORMAT} (format "
                           f"{manifest.get('format') if isinstance(manifest, dict) else None!r})")
        if manifest.get("format_version") != FORMAT_VERSION:
            raise FmiError(f"{path}: {where} has format version "
                           f"{manifest.get('format_version')!r}, this toolkit reads version "
                           f"{FORMAT_VERSION}; load it with the toolkit that wrote it "
                           f"({manifest.get('toolkit_version')})")
        written = manifest.get("casadi_version", "")
        if _version(written) > _version(ca.__version__):
            raise FmiError(f"{path}: its casadi Functions were serialized by casadi {written}, "
                           f"newer than the installed {ca.__version__}; install casadi>={written} "
                           "to load it")
        token, refs = _model_description_token(zf, path)
        if manifest.get("instantiation_token") != token:
            raise FmiError(f"{path}: {where} belongs to the FMU with instantiation token "
                           f"{manifest.get('instantiation_token')}, but modelDescription.xml says "
                           f"{token}; the archive was altered, export the FMU again")
        try:
            sampled = bool(manifest["sampled"])
            for role in _TABLES:
                for v in manifest["variables"][role]:
                    if refs.get(v["name"]) != v["value_reference"]:
                        raise FmiError(
                            f"{path}: {where} gives {role} {v['name']!r} the value reference "
                            f"{v['value_reference']}, but modelDescription.xml "
                            + (f"{refs[v['name']]}" if v["name"] in refs else "has no such "
                               "variable") + "; the archive was altered, export the FMU again")
            listed = manifest["functions"]
            functions = {}
            for slot in [*SLOTS[sampled], *(["diagram_step"] if "diagram" in manifest else [])]:
                member = f"{folder}/{listed[slot]['file']}"
                try:
                    text = zf.read(member).decode()
                except KeyError:
                    raise FmiError(f"{path}: {where} names {member} ({slot}), which the "
                                   "archive lacks; export the FMU again") from None
                try:
                    functions[slot] = ca.Function.deserialize(text)
                except RuntimeError as exc:
                    first = str(exc).strip().splitlines()[-1] if str(exc).strip() else ""
                    raise FmiError(f"{path}: casadi cannot read {member} ({first}); export "
                                   "the FMU again") from None
        except (KeyError, TypeError) as exc:
            raise FmiError(f"{path}: {where} lacks the entry {exc}; export the FMU "
                           "again") from None
    return manifest, functions


def _variables(entries: list[dict], kind: str) -> tuple[Variable, ...]:
    out = []
    for i, v in enumerate(entries):
        lo, hi = v.get("min"), v.get("max")
        out.append(Variable(name=v["name"], kind=kind, index=i, unit=v.get("unit", ""),
                            description=v.get("description", ""), start=float(v["start"]),
                            value=float(v.get("value", 0.0)),
                            min=-math.inf if lo is None else float(lo),
                            max=math.inf if hi is None else float(hi)))
    return tuple(out)


def load_glassbox_system(path: Path | str) -> FmuSystem:
    """The :class:`FmuSystem` a glass-box FMU was built from (its exact casadi Functions)."""
    return _system_of(path, *read_glassbox(path))


def _system_of(path, manifest: dict, functions: dict[str, ca.Function]) -> FmuSystem:
    tables = {field: _variables(manifest["variables"][role], role)
              for role, field in _TABLES.items()}
    values = tuple(v.value for v in tables["parameters"])
    try:
        if manifest["sampled"]:
            return sampled_system(manifest["model_name"], functions["dynamics"],
                                  parameter_values=values, sample_time=manifest["sample_time"],
                                  description=manifest.get("description", ""),
                                  code_name=manifest.get("code_name", ""), **tables)
        return FmuSystem(name=manifest["model_name"], description=manifest.get("description", ""),
                         sampled=False, parameter_values=values, dynamics=functions["dynamics"],
                         output=functions["output"], code_name=manifest.get("code_name", ""),
                         **tables)
    except FmiError as exc:
        raise FmiError(f"{path}: the manifest does not match its Functions: {exc}") from None


def _layout(entry: dict):
    from toolkit.layout import Layout, Slot

    return Layout(entry["what"], [Slot(s["name"], int(s["start"]), int(s["width"]),
                                       tuple(s["units"]), tuple(s["labels"]),
                                       s["description"], s["kind"]) for s in entry["slots"]])


def _frozen(values) -> np.ndarray:
    vec = np.asarray(values, dtype=float)
    vec.flags.writeable = False
    return vec


def flat_diagram_from_manifest(manifest: dict, step: ca.Function):
    """The :class:`~toolkit.diagram.FlatDiagram` described by a manifest's ``diagram`` entry,
    with its exact ``step``."""
    from toolkit.diagram import FlatDiagram

    d = manifest["diagram"]
    layouts = {key: _layout(d["layouts"][key]) for key in _LAYOUTS}
    sizes = {"states": step.numel_in(1), "inputs": step.numel_in(2), "params": step.numel_in(3),
             "outputs": step.numel_out(1), "signals": step.numel_out(2)}
    for key, layout in layouts.items():
        if layout.size != sizes[key]:
            raise FmiError(f"the diagram's {key} layout has {layout.size} elements but its step "
                           f"{step.name()} {sizes[key]}")
    return FlatDiagram(
        name=d["name"], sample_time=float(d["sample_time"]), integrator=d["integrator"],
        substeps=int(d["substeps"]), step=step, **layouts, x0=_frozen(d["x0"]),
        p0=_frozen(d["p0"]), u0=_frozen(d["u0"]),
        outport_sources={k: tuple(tuple(r) for r in v) for k, v in d["outport_sources"].items()},
        description=d["description"], recorded=dict(d["recorded"]), code_name=d["code_name"])


def _vec(symbols: list) -> ca.SX:
    return ca.vertcat(*symbols) if symbols else ca.SX(0, 1)


def model_from_system(system: FmuSystem) -> FinalizedModel:
    """A :class:`FinalizedModel` with the variables of a continuous-time ``system`` whose
    equations are its Functions applied to the model's symbols (the same operations: equal
    results and derivatives)."""
    if system.sampled or not system.dynamics.is_a("SXFunction") \
            or not system.output.is_a("SXFunction"):
        raise FmiError(f"system {system.name}: only a continuous-time system of SX Functions "
                       "becomes a FinalizedModel")
    m = Model(system.name, system.description)
    p = [m.parameter(v.name, value, unit=v.unit, min=v.min, max=v.max,
                     description=v.description)
         for v, value in zip(system.parameters, system.parameter_values)]
    x = [m.state(v.name, start=v.start, unit=v.unit, min=v.min, max=v.max,
                 description=v.description) for v in system.states]
    u = [m.input(v.name, start=v.start, unit=v.unit, min=v.min, max=v.max,
                 description=v.description) for v in system.inputs]
    args = (m.time, _vec(x), _vec(u), _vec(p))
    xdot, y = system.dynamics(*args), system.output(*args)
    for i, state in enumerate(x):
        m.der(state, xdot[i])
    for i, v in enumerate(system.outputs):
        m.output(v.name, y[i], unit=v.unit, description=v.description)
    return m.finalize()


#: The block of :func:`model_diagram` that holds the model.
MODEL_BLOCK = "model"


def model_diagram(model: FinalizedModel, step_size: float, substeps: int = 1):
    """The diagram that steps ``model`` as its FMU's Co-Simulation interface does: every
    ``step_size`` [s] ``substeps`` RK4 steps with the inputs held, one Inport per input and one
    Outport per output, named as the FMU's variables (block :data:`MODEL_BLOCK` holds the
    model: its parameters are ``model.NAME``, its states ``model.x.NAME``). None when a name
    of the model is no block name (a hierarchical ``a.b``) or clashes with
    :data:`MODEL_BLOCK` or a port of the block."""
    from toolkit.blocks.library import Inport, Outport
    from toolkit.blocks.plant import PlantBlock
    from toolkit.diagram import Diagram

    names = [v.name for v in (*model.inputs, *model.outputs)]
    if any(not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", n) or n == MODEL_BLOCK for n in names) \
            or len(set(names)) != len(names):
        return None
    d = Diagram(f"{model.name}_model", sample_time=step_size, substeps=int(substeps),
                description=model.description)
    try:
        d.add(PlantBlock(MODEL_BLOCK, model, inputs={v.name: [v.name] for v in model.inputs},
                         outputs={v.name: [v.name] for v in model.outputs}))
        for v in model.inputs:
            d.add(Inport(v.name, default=v.start, unit=v.unit, description=v.description))
            d.connect(f"{v.name}.y", f"{MODEL_BLOCK}.{v.name}")
        for v in model.outputs:
            d.add(Outport(v.name, unit=v.unit, description=v.description))
            d.connect(f"{MODEL_BLOCK}.{v.name}", f"{v.name}.u")
    except DiagramError:   # a port name the block has already (a state "x", an output "x")
        return None
    return d


def load_glassbox(path: Path | str):
    """The model a glass-box FMU was exported from, with its exact casadi Functions.

    A continuous-time FMU of SX Functions (an exported FinalizedModel) gives a
    :class:`FinalizedModel`; the FMU of a diagram its :class:`~toolkit.diagram.FlatDiagram`
    (step, layouts, start and parameter values: what every command takes for a diagram); any
    other (an exported :class:`FmuSystem`: sampled, or of MX Functions) that
    :class:`FmuSystem` (what ``export_fmu`` takes). Raises
    :class:`FmiError` in one line for an FMU that is not a glass-box FMU, a manifest that does
    not match the model description or its Functions, a missing file, or Functions serialized
    by a newer casadi than the installed one.
    """
    manifest, functions = read_glassbox(path)
    if manifest.get("events"):
        raise FmiError(f"{path}: model {manifest['model_name']} has events "
                       f"({', '.join(manifest['events'])}), which its glass-box Functions do not "
                       "carry; give the command the model it came from (FILE.py:FACTORY), or "
                       f"co-simulate the FMU itself with `toolkit cosim {path}`")
    if "diagram" in manifest:
        try:
            return flat_diagram_from_manifest(manifest, functions["diagram_step"])
        except (KeyError, TypeError, ValueError) as exc:
            raise FmiError(f"{path}: the manifest's diagram lacks or mangles {exc}; export the "
                           "FMU again") from None
        except FmiError as exc:
            raise FmiError(f"{path}: {exc}") from None
    system = _system_of(path, manifest, functions)
    if system.sampled or not (system.dynamics.is_a("SXFunction")
                              and system.output.is_a("SXFunction")):
        return system
    try:
        return model_from_system(system)
    except ToolkitError as exc:   # a name or bound a Model refuses
        raise FmiError(f"{path}: {exc}") from None


__all__ = ["FOLDER", "MANIFEST", "glassbox_entries", "is_glassbox", "load_glassbox",
           "load_glassbox_system", "model_diagram", "model_from_system", "read_glassbox"]
