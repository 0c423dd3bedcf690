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

An endpoint names one scalar variable, or a group: a diagram port of width n (``ctrl:state``)
or the structured names under a prefix (``plant:q`` for ``q[1]``, ``q[2]``); ``from`` and ``to``
must have the same width. Every input must be connected or given a value (``[participant.start]``
for an FMU, ``[participant.inputs]`` for a diagram). Every error names the file, the line and the
name at fault (:class:`~toolkit.errors.FmiError`), before anything is built or run.

:func:`load_connections` reads and checks the file's shape, :func:`open_setup` builds the
participants and checks every name, width and type, :func:`run_master` co-simulates with
:func:`toolkit.fmi.cosim.cosimulate`, :func:`run_container` packs the same setup with
fmucontainer and simulates it with fmpy, and :func:`agreement` compares the two.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from toolkit.errors import FmiError, ToolkitError
from toolkit.fmi.cosim import (DiagramParticipant, FmuParticipant, Participant, compare_results,
                               cosimulate, pack_container, simulate_with_fmpy)
from toolkit.names import IDENTIFIER, did_you_mean
from toolkit.parameters import read_toml
from toolkit.result import SignalInfo, SimResult

_TOP = ("description", "step_size", "stop_time", "start_time", "participant", "connection")
_PARTICIPANT = ("name", "fmu", "diagram", "experiment", "interface", "substeps", "feedthrough",
                "validate", "start", "parameters", "inputs")
_CONNECTION = ("from", "to")
_TABLES = ("start", "parameters", "inputs")
#: Suffix of the held (one sample earlier) copy of a diagram output in a container.
HELD = "_held"
_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?")


# ---------------------------------------------------------------------------- line numbers
class _Lines:
    """Line numbers of the keys of a TOML text's ``[[participant]]`` / ``[[connection]]`` entries
    (and their sub-tables ``[participant.start]``), for messages."""

    def __init__(self, text: str):
        self.top: dict[str, int] = {}
        self.entries: dict[str, list[dict[str, int]]] = {"participant": [], "connection": []}
        current: dict[str, int] | None = self.top
        prefix = ""
        for i, line in enumerate(text.splitlines(), start=1):
            m = _HEADER.match(line)
            if m:
                double, name = m.group(1) == "[[", m.group(2).strip()
                if double and name in self.entries:
                    current = {"": i}
                    self.entries[name].append(current)
                    prefix = ""
                elif not double and "." in name and name.split(".", 1)[0] in self.entries:
                    prefix = name.split(".", 1)[1] + "."
                    if current is not None:
                        current.setdefault(prefix[:-1], i)
                else:
                    self.top.setdefault(name, i)
                    current, prefix = None, ""
                continue
            key = re.match(r'^\s*"?([^"=\s]+)"?\s*=', line)
            if key and current is not None:
                current.setdefault(prefix + key.group(1), i)

    def of(self, table: str | None, index: int | None = None, key: str = "") -> int | None:
        if table is None:
            return self.top.get(key)
        entries = self.entries[table]
        if index is None or index >= len(entries):
            return None
        entry = entries[index]
        return entry.get(key, entry.get(key.split(".")[0], entry[""]))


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


def _number(where: str, key: str, value, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise FmiError(f"{where}: {key!r} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise FmiError(f"{where}: {key!r} must be positive (seconds), got {value!r}")
    return float(value)


def _unknown_keys(where: Callable[[str], str], given, known, what: str) -> None:
    for key in given:
        if key not in known:
            raise FmiError(f"{where(key)}: unknown key {key!r} in {what}"
                           + did_you_mean(key, known) + f"; known keys: {', '.join(known)}")


def _endpoint_text(where: str, key: str, value) -> tuple[str, str]:
    if not isinstance(value, str) or ":" not in value:
        raise FmiError(f"{where}: {key} = {value!r} is not 'PARTICIPANT:VARIABLE' (e.g. "
                       "\"plant.fmu:x\" or \"ctrl:u\")")
    participant, _, variable = value.partition(":")
    if not participant or not variable:
        raise FmiError(f"{where}: {key} = {value!r} is not 'PARTICIPANT:VARIABLE'")
    return participant.strip(), variable.strip()


def load_connections(path: Path | str) -> CosimSetup:
    """Read a connection file and check its shape: keys, numbers, participants, endpoints.

    Names inside FMUs and diagrams are checked by :func:`open_setup` (it opens them).
    """
    path = Path(path)
    data, text = read_toml(path, FmiError)
    lines = _Lines(text)
    _unknown_keys(lambda k: f"{path}:{lines.of(None, key=k) or '?'}", data, _TOP,
                  "a connection file")
    top = {k: lines.of(None, key=k) for k in data}
    timing = {}
    for key, default in (("step_size", None), ("stop_time", None), ("start_time", 0.0)):
        if key not in data and default is None:
            raise FmiError(f"{path}: {key!r} is missing; give {key} = ... (seconds)")
        timing[key] = _number(f"{path}:{top.get(key) or '?'}", key, data.get(key, default),
                              positive=key == "step_size")
    if timing["stop_time"] <= timing["start_time"]:
        raise FmiError(f"{path}:{top.get('stop_time') or '?'}: stop_time {timing['stop_time']:g} s"
                       f" must come after start_time {timing['start_time']:g} s")
    raw_parts = data.get("participant", [])
    if not isinstance(raw_parts, list) or not raw_parts:
        raise FmiError(f"{path}: no [[participant]] tables; declare each FMU or diagram with "
                       "[[participant]] fmu = \"...\" (or diagram = \"...\")")
    parts: list[ParticipantSpec] = []
    for i, raw in enumerate(raw_parts):
        at = lambda key="", i=i: f"{path}:{lines.of('participant', i, key) or '?'}"  # noqa: E731
        _unknown_keys(at, raw, _PARTICIPANT, "a [[participant]]")
        kinds = [k for k in ("fmu", "diagram") if k in raw]
        if len(kinds) != 1:
            raise FmiError(f"{at()}: a [[participant]] needs exactly one of fmu = \"FILE.fmu\" "
                           f"or diagram = \"REF\", got {' and '.join(kinds) or 'neither'}")
        for key in ("name", "fmu", "diagram", "experiment", "interface"):
            if key in raw and not isinstance(raw[key], str):
                raise FmiError(f"{at(key)}: {key!r} must be a string, got {raw[key]!r}")
        fmu = None
        if "fmu" in raw:
            fmu = (path.parent / raw["fmu"]).resolve()
            if not fmu.is_file():
                raise FmiError(f"{at('fmu')}: FMU {raw['fmu']!r} does not exist ({fmu})")
        name = raw.get("name") or (fmu.stem if fmu is not None else None)
        if not name:
            raise FmiError(f"{at()}: a diagram participant needs a name = \"...\"")
        if not IDENTIFIER.match(name):
            raise FmiError(f"{at('name')}: participant name {name!r} must be an identifier "
                           "(letters, digits, '_'); give name = \"...\"")
        if any(p.name == name for p in parts):
            raise FmiError(f"{at('name')}: participant {name!r} is declared twice")
        substeps = raw.get("substeps", 1)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise FmiError(f"{at('substeps')}: substeps must be a whole number >= 1, got "
                           f"{substeps!r}")
        flags = {}
        for key in ("feedthrough", "validate"):
            if key in raw and not isinstance(raw[key], bool):
                raise FmiError(f"{at(key)}: {key} must be true or false, got {raw[key]!r}")
            flags[key] = raw.get(key)
        tables = {}
        for table in _TABLES:
            given = raw.get(table, {})
            if not isinstance(given, dict):
                raise FmiError(f"{at(table)}: {table!r} must be a table "
                               f"[participant.{table}] of name = value lines")
            tables[table] = {k: _number(at(f"{table}.{k}"), k, v) for k, v in given.items()}
        diagram = raw.get("diagram")
        if diagram is not None:
            head, sep, tail = diagram.rpartition(":")
            if sep and head.endswith(".py") and not Path(head).is_absolute():
                diagram = f"{(path.parent / head).resolve()}:{tail}"
        parts.append(ParticipantSpec(name, lines.of("participant", i) or 0, fmu, diagram,
                                     raw.get("experiment"), raw.get("interface", "auto"),
                                     substeps, flags["feedthrough"],
                                     flags["validate"] is not False, **tables))
    aliases = {p.name: p.name for p in parts}
    aliases.update({p.fmu.name: p.name for p in parts if p.fmu is not None})
    conns = []
    raw_conns = data.get("connection", [])
    if not isinstance(raw_conns, list):
        raise FmiError(f"{path}: write each connection as a [[connection]] table")
    for i, raw in enumerate(raw_conns):
        at = lambda key="", i=i: f"{path}:{lines.of('connection', i, key) or '?'}"  # noqa: E731
        _unknown_keys(at, raw, _CONNECTION, "a [[connection]]")
        ends = []
        for key in _CONNECTION:
            if key not in raw:
                raise FmiError(f"{at()}: a [[connection]] needs {key} = \"PARTICIPANT:VARIABLE\"")
            who, var = _endpoint_text(at(key), key, raw[key])
            if who not in aliases:
                raise FmiError(f"{at(key)}: {key} = {raw[key]!r} names the participant {who!r}, "
                               "which is not declared" + did_you_mean(who, aliases)
                               + f"; the participants are {', '.join(sorted(aliases))}; add a "
                               "[[participant]] for it")
            ends.append((aliases[who], var))
        conns.append(ConnectionSpec(ends[0], ends[1], lines.of("connection", i, "from") or 0,
                                    lines.of("connection", i, "to") or 0))
    return CosimSetup(path, str(data.get("description", "")), timing["step_size"],
                      timing["stop_time"], timing["start_time"], tuple(parts), tuple(conns))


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
    inputs = {v.name: float(v.start or 0.0) for v in md.modelVariables
              if v.causality == "input" and v.type in ("Real", "Float64")}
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
        if spec.fmu is not None:
            start = {**spec.parameters, **spec.start, **spec.inputs}
            return open_fmu(spec.name, spec.fmu, interface=spec.interface, start=start,
                            substeps=spec.substeps, feedthrough=spec.feedthrough,
                            validate=spec.validate), None
        for key in ("interface", "substeps", "feedthrough", "validate"):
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


def _resolve(setup: CosimSetup, p: Participant, var: str, role: str, line: int) -> list[str]:
    """The scalar names of ``p``'s inputs or outputs that ``var`` names (a group allowed)."""
    names = p.outputs if role == "output" else p.inputs
    where = setup.where(line)
    kind = getattr(p, "unexchanged", {}).get(var)
    if kind is not None:
        raise FmiError(f"{where}: {role} {var!r} of participant {p.name!r} is of type {kind}; "
                       "the master exchanges Real / Float64 values only (type mismatch)")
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
    for p in opened.participants:
        if isinstance(p, ModelExchangeParticipant):
            return (f"participant {p.name!r} is a Model Exchange FMU; fmucontainer embeds "
                    "Co-Simulation FMUs only")
        if isinstance(p, DiagramParticipant):
            if opened.diagrams.get(p.name) is None:
                return (f"diagram participant {p.name!r} is a FlatDiagram; its held outputs "
                        "need the Diagram")
        elif p.feedthrough and any(b.split(".", 1)[0] == p.name for _, b in opened.connections):
            return (f"FMU participant {p.name!r} has direct feedthrough; fmucontainer would read "
                    "its outputs after its step, one step later than the master")
        else:
            plain.add(p.name)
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
    versions = [int(p.model_description.fmiMajorVersion) for p in opened.participants
                if isinstance(p, FmuParticipant)]
    version = fmi_version or min(versions or [3])
    out_dir = Path(out_dir)
    fmus, start, held = [], {}, {}
    diagrams = [p for p in opened.participants if isinstance(p, DiagramParticipant)]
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
