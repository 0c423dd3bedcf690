"""One closed-loop run of a diagram and the runtime parameters chosen by name."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np

from toolkit.diagram import Diagram, FlatDiagram
from toolkit.errors import SensitivityError, SimulationError
from toolkit.names import did_you_mean
from toolkit.simulation import step_count
from toolkit.system import System, as_system


@dataclass(frozen=True, eq=False)
class Run:
    """One closed-loop run: ``n_steps`` samples of ``flat`` from ``x0`` with parameters ``p``
    and external inputs ``u`` (``n_steps`` × nu), starting at ``t0`` [s]."""

    flat: FlatDiagram
    n_steps: int
    x0: np.ndarray
    p: np.ndarray
    u: np.ndarray
    t0: float = 0.0
    name: str = ""

    @classmethod
    def of(cls, flat: FlatDiagram | Diagram, n_steps: int | None = None, *,
           duration: float | None = None, x0=None, p=None, u=None, t0: float = 0.0,
           name: str = "") -> "Run":
        """A run of ``flat`` for ``n_steps`` samples or ``duration`` [s]; ``x0``, ``p``: full
        vectors or ``{name: value}`` overrides; ``u``: a constant vector or (n, nu) rows."""
        system = _sampled_diagram(flat)
        flat = system.source
        n = step_count(flat.sample_time, n_steps, duration, error=SensitivityError)
        if u is None:
            rows = np.tile(system.inputs.default, (n, 1))
        else:
            v = np.asarray(u, dtype=float)
            rows = np.tile(v.ravel(), (n, 1)) if v.size == flat.nu and v.ndim <= 1 else v
            if rows.shape != (n, flat.nu):
                raise SensitivityError(f"u: give {flat.nu} value(s) or ({n}, {flat.nu}) rows, "
                                       f"got shape {v.shape}")
        x0, p = (axis.vector(values, system.owner, SensitivityError)
                 for axis, values in ((system.states, x0), (system.parameters, p)))
        return cls(flat, n, x0, p, np.ascontiguousarray(rows, dtype=float), float(t0),
                   name or flat.name)

    @cached_property
    def system(self) -> System:
        """The diagram run, as a :class:`~toolkit.system.System`."""
        return as_system(self.flat)

    @property
    def time(self) -> np.ndarray:
        """Sample times t_k = t0 + k·dt [s]."""
        return self.t0 + np.arange(self.n_steps, dtype=float) * self.flat.sample_time

    def with_parameters(self, p: np.ndarray) -> "Run":
        """The same run with the full parameter vector ``p``."""
        return Run(self.flat, self.n_steps, self.x0, np.asarray(p, dtype=float).copy(), self.u,
                   self.t0, self.name)


def _sampled_diagram(target) -> System:
    """The System of a Diagram or FlatDiagram; anything else is refused in one line."""
    system = as_system(target, error=SensitivityError, purpose="run")
    if not isinstance(system.source, FlatDiagram):
        why = "is continuous" if not system.sampled else "is not a diagram (no block signals)"
        raise SensitivityError(f"{system.owner} {why}: a run needs a sampled diagram (a "
                               "Diagram or FlatDiagram); run a model in its open-loop diagram "
                               "(toolkit.open_loop.open_loop_diagram)")
    return system


def experiment_run(target: Diagram | FlatDiagram, experiment=None,
                   duration: float | None = None, *, owner: str | None = None
                   ) -> tuple[str, Run]:
    """``(label, Run)`` of ``target``, the diagram built for ``experiment`` (None: without
    one), for ``duration`` [s] (default: the experiment's). The label is the experiment's name,
    else the diagram's; ``owner`` names the target in messages (default: the diagram)."""
    system = _sampled_diagram(target)
    duration = duration if duration is not None else getattr(experiment, "duration", None)
    if duration is None:
        raise SensitivityError(f"{owner or system.owner} runs without an experiment: give its "
                               "duration in seconds")
    label = getattr(experiment, "name", None) or system.name
    return label, Run.of(system.source, duration=duration, name=label)


# ----------------------------------------------------------------------- parameter selection
@dataclass(frozen=True)
class Selection:
    """The scalar parameters chosen by name: component names, indices into ``p``, units."""

    names: tuple[str, ...]
    index: np.ndarray
    units: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)


def _blocks_of(flat: FlatDiagram) -> set[str]:
    return {name.split(".", 1)[0] for layout in (flat.states, flat.params, flat.signals)
            for name in layout.names()} | set(flat.inputs.names())


def select_parameters(flat: FlatDiagram, names: Sequence[str]) -> Selection:
    """The runtime parameters ``names`` (``"block.param"``, ``"block.param[i]"``) of ``flat``.

    A name of a block that exists but is not one of its runtime parameters is structural
    (compiled into the step), a state or a signal; each raises a one-line
    :class:`SensitivityError` that says which and what to do.
    """
    if isinstance(names, str):
        names = [names]
    if not names:
        raise SensitivityError("no parameters chosen; give block.param names, e.g. --params k.k")
    axis = as_system(flat).parameters
    comp, unit_of, units, index = axis.names, axis.units, [], []
    chosen: list[str] = []
    for name in names:
        name = str(name).strip()
        if not axis.knows(name):
            raise _not_a_parameter(flat, name)
        a, b = axis.locate(name)
        for i in range(a, b):
            if i in index:
                raise SensitivityError(f"parameter {comp[i]!r} is chosen twice; name it once")
            index.append(i)
            chosen.append(comp[i])
            units.append(unit_of[i])
    return Selection(tuple(chosen), np.asarray(index, dtype=np.intp), tuple(units))


def _not_a_parameter(flat: FlatDiagram, name: str) -> SensitivityError:
    block = name.split(".", 1)[0].split("[", 1)[0]
    own = [n.split(".", 1)[1] for n in flat.params.names() if n.split(".", 1)[0] == block]
    for layout, what in ((flat.states, "a state"), (flat.signals, "a signal")):
        try:
            layout.locate(name)
        except SimulationError:
            continue
        return SensitivityError(
            f"{name!r} is {what} of diagram {flat.name}, not a runtime parameter; the "
            f"parameters of block {block!r}: {', '.join(own) or '(none)'}")
    if block in _blocks_of(flat) and not did_you_mean(name, flat.params.names()):
        return SensitivityError(
            f"{name!r} is not a runtime parameter of diagram {flat.name}: block {block!r} has "
            f"the runtime parameters {', '.join(own) or '(none)'}; anything else of it is "
            "structural (compiled into the step): change it in the diagram and rebuild")
    return SensitivityError(
        f"diagram {flat.name} has no parameter {name!r}" + did_you_mean(name, flat.params.names())
        + f"; its parameters: {', '.join(flat.params.names()) or '(none)'}")
