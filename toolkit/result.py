"""Simulation results: time, named multi-component signals with units, and metadata.

A :class:`SimResult` is what every simulation, co-simulation and FMU run returns, so metrics,
plots and Rerun logging work on any of them::

    res["Z"]                 # (n, 3) array: task-point x, y, heading
    res.component("Z", "x")  # (n,) array
    res.info["Z"].units      # ("m", "m", "rad")
    res.save("build/runs/e4")          # -> build/runs/e4.npz (self-describing)
    SimResult.load("build/runs/e4.npz")
    res.to_csv("build/runs/e4.csv")    # one column per component, with a documented header
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from toolkit.errors import SimulationError
from toolkit.names import component_labels
from toolkit.paths import atomic_write

FORMAT = "toolkit.SimResult/1"


@dataclass(frozen=True)
class SignalInfo:
    """What a recorded signal is: its components' names and units, and a description."""

    name: str
    components: tuple[str, ...]
    units: tuple[str, ...]
    description: str = ""

    @property
    def width(self) -> int:
        return len(self.components)

    @staticmethod
    def make(name: str, width: int, units: str | Sequence[str] = "", description: str = "",
             components: Sequence[str] | None = None) -> "SignalInfo":
        """Build a SignalInfo; ``units`` may be one unit for all components."""
        comps = component_labels(components or (), width)
        if len(comps) != width:
            raise SimulationError(f"signal {name!r}: {len(comps)} component names for width {width}")
        us = (units,) * width if isinstance(units, str) else tuple(units)
        if len(us) != width:
            raise SimulationError(f"signal {name!r}: {len(us)} units for width {width}")
        return SignalInfo(name, comps, us, description)

    def column(self, i: int) -> str:
        """CSV column name of component ``i``: ``Z.x`` (or ``S`` for a scalar, also one whose
        only component is named after the signal: a model's variable ``x``, not ``x.x``)."""
        c = self.components[i]
        return f"{self.name}.{c}" if c and not (self.width == 1 and c == self.name) else self.name


@dataclass
class SimResult:
    """Time vector plus named signals, each an ``(n, width)`` float array."""

    time: np.ndarray
    data: dict[str, np.ndarray]
    info: dict[str, SignalInfo]
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.time = np.asarray(self.time, dtype=float).ravel()
        n = self.time.size
        for name, arr in list(self.data.items()):
            a = np.asarray(arr, dtype=float)
            if a.ndim == 1:
                a = a[:, None]
            if a.shape[0] != n:
                raise SimulationError(f"signal {name!r} has {a.shape[0]} samples, time has {n}")
            if name not in self.info:
                self.info[name] = SignalInfo.make(name, a.shape[1])
            if self.info[name].width != a.shape[1]:
                raise SimulationError(
                    f"signal {name!r}: width {a.shape[1]} but its info lists "
                    f"{self.info[name].width} components")
            self.data[name] = a

    # ---------------------------------------------------------------------------------- access
    @property
    def names(self) -> list[str]:
        return list(self.data)

    def __len__(self) -> int:
        return self.time.size

    def __contains__(self, name: str) -> bool:
        return name in self.data

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[name]
        except KeyError:
            from toolkit.names import did_you_mean

            raise SimulationError(
                f"result has no signal {name!r}" + did_you_mean(name, self.data)
                + f"; signals: {', '.join(self.data)}") from None

    def component(self, name: str, comp: str | int) -> np.ndarray:
        """One component of a signal as a 1-D array, by component name or index."""
        arr = self[name]
        if isinstance(comp, int):
            return arr[:, comp]
        comps = self.info[name].components
        if comp not in comps:
            raise SimulationError(f"signal {name!r} has no component {comp!r}; it has {comps}")
        return arr[:, comps.index(comp)]

    @property
    def dt(self) -> float:
        """The (fixed) sample time, from metadata or the time vector."""
        if "sample_time" in self.metadata:
            return float(self.metadata["sample_time"])
        return float(self.time[1] - self.time[0]) if self.time.size > 1 else 0.0

    def select(self, names: Sequence[str]) -> "SimResult":
        """A result holding only the named signals."""
        return SimResult(self.time, {n: self[n] for n in names},
                         {n: self.info[n] for n in names}, dict(self.metadata))

    # ----------------------------------------------------------------------------- persistence
    def save(self, path: Path | str) -> Path:
        """Write a self-describing ``.npz`` (arrays plus JSON header); atomic. Returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        header = {
            "format": FORMAT,
            "signals": [
                {"name": i.name, "components": list(i.components), "units": list(i.units),
                 "description": i.description} for i in self.info.values() if i.name in self.data
            ],
            "metadata": self.metadata,
        }
        arrays = {"time": self.time}
        arrays.update({f"signal/{n}": a for n, a in self.data.items()})
        buf = io.BytesIO()
        try:
            text = json.dumps(header, default=_json_scalar)
        except TypeError as exc:
            raise SimulationError(f"{path}: the result's metadata cannot be saved: {exc}; keep "
                                  "metadata to numbers, strings, lists and dicts") from None
        np.savez(buf, __header__=np.frombuffer(text.encode(), dtype=np.uint8),
                 **arrays)
        atomic_write(path, buf.getvalue())
        return path

    @classmethod
    def load(cls, path: Path | str) -> "SimResult":
        """Read a file written by :meth:`save`."""
        path = Path(path)
        try:
            with open(path, "rb") as f:
                if f.read(4) != b"PK\x03\x04":   # every .npz is a zip archive
                    raise SimulationError(f"{path}: not a result file (.npz written by "
                                          "SimResult.save)")
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(bytes(z["__header__"]).decode())
                if header.get("format") != FORMAT:
                    raise SimulationError(f"{path}: not a toolkit result file ({header.get('format')})")
                info = {s["name"]: SignalInfo(s["name"], tuple(s["components"]), tuple(s["units"]),
                                              s.get("description", "")) for s in header["signals"]}
                data = {n: z[f"signal/{n}"] for n in info}
                return cls(z["time"], data, info, header.get("metadata", {}))
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
            raise SimulationError(f"{path}: cannot read result file: {exc}") from None

    def to_csv(self, path: Path | str) -> Path:
        """Write one column per signal component, with a ``#`` header documenting each column."""
        path = Path(path)
        cols, docs, mats = ["time"], ["# time: simulation time [s]"], [self.time[:, None]]
        for n, arr in self.data.items():
            i = self.info[n]
            for k in range(i.width):
                col = i.column(k)
                cols.append(col)
                unit = f"[{i.units[k]}]" if i.units[k] else ""
                docs.append(" ".join(filter(None, (f"# {col}:", i.description, unit))))
            mats.append(arr)
        table = np.hstack(mats)
        buf = io.StringIO()
        # a model run alone names its model, not the diagram that wrapped it
        shown = ("scenario_name", "controller", "model" if "model" in self.metadata else "diagram")
        for key in shown:
            if key in self.metadata:
                buf.write(f"# {key} = {self.metadata[key]}\n")
        buf.write("\n".join(docs) + "\n")
        buf.write(",".join(cols) + "\n")
        np.savetxt(buf, table, delimiter=",", fmt="%.17g")
        atomic_write(path, buf.getvalue().encode())
        return path

    @staticmethod
    def concat(parts: Sequence["SimResult"]) -> "SimResult":
        """Join results with the same signals along time (e.g. chunks of one run)."""
        first = parts[0]
        return SimResult(np.concatenate([p.time for p in parts]),
                         {n: np.concatenate([p[n] for p in parts]) for n in first.names},
                         dict(first.info), dict(first.metadata))




def _json_scalar(value):
    """numpy scalars and arrays in metadata as the plain JSON values they stand for."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} {value!r} is not JSON serializable")


def make_result(time, signals: Mapping[str, tuple[np.ndarray, SignalInfo]],
                metadata: dict | None = None) -> SimResult:
    """Build a result from ``{name: (array, info)}``."""
    return SimResult(time, {n: a for n, (a, _) in signals.items()},
                     {n: i for n, (_, i) in signals.items()}, dict(metadata or {}))
