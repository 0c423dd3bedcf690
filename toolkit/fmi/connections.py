"""Connection files: which participants take part in a co-simulation and which output feeds
which input (TOML).

::

    description = "mass-spring-damper FMU under a PI controller"
    step_size = 0.001            # [s] macro step (= the sample time of every diagram)
    stop_time = 2.0              # [s]
    start_time = 0.0             # [s] (optional)

    [[participant]]
    name = "plant"               # optional for an FMU: default the file's stem
    fmu = "msd.fmu"              # relative to this file
    interface = "auto"           # "CS" | "ME" | "auto": Co-Simulation if offered, else ME
    substeps = 1                 # RK4 steps per macro step for a Model Exchange FMU
    feedthrough = false          # only for an FMU that declares no output dependencies
    validate = true              # fmpy's validator must pass (false: run an invalid FMU anyway)
    [participant.start]          # start values (parameters, states, inputs), by FMU name
    k = 5.0

    [[participant]]
    name = "ctrl"
    diagram = "pi.py:pi_controller"   # NAME, PACKAGE:NAME or FILE.py:FACTORY (of a diagram)
    experiment = "initial_tilt"       # optional: one of the diagram package's experiments
    [participant.parameters]          # diagram parameters, "block.param" = value
    "kp.k" = 12.0
    [participant.start]               # diagram states, "block.state" = value
    [participant.inputs]              # values of Inports nobody drives (held)

    [[connection]]
    from = "plant.fmu:x"         # PARTICIPANT:VARIABLE, PARTICIPANT = name or FMU file name
    to = "ctrl:y"

An endpoint names one scalar variable (or an alias of one), or a group: a diagram port of width
n (``ctrl:state``), an FMI 3 array (``plant:y`` for ``y[1]``, ``y[2]``) or the structured names
under a prefix (``plant:q`` for ``q[1]``, ``q[2]``); ``from`` and ``to`` must have the same width,
and each pair of ends one kind of value (Real, Integer or Boolean:
:func:`~toolkit.fmi.participants.connection_mismatch`). Every input must be connected or given
a value (``[participant.start]`` for an FMU, ``[participant.inputs]`` for a diagram). Every
error names the file, the line and the name at fault (:class:`~toolkit.errors.FmiError`), before
anything is built or run.

:func:`load_connections` reads and checks the file's shape, :func:`open_setup` builds the
participants and checks every name, width and type, :func:`run_master` co-simulates with
:func:`toolkit.fmi.cosim.cosimulate`, :func:`run_container` packs the same setup with
fmucontainer and simulates it with fmpy, and :func:`agreement` compares the two.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from toolkit.errors import FmiError, ToolkitError
from toolkit.fmi.cosim import (DiagramParticipant, FmuParticipant, Participant, compare_results,
                               cosimulate, pack_container, simulate_with_fmpy)
from toolkit.fmi.participants import connection_mismatch
from toolkit.names import IDENTIFIER, did_you_mean
from toolkit.schema import Array, Document, Field, Table, read
from toolkit.result import SignalInfo, SimResult

_TABLES = ("start", "parameters", "inputs")
#: Suffix of the held (one sample earlier) copy of a diagram output in a container.
HELD = "_held"


# ------------------------------------------------------------------------------ the setup
@dataclass(frozen=True)
class ParticipantSpec:
    """One ``[[participant]]`` entry. ``fmu`` (absolute path) or ``diagram`` (a reference)."""

    name: str
    line: int
    fmu: Path | None = None
    diagram: str | None = None
    experiment: str | None = None
    interface: str = "auto"
    substeps: int = 1
    feedthrough: bool | None = None
    validate: bool = True
    glassbox: bool = True
    start: Mapping[str, float] = field(default_factory=dict)
    parameters: Mapping[str, float] = field(default_factory=dict)
    inputs: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ConnectionSpec:
    """One ``[[connection]]``: endpoints ``(participant, variable)`` and the lines they are on."""

    source: tuple[str, str]
    target: tuple[str, str]
    line_from: int
    line_to: int


@dataclass(frozen=True)
class CosimSetup:
    """A parsed connection file (times in s)."""

    path: Path
    description: str
    step_size: float
    stop_time: float
    start_time: float
    participants: tuple[ParticipantSpec, ...]
    connections: tuple[ConnectionSpec, ...]

    def where(self, line: int | None) -> str:
        """``file:line`` for messages."""
        return f"{self.path}:{line}" if line else str(self.path)

    @property
    def duration(self) -> float:
        """``stop_time - start_time`` [s]."""
        return self.stop_time - self.start_time


def _values(table: str, doc: str) -> Field:
    return Field(table, Table(f"[participant.{table}]", values=Field("", float)), default={},
                 doc=doc)


#: The field tables of a connection file (the rules across fields: :func:`load_connections`).
PARTICIPANT = Table("[[participant]]", (
    Field("name", str, doc="optional for an FMU: default the file's stem"),
    Field("fmu", str, doc="an FMU file, relative to this file"),
    Field("diagram", str, doc="NAME, PACKAGE:NAME or FILE.py:FACTORY (of a diagram)"),
    Field("experiment", str, doc="one of the diagram package's experiments"),
    Field("interface", str, default="auto", doc='"CS", "ME" or "auto"'),
    Field("substeps", int, default=1, min=1,
          doc="RK4 steps per macro step for a Model Exchange FMU"),
    Field("feedthrough", bool, doc="only for an FMU that declares no output dependencies"),
    Field("validate", bool, default=True, doc="fmpy's validator must pass"),
    Field("glassbox", bool, default=True,
          doc="a glass-box FMU runs as the model or diagram it came from; false: step its "
              "binary"),
    _values("start", "start values (parameters, states, inputs), by name"),
    _values("parameters", "diagram parameters, \"block.param\" = value"),
    _values("inputs", "values of a diagram's Inports nobody drives (held)"),
))
_ENDPOINT = "PARTICIPANT:VARIABLE, e.g. \"plant.fmu:x\" or \"ctrl:u\""
CONNECTION = Table("[[connection]]", (
    Field("from", str, required=True, doc=_ENDPOINT),
    Field("to", str, required=True, doc=_ENDPOINT),
))
CONNECTION_FILE = Table("a connection file", (
    Field("description", str, default=""),
    Field("step_size", float, required=True, min=0.0, exclusive_min=True, unit="s",
          doc="the macro step (= the sample time of every diagram)"),
    Field("stop_time", float, required=True, unit="s"),
    Field("start_time", float, default=0.0, unit="s"),
    Field("participant", Array(PARTICIPANT), default=[]),
    Field("connection", Array(CONNECTION), default=[]),
))


def _endpoint(doc: Document, i: int, key: str, aliases: Mapping[str, str]) -> tuple[str, str]:
    """``(participant, variable)`` of the ``key`` end of the ``i``-th connection."""
    value = doc.values["connection"][i][key]
    participant, _, variable = value.partition(":")
    participant, variable = participant.strip(), variable.strip()
    if not participant or not variable:
        raise doc.error(("connection", i, key), f"{key} = {value!r} is not "
                        f"'PARTICIPANT:VARIABLE' (e.g. \"plant.fmu:x\" or \"ctrl:u\")")
    if participant not in aliases:
        raise doc.error(("connection", i, key), f"{key} = {value!r} names the participant "
                        f"{participant!r}, which is not declared"
                        + did_you_mean(participant, aliases)
                        + f"; the participants are {', '.join(sorted(aliases))}; add a "
                        "[[participant]] for it")
    return aliases[participant], variable


def load_connections(path: Path | str) -> CosimSetup:
    """Read a connection file and check its shape: keys, numbers, participants, endpoints
    (fields: :data:`CONNECTION_FILE`).

    Names inside FMUs and diagrams are checked by :func:`open_setup` (it opens them).
    """
    path = Path(path)
    doc = read(path, CONNECTION_FILE, error=FmiError)
    data = doc.values
    if data["stop_time"] <= data["start_time"]:
        raise doc.error(("stop_time",), f"stop_time {data['stop_time']:g} s must come after "
                        f"start_time {data['start_time']:g} s")
    if not data["participant"]:
        raise doc.error((), "no [[participant]] tables; declare each FMU or diagram with "
                        "[[participant]] fmu = \"...\" (or diagram = \"...\")")
    parts: list[ParticipantSpec] = []
    for i, raw in enumerate(data["participant"]):
        kinds = [k for k in ("fmu", "diagram") if k in raw]
        if len(kinds) != 1:
            raise doc.error(("participant", i), "a [[participant]] needs exactly one of fmu = "
                            f"\"FILE.fmu\" or diagram = \"REF\", got "
                            f"{' and '.join(kinds) or 'neither'}")
        fmu = None
        if "fmu" in raw:
            fmu = (path.parent / raw["fmu"]).resolve()
            if not fmu.is_file():
                raise doc.error(("participant", i, "fmu"),
                                f"FMU {raw['fmu']!r} does not exist ({fmu})")
        name = raw.get("name") or (fmu.stem if fmu is not None else None)
        if not name:
            raise doc.error(("participant", i), "a diagram participant needs a name = \"...\"")
        if not IDENTIFIER.match(name):
            raise doc.error(("participant", i, "name"), f"participant name {name!r} must be an "
                            "identifier (letters, digits, '_'); give name = \"...\"")
        if any(p.name == name for p in parts):
            raise doc.error(("participant", i, "name"), f"participant {name!r} is declared twice")
        diagram = raw.get("diagram")
        if diagram is not None:
            head, sep, tail = diagram.rpartition(":")
            if sep and head.endswith(".py") and not Path(head).is_absolute():
                diagram = f"{(path.parent / head).resolve()}:{tail}"
        parts.append(ParticipantSpec(name, doc.line("participant", i) or 0, fmu, diagram,
                                     raw.get("experiment"), raw["interface"], raw["substeps"],
                                     raw.get("feedthrough"), raw["validate"],
                                     raw["glassbox"], **{t: raw[t] for t in _TABLES}))
    aliases = {p.name: p.name for p in parts}
    aliases.update({p.fmu.name: p.name for p in parts if p.fmu is not None})
    conns = [ConnectionSpec(_endpoint(doc, i, "from", aliases), _endpoint(doc, i, "to", aliases),
                            doc.line("connection", i, "from") or 0,
                            doc.line("connection", i, "to") or 0)
             for i in range(len(data["connection"]))]
    return CosimSetup(path, data["description"], data["step_size"], data["stop_time"],
                      data["start_time"], tuple(parts), tuple(conns))


def fmu_setup(fmu: Path | str, *, step_size: float | None = None,
              stop_time: float | None = None, validate: bool = True) -> CosimSetup:
    """A setup of one FMU alone (``toolkit cosim my.fmu``): its inputs held at their start
    values; step and stop time default to the FMU's DefaultExperiment (else 1 ms and 1 s)."""
    from fmpy import read_model_description

    fmu = Path(fmu).resolve()
    if not fmu.is_file():
        raise FmiError(f"FMU {fmu} does not exist")
    try:
        md = read_model_description(str(fmu), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable archives
        raise FmiError(f"{fmu}: cannot read the model description: {exc}") from None
    exp = md.defaultExperiment
    step = step_size or (exp and exp.stepSize and float(exp.stepSize)) or 1e-3
    stop = stop_time or (exp and exp.stopTime and float(exp.stopTime)) or 1.0
    from toolkit.fmi.fmu_participant import input_starts

    inputs = input_starts(md)   # every input element the master carries (arrays: y[1], ...)
    name = re.sub(r"[^A-Za-z0-9_]", "_", fmu.stem)
    name = name if name[:1].isalpha() else f"fmu_{name}"
    alone = ParticipantSpec(name, 0, fmu, validate=validate, start=inputs)
    return CosimSetup(fmu, f"{fmu.name} alone, inputs held at their start values", float(step),
                      float(stop), 0.0, (alone,), ())


# ------------------------------------------------------------------------- opening the setup
@dataclass
class OpenSetup:
    """The participants of a setup, built and checked, with their wiring."""

    setup: CosimSetup
    participants: list[Participant]
    connections: list[tuple[str, str]]
    diagrams: dict[str, object]  # participant name -> the Diagram (for a container), or None
    #: what built the diagram participants (see :func:`open_setup`), for the container's copies
    find_diagram: "DiagramFinder | None" = None


#: ``(diagram name, experiment name or None) -> Diagram | FlatDiagram``: how a setup's diagram
#: participants, named in the connection file, are built (the command passes
#: :func:`toolkit.packages.build_diagram`; this module resolves no names itself).
DiagramFinder = Callable[[str, "str | None"], object]


def _diagram_of(spec: ParticipantSpec, where: str, find_diagram: DiagramFinder | None):
    from toolkit.diagram import Diagram

    if find_diagram is None:
        raise FmiError(f"{where}: participant {spec.name!r} is the diagram {spec.diagram!r}: "
                       "open the setup with a diagram finder (open_setup(setup, "
                       "toolkit.packages.build_diagram))")
    try:
        diagram = find_diagram(spec.diagram, spec.experiment)
    except FmiError:
        raise
    except ToolkitError as exc:
        raise FmiError(f"{where}: participant {spec.name!r}: {exc}") from None
    return diagram if isinstance(diagram, Diagram) else None, (
        diagram.flatten() if isinstance(diagram, Diagram) else diagram)


def _participant(setup: CosimSetup, spec: ParticipantSpec,
                 find_diagram: DiagramFinder | None = None):
    from toolkit.fmi.foreign import open_fmu

    where = setup.where(spec.line)
    try:
        glass = _glassbox_participant(spec, setup.step_size)
        if glass is not None:
            glass.check_step(setup.step_size)
            return glass, None
        if spec.fmu is not None:
            start = {**spec.parameters, **spec.start, **spec.inputs}
            return open_fmu(spec.name, spec.fmu, interface=spec.interface, start=start,
                            substeps=spec.substeps, feedthrough=spec.feedthrough,
                            validate=spec.validate), None
        for key in ("interface", "substeps", "feedthrough", "validate", "glassbox"):
            if getattr(spec, key) != ParticipantSpec.__dataclass_fields__[key].default:
                raise FmiError(f"{key} applies to FMU participants, not to diagram "
                               f"{spec.diagram!r}")
        diagram, flat = _diagram_of(spec, where, find_diagram)
        p = DiagramParticipant(spec.name, flat, x0=spec.start or None,
                               p=spec.parameters or None, u=spec.inputs or None)
        p.check_step(setup.step_size)
        return p, diagram
    except FmiError as exc:
        text = str(exc)
        raise FmiError(text if text.startswith(str(setup.path)) else f"{where}: {text}") from None


def _glassbox_participant(spec: ParticipantSpec, step_size: float):
    """The participant that runs what an FMU participant's glass-box FMU was exported from
    (its exact Functions), or None: not an FMU, ``glassbox = false``, an FMU of another tool
    or of an FmuSystem, or of a model with names no diagram block takes (their binary is
    stepped). A diagram runs as itself; a model in :func:`~toolkit.fmi.glassbox.model_diagram`,
    stepped as the FMU steps it (Co-Simulation: RK4 steps of ``fixed_step``; Model Exchange:
    ``substeps`` RK4 steps per macro step). The FMU's start values (by its variable names) go
    to the diagram's parameters, Inport values and start states."""
    from toolkit.diagram import FlatDiagram
    from toolkit.fmi.glassbox import MODEL_BLOCK, is_glassbox, load_glassbox, model_diagram
    from toolkit.model import FinalizedModel

    if spec.fmu is None or not spec.glassbox or not is_glassbox(spec.fmu):
        return None
    loaded = load_glassbox(spec.fmu)
    values = {**spec.parameters, **spec.start, **spec.inputs}
    if isinstance(loaded, FinalizedModel):
        if spec.interface == "ME":
            substeps = spec.substeps
        else:   # as fmu_do_step: ceil(H / fixed_step) equal steps
            fixed = values.pop("fixed_step", None) or _fixed_step(spec.fmu)
            substeps = max(1, math.ceil(step_size / fixed * (1.0 - 1e-9)))
        diagram = model_diagram(loaded, step_size, substeps)
        if diagram is None:
            return None
        renamed = {**{n: f"{MODEL_BLOCK}.{n}" for n in loaded.parameters},
                   **{v.name: f"{MODEL_BLOCK}.x.{v.name}" for v in loaded.states}}
        values = {renamed.get(k, k): v for k, v in values.items()}
        loaded = diagram.flatten()
    elif not isinstance(loaded, FlatDiagram):
        return None
    roles = {"p": loaded.params, "u": loaded.inputs}
    split: dict[str, dict] = {"p": {}, "u": {}, "x0": {}}
    for key, value in values.items():
        role = next((r for r, layout in roles.items()
                     if key in layout.names() or key in layout.component_names()), "x0")
        split[role][key] = value
    participant = DiagramParticipant(spec.name, loaded,
                                     **{k: v or None for k, v in split.items()})
    participant.kind = "fmu"   # listed as any FMU participant is (the output stays as it was)
    participant.glassbox = True
    return participant


def _fixed_step(fmu: Path) -> float:
    """The start value of a continuous-time FMU's ``fixed_step`` parameter [s]."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    return float(next(v.start for v in md.modelVariables if v.name == "fixed_step"))


def _resolve(setup: CosimSetup, p: Participant, var: str, role: str, line: int) -> list[str]:
    """The scalar names of ``p``'s inputs or outputs that ``var`` names (a group allowed)."""
    names = p.outputs if role == "output" else p.inputs
    where = setup.where(line)
    kind = getattr(p, "unexchanged", {}).get(var)
    if kind is not None:
        raise FmiError(f"{where}: {role} {var!r} of participant {p.name!r} is of type {kind}; "
                       "the master exchanges Real, Integer and Boolean values only (type "
                       "mismatch)")
    var = getattr(p, "aliases", {}).get(var, var)   # an alias is its variable
    if var in names:
        return [var]
    group = [n for n in names if n.startswith(var + ".") or n.startswith(var + "[")]
    if group:
        return group
    other = p.inputs if role == "output" else p.outputs
    hint = (f"; {var!r} is an {'input' if role == 'output' else 'output'} of {p.name!r}: "
            "connections go from = output, to = input") if var in other else ""
    every = list(names) + sorted({re.split(r"[.\[]", n)[0] for n in names})
    raise FmiError(f"{where}: participant {p.name!r} has no {role} {var!r}"
                   + did_you_mean(var, every) + hint
                   + f"; its {role}s: {', '.join(names) or '(none)'}")


def open_setup(setup: CosimSetup, find_diagram: DiagramFinder | None = None) -> OpenSetup:
    """Build every participant of ``setup`` and check every connection and input; diagram
    participants are built by ``find_diagram`` (:data:`DiagramFinder`; a setup of FMUs alone
    needs none).

    Raises :class:`FmiError` naming the file and line for an unknown variable (with a
    did-you-mean), a width or type mismatch, an input driven twice or left unconnected.
    """
    participants, diagrams = [], {}
    for spec in setup.participants:
        p, diagram = _participant(setup, spec, find_diagram)
        participants.append(p)
        diagrams[spec.name] = diagram
    by_name = {p.name: p for p in participants}
    wires: list[tuple[str, str]] = []
    driven: dict[tuple[str, str], int] = {}
    for c in setup.connections:
        src = _resolve(setup, by_name[c.source[0]], c.source[1], "output", c.line_from)
        dst = _resolve(setup, by_name[c.target[0]], c.target[1], "input", c.line_to)
        if len(src) != len(dst):
            raise FmiError(f"{setup.where(c.line_to)}: width mismatch: from "
                           f"'{c.source[0]}:{c.source[1]}' has {len(src)} component(s) "
                           f"({', '.join(src)}), to '{c.target[0]}:{c.target[1]}' has "
                           f"{len(dst)} ({', '.join(dst)}); connect groups of equal width")
        if c.source[0] == c.target[0]:
            raise FmiError(f"{setup.where(c.line_to)}: connects participant {c.source[0]!r} to "
                           "itself; feed it back inside the participant")
        for a, b in zip(src, dst):
            why = connection_mismatch(by_name[c.source[0]], a, by_name[c.target[0]], b)
            if why:
                raise FmiError(f"{setup.where(c.line_to)}: {why}")
            key = (c.target[0], b)
            if key in driven:
                raise FmiError(f"{setup.where(c.line_to)}: input '{c.target[0]}:{b}' is already "
                               f"driven by the connection at line {driven[key]}; an input takes "
                               "one source")
            driven[key] = c.line_to
            wires.append((f"{c.source[0]}.{a}", f"{c.target[0]}.{b}"))
    for spec, p in zip(setup.participants, participants):
        given = set(spec.inputs) | (set(spec.start) if spec.fmu is not None else set())
        for name in p.inputs:
            if (p.name, name) not in driven and name not in given:
                table = "start" if spec.fmu is not None else "inputs"
                raise FmiError(f"{setup.where(spec.line)}: input {name!r} of participant "
                               f"{p.name!r} is not connected; add a [[connection]] with to = "
                               f"\"{p.name}:{name}\" or give its value in "
                               f"[participant.{table}]")
    return OpenSetup(setup, participants, wires, diagrams, find_diagram)


# --------------------------------------------------------------------------------- running
def run_master(opened: OpenSetup, *, progress=True, on_chunk=None) -> SimResult:
    """Co-simulate ``opened`` with the fixed-step master; every output recorded as
    ``participant.output``."""
    s = opened.setup
    return cosimulate(opened.participants, opened.connections, step_size=s.step_size,
                      duration=s.duration, t0=s.start_time, progress=progress,
                      on_chunk=on_chunk, name=f"{s.path.name} co-simulation",
                      metadata={"connection_file": str(s.path), "description": s.description})


def container_obstacle(opened: OpenSetup) -> str | None:
    """Why fmucontainer cannot run this setup with the master's ordering, or None.

    fmucontainer steps its FMUs in sequence and reads each one's outputs after its step; the
    master's ordering is kept when every participant with feedthrough is one of our diagrams
    (whose held outputs give the values of t_k after the step) and stepped first, and the
    participants without feedthrough (plants) do not feed one another.
    """
    from toolkit.fmi.foreign import ModelExchangeParticipant

    plain = set()
    glass = _glassbox_specs(opened)
    for p in opened.participants:
        if isinstance(p, ModelExchangeParticipant) or (
                p.name in glass and glass[p.name].interface == "ME"):
            return (f"participant {p.name!r} is a Model Exchange FMU; fmucontainer embeds "
                    "Co-Simulation FMUs only")
        if isinstance(p, DiagramParticipant) and p.name not in glass:
            if opened.diagrams.get(p.name) is None:
                return (f"diagram participant {p.name!r} is a FlatDiagram; its held outputs "
                        "need the Diagram")
        elif p.feedthrough and any(b.split(".", 1)[0] == p.name for _, b in opened.connections):
            return (f"FMU participant {p.name!r} has direct feedthrough; fmucontainer would read "
                    "its outputs after its step, one step later than the master")
        else:
            plain.add(p.name)
    for p in opened.participants:
        if not isinstance(p, FmuParticipant):
            continue
        array = next((n for n in p.outputs + p.inputs if p.scalars[n][0].shape), None)
        if array is not None:
            return (f"{array!r} of {p.name!r} is an element of an FMI 3 array variable, which "
                    "the container does not expose element by element")
        if p.model_description.fmiMajorVersion == 3 and _has_resources(p.path):
            return (f"{p.path.name} reads files from its resources folder, and fmucontainer "
                    "hands an embedded FMI 3 FMU a resource path without the trailing "
                    "separator FMI 3.0 requires")
    driven = {b for _, b in opened.connections}
    for p in opened.participants:
        free = [i for i in p.inputs if f"{p.name}.{i}" not in driven]
        if free:
            return (f"input {free[0]!r} of {p.name!r} is held at a start value, and fmucontainer "
                    "requires every input of an embedded FMU to be connected")
    for a, b in opened.connections:
        if a.split(".", 1)[0] in plain and b.split(".", 1)[0] in plain:
            return f"FMUs without feedthrough feed one another ({a} -> {b}); the container would "\
                   "hand over the value after the source's step"
    return None


def _glassbox_specs(opened: OpenSetup) -> dict[str, ParticipantSpec]:
    """The specs of the participants that run a glass-box FMU's Functions, by name: the
    container packs their FMU itself (its binary steps them alike)."""
    specs = {s.name: s for s in opened.setup.participants}
    return {p.name: specs[p.name] for p in opened.participants
            if getattr(p, "glassbox", False) and p.name in specs}


def _fmi_version(path: Path) -> int:
    from fmpy import read_model_description

    return int(str(read_model_description(str(path), validate=False).fmiVersion)[0])


def _has_resources(path: Path) -> bool:
    """True if the FMU at ``path`` carries files under ``resources/``."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        return any(n.startswith("resources/") and not n.endswith("/")
                   for n in archive.namelist())


def _held_diagram(diagram):
    """``diagram`` with every Outport's source once more through a UnitDelay as
    ``<outport>_held``: after a step it holds the value the Outport had before it."""
    from toolkit.blocks.library import Outport, UnitDelay

    outports = [b for b in diagram.blocks.values() if isinstance(b, Outport)]
    sources = {c.dst.block: str(c.src) for c in diagram.connections
               if c.dst.block in {o.name for o in outports}}
    for out in outports:
        spec = out.inputs["u"]
        common = dict(unit=spec.units(), labels=spec.labels)
        diagram.add(UnitDelay(f"{out.name}_hold", np.zeros(spec.width), **common),
                    Outport(out.name + HELD, spec.width, **common,
                            description=f"{spec.description} (one sample earlier)"))
        diagram.connect(sources[out.name], f"{out.name}_hold.u")
        diagram.connect(f"{out.name}_hold.y", f"{out.name}{HELD}.u")
    diagram.check()
    return diagram


def _exposed(participant: str, var: str) -> str:
    return f"{participant}_" + re.sub(r"[^A-Za-z0-9_]", "_", var)


def run_container(opened: OpenSetup, out_dir: Path, *, fmi_version: int | None = None
                  ) -> SimResult:
    """Pack ``opened`` into one fmucontainer container (sequential: our diagrams, exported as
    FMUs with held outputs, first) and simulate it with fmpy; the SimResult has the master's
    signal names and samples t_0 .. t_N-1.

    Raises :class:`FmiError` with :func:`container_obstacle`'s reason when it cannot.
    """
    from toolkit.fmi.export import build_fmu

    why = container_obstacle(opened)
    if why:
        raise FmiError(f"cannot run {opened.setup.path.name} in fmucontainer: {why}")
    s = opened.setup
    glass = _glassbox_specs(opened)
    versions = [int(p.model_description.fmiMajorVersion) for p in opened.participants
                if isinstance(p, FmuParticipant)] + [_fmi_version(g.fmu) for g in glass.values()]
    version = fmi_version or min(versions or [3])
    out_dir = Path(out_dir)
    fmus, start, held = [], {}, {}
    diagrams = [p for p in opened.participants
                if isinstance(p, DiagramParticipant) and p.name not in glass]
    for p in diagrams:
        spec = next(x for x in s.participants if x.name == p.name)
        # A fresh copy of the diagram (the factory runs again): held ports are added to it.
        diagram = _held_diagram(_diagram_of(spec, s.where(spec.line), opened.find_diagram)[0])
        flat = diagram.flatten()
        built = build_fmu(flat, version, out_dir / "container_parts",
                          stop_time=s.stop_time, model_identifier=f"{p.name}_held")
        fmus.append((p.name, built.path))
        x0 = flat.initial_state(dict(zip(p.flat.states.component_names(), p.x0.tolist())))
        pv = flat.parameter_vector(dict(zip(p.flat.params.component_names(), p.p.tolist())))
        start.update({f"{p.name}.{k}": v for k, v in
                      zip(flat.states.component_names(), x0.tolist())})
        start.update({f"{p.name}.{k}": v for k, v in
                      zip(flat.params.component_names(), pv.tolist())})
        start.update({f"{p.name}.{k}": v for k, v in zip(p.inputs, p.u0.tolist())})
        held[p.name] = {o: _held_name(o) for o in p.outputs}
    for p in opened.participants:
        if isinstance(p, FmuParticipant):
            fmus.append((p.name, p.path))
            start.update({f"{p.name}.{k}": v for k, v in p.start.items()})
        elif p.name in glass:
            g = glass[p.name]
            fmus.append((p.name, g.fmu))
            start.update({f"{p.name}.{k}": v for k, v in
                          {**g.parameters, **g.start, **g.inputs}.items()})

    def source(who: str, var: str) -> str:
        return f"{who}.{held[who][var]}" if who in held else f"{who}.{var}"

    links = [(source(*a.split(".", 1)), b) for a, b in opened.connections]
    outputs, columns, info = {}, [], {}
    for p in opened.participants:
        for o in p.outputs:
            exposed = _exposed(p.name, o)
            outputs[exposed] = source(p.name, o)
            columns.append((f"{p.name}.{o}", exposed, p.name in held))
            unit = p.locate(o)[1].units
            info[f"{p.name}.{o}"] = SignalInfo(f"{p.name}.{o}", ("",), unit)
    build = pack_container(fmus, links=links, outputs=outputs, start=start,
                           step_size=s.step_size, fmi_version=version,
                           out=out_dir / f"{s.path.stem}_container_fmi{version}.fmu")
    n = int(round(s.duration / s.step_size))
    raw = simulate_with_fmpy(build.path, step_size=s.step_size, duration=s.duration,
                             outputs=[e for _, e, _ in columns], t0=s.start_time)
    if len(raw) != n + 1:
        raise FmiError(f"fmpy returned {len(raw)} samples of the container, expected {n + 1}")
    # Plant outputs at t_k are row k; a diagram's held outputs of row k+1 are its t_k values.
    data = {name: raw[exposed][1:n + 1] if is_held else raw[exposed][:n]
            for name, exposed, is_held in columns}
    data = {k: np.asarray(v, float).reshape(n, -1) for k, v in data.items()}
    return SimResult(raw.time[:n], data, info,
                     {"engine": "fmucontainer via fmpy", "container": str(build.path),
                      "fmi_version": version, "order": list(build.order)})


def _held_name(output_component: str) -> str:
    """The held copy of an Outport component: ``u`` -> ``u_held``, ``tau.R`` -> ``tau_held.R``,
    ``y[1]`` -> ``y_held[1]``."""
    m = re.match(r"^([^.\[]+)(.*)$", output_component)
    return f"{m.group(1)}{HELD}{m.group(2)}"


def agreement(master: SimResult, container: SimResult) -> dict[str, float]:
    """Largest absolute difference per signal between the master's and the container's run."""
    return compare_results(master, container, [n for n in master.names if n in container])


__all__ = ["CosimSetup", "ParticipantSpec", "ConnectionSpec", "OpenSetup", "load_connections",
           "fmu_setup", "open_setup", "run_master", "run_container", "container_obstacle",
           "agreement", "HELD"]
