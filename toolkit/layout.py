"""Layouts of flat vectors: named slots ``start:start+width`` with units and component labels.

The state, parameter, input, output and signal vectors of a flattened diagram are each a
:class:`Layout`; blocks declare ports, states and parameters whose component names come from
:func:`~toolkit.names.component_labels`. A bottom module: it imports only errors, names and the
:class:`~toolkit.result.SignalInfo` a slot describes itself as.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable, Iterator, Mapping, Sequence

import numpy as np

from toolkit.errors import SimulationError
from toolkit.names import component_labels, did_you_mean
from toolkit.result import SignalInfo

_INDEXED = re.compile(r"^(.*)\[\s*(\d+)\s*(?:(:)\s*(\d+)\s*)?\]$")


def per_component_units(unit: str | Sequence[str], width: int) -> tuple[str, ...]:
    """One unit per component from one unit for all or a sequence of units."""
    return (unit,) * width if isinstance(unit, str) else tuple(unit)


@dataclass(frozen=True)
class Slot:
    """A named slice ``start:start+width`` of a flat vector, with units and component labels."""

    name: str
    start: int
    width: int
    units: tuple[str, ...]
    labels: tuple[str, ...] = ()
    description: str = ""
    kind: str = ""  # states: "discrete" or "continuous"

    @property
    def stop(self) -> int:
        return self.start + self.width

    def components(self) -> tuple[str, ...]:
        """Component names for a :class:`SignalInfo`: labels, ``""`` or ``"0".."n-1"``."""
        return component_labels(self.labels, self.width)

    def component_name(self, i: int) -> str:
        """``name.label``, ``name[i]``, or ``name`` for an unlabelled scalar."""
        if self.labels:
            return f"{self.name}.{self.labels[i]}"
        return self.name if self.width == 1 else f"{self.name}[{i}]"

    def info(self, name: str | None = None) -> SignalInfo:
        """This slot as a :class:`SignalInfo` (optionally under another name)."""
        return signal_info(name or self.name, self.labels, self.units, self.description)


def signal_info(name: str, labels: Sequence[str], units: Sequence[str], description: str,
                start: int = 0, stop: int | None = None) -> SignalInfo:
    """The :class:`SignalInfo` ``name`` of components ``start:stop`` (default: all) of a port or
    slot with these component ``labels`` (``()``: unlabelled) and per-component ``units``. A
    slice keeps the labels (or indices) of its components; one unlabelled component of a
    vector is a scalar (component ``""``)."""
    width = len(units)
    stop = width if stop is None else stop
    comps = component_labels(labels, width)
    if (start, stop) != (0, width):
        comps = comps[start:stop]
        if len(comps) == 1 and not labels:
            comps = ("",)
    return SignalInfo(name, tuple(comps), tuple(units[start:stop]), description)


class Layout:
    """The named slots of one flat vector (state, parameters, inputs, outputs or signals).

    Keys accepted by :meth:`locate`: ``"block.name"`` (a whole slot), ``"block.name.label"``
    (one labelled component), ``"block.name[i]"`` and ``"block.name[a:b]"``.
    """

    def __init__(self, what: str, slots: Sequence[Slot]):
        self.what = what
        self.slots = tuple(slots)
        self._by_name = {s.name: s for s in self.slots}
        self.size = self.slots[-1].stop if self.slots else 0

    def __iter__(self) -> Iterator[Slot]:
        return iter(self.slots)

    def __len__(self) -> int:
        return len(self.slots)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> Slot:
        if name not in self._by_name:
            raise self._unknown(name)
        return self._by_name[name]

    def _unknown(self, name: str) -> SimulationError:
        return SimulationError(
            f"no {self.what} {name!r}" + did_you_mean(name, self._by_name)
            + f"; the {self.what}s are: {', '.join(self._by_name) or '(none)'}")

    def names(self) -> list[str]:
        """Slot names in vector order."""
        return list(self._by_name)

    def component_names(self) -> list[str]:
        """One name per vector element (see :meth:`Slot.component_name`)."""
        return [s.component_name(i) for s in self.slots for i in range(s.width)]

    def locate(self, key: str) -> tuple[Slot, int, int]:
        """The slot and the element range ``start:stop`` (absolute) that ``key`` names."""
        if key in self._by_name:
            slot = self._by_name[key]
            return slot, slot.start, slot.stop
        m = _INDEXED.match(key)
        if m and m.group(1) in self._by_name:
            slot = self._by_name[m.group(1)]
            a = int(m.group(2))
            b = int(m.group(4)) if m.group(3) else a + 1
            if not 0 <= a < b <= slot.width:
                raise SimulationError(f"{self.what} {key!r}: index out of range for {slot.name} "
                                      f"of width {slot.width}")
            return slot, slot.start + a, slot.start + b
        head, _, label = key.rpartition(".")
        if head in self._by_name:
            slot = self._by_name[head]
            if label in slot.labels:
                i = slot.labels.index(label)
                return slot, slot.start + i, slot.start + i + 1
            raise SimulationError(
                f"{self.what} {head!r} has no component {label!r}"
                + did_you_mean(label, slot.labels)
                + f"; its components are {', '.join(slot.labels) or '(unlabelled: use [i])'}")
        raise self._unknown(key)

    def vector(self, default: np.ndarray, values=None) -> np.ndarray:
        """``default`` with ``values`` applied: ``None``, a full vector, or ``{key: value(s)}``."""
        vec = np.array(default, dtype=float, copy=True)
        if values is None:
            return vec
        if isinstance(values, Mapping):
            for key, value in values.items():
                _, a, b = self.locate(str(key))
                v = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
                if v.size != b - a:
                    raise SimulationError(f"{self.what} {key!r} is {b - a} wide, got "
                                          f"{v.size} value(s)")
                vec[a:b] = v
            return vec
        v = np.asarray(values, dtype=float).ravel()
        if v.size != self.size:
            raise SimulationError(
                f"{self.what} vector has {v.size} values, the diagram has {self.size} "
                f"({', '.join(self.names()) or 'none'}); or pass a mapping {{name: value}}")
        return v.copy()

    def by_name(self, vec) -> dict[str, float | list[float]]:
        """``{slot name: value}`` of ``vec`` (floats for scalars, lists otherwise; JSON-ready)."""
        vec = np.asarray(vec, dtype=float).ravel()
        return {s.name: (float(vec[s.start]) if s.width == 1 else vec[s.start:s.stop].tolist())
                for s in self.slots}


def build_layout(what: str, entries: Iterable[tuple[str, int, tuple, tuple, str, str]]) -> Layout:
    """A :class:`Layout` of consecutive slots from ``(name, width, units, labels, description,
    kind)`` entries, the first starting at element 0."""
    slots, start = [], 0
    for name, width, units, labels, description, kind in entries:
        slots.append(Slot(name, start, width, tuple(units), tuple(labels), description, kind))
        start += width
    return Layout(what, slots)


class AxisSizes:
    """``nx``, ``nu``, ``ny``: the sizes of the ``states``, ``inputs`` and ``outputs`` layouts
    of a system (a flattened diagram, a :class:`toolkit.system.System`)."""

    @property
    def nx(self) -> int:
        return self.states.size

    @property
    def nu(self) -> int:
        return self.inputs.size

    @property
    def ny(self) -> int:
        return self.outputs.size


__all__ = ["Slot", "Layout", "AxisSizes", "build_layout", "component_labels",
           "per_component_units"]
