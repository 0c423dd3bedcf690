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
integrated by this master's RK4 with their state, time and step events located inside the macro
step (:class:`toolkit.fmi.foreign.ModelExchangeParticipant`; FMUs of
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
   their t_k values (zero-order hold). A participant that asks to terminate on the way
   (:class:`~toolkit.fmi.participants.StopRequest`) ends the run: the others finish the step,
   the outputs at t_k+1 are sampled once more when the request came exactly there, and the
   result says who stopped it and when (``metadata["terminated"]``).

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

from dataclasses import dataclass, fields
from typing import Callable, Mapping, Sequence

import numpy as np

from toolkit.errors import FmiError
from toolkit.fmi.participants import (TIME_TOLERANCE, Participant, StopRequest, _finite_value,
                                      connection_mismatch)
from toolkit.names import did_you_mean
from toolkit.result import SignalInfo, SimResult


#: One-line statement of the master's ordering, recorded in the result metadata.
ORDERING = ("per macro step t_k -> t_k+1: outputs at t_k in feedthrough order (inputs of a "
            "feedthrough participant set first), then every connection propagated and the "
            "signals recorded, then every participant stepped from t_k with inputs held")
#: Samples per chunk handed to ``on_chunk`` and the progress line (default).
DEFAULT_CHUNK = 250
#: Events per participant listed in a result's metadata (the first ones; all are counted).
EVENTS_IN_METADATA = 1000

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
    var = getattr(p, "aliases", {}).get(var, var)   # an alias is its variable
    if var not in names:
        other = p.inputs if role == "output" else p.outputs
        hint = (f"; {var!r} is an {'input' if role == 'output' else 'output'}: a connection goes "
                "from an output to an input") if var in other else ""
        kind = getattr(p, "unexchanged", {}).get(var)
        if kind is not None:
            raise FmiError(f"{where}: {role} {var!r} of participant {pname!r} is of type "
                           f"{kind}; the master exchanges Real, Integer and Boolean values only")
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
        why = connection_mismatch(objects[src[0]], objects[src[0]].outputs[src[1]],
                                  objects[dst[0]], objects[dst[0]].inputs[dst[1]])
        if why:
            raise FmiError(f"{where}: {why}")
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


@dataclass(frozen=True)
class CosimSettings:
    """How :func:`cosimulate` runs: macro step ``step_size`` [s]; ``n_steps`` or ``duration`` [s]
    (a whole number of steps) from ``t0`` [s]; what to ``record``; ``progress``, ``on_chunk``
    every ``chunk`` samples, result ``metadata`` and the run's ``name`` (see :func:`cosimulate`)."""

    step_size: float
    n_steps: int | None = None
    duration: float | None = None
    t0: float = 0.0
    record: Mapping[str, tuple[str, str | Sequence[str]]] | None = None
    progress: bool | Callable[[int, int], None] = True
    on_chunk: Callable[[SimResult], None] | None = None
    chunk: int | None = None
    metadata: Mapping | None = None
    name: str = "co-simulation"


def _settings(settings: CosimSettings | None, options: dict) -> CosimSettings:
    """``settings``, or one made of the keyword ``options`` (the keyword form of the call)."""
    if settings is not None:
        if options:
            raise FmiError(f"cosimulate: give a CosimSettings or keywords, not both (got "
                           f"{', '.join(sorted(options))} besides the settings)")
        if not isinstance(settings, CosimSettings):
            raise FmiError(f"cosimulate: settings must be a CosimSettings, got "
                           f"{type(settings).__name__}")
        return settings
    known = [f.name for f in fields(CosimSettings)]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise FmiError(f"cosimulate: unknown setting {unknown[0]!r}"
                       + did_you_mean(unknown[0], known) + f"; the settings are {', '.join(known)}")
    if "step_size" not in options:
        raise FmiError("cosimulate: give step_size, the macro step [s]")
    return CosimSettings(**options)


def _recording(participants: Sequence[Participant], record) -> tuple[list, list[SignalInfo]]:
    """``[(participant index, columns of its observation)]`` and the SignalInfo of every
    recorded signal (``record`` as :func:`cosimulate` takes it)."""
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
    return columns, infos


def stop_line(stop: StopRequest, step_size: float, t0: float, done: int) -> str:
    """One line: which participant ended the run, when, and where the results end."""
    last = t0 + (done - 1) * step_size if done else t0
    return (f"stopped: {stop}; the results end at t = {last:.9g} s ({done} sample"
            f"{'s' if done != 1 else ''})")


def cosimulate(participants: Sequence[Participant], connections: Sequence[tuple[str, str]] = (),
               settings: CosimSettings | None = None, **options) -> SimResult:
    """Co-simulate ``participants`` wired by ``connections`` as ``settings`` say.

    ``settings`` is a :class:`CosimSettings`; its fields may be given as keywords instead
    (``cosimulate(ps, wires, step_size=1e-3, duration=2.0)``). ``connections`` are pairs
    ``("source.output", "target.input")``. ``record`` maps a result signal name to
    ``(participant, ref)``: a variable name, a list of names or a prefix of structured names
    (FMUs, tables), an Outport or signal reference (diagrams); default: every output of every
    participant as ``"participant.output"``. ``progress`` is True (status line on stderr), False
    or ``fn(done, total)``; ``on_chunk(part)`` receives every ``chunk`` (default 250) new
    samples. Ctrl-C stops after the current step and returns the samples so far
    (``metadata["interrupted"]``). The ordering of a step is the module docstring's.

    A participant that asks to terminate (an FMU's request, :class:`StopRequest`) ends the run:
    the result holds the samples up to that time (the sample at the end of the macro step too
    when the request came exactly there) and ``metadata["terminated"]`` says who asked, when
    and why (:func:`stop_line` makes it one line). Events located by Model Exchange
    participants are listed in ``metadata["cosimulation"]["events"]`` (the first
    :data:`EVENTS_IN_METADATA` of each, as ``[time, kind]``; ``"event_counts"`` counts them all).

    Raises :class:`FmiError` for bad wiring, an algebraic loop, or a failed participant (with
    ``.partial_result``, the samples before the failure).
    """
    s = _settings(settings, options)
    from toolkit.progress import InterruptFlag, Progress

    participants = list(participants)
    if not participants:
        raise FmiError("cosimulate: no participants given")
    names = [p.name for p in participants]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise FmiError(f"participant names must be unique; {', '.join(dup)} appear twice")
    step_size = _finite_value("step_size", s.step_size)
    t0 = _finite_value("t0", s.t0)
    if step_size <= 0:
        raise FmiError(f"step_size must be a positive number of seconds, got {step_size!r}")
    n = _macro_steps(step_size, s.n_steps, s.duration)
    chunk = s.chunk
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

    columns, infos = _recording(participants, s.record)
    widths = [info.width for info in infos]
    offsets = np.concatenate([[0], np.cumsum(widths)]).astype(int)
    rec = np.empty((n, int(offsets[-1])))
    observed = sorted({i for i, _ in columns})
    t_end = t0 + n * step_size
    meta = dict(s.metadata or {})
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
        events = {p.name: [[float(t), kind] for t, kind in p.events[:EVENTS_IN_METADATA]]
                  for p in participants if p.events}
        if events:
            counts = {p.name: len(p.events) for p in participants if p.events}
            extra = {**extra, "cosimulation": {**meta["cosimulation"], "events": events,
                                               "event_counts": counts}}
        return SimResult(time, data, {info.name: info for info in infos}, {**meta, **extra})

    outputs: list[np.ndarray] = [np.zeros(len(p.outputs)) for p in participants]

    def propagate(wire: _Wire) -> None:
        participants[wire.dst].set_inputs(wire.dst_inputs, outputs[wire.src][wire.src_outputs])

    def sample(k: int, t: float) -> None:
        """Steps 1 and 2 of macro step k: the outputs at t, propagated, recorded in row k."""
        for i in order:
            for wire in early.get(i, ()):
                propagate(wire)
            outputs[i] = participants[i].read(t)
        for wire in late:
            propagate(wire)
        seen = {i: participants[i].observe() for i in observed}
        for j, (i, cols) in enumerate(columns):
            rec[k, offsets[j]:offsets[j + 1]] = seen[i][cols]

    def advance(t: float) -> list[StopRequest]:
        """Step 3: every participant from t; the requests to terminate made on the way."""
        requests = []
        for p in participants:
            try:
                p.step(t, step_size)
            except StopRequest as request:
                requests.append(request)
        return requests

    report = Progress(s.progress, s.name, n)
    done, interrupted, reported = 0, False, 0
    terminated: StopRequest | None = None
    opened: list[Participant] = []
    try:
        for p in participants:
            opened.append(p)
            p.open(t0, t_end)
        with InterruptFlag() as stop:
            for k in range(n):
                t = t0 + k * step_size
                try:
                    sample(k, t)
                    requests = advance(t)
                    done = k + 1
                    if requests:
                        terminated = min(requests, key=lambda r: r.time)
                        t_next = t0 + (k + 1) * step_size
                        at_end = all(abs(r.time - t_next) <= TIME_TOLERANCE * max(
                            step_size, abs(t_next)) for r in requests)
                        if at_end and k + 1 < n:
                            sample(k + 1, t_next)
                            done = k + 2
                except FmiError as exc:
                    done = k
                    report(done, final=True, note="  (stopped: a participant failed)")
                    err = FmiError(f"{s.name}, macro step {k} (t = {t:.9g} s): {exc}")
                    err.partial_result = result(0, k, {"interrupted": False,
                                                       "n_steps_done": k})
                    raise err from None
                if done - reported >= chunk or done == n or stop.set or terminated:
                    if s.on_chunk is not None:
                        s.on_chunk(result(reported, done, {}))
                    reported = done
                    if terminated is None:
                        report(done, final=done == n)
                if terminated is not None:
                    report(done, final=True, note=f"  (stopped: {terminated.participant} asked "
                                                  "to terminate)")
                    break
                if stop.set and done < n:
                    interrupted = True
                    report(done, final=True, note="  (interrupted)")
                    break
    finally:
        for p in reversed(opened):
            p.close()
    extra = {"interrupted": interrupted, "n_steps_done": done}
    if terminated is not None:
        extra["terminated"] = {"participant": terminated.participant,
                               "time": float(terminated.time), "reason": terminated.reason,
                               "line": stop_line(terminated, step_size, t0, done)}
    return result(0, done, extra)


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


__all__ = ["cosimulate", "CosimSettings", "stop_line", "evaluation_order", "compare_results", "ORDERING", "DEFAULT_CHUNK"]
