"""SSP 1.0 systems (System Structure and Parameterization) read into a co-simulation setup.

::

    setup = load_ssp("loop.ssp")              # a CosimSetup, like load_connections(TOML)
    opened = open_setup(setup, ssp_diagrams(setup))
    run_master(opened)

An ``.ssp`` is a zip archive: ``SystemStructure.ssd`` (the System Structure Description) and
the files it names (FMUs, ``.ssv`` parameter values, ``.ssm`` parameter mappings), usually
under ``resources/``. What is read, and how it maps onto the connection TOML
(:mod:`toolkit.fmi.connections`):

* ``ssd:Component`` of type ``application/x-fmu-sharedlibrary`` -> an FMU participant
  (``implementation`` ``CoSimulation`` / ``ModelExchange`` / ``any`` -> ``interface`` CS / ME /
  auto); its ``source`` must lie inside the archive;
* ``ssd:System`` inside ``ssd:Elements`` (a nested system) is flattened: its components become
  participants named ``SYSTEM_COMPONENT``, and connections through its connectors are traced to
  the components at their ends;
* ``ssd:Connection`` -> a connection of one scalar output to one input; both connectors must be
  ``ssc:Real`` (the master exchanges Real values) of the same unit (no ``LinearTransformation``:
  the master does not convert);
* ``ssd:ParameterBinding`` (inline ``ssv:ParameterSet`` or ``source=".ssv"``, with ``prefix``,
  and an ``ssd:ParameterMapping``: inline or ``.ssm``, entries by name with an optional
  ``ssc:LinearTransformation``) -> start values; bindings of an enclosing system win over those
  of the element, later ones over earlier ones (SSP 1.0, 5.3.3); a value with a unit other
  than its connector's is converted (refused when it does not convert); a name that resolves
  to no element is ignored, as the standard says, a name of an element that has no such
  variable is an error of the participant; an input nothing drives keeps its start value (the
  files themselves: :mod:`toolkit.fmi.ssp_files`);
* ``ssd:DefaultExperiment`` -> start and stop time; the macro step comes from this toolkit's
  annotation (``org.toolkit.cosim``, written by :func:`toolkit.fmi.ssp_export.export_ssp`), an
  SSP 1.1 ``ssd:FixedStepMaster``, else the smallest DefaultExperiment step of its FMUs.

A component this toolkit exported from a diagram carries the annotation ``org.toolkit.cosim``
with ``run="diagram"``: it runs as that diagram again (the glass-box Functions inside the FMU,
:mod:`toolkit.fmi.glassbox`), so an SSP written from a connection file runs exactly as the
file does. Everything else is refused in one :class:`~toolkit.errors.FmiError` line naming the
``.ssp``, ``SystemStructure.ssd`` (or the ``.ssv``/``.ssm``), its line and the element.
"""

from __future__ import annotations

import hashlib
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from toolkit.errors import FmiError
from toolkit.fmi.connections import ConnectionSpec, CosimSetup, ParticipantSpec
from toolkit.fmi.ssp_files import (ANNOTATION, FMU_TYPE, NS, SSD, SspFile, binding_values,
                                   convert, describe, member, number, tag)
from toolkit.names import IDENTIFIER

INTERFACE = {"any": "auto", "CoSimulation": "CS", "ModelExchange": "ME"}
_VALUE_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")


@dataclass(frozen=True)
class SspSetup(CosimSetup):
    """A :class:`CosimSetup` read from an SSP; ``diagrams`` maps a participant run as the
    diagram it was exported from to its FMU; lines are lines of ``SystemStructure.ssd``."""

    diagrams: dict = field(default_factory=dict)

    def where(self, line: int | None) -> str:
        return f"{self.path}:{SSD}:{line}" if line else f"{self.path}:{SSD}"


def _annotation(element) -> dict[str, str]:
    """The attributes of this toolkit's annotation on ``element`` (empty if none)."""
    for a in element.findall("*/ssc:Annotation", NS):
        if a.get("type") == ANNOTATION:
            settings = a.find("tk:Settings", NS)
            return dict(settings.attrib) if settings is not None else {}
    return {}


# ---------------------------------------------------------------------------- the structure
@dataclass
class _Component:
    name: str            # participant name
    path: tuple[str, ...]
    element: object
    fmu: str             # member of the archive
    connectors: dict = field(default_factory=dict)   # name -> (kind, type, unit, element)
    start: dict = field(default_factory=dict)


@dataclass
class _Structure:
    components: dict = field(default_factory=dict)   # path tuple -> _Component
    systems: dict = field(default_factory=dict)      # path tuple -> system element
    connectors: dict = field(default_factory=dict)   # (path, connector) -> (kind, type, unit, el)
    edges: list = field(default_factory=list)        # ((path, conn), (path, conn), element)
    bindings: list = field(default_factory=list)     # (depth, order, path, binding element)


def _connectors(doc: SspFile, element) -> dict:
    found = {}
    for c in element.findall("ssd:Connectors/ssd:Connector", NS):
        kind = c.get("kind")
        typed = [t for t in c if isinstance(t.tag, str) and t.tag.startswith(f"{{{NS['ssc']}}}")
                 and t.tag.rsplit("}", 1)[-1] in _VALUE_TYPES]
        vtype = typed[0].tag.rsplit("}", 1)[-1] if typed else None
        unit = typed[0].get("unit") if typed else None
        found[c.get("name")] = (kind, vtype, unit, c)
    return found


def _walk(doc: SspFile, system, path: tuple[str, ...], out: _Structure, order: list) -> None:
    out.systems[path] = system
    for key, value in _connectors(doc, system).items():
        out.connectors[(path, key)] = value
    for b in system.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        out.bindings.append((len(path), len(order), path, b))
        order.append(b)
    for element in system.findall("ssd:Elements/*", NS):
        local = element.tag.rsplit("}", 1)[-1]
        name = element.get("name")
        sub = path + (name,)
        if local == "System":
            _walk(doc, element, sub, out, order)
            continue
        if local != "Component":
            raise doc.error(element, f"{describe(element)}: a {local} is not supported in a "
                            "co-simulation (components and systems only)")
        ctype = element.get("type", FMU_TYPE)
        if ctype != FMU_TYPE:
            raise doc.error(element, f"component {name!r} is of type {ctype!r}; only FMUs "
                            f"({FMU_TYPE}) are supported, not nested SSPs: unpack it into an "
                            "ssd:System of this file")
        source = element.get("source", "")
        fmu = member(doc, element, source)
        participant = "_".join(sub)
        if not IDENTIFIER.match(participant):
            participant = re.sub(r"[^A-Za-z0-9_]", "_", participant)
            participant = participant if participant[:1].isalpha() else f"c_{participant}"
        if any(c.name == participant for c in out.components.values()):
            raise doc.error(element, f"component {name!r} gives the participant name "
                            f"{participant!r} twice; rename one of the elements")
        comp = _Component(participant, sub, element, fmu, _connectors(doc, element))
        out.components[sub] = comp
        for key, value in comp.connectors.items():
            out.connectors[(sub, key)] = value
        for b in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            out.bindings.append((len(sub), len(order), sub, b))
            order.append(b)
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        ends = []
        for side in ("start", "end"):
            el = c.get(f"{side}Element")
            ends.append((path + (el,) if el else path, c.get(f"{side}Connector")))
        for end in ends:
            if end not in out.connectors:
                raise doc.error(c, f"connection {_connection_text(c)}: "
                                f"{'.'.join(end[0] + (end[1],))} is not a declared connector; "
                                "declare it in the element's ssd:Connectors")
        if c.find("ssc:LinearTransformation", NS) is not None or len(
                [t for t in c if isinstance(t.tag, str) and t.tag.endswith("Transformation")]):
            raise doc.error(c, f"connection {_connection_text(c)} has a transformation; the "
                            "master copies values unchanged: convert inside a component")
        _check_edge(doc, out, path, ends, c)
        out.edges.append((ends[0], ends[1], c))


def _check_edge(doc: SspFile, out: _Structure, path: tuple[str, ...], ends, c) -> None:
    """Kinds, types and units of the two connectors of one connection of system ``path``: a
    connection goes from an element's output (or the system's own input) to an element's
    input (or the system's own output)."""
    found = []
    for (owner, name), role in zip(ends, ("output", "input")):
        kind, vtype, unit, connector = out.connectors[(owner, name)]
        if owner == path:   # the system's own connector: seen from inside, reversed
            role = "input" if role == "output" else "output"
        if kind not in (role, "inout"):
            raise doc.error(c, f"connection {_connection_text(c)}: connector {name!r} is of "
                            f"kind {kind!r}; a connection goes from an output to an input")
        if vtype not in (None, "Real"):
            raise doc.error(connector, f"connector {name!r} is of type {vtype}; the master "
                            "exchanges Real values only")
        found.append(unit)
    if found[0] and found[1] and found[0] != found[1]:
        raise doc.error(c, f"connection {_connection_text(c)} joins unit {found[0]!r} to unit "
                        f"{found[1]!r}; the master does not convert units: connect connectors "
                        "of one unit")


def _connection_text(c) -> str:
    start = ".".join(x for x in (c.get("startElement"), c.get("startConnector")) if x)
    end = ".".join(x for x in (c.get("endElement"), c.get("endConnector")) if x)
    return f"{start} -> {end}"


# ------------------------------------------------------------------------------- parameters
def _apply_bindings(doc: SspFile, zf, s: _Structure) -> None:
    """Start values of the components; outer systems win, later bindings win."""
    for _, _, path, binding in sorted(s.bindings, key=lambda b: (-b[0], b[1])):
        for name, value, element, where, unit, units in binding_values(doc, zf, binding):
            target = _resolve_parameter(s, path, name)
            if target is not None:
                comp, variable = target
                connector = comp.connectors.get(variable)
                comp.start[variable] = convert(where, element, value, unit,
                                                connector[2] if connector else None, units)


def _resolve_parameter(s: _Structure, path: tuple[str, ...], name: str):
    """``(component, variable)`` the hierarchical ``name`` seen from ``path`` names, or None."""
    if path in s.components:
        return s.components[path], name
    head, dot, rest = name.partition(".")
    while dot:
        sub = path + (head,)
        if sub in s.components or sub in s.systems:
            return _resolve_parameter(s, sub, rest)
        more, dot, rest = rest.partition(".")
        head = f"{head}.{more}"
    return None


# ------------------------------------------------------------------------------ connections
def _driver(doc: SspFile, s: _Structure, end, edge_element):
    """The component output at the start of the chain of connections that ends at ``end``."""
    seen = set()
    start = end
    while start[0] not in s.components:
        if start in seen:
            raise doc.error(edge_element, f"connection {_connection_text(edge_element)} is "
                            "part of a loop of system connectors")
        seen.add(start)
        into = [e for e in s.edges if e[1] == start]
        if not into:
            raise doc.error(edge_element, f"connection {_connection_text(edge_element)}: system "
                            f"connector {'.'.join(start[0] + (start[1],)) or start[1]!r} is "
                            "driven by nothing; a system run alone needs every input "
                            "connected to a component's output (or bound as a parameter)")
        if len(into) > 1:
            raise doc.error(into[1][2], f"system connector {start[1]!r} is driven twice")
        start, edge_element = into[0][0], into[0][2]
    return start


def _connections(doc: SspFile, s: _Structure) -> list[ConnectionSpec]:
    specs = []
    for src, dst, element in s.edges:
        if dst[0] not in s.components:
            continue        # into a system connector: the chain is followed from its end
        origin = _driver(doc, s, src, element)
        line = element.sourceline or 0
        specs.append(ConnectionSpec((s.components[origin[0]].name, origin[1]),
                                    (s.components[dst[0]].name, dst[1]), line, line))
    return specs


# ------------------------------------------------------------------------------------ timing
def _timing(doc: SspFile, zf, root, s: _Structure, members: dict) -> tuple[float, float, float]:
    from fmpy import read_model_description

    experiment = root.find("ssd:DefaultExperiment", NS)
    start = stop = step = None
    if experiment is not None:
        start = number(doc, experiment, "startTime", 0.0)
        stop = experiment.get("stopTime") and number(doc, experiment, "stopTime")
        settings = _annotation(experiment)
        if "stepSize" in settings:
            step = float(settings["stepSize"])
    if step is None:
        master = root.find(".//ssd:SimulationInformation/ssd:FixedStepMaster", NS)
        if master is not None:
            step = number(doc, master, "stepSize")
    steps, stops = [], []
    for comp in s.components.values():
        md = read_model_description(str(members[comp.fmu]), validate=False)
        exp = md.defaultExperiment
        if exp is not None and exp.stepSize:
            steps.append(float(exp.stepSize))
        if exp is not None and exp.stopTime:
            stops.append(float(exp.stopTime))
    step = step or (min(steps) if steps else None)
    if not step or step <= 0:
        raise doc.error(experiment if experiment is not None else root,
                        "no macro step: give a positive stepSize in a ssd:FixedStepMaster, or "
                        f"an annotation {ANNOTATION!r} <tk:Settings stepSize=...> in "
                        "ssd:DefaultExperiment, or DefaultExperiment stepSize in an FMU")
    start = start or 0.0
    stop = stop if stop is not None else (max(stops) if stops else None)
    if stop is None or stop <= start:
        raise doc.error(experiment if experiment is not None else root,
                        f"stopTime {stop} s must be given and come after startTime {start:g} s "
                        "(ssd:DefaultExperiment)")
    return float(start), float(stop), float(step)


# ---------------------------------------------------------------------------------- loading
def unpack_dir(path: Path) -> Path:
    """Where the FMUs of the SSP at ``path`` are unpacked (``build/ssp/<stem>-<hash>``)."""
    from toolkit.paths import build_dir

    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return build_dir() / "ssp" / f"{path.stem}-{digest}"


def load_ssp(path: Path | str) -> SspSetup:
    """Read the SSP at ``path`` into a :class:`SspSetup` (its FMUs unpacked under
    :func:`unpack_dir`); every unsupported element is refused in one line naming it."""
    path = Path(path).resolve()
    if not path.is_file():
        raise FmiError(f"SSP {path} does not exist")
    if not zipfile.is_zipfile(path):
        raise FmiError(f"{path} is not an SSP (not a zip archive)")
    with zipfile.ZipFile(path) as zf:
        if SSD not in zf.namelist():
            raise FmiError(f"{path}: the archive has no {SSD} at its top level")
        doc = SspFile(path, zf, SSD)
        root = doc.root
        if root.tag != tag("ssd", "SystemStructureDescription"):
            raise doc.error(root, f"the root element is {describe(root)}, not "
                            "ssd:SystemStructureDescription (SSP 1.0 namespaces)")
        if root.get("version") not in ("1.0", "2.0"):
            raise doc.error(root, f"SSP version {root.get('version')!r} is not supported "
                            "(1.0)")
        system = root.find("ssd:System", NS)
        if system is None:
            raise doc.error(root, "no ssd:System")
        s = _Structure()
        _walk(doc, system, (), s, [])
        if not s.components:
            raise doc.error(system, f"system {system.get('name')!r} has no components")
        target = unpack_dir(path)
        members = {}
        for comp in s.components.values():
            if comp.fmu not in zf.namelist():
                raise doc.error(comp.element, f"component {comp.path[-1]!r}: source "
                                f"{comp.fmu!r} is not in the archive")
            dest = target / comp.fmu
            if not dest.is_file():
                dest.parent.mkdir(parents=True, exist_ok=True)
                tmp = dest.with_suffix(".part")
                tmp.write_bytes(zf.read(comp.fmu))
                tmp.replace(dest)
            members[comp.fmu] = dest
        _apply_bindings(doc, zf, s)
        connections = _connections(doc, s)
        start, stop, step = _timing(doc, zf, root, s, members)
    participants, diagrams = [], {}
    driven = {c.target for c in connections}
    for comp in s.components.values():
        settings = _annotation(comp.element)
        fmu = members[comp.fmu]
        line = comp.element.sourceline or 0
        interface = INTERFACE.get(comp.element.get("implementation", "any"), "auto")
        if settings.get("run") == "diagram":
            diagrams[comp.name] = fmu
            participants.append(_diagram_spec(doc, comp, fmu, line, driven))
            continue
        held = {name: value for name, value in _input_starts(fmu).items()
                if (comp.name, name) not in driven}
        participants.append(ParticipantSpec(
            comp.name, line, fmu, interface=interface,
            substeps=int(settings.get("substeps", 1)),
            feedthrough={"true": True, "false": False}.get(settings.get("feedthrough", "")),
            validate=settings.get("validate", "true") != "false",
            start={**held, **comp.start}))
    description = system.get("description") or root.get("name", "")
    return SspSetup(path, description, step, stop, start, tuple(participants),
                    tuple(connections), diagrams)


def _input_starts(fmu: Path) -> dict[str, float]:
    """The start values of an FMU's Real inputs: an SSP input nothing drives keeps its start
    value (SSP 1.0 binds no value to it)."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    return {v.name: float(v.start or 0.0) for v in md.modelVariables
            if v.causality == "input" and v.type in ("Real", "Float64")}


def _diagram_spec(doc: SspFile, comp: _Component, fmu: Path, line: int,
                  driven: set) -> ParticipantSpec:
    """A diagram participant: the start values split into parameters, states and inputs (an
    input nothing drives keeps its Inport's default)."""
    from toolkit.fmi.glassbox import load_glassbox

    flat = load_glassbox(fmu)
    roles = {"parameters": set(flat.params.component_names()),
             "start": set(flat.states.component_names()),
             "inputs": set(flat.inputs.component_names())}
    split = {role: {} for role in roles}
    for name, value in comp.start.items():
        role = next((r for r, names in roles.items() if name in names), None)
        if role is None:
            raise doc.error(comp.element, f"component {comp.path[-1]!r}: a parameter binding "
                            f"sets {name!r}, which its diagram has not (parameters, states and "
                            "inputs only)")
        split[role][name] = value
    defaults = dict(zip(flat.inputs.component_names(), flat.input_vector(None).tolist()))
    split["inputs"] = {**{n: v for n, v in defaults.items() if (comp.name, n) not in driven},
                       **split["inputs"]}
    return ParticipantSpec(comp.name, line, diagram=f"ssp:{comp.name}", **split)


def ssp_diagrams(setup: SspSetup):
    """The diagram finder of :func:`toolkit.fmi.connections.open_setup` for ``setup``: each
    diagram participant is the FlatDiagram in its glass-box FMU."""
    from toolkit.fmi.glassbox import load_glassbox

    def find(reference: str, experiment):
        name = reference.partition(":")[2]
        return load_glassbox(setup.diagrams[name])

    return find


def is_ssp(path: Path | str) -> bool:
    """True for a file named ``*.ssp``."""
    return Path(path).suffix.lower() == ".ssp"


__all__ = ["SspSetup", "load_ssp", "ssp_diagrams", "is_ssp", "unpack_dir", "NS", "ANNOTATION",
           "SSD"]
