"""One closed-loop run of a diagram and the runtime parameters chosen by name."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from toolkit.diagram import Diagram, FlatDiagram
from toolkit.errors import SensitivityError, SimulationError
from toolkit.names import did_you_mean
from toolkit.simulate import step_count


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
        if isinstance(flat, Diagram):
            flat = flat.flatten()
        if not isinstance(flat, FlatDiagram):
            raise SensitivityError(f"a run needs a Diagram or FlatDiagram, got "
                                   f"{type(flat).__name__}")
        n = step_count(flat.sample_time, n_steps, duration, error=SensitivityError)
        if u is None:
            rows = np.tile(flat.u0, (n, 1))
        else:
            v = np.asarray(u, dtype=float)
            rows = np.tile(v.ravel(), (n, 1)) if v.size == flat.nu and v.ndim <= 1 else v
            if rows.shape != (n, flat.nu):
                raise SensitivityError(f"u: give {flat.nu} value(s) or ({n}, {flat.nu}) rows, "
                                       f"got shape {v.shape}")
        return cls(flat, n, flat.initial_state(x0), flat.parameter_vector(p),
                   np.ascontiguousarray(rows, dtype=float), float(t0), name or flat.name)

    @property
    def time(self) -> np.ndarray:
        """Sample times t_k = t0 + k·dt [s]."""
        return self.t0 + np.arange(self.n_steps, dtype=float) * self.flat.sample_time

    def with_parameters(self, p: np.ndarray) -> "Run":
        """The same run with the full parameter vector ``p``."""
        return Run(self.flat, self.n_steps, self.x0, np.asarray(p, dtype=float).copy(), self.u,
                   self.t0, self.name)


def package_run(diagram: str, experiment: str | None = None, duration: float | None = None,
                base=None, note=None) -> tuple[str, Run, Diagram | FlatDiagram]:
    """``(label, Run, diagram)`` of a registered diagram (``NAME``, ``PACKAGE:NAME`` or
    ``FILE.py:FACTORY``) for ``experiment`` (one of the package's, or a ``.toml`` file; None:
    the diagram's default), ``duration`` [s] overriding the experiment's. Relative files are
    taken relative to the folder ``base`` when given. A model runs alone in its open-loop
    diagram (:meth:`toolkit.packages.Found.runnable`); ``note(text)`` is then told how that
    diagram names the model's parameters and signals."""
    from pathlib import Path

    from toolkit.experiment import load_experiment
    from toolkit.packages import find_runnable

    head, sep, tail = diagram.rpartition(":")
    if sep and head.endswith(".py") and base is not None and not Path(head).is_absolute():
        diagram = f"{Path(base) / head}:{tail}"
    found = find_runnable(diagram)
    if found.kind == "model" and note is not None:
        note(found.model_note())
    if experiment is None:
        exp = None
    elif experiment.endswith(".toml"):
        file = Path(experiment)
        exp = load_experiment(file if base is None or file.is_absolute() else Path(base) / file)
    else:
        exp = found.package.experiment(experiment)
    built = found.runnable(exp)
    flat = built if isinstance(built, FlatDiagram) else built.flatten()
    duration = duration if duration is not None else getattr(exp, "duration", None)
    if duration is None:
        raise SensitivityError(f"{found.kind} {found.name!r} runs without an experiment: give "
                               "its duration in seconds")
    label = getattr(exp, "name", None) or flat.name
    return label, Run.of(flat, duration=duration, name=label), built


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
    comp, units, index = flat.params.component_names(), [], []
    unit_of = [u for slot in flat.params for u in
               (slot.units if len(slot.units) == slot.width
                else (slot.units or ("",)) * slot.width)]
    chosen: list[str] = []
    for name in names:
        name = str(name).strip()
        try:
            _, a, b = flat.params.locate(name)
        except SimulationError:
            raise _not_a_parameter(flat, name) from None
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
