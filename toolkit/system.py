"""A model or a diagram seen as a system: named axes, ``f(t, x, u, p)``, outputs and Jacobians.

::

    sys = as_system(plant)          # a FinalizedModel, a Diagram, a FlatDiagram or a System
    sys.states.names, sys.inputs.units, sys.parameters.default, sys.sample_time
    x, u, p = sys.vectors({"theta": 0.1}, None, {"m": 2.0})   # defaults with overrides
    xdot, y = sys.evaluate(0.0, x, u, p)                     # or x_next, y when sampled
    A, B, C, D, f, y = sys.jacobians()[0](0.0, x, u, p)

:class:`System` is what linearization, trim, sensitivities, tuning and the FMU description
see of what they are given, whatever it was:

* a :class:`~toolkit.model.FinalizedModel` is continuous (``sample_time is None``):
  ``dynamics(t, x, u, p) -> ẋ`` is its ``ode``, ``output`` its ``out``; every axis has one slot
  per declared variable;
* a :class:`~toolkit.diagram.FlatDiagram` (or a Diagram, flattened) is sampled every
  ``sample_time`` s: ``dynamics(t, x, u, p) -> (x_next, y, signals)`` is its ``step``; the axes
  are its layouts (``"plant.x"``, ``"k.k"``) and ``signals`` its block outputs;
* a System written by hand (an FMU participant built from CasADi Functions, see
  :func:`toolkit.fmi.description.sampled_system`) has the same shape.

**Why one concrete frozen dataclass, not a** ``typing.Protocol``: the three kinds differ only in
how their tables and Functions are obtained, never in what is done with them, so the
conversion happens once, in :func:`as_system`, and everything after it is one code path. A
Protocol would let each kind keep its own implementation of names, vectors and Jacobians, the
very copies this module replaces; a dataclass also checks its Functions against its tables once,
at construction, where a Protocol cannot. Callers never tell kinds apart with ``hasattr``:
``kind`` says what the system came from and ``source`` holds that object.

Every axis (:class:`Axis`) is both the tuple of its scalar :class:`~toolkit.model.Variable`
components (name, unit, description, start or value, bounds; what an FMU lists) and a
:class:`~toolkit.layout.Layout` of named slots (what a user writes: ``"plant.x"``,
``"plant.x[0]"``); its vectors are built by :meth:`toolkit.layout.Layout.vector`, the one
function that does it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Iterable, Iterator, Mapping, Sequence

import casadi as ca
import numpy as np

from toolkit.errors import ModelError, SimulationError, ToolkitError
from toolkit.layout import AxisSizes, Layout, build_layout
from toolkit.model import FinalizedModel, Model, Variable
from toolkit.names import did_you_mean

#: What an axis holds, in the order of the arguments of ``f(t, x, u, p)`` and then the outputs.
AXES = ("state", "input", "output", "parameter")


# -------------------------------------------------------------------------------------- axes
def _article(what: str) -> str:
    return ("an " if what[0] in "aeiou" else "a ") + what


def unknown_name(owner: str, what: str, name: str, names: Iterable[str],
                 error: type[ToolkitError] = ModelError, hint: str = "",
                 plural: str | None = None) -> ToolkitError:
    """``{owner} has no {what} {name!r} (did you mean ...); its {what}s are: ...`` as ``error``."""
    names = list(names)
    return error(f"{owner} has no {what} {name!r}" + did_you_mean(name, names)
                 + f"; its {plural or what + 's'} are: " + (", ".join(names) or "(none)") + hint)


@dataclass(frozen=True, eq=False)
class Axis(Sequence[Variable]):
    """The named components of one vector of a system (its states, inputs, outputs, parameters
    or signals): a sequence of scalar :class:`~toolkit.model.Variable` (one per element, in
    vector order) grouped into the named slots of ``layout``.

    ``scalar`` axes (a model's) have one slot per variable and name unknowns in the model's
    words (``model M has no state 'x'``); the others (a diagram's) in the layout's.
    """

    what: str
    variables: tuple[Variable, ...]
    layout: Layout
    scalar: bool = True

    def __len__(self) -> int:
        return len(self.variables)

    def __iter__(self) -> Iterator[Variable]:
        return iter(self.variables)

    def __getitem__(self, i):
        return self.variables[i]

    @property
    def size(self) -> int:
        return len(self.variables)

    @property
    def names(self) -> tuple[str, ...]:
        """One name per element (``"theta"``, ``"plant.x[0]"``, ``"k.y.label"``)."""
        return tuple(v.name for v in self.variables)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(v.unit for v in self.variables)

    @property
    def default(self) -> np.ndarray:
        """Start values (states, inputs) or current values (parameters) as a vector."""
        field = "value" if self.what == "parameter" else "start"
        return np.array([getattr(v, field) for v in self.variables], dtype=float)

    @property
    def lower(self) -> np.ndarray:
        return np.array([v.min for v in self.variables], dtype=float)

    @property
    def upper(self) -> np.ndarray:
        return np.array([v.max for v in self.variables], dtype=float)

    def locate(self, key: str, owner: str = "system",
               error: type[ToolkitError] = ModelError) -> tuple[int, int]:
        """The element range ``start, stop`` of a slot or component name; an unknown name
        raises ``error`` naming ``owner`` and the known names."""
        try:
            _, a, b = self.layout.locate(key)
        except SimulationError as exc:
            if self.scalar:
                raise unknown_name(owner, self.what, key, self.layout.names(), error) from None
            raise error(f"{owner}: {exc}") from None
        return a, b

    def knows(self, key: str) -> bool:
        """Whether ``key`` names a slot or component of this axis."""
        try:
            self.layout.locate(key)
        except SimulationError:
            return False
        return True

    def vector(self, values=None, owner: str = "system",
               error: type[ToolkitError] = ModelError) -> np.ndarray:
        """``default`` with ``values`` applied: ``None``, a full vector or ``{name: value(s)}``;
        every value finite. Wrong names, sizes and values raise ``error`` naming ``owner``."""
        if isinstance(values, Mapping):
            for key in values:
                self.locate(str(key), owner, error)
        elif values is not None and np.asarray(values).size != self.size:
            raise error(f"{owner}: the {self.what} vector has {np.asarray(values).size} values, "
                        f"expected {self.size} ({', '.join(self.names) or 'none'}); or pass "
                        "{name: value}")
        try:
            vec = self.layout.vector(self.default, values)
        except SimulationError as exc:
            raise error(f"{owner}: {exc}") from None
        if not np.all(np.isfinite(vec)):
            bad = [n for n, v in zip(self.names, vec) if not np.isfinite(v)]
            raise error(f"{owner}: {self.what} {', '.join(bad)} not finite")
        return vec


def variable_axis(what: str, variables: Iterable[Variable]) -> Axis:
    """An :class:`Axis` of one slot per variable (a model's, or a hand-made system's)."""
    variables = tuple(variables)
    layout = build_layout(what, [(v.name, 1, (v.unit,), (), v.description, "")
                                 for v in variables])
    return Axis(what, variables, layout, scalar=True)


def _slot_units(slot) -> list[str]:
    given = list(slot.units)
    return given if len(given) == slot.width else [given[0] if given else ""] * slot.width


def layout_axis(what: str, layout: Layout, values=None) -> Axis:
    """An :class:`Axis` of a diagram layout: one Variable per element (names
    ``block.port[.label|[i]]``), with ``values`` as start and value (0 without)."""
    out = []
    for slot in layout:
        units = _slot_units(slot)
        for i in range(slot.width):
            k = slot.start + i
            value = float(values[k]) if values is not None else 0.0
            out.append(Variable(name=slot.component_name(i), kind=what, index=k, unit=units[i],
                                description=slot.description, start=value, value=value))
    return Axis(what, tuple(out), layout, scalar=False)


def _as_axis(what: str, axis) -> Axis:
    return axis if isinstance(axis, Axis) else variable_axis(what, axis)


# ------------------------------------------------------------------------------------ system
@dataclass(frozen=True, eq=False)
class System(AxisSizes):
    """A model or a diagram seen as ``f(t, x, u, p)`` with named axes (see the module doc).

    Continuous (``sample_time is None``): ``dynamics(t, x, u, p) -> ẋ`` and
    ``output(t, x, u, p) -> y``. Sampled every ``sample_time`` [s]: ``dynamics(t, x, u, p) ->
    (x_next, y, ...)`` gives the state at the next sample and the outputs at this one
    (``output`` is None); with ``signals`` its third output is their vector. ``code_name``
    names generated C (default ``name``); ``source`` is the object converted, if any.
    """

    name: str
    states: Axis
    inputs: Axis
    outputs: Axis
    parameters: Axis
    dynamics: ca.Function
    output: ca.Function | None = None
    sample_time: float | None = None
    description: str = ""
    code_name: str = ""
    kind: str = "system"
    signals: Axis | None = None
    source: object = None

    def __post_init__(self):
        for what, attr in zip(AXES, ("states", "inputs", "outputs", "parameters")):
            object.__setattr__(self, attr, _as_axis(what, getattr(self, attr)))
        where = f"system {self.name}"
        if self.sampled:
            if not (isinstance(self.sample_time, (int, float)) and not isinstance(
                    self.sample_time, bool) and math.isfinite(self.sample_time)
                    and self.sample_time > 0):
                raise ModelError(f"{where}: sample_time must be a positive number of seconds, "
                                 f"got {self.sample_time!r}")
            outs = [("x_next", self.nx), ("y", self.ny)]
            if self.signals is not None:
                outs.append(("signals", self.signals.size))
            shapes = {"dynamics": (self.dynamics, *outs)}
            expected = "(t, x, u, p) -> (x_next, y, ...)"
        else:
            shapes = {"dynamics": (self.dynamics, ("xdot", self.nx)),
                      "output": (self.output, ("y", self.ny))}
            expected = "(t, x, u, p) -> xdot / y"
        sizes_in = (("t", 1), ("x", self.nx), ("u", self.nu), ("p", self.n_parameters))
        for slot, (fn, *outs) in shapes.items():
            if not isinstance(fn, ca.Function) or fn.n_in() != 4 or fn.n_out() < len(outs):
                raise ModelError(f"{where}: {slot} must be a casadi Function {expected}, got "
                                 f"{fn!r}")
            for i, (what, n) in enumerate(sizes_in):
                if fn.numel_in(i) != n:
                    raise ModelError(f"{where}: input {i} ({what}) of {fn.name()} has "
                                     f"{fn.numel_in(i)} elements but the variable table has {n}")
            for i, (what, n) in enumerate(outs):
                if fn.numel_out(i) != n:
                    raise ModelError(f"{where}: output {i} ({what}) of {fn.name()} has "
                                     f"{fn.numel_out(i)} elements but the variable table has {n}")

    # ------------------------------------------------------------------ sizes and names
    @property
    def sampled(self) -> bool:
        """True for a discrete-time system (a diagram's step), False for continuous time."""
        return self.sample_time is not None

    @property
    def owner(self) -> str:
        """``"model NAME"``, ``"diagram NAME"`` or ``"system NAME"``, for messages."""
        return f"{self.kind} {self.name}"

    @property
    def n_parameters(self) -> int:
        return self.parameters.size

    @property
    def parameter_values(self) -> tuple[float, ...]:
        """The current parameter values (``parameters.default`` as floats)."""
        return tuple(float(v) for v in self.parameters.default)

    def axis_of(self, name: str) -> Axis | None:
        """The axis (states, inputs or parameters) that knows ``name``, or None."""
        return next((a for a in (self.states, self.inputs, self.parameters) if a.knows(name)),
                    None)

    def vectors(self, x0=None, u0=None, p=None, error: type[ToolkitError] = ModelError
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The state, input and parameter vectors: defaults with ``x0``, ``u0``, ``p`` applied
        (full vectors or ``{name: value}``); a name given in the wrong mapping is named with the
        argument it belongs in."""
        given = {"x0": (self.states, x0), "u0": (self.inputs, u0), "p": (self.parameters, p)}
        for arg, (axis, values) in given.items():
            for key in values if isinstance(values, Mapping) else ():
                home = self.axis_of(str(key))
                if home in (axis, None):
                    continue  # known here, or unknown everywhere: vector() names it
                other = next(a for a, (ax, _) in given.items() if ax is home)
                raise error(f"{self.owner}: {key!r} is {_article(home.what)}, not "
                            f"{_article(axis.what)}; give it in {other}, not in {arg}")
        return tuple(axis.vector(values, self.owner, error) for axis, values in given.values())

    # ------------------------------------------------------------------ evaluation
    def symbols(self) -> tuple:
        """Fresh symbols ``(t, x, u, p)`` of the right sizes (SX, or MX for MX Functions)."""
        kind = ca.SX if self.dynamics.is_a("SXFunction") else ca.MX
        return (kind.sym("t"), kind.sym("x", self.nx), kind.sym("u", self.nu),
                kind.sym("p", self.n_parameters))

    def evaluate(self, t, x, u, p) -> tuple:
        """``(ẋ or x_next, y)`` as expressions of the given symbols, or numbers."""
        if self.sampled:
            x_next, y = self.dynamics(t, x, u, p)[:2]
            return x_next, y
        return self.dynamics(t, x, u, p), self.output(t, x, u, p)

    def select_outputs(self, names: Sequence[str] | None, t, x, u, p,
                       error: type[ToolkitError] = ModelError) -> tuple[object, list, list]:
        """``(expression, names, units)`` of the chosen rows: by default every output, else the
        named outputs, signals (a diagram's) or states, as expressions of ``t, x, u, p``."""
        if self.sampled and self.signals is not None:
            _, y, signals = self.dynamics(t, x, u, p)[:3]
        else:
            y, signals = self.evaluate(t, x, u, p)[1], None
        if names is None:
            return y, list(self.outputs.names), list(self.outputs.units)
        where = [(self.outputs, y)] + ([(self.signals, signals)] if signals is not None else []) \
            + [(self.states, x)]
        rows, labels, units = [], [], []
        for ref in names:
            for axis, vec in where:
                if axis.knows(ref):
                    a, b = axis.locate(ref)
                    rows.append(vec[a:b])
                    labels += axis.names[a:b]
                    units += axis.units[a:b]
                    break
            else:
                raise self._unknown_output(ref, error)
        empty = ca.SX(0, 1) if isinstance(y, ca.SX) else ca.MX(0, 1)
        return (ca.vertcat(*rows) if rows else empty), labels, units

    def _unknown_output(self, ref: str, error) -> ToolkitError:
        if self.signals is None:
            return unknown_name(self.owner, "output", ref,
                                self.outputs.layout.names() + self.states.layout.names(), error,
                                " (an output may also be a state)")
        outs, sigs = self.outputs.layout.names(), self.signals.layout.names()
        return error(f"{self.owner} has no output, signal or state {ref!r}"
                     + did_you_mean(ref, outs + sigs)
                     + f"; its outputs are: {', '.join(outs) or '(none)'}, its "
                     f"signals: {', '.join(sigs) or '(none)'}")

    def jacobians(self, outputs: Sequence[str] | None = None,
                  error: type[ToolkitError] = ModelError) -> tuple[ca.Function, list, list]:
        """``(F, output names, output units)``: the CasADi Function ``F(t, x, u, p) -> (A, B, C,
        D, f, y)`` with ``A = ∂f/∂x``, ``B = ∂f/∂u``, ``C = ∂y/∂x``, ``D = ∂y/∂u`` (``f`` is ẋ or
        x_next), ``y`` the rows chosen by :meth:`select_outputs`."""
        t, x, u, p = self.symbols()
        f = self.evaluate(t, x, u, p)[0]
        g, names, units = self.select_outputs(outputs, t, x, u, p, error)
        fn = ca.Function("jacobians", [t, x, u, p],
                         [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(g, x),
                          ca.jacobian(g, u), f, g], ["t", "x", "u", "p"],
                         ["A", "B", "C", "D", "f", "y"])
        return fn, names, units


# -------------------------------------------------------------------------------- conversion
def model_system(model: FinalizedModel) -> System:
    """The continuous-time :class:`System` of a finalized model (its ``ode`` and ``out``; the
    parameters at their current values ``model.p``)."""
    params = tuple(replace(v, value=float(value))
                   for v, value in zip(model.parameters.values(), model.p))
    return System(
        name=model.name, states=variable_axis("state", model.states),
        inputs=variable_axis("input", model.inputs),
        outputs=variable_axis("output", model.outputs),
        parameters=variable_axis("parameter", params), dynamics=model.ode, output=model.out,
        description=model.description, kind="model", source=model)


def diagram_system(flat) -> System:
    """The sampled :class:`System` of a :class:`~toolkit.diagram.FlatDiagram`: its ``step``,
    its layouts as axes, its block outputs as ``signals``."""
    return System(
        name=flat.name, states=layout_axis("state", flat.states, flat.x0),
        inputs=layout_axis("input", flat.inputs, flat.u0),
        outputs=layout_axis("output", flat.outputs),
        parameters=layout_axis("parameter", flat.params, flat.p0), dynamics=flat.step,
        sample_time=float(flat.sample_time), description=flat.description,
        code_name=flat.c_name, kind="diagram", signals=layout_axis("signal", flat.signals),
        source=flat)


def as_system(obj, *, error: type[ToolkitError] = ModelError,
              purpose: str = "use as a system") -> System:
    """The :class:`System` of a FinalizedModel, a Diagram (flattened), a FlatDiagram, or a
    System itself. Anything else raises ``error`` in one line: ``cannot {purpose} a TYPE``."""
    from toolkit.diagram import Diagram, FlatDiagram

    if isinstance(obj, System):
        return obj
    if isinstance(obj, FinalizedModel):
        return model_system(obj)
    if isinstance(obj, Diagram):
        return diagram_system(obj.flatten())
    if isinstance(obj, FlatDiagram):
        return diagram_system(obj)
    if isinstance(obj, Model):
        raise error(f"model {obj.name} is not finalized; give model.finalize(), the checked "
                    "model")
    raise error(f"cannot {purpose} a {type(obj).__name__}: give a finalized Model "
                "(Model(...).finalize()), a Diagram or a FlatDiagram")


__all__ = ["System", "Axis", "as_system", "model_system", "diagram_system", "variable_axis",
           "layout_axis", "unknown_name", "AXES"]
