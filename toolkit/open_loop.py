"""Simulate a finalized model alone, with given inputs, without writing a diagram.

::

    res = simulate_model(pendulum, duration=2.0, sample_time=1e-3, start={"theta": 0.3})
    res["theta"], res["omega"]                      # one signal per state, output and input
    res = simulate_model(cart, experiment)          # duration, start, parameters, inputs of it
    res = simulate_model(cart, duration=1.0, inputs={"F": 1.0, "F_dist": InputTable(...)})

The model is wrapped in a diagram ``<Model>_open_loop``: a :class:`PlantBlock` with one port per
input and one per state and output, and one source block per input (a :class:`Constant`, or a
sampled :class:`TimeFunction` for a table: a sampled input is held over each sample, as an FMU's
input is over a communication step). The diagram runs with :func:`toolkit.simulation.simulate`.
"""

from __future__ import annotations

from typing import Mapping

from toolkit.blocks import Block, Constant, PlantBlock, TimeFunction
from toolkit.diagram import Diagram
from toolkit.errors import SimulationError
from toolkit.experiment import Experiment, InputTable
from toolkit.model import FinalizedModel
from toolkit.names import did_you_mean
from toolkit.result import SimResult

PLANT = "plant"


def _safe(name: str) -> str:
    """A model variable's name as part of a block or port name (a hierarchical name's dots
    become underscores)."""
    return name.replace(".", "_")


def _source_name(input_name: str) -> str:
    return f"input_{_safe(input_name)}"


def input_source(name: str, given: float | InputTable, *, unit: str = "", what: str = ""
                 ) -> Block:
    """A source block ``name`` (output ``y``) giving an input: a :class:`Constant` for a
    number (a tunable parameter), a sampled :class:`TimeFunction` for an :class:`InputTable`."""
    if isinstance(given, InputTable):
        return TimeFunction(name, given.expression, unit=unit, description=f"table of {what}")
    return Constant(name, float(given), unit=unit, description=f"constant {what}")


def open_loop_diagram(model: FinalizedModel, sample_time: float, *,
                      inputs: Mapping[str, float | InputTable] | None = None,
                      start: Mapping[str, float] | None = None, integrator: str = "rk4",
                      substeps: int = 1) -> Diagram:
    """``model`` driven by one source per input (default: each input's start value).

    Blocks: ``plant`` (ports ``in_<input>``, ``out_<state or output>``) and a source
    ``input_<name>`` per input. ``start`` overrides state start values; ``sample_time`` [s].
    """
    if not isinstance(model, FinalizedModel):
        raise SimulationError(f"simulate_model needs a FinalizedModel (Model(...).finalize()), "
                              f"got {type(model).__name__}")
    inputs = dict(inputs or {})
    known = [v.name for v in model.inputs]
    for name in inputs:
        if name not in known:
            raise SimulationError(f"model {model.name} has no input {name!r}"
                                  + did_you_mean(name, known)
                                  + f"; its inputs: {', '.join(known) or '(none)'}")
    d = Diagram(f"{model.name}_open_loop", sample_time, integrator=integrator, substeps=substeps,
                description=f"{model.name} alone, driven by its inputs")
    observed = [v.name for v in model.states] + [v.name for v in model.outputs]
    # Port names are prefixed: the block's own state is called x, and a model may be too.
    ports = [f"in_{_safe(n)}" for n in known] + [f"out_{_safe(n)}" for n in observed]
    if len(set(ports)) != len(ports):
        clash = next(p for p in ports if ports.count(p) > 1)
        raise SimulationError(f"model {model.name}: two variables map to the port {clash!r} "
                              "(names that differ only in '.' against '_'); rename one")
    d.add(PlantBlock(PLANT, model, inputs={f"in_{_safe(n)}": [n] for n in known},
                     outputs={f"out_{_safe(n)}": [n] for n in observed}, x0=dict(start or {})))
    for var in model.inputs:
        source = input_source(_source_name(var.name), inputs.get(var.name, var.start),
                              unit=var.unit, what=var.name)
        d.add(source)
        d.connect(f"{source.name}.y", f"{PLANT}.in_{_safe(var.name)}")
    return d


def simulate_model(model: FinalizedModel, experiment: Experiment | None = None, *,
                   duration: float | None = None, sample_time: float | None = None,
                   inputs: Mapping[str, float | InputTable] | None = None,
                   start: Mapping[str, float] | None = None,
                   parameters: Mapping[str, float] | None = None, integrator: str = "rk4",
                   substeps: int = 1, progress: bool = False, **options) -> SimResult:
    """Run ``model`` alone for ``duration`` [s] in samples of ``sample_time`` [s].

    ``experiment`` (checked against the model) gives the defaults of duration, sample time,
    start values, parameter overrides and inputs; the keyword arguments override it, item by
    item. ``inputs`` maps input names to a number (constant) or an :class:`InputTable`; inputs
    not named keep their start values. The result has one signal per state, output and input,
    named after the model variable (``res["theta"]``). Further ``options`` go to
    :func:`toolkit.simulation.simulate` (``cc``, ``chunk``, ``on_chunk``, ...).
    """
    from toolkit.simulation import simulate

    if experiment is not None:
        experiment.check(model)
        duration = experiment.duration if duration is None else duration
        sample_time = experiment.sample_time if sample_time is None else sample_time
        inputs = {**experiment.inputs, **(inputs or {})}
        start = {**experiment.start, **(start or {})}
        parameters = {**experiment.parameters, **(parameters or {})}
    if duration is None or sample_time is None:
        raise SimulationError("simulate_model needs duration and sample_time (seconds), or an "
                              "experiment that gives them")
    if parameters:
        model = model.with_parameters(parameters)
    d = open_loop_diagram(model, sample_time, inputs=inputs, start=start,
                          integrator=integrator, substeps=substeps)
    record = {v.name: f"{PLANT}.out_{_safe(v.name)}" for v in model.states + model.outputs}
    record.update({v.name: f"{_source_name(v.name)}.y" for v in model.inputs})
    meta = {"model": model.name, "parameter_set": model.parameter_set_name}
    if experiment is not None:
        meta["experiment"] = experiment.name
    try:
        return simulate(d.flatten(), duration=duration, record=record, progress=progress,
                        metadata=meta, **options)
    except SimulationError as exc:
        why = _diagnosis(model, exc)
        if why is None:
            raise
        err = SimulationError(f"{exc}; {why}")
        err.__dict__.update(exc.__dict__)
        raise err from None


def _diagnosis(model: FinalizedModel, exc: SimulationError) -> str | None:
    """What a model that can explain itself (an acausal one) says of the last finite sample
    of a run that failed."""
    diagnose = getattr(model, "diagnose", None)
    partial = getattr(exc, "partial_result", None)
    if diagnose is None or partial is None:
        return None
    import numpy as np
    try:
        xs = np.column_stack([np.asarray(partial[v.name], dtype=float).reshape(-1)
                              for v in model.states])
        us = np.column_stack([np.asarray(partial[v.name], dtype=float).reshape(-1)
                              for v in model.inputs]) if model.inputs else None
    except (KeyError, ValueError):
        return None
    good = np.flatnonzero(np.all(np.isfinite(xs), axis=1))
    if not good.size:
        return None
    k = good[-1]
    u = us[k] if us is not None else model.u0
    return diagnose(float(partial.time[k]), xs[k], u, model.p)


__all__ = ["simulate_model", "open_loop_diagram", "input_source", "PLANT"]
