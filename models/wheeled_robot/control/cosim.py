"""Fig. 1 as a co-simulation: the plant as an FMU, the controller compiled in process or an FMU.

::

    res = cosim.run("E4", "enn_fpd", fmi_version=3, controller_as="fmu", duration=2.0)
    mono = fig1.run("E4", "enn_fpd", duration=2.0)
    compare_results(res, mono)          # {"Z": 3e-15, "tau": 2e-12, ...}

The loop is cut at the plant (see :func:`controller_diagram`)::

    plant FMU ── Z, wheel_rates ──► controller (every Fig. 1 block but the plant) ── τ ──┐
        ▲                                                                             │
        └─────────────────────────────────────────────────────────────────────────────┘

* the plant is the scenario's plant model exported as a Co-Simulation FMU (FMI 2.0 or 3.0); its
  initial pose, parameters (including the load) and ``fixed_step = sample_time / substeps`` are
  set before initialization, so its RK4 step is the diagram's;
* the controller is the rest of the diagram: ``controller_as="compiled"`` runs its flattened
  step in process (compiled C, :class:`toolkit.fmi.cosim.DiagramParticipant`),
  ``controller_as="fmu"`` exports it as a sampled Co-Simulation FMU (one doStep = one sample)
  with the run's initial states and parameters (the controller configuration) set by name.

The master's ordering (:mod:`toolkit.fmi.cosim`) gives τ_k = g(x_c,k, y(t_k)) to the plant over
[t_k, t_k+1] exactly as the monolithic diagram does, so the co-simulation reproduces
:func:`~.fig1.run` up to floating-point round-off. The result holds
the signals the Fig. 1 diagram records, with the components, units and descriptions of its ports
(``build.diagram.recorded_info()``): those the plant block produces (Z, wheel_rates, q) come
from the plant FMU, the others from the controller's Outports.

``fmucontainer`` (:func:`pack_container`, :func:`run_container`) steps its FMUs itself: each
FMU's outputs are read *after* its doStep. Stepped in sequence (controller, then plant), the
controller's direct outputs after its step would already belong to t_k+1 with inputs of t_k, so
the container links the plant to the controller's *held* outputs instead (each recorded signal
once more through a UnitDelay, ``<name>_held``): after the controller's step from t_k they hold
exactly τ_k and the other signals of t_k. The plant therefore receives τ_k over [t_k, t_k+1]
(no delay in the loop), and only the reporting of controller-side signals moves one
communication point later, which :func:`run_container` undoes when it builds the result.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Callable, Mapping

import casadi as ca
import numpy as np

from toolkit.blocks.library import Inport, Outport, UnitDelay
from toolkit.diagram import Diagram, FlatDiagram
from toolkit.errors import FmiError, ScenarioError
from toolkit.fmi.cosim import (ContainerBuild, DiagramParticipant, FmuParticipant, cosimulate,
                               pack_container, simulate_with_fmpy)
from toolkit.fmi.export import build_fmu, check_fmi_version
from toolkit.names import did_you_mean
from toolkit.paths import build_dir
from toolkit.result import SimResult

from ..model.scenario import Scenario
from . import fig1
from .fig1 import LAW, PLANT, Fig1Build

#: How the controller takes part in a co-simulation.
CONTROLLER_AS = ("compiled", "fmu")
#: Participant names (also the prefixes of variables in connections and container outputs).
PLANT_PARTICIPANT, CONTROLLER_PARTICIPANT = "plant", "controller"
#: Suffix of the held (one-sample delayed) copy of every controller output.
HELD = "_held"
#: Plant input port driven by the controller, and the law output that drives it.
TAU_PORT, TAU_SOURCE = "tau", f"{LAW}.tau"


def check_controller_as(value: str) -> str:
    """``compiled`` or ``fmu`` (:class:`ScenarioError` with a hint otherwise)."""
    text = str(value).strip().lower()
    if text not in CONTROLLER_AS:
        raise ScenarioError(f"controller-as {value!r} is not one of {', '.join(CONTROLLER_AS)}"
                            + did_you_mean(text, CONTROLLER_AS))
    return text


def _source(name: str, ref: str) -> tuple[str, str]:
    """``(block, port)`` of the recorded signal ``name`` = ``"block.port"``."""
    block, port = ref.split(".", 1)
    if "[" in port:
        raise ScenarioError(f"recorded signal {name!r} = {ref!r}: a co-simulation records whole "
                            f"ports; record {block}.{port.split('[')[0].strip()} instead")
    return block, port


def plant_signals(build: Fig1Build) -> dict[str, str]:
    """``{recorded signal: "plant.port"}`` of the recorded signals the plant block produces
    (in a co-simulation they come from the plant FMU)."""
    return {name: ref for name, ref in build.diagram.recorded.items()
            if _source(name, ref)[0] == PLANT}


def controller_signals(build: Fig1Build) -> dict[str, str]:
    """``{recorded signal: "block.port"}`` of the recorded signals every other block produces
    (the controller side of the cut)."""
    return {name: ref for name, ref in build.diagram.recorded.items()
            if _source(name, ref)[0] != PLANT}


# ---------------------------------------------------------------------------------- diagram
def _plant_ports_read(build: Fig1Build) -> list[str]:
    plant = build.diagram.blocks[PLANT]
    used = {c.src.port for c in build.diagram.connections if c.src.block == PLANT}
    return [port for port in plant.outputs if port in used]


def controller_diagram(build: Fig1Build) -> Diagram:
    """The Fig. 1 diagram of ``build`` without its plant, as a diagram with external ports.

    * Inports named after the plant outputs the controller reads (``Z``, ``wheel_rates``), with
      their widths, units and labels; every wire from the plant now starts there;
    * every other block and wire of Fig. 1 unchanged (the same block objects);
    * Outports: ``tau`` (the law's output, which drove the plant), one per recorded
      controller-side signal (``Z_d``, ``Zdot``, ... ``clearance``), and each of those once more
      through a UnitDelay as ``<name>_held`` (its value one sample earlier), for masters that
      read outputs after a step.
    """
    full = build.diagram
    d = Diagram(f"{full.name}_controller", full.sample_time, integrator=full.integrator,
                substeps=full.substeps,
                description=f"{full.description}: controller side (plant cut out)")
    plant = full.blocks[PLANT]
    for port in _plant_ports_read(build):
        spec = plant.outputs[port]
        d.add(Inport(port, spec.width, unit=spec.units(), labels=spec.labels,
                     description=spec.description))
    d.add(*(blk for name, blk in full.blocks.items() if name != PLANT))
    for c in full.connections:
        if c.dst.block == PLANT:
            continue
        src = str(c.src)
        if c.src.block == PLANT:
            src = f"{c.src.port}.y" + (str(c.src)[len(c.src.port_name):] if c.src.sliced else "")
        d.connect(src, str(c.dst))
    sources = {TAU_PORT: TAU_SOURCE, **controller_signals(build)}
    for name, ref in sources.items():
        block, port = ref.split(".", 1)
        spec = full.blocks[block].outputs[port]
        common = dict(unit=spec.units(), labels=spec.labels)
        d.add(Outport(name, spec.width, description=spec.description, **common),
              UnitDelay(f"{name}_hold", np.zeros(spec.width), **common),
              Outport(name + HELD, spec.width, **common,
                      description=f"{spec.description} (one sample earlier)"))
        d.connect(ref, f"{name}.u", f"{name}_hold.u")
        d.connect(f"{name}_hold.y", f"{name}{HELD}.u")
    d.check()
    return d


class _ByStructure:
    """A Fig1Build that hashes and compares by its structure: builds that differ only in
    parameter and initial-state values share one flattened controller."""

    def __init__(self, build: Fig1Build):
        self.build = build

    def __hash__(self) -> int:
        return hash(self._key)

    @property
    def _key(self) -> tuple:
        # The display name too: the controller diagram (and its FMU) is named after the scenario.
        return self.build.structure, self.build.diagram.name

    def __eq__(self, other) -> bool:
        return isinstance(other, _ByStructure) and other._key == self._key


@functools.lru_cache(maxsize=8)
def _flattened(key: _ByStructure) -> FlatDiagram:
    return controller_diagram(key.build).flatten()


def controller_flat(build: Fig1Build) -> FlatDiagram:
    """The flattened :func:`controller_diagram`, cached in process per Fig. 1 structure (its
    ``x0``/``p0`` are the first build's: runs pass :func:`controller_vectors`)."""
    return _flattened(_ByStructure(build))


def controller_vectors(build: Fig1Build, flat: FlatDiagram) -> tuple[np.ndarray, np.ndarray]:
    """Initial state and parameters of ``build``'s controller blocks, laid out for ``flat``."""
    prefix = f"{PLANT}."
    states = {k: v for k, v in build.initial_states().items() if not k.startswith(prefix)}
    params = {k: v for k, v in build.parameter_values().items() if not k.startswith(prefix)}
    return flat.initial_state(states), flat.parameter_vector(params)


# --------------------------------------------------------------------------------- the FMUs
def fmu_dir(build: Fig1Build) -> Path:
    """Where the co-simulation FMUs of this Fig. 1 structure are built."""
    return build_dir() / "cosim" / build.diagram.name


def plant_fmu(build: Fig1Build, fmi_version: int = 3) -> Path:
    """Build the plant of ``build`` as a Co-Simulation FMU (and Model Exchange); its path.

    The FMU's default ``fixed_step`` is the diagram's ``sample_time / substeps``. Rebuilding is
    cheap: the compiled binary comes from the content-hash cache.
    """
    diagram = build.diagram
    if diagram.integrator != "rk4":
        raise FmiError(f"scenario {build.scenario.name}: the plant FMU integrates with RK4, but "
                       f"the scenario's option integrator = {diagram.integrator!r}; "
                       "co-simulate with integrator 'rk4' (the default)")
    model = diagram.blocks[PLANT].model
    return build_fmu(model, check_fmi_version(fmi_version), fmu_dir(build),
                     fixed_step=diagram.sample_time / diagram.substeps,
                     stop_time=build.scenario.duration).path


def controller_fmu(build: Fig1Build, fmi_version: int = 3) -> Path:
    """Build :func:`controller_diagram` of ``build`` as a sampled Co-Simulation FMU; its path.

    Its start values are those of the structure's first build; a run sets its own states and
    parameters (:func:`controller_start`), so one FMU serves all four controllers.
    """
    return build_fmu(controller_flat(build), check_fmi_version(fmi_version), fmu_dir(build),
                     stop_time=build.scenario.duration).path


def plant_start(build: Fig1Build) -> dict[str, float]:
    """Plant FMU start values of ``build``: states (start pose), parameters, ``fixed_step``."""
    block = build.diagram.blocks[PLANT]
    model = block.model
    x0 = np.asarray(build.initial_states()[f"{PLANT}.x"], dtype=float)
    values = {v.name: float(x0[i]) for i, v in enumerate(model.states)}
    params = build.parameter_values()
    values.update({name: float(np.asarray(params[f"{PLANT}.{name}"]).ravel()[0])
                   for name in model.parameters})
    values["fixed_step"] = build.diagram.sample_time / build.diagram.substeps
    return values


def controller_start(build: Fig1Build, flat: FlatDiagram) -> dict[str, float]:
    """Controller FMU start values of ``build``: every state and parameter by FMU name."""
    x0, p = controller_vectors(build, flat)
    values = dict(zip(flat.states.component_names(), x0.tolist()))
    values.update(zip(flat.params.component_names(), p.tolist()))
    return values


def connections(build: Fig1Build, flat: FlatDiagram, *, held: bool = False
                ) -> list[tuple[str, str]]:
    """The co-simulation wiring: plant outputs to controller Inports, τ to the plant inputs.

    ``held=True`` feeds the plant from ``tau_held`` (for masters that read outputs after a step).
    """
    plant = build.diagram.blocks[PLANT]
    wires = []
    for port in _plant_ports_read(build):
        slot = flat.inputs[port]
        for i, var in enumerate(plant.output_variables(port)):
            wires.append((f"{PLANT_PARTICIPANT}.{var}",
                          f"{CONTROLLER_PARTICIPANT}.{slot.component_name(i)}"))
    tau = flat.outputs[TAU_PORT + HELD if held else TAU_PORT]
    for i, var in enumerate(plant.input_variables(TAU_PORT)):
        wires.append((f"{CONTROLLER_PARTICIPANT}.{tau.component_name(i)}",
                      f"{PLANT_PARTICIPANT}.{var}"))
    return wires


# --------------------------------------------------------------------------------- results
def _as_recorded(result: SimResult, build: Fig1Build) -> SimResult:
    """``result`` with the components, units and descriptions the diagram's ports give its
    signals (the FMU variables name them after the plant's model variables)."""
    info = build.diagram.recorded_info()
    return SimResult(result.time, result.data, {name: info[name] for name in result.names},
                     result.metadata)


def _record(build: Fig1Build) -> dict[str, tuple[str, object]]:
    """The recorded signals, in the order of fig1.run: the plant's from the plant FMU."""
    plant = build.diagram.blocks[PLANT]
    on_plant = plant_signals(build)
    record = {}
    for name, ref in build.diagram.recorded.items():
        if name in on_plant:
            port = _source(name, ref)[1]
            record[name] = (PLANT_PARTICIPANT, list(plant.output_variables(port)))
        else:
            record[name] = (CONTROLLER_PARTICIPANT, name)
    return record


def _prepared(scenario, controller: str, duration, overrides) -> tuple[Fig1Build, Scenario]:
    build = fig1.assemble(scenario, controller, overrides)
    scen = build.scenario if duration is None else build.scenario.with_duration(duration)
    return build, scen


def run(scenario: Scenario | str | Path, controller: str, *, fmi_version: int = 3,
        controller_as: str = "compiled", duration: float | None = None,
        overrides: Mapping | None = None, progress: bool = True,
        on_chunk: Callable[[SimResult], None] | None = None) -> SimResult:
    """Co-simulate Fig. 1 for ``scenario`` and ``controller`` with the plant as an FMU.

    ``fmi_version`` (2 or 3) is that of the FMUs; ``controller_as`` is ``"compiled"`` (the
    controller's step in process) or ``"fmu"`` (the controller as a second FMU). ``duration``
    [s], ``overrides``, ``progress`` and ``on_chunk`` as in :func:`fig1.run`. Returns the
    SimResult of the diagram's recorded signals (as :func:`fig1.run`);
    ``metadata["cosimulation"]`` names the participants.
    """
    version = check_fmi_version(fmi_version)
    how = check_controller_as(controller_as)
    build, scen = _prepared(scenario, controller, duration, overrides)
    flat = controller_flat(build)
    if progress:
        # The first controller FMU of a structure compiles for a while; say what is happening.
        what = "the plant FMU" + (" and the controller FMU" if how == "fmu" else "")
        print(f"building {what} (FMI {version}.0) under {fmu_dir(build)}", file=sys.stderr,
              flush=True)
    plant = FmuParticipant(PLANT_PARTICIPANT, plant_fmu(build, version), start=plant_start(build))
    if how == "compiled":
        x0, p = controller_vectors(build, flat)
        ctrl = DiagramParticipant(CONTROLLER_PARTICIPANT, flat, x0=x0, p=p)
    else:
        ctrl = FmuParticipant(CONTROLLER_PARTICIPANT, controller_fmu(build, version),
                              start=controller_start(build, flat))
    metadata = dict(build.metadata, scenario=scen.metadata(), controller_as=how,
                    fmi_version=version)
    sink = None
    if on_chunk is not None:
        def sink(part: SimResult) -> None:
            on_chunk(_as_recorded(part, build))
    result = cosimulate([plant, ctrl], connections(build, flat),
                        step_size=scen.sample_time, duration=scen.duration,
                        record=_record(build), progress=progress, on_chunk=sink,
                        metadata=metadata, name=f"{build.diagram.name} co-simulation")
    return _as_recorded(result, build)


# ------------------------------------------------------------------------------- container
def container_path(build: Fig1Build, fmi_version: int, sequential: bool = True) -> Path:
    """Where :func:`pack` writes the container FMU of ``build``."""
    mode = "" if sequential else "_parallel"
    return fmu_dir(build) / f"{build.diagram.name}_container{mode}_fmi{fmi_version}.fmu"


def _output_of_state(model, name: str) -> str:
    """The model output that *is* state ``name`` (same expression), for tools that expose only
    outputs: fmucontainer cannot expose an embedded FMU's local variables."""
    t, x, u, p = (ca.SX.sym("t"), ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu),
                  ca.SX.sym("p", model.p.size))
    y = model.out(t, x, u, p)
    j = [v.name for v in model.states].index(name)
    for i, out in enumerate(model.outputs):
        if ca.is_equal(y[i], x[j], 1):
            return out.name
    raise FmiError(f"model {model.name}: state {name!r} is recorded but no output equals it; "
                   f"add an output {name}_out = {name} so that a container can expose it")


def container_signals(build: Fig1Build, flat: FlatDiagram) -> dict[str, list[tuple[str, str]]]:
    """Per recorded signal, its container outputs as ``(exposed name, "fmu.variable")`` pairs.

    Plant-side signals read plant outputs (a state through the output equal to it); the
    controller side reads the held outputs. Exposed names are ``plant_<var>`` and
    ``controller_<var>`` (``plant.<var>`` is what fmucontainer calls its link variables).
    """
    model = build.diagram.blocks[PLANT].model
    outputs = {v.name for v in model.outputs}
    signals = {}
    for name, (participant, ref) in _record(build).items():
        if participant == PLANT_PARTICIPANT:
            names = [var if var in outputs else _output_of_state(model, var) for var in ref]
        else:
            slot = flat.outputs[name + HELD]
            names = [slot.component_name(i) for i in range(slot.width)]
        signals[name] = [(f"{participant}_{var}", f"{participant}.{var}") for var in names]
    return signals


def pack(scenario: Scenario | str | Path, controller: str = "enn_fpd", *,
         fmi_version: int = 3, duration: float | None = None,
         overrides: Mapping | None = None, sequential: bool = True) -> ContainerBuild:
    """Pack the plant FMU and the controller FMU of Fig. 1 into one container with fmucontainer.

    Sequential mode, controller first, plant fed from ``tau_held`` (module docstring); the run's
    initial states and parameters are the container's start values, its internal step the
    sample time. ``sequential=False`` builds fmucontainer's default parallel mode instead, where
    the plant receives the held output of the *previous* step: τ_k-1 over [t_k, t_k+1], one
    sample of delay in the loop. Returns the :class:`ContainerBuild` (at :func:`container_path`).
    """
    version = check_fmi_version(fmi_version)
    build, scen = _prepared(scenario, controller, duration, overrides)
    flat = controller_flat(build)
    start = {f"{PLANT_PARTICIPANT}.{k}": v for k, v in plant_start(build).items()}
    start.update({f"{CONTROLLER_PARTICIPANT}.{k}": v
                  for k, v in controller_start(build, flat).items()})
    return pack_container(
        [(CONTROLLER_PARTICIPANT, controller_fmu(build, version)),
         (PLANT_PARTICIPANT, plant_fmu(build, version))],
        links=connections(build, flat, held=True),
        outputs=dict(pair for pairs in container_signals(build, flat).values() for pair in pairs),
        start=start, step_size=scen.sample_time, fmi_version=version,
        out=container_path(build, version, sequential), sequential=sequential)


def run_container(scenario: Scenario | str | Path, controller: str, *, fmi_version: int = 3,
                  duration: float | None = None, overrides: Mapping | None = None,
                  container: ContainerBuild | None = None) -> SimResult:
    """Simulate the :func:`pack`-ed container with fmpy; the SimResult of the recorded signals.

    fmpy records the container's outputs at t_0 .. t_N. Plant-side signals at t_k are row k;
    the controller's held outputs at t_k+1 are its signals of t_k, so they are taken from row
    k+1: the result has the rows t_0 .. t_N-1 of :func:`fig1.run`. ``container`` is a build of
    :func:`pack` for the same arguments (default: packed now, in sequential mode).
    """
    version = check_fmi_version(fmi_version)
    build, scen = _prepared(scenario, controller, duration, overrides)
    flat = controller_flat(build)
    container = container or pack(scenario, controller, fmi_version=version,
                                  duration=duration, overrides=overrides)
    signals = container_signals(build, flat)
    exposed = [name for pairs in signals.values() for name, _ in pairs]
    raw = simulate_with_fmpy(container.path, step_size=scen.sample_time, duration=scen.duration,
                             outputs=exposed)
    n = scen.n_steps
    if len(raw) != n + 1:
        raise FmiError(f"fmpy returned {len(raw)} samples of the container, expected {n + 1} "
                       f"(t = 0 .. {scen.duration:g} s every {scen.sample_time:g} s)")
    # Plant outputs at t_k are row k; the controller's held outputs of row k+1 are its t_k.
    rows = {PLANT_PARTICIPANT: slice(0, n), CONTROLLER_PARTICIPANT: slice(1, n + 1)}
    data = {name: np.column_stack([raw[exposed][rows[source.split(".")[0]], 0]
                                   for exposed, source in pairs])
            for name, pairs in signals.items()}
    info = build.diagram.recorded_info()
    metadata = dict(build.metadata, scenario=scen.metadata(), engine="fmucontainer via fmpy",
                    container={"path": str(container.path),
                               "description": str(container.description),
                               "fmi_version": version, "order": list(container.order),
                               "mode": "sequential" if container.sequential else "parallel"})
    return SimResult(raw.time[:n], data, {name: info[name] for name in data}, metadata)


__all__ = ["CONTROLLER_AS", "HELD", "check_controller_as",
           "check_fmi_version", "plant_signals", "controller_signals", "controller_diagram",
           "controller_flat",
           "controller_vectors", "fmu_dir", "plant_fmu", "controller_fmu", "plant_start",
           "controller_start", "connections", "run", "container_path", "container_signals",
           "pack", "run_container"]
