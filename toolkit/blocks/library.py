"""General-purpose blocks (the Simulink-like library): sources, math, routing, discrete, continuous.

Every numeric setting that can change without changing the diagram's structure (constant values,
gains, limits, step times, thresholds) is a block *parameter*: tunable at run time without
recompiling. Structure (widths, signs, number of inputs) is fixed at construction.

Port names follow the Modelica convention: ``u`` / ``y`` for a single input / output, ``u1``,
``u2``, ... for several inputs and ``y1``, ``y2``, ... for several outputs.

Diagram-level :class:`Inport` and :class:`Outport` blocks mark the external inputs and outputs of a
diagram (the ``u`` and ``y`` of its flattened step), used when a diagram is exported or
co-simulated.

Stateless math blocks take ``continuous_time=True`` when they sit between continuous blocks and
must be evaluated at every integrator stage instead of being sampled and held.
"""

from __future__ import annotations

from typing import Callable, Sequence

import casadi as ca
import numpy as np

from toolkit.blocks.base import Block, Context
from toolkit.errors import DiagramError


class _Stateless(Block):
    """A block without states; may be marked ``continuous_time``."""

    def __init__(self, name: str, continuous_time: bool = False):
        super().__init__(name)
        self.continuous_time = bool(continuous_time)


def _width_of(name: str, what: str, *values) -> int:
    """The common width of scalar-or-vector settings (scalars broadcast)."""
    sizes = {np.size(v) for v in values} - {1}
    if len(sizes) > 1:
        raise DiagramError(f"block {name!r}: {what} have different lengths {sorted(sizes)}")
    return sizes.pop() if sizes else 1


def _broadcast(value, width: int) -> np.ndarray:
    vec = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
    return np.full(width, vec[0]) if vec.size == 1 else vec


def _initial(name: str, initial, width: int | None) -> np.ndarray:
    """The initial state: ``initial`` broadcast to ``width`` (default: its own length)."""
    width = width or int(np.size(initial))
    vec = _broadcast(initial, width)
    if vec.size != width:
        raise DiagramError(f"block {name!r}: initial value has {vec.size} components but "
                           f"width={width}; give a scalar or {width} values")
    return vec


def _numbered(prefix: str, count: int) -> list[str]:
    return [f"{prefix}{i + 1}" for i in range(count)]


# ------------------------------------------------------------------------------------ sources
class Constant(Block):
    """Constant output ``y = value`` (tunable parameter ``value``, in ``unit``)."""

    kind = "Constant"

    def __init__(self, name: str, value, *, unit: str = "", labels: Sequence[str] = (),
                 description: str = ""):
        super().__init__(name)
        self.add_param("value", value, unit=unit, description="constant output value")
        width = self.params["value"].width
        self.add_output("y", width, unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        return {"y": ctx.p["value"]}


class Step(Block):
    """Step source: ``y = before`` for ``t < step_time`` [s], ``y = after`` from then on.

    ``before`` and ``after`` are scalars or equally long vectors (in ``unit``); all three are
    tunable parameters.
    """

    kind = "Step"

    def __init__(self, name: str, step_time: float = 0.0, before=0.0, after=1.0, *,
                 unit: str = "", labels: Sequence[str] = (), description: str = ""):
        super().__init__(name)
        width = _width_of(name, "before and after", before, after)
        self.add_param("step_time", step_time, unit="s", description="time of the step")
        self.add_param("before", _broadcast(before, width), unit=unit,
                       description="output before the step")
        self.add_param("after", _broadcast(after, width), unit=unit,
                       description="output from the step on")
        self.add_output("y", width, unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        after = ctx.t >= ctx.p["step_time"]
        return {"y": ca.if_else(after, ctx.p["after"], ctx.p["before"])}


class TimeFunction(_Stateless):
    """Output ``y = fn(t)``: ``fn`` maps the SX time ``t`` [s] to an SX scalar or column.

    ``fn`` may use only ``t`` and numbers (casadi operations: ``ca.sin``, ``ca.if_else``, ...).
    Sampled by default (evaluated at each sample time and held); ``continuous_time=True``
    evaluates it at every integrator stage, e.g. as a disturbance acting on a plant.
    """

    kind = "TimeFunction"

    def __init__(self, name: str, fn: Callable[[ca.SX], ca.SX], *, unit: str = "",
                 labels: Sequence[str] = (), description: str = "",
                 continuous_time: bool = False):
        super().__init__(name, continuous_time)
        if not callable(fn):
            raise DiagramError(f"block {name!r}: fn must be a callable t -> SX expression, "
                               f"got {type(fn).__name__}")
        t = ca.SX.sym("t")
        try:
            expr = ca.SX(fn(t))
        except Exception as exc:  # the user's function may fail in any way; say where
            raise DiagramError(f"block {name!r}: fn(t) failed on a symbolic t: {exc}; use "
                               "casadi operations (ca.sin, ca.if_else, ...), not math/numpy"
                               ) from None
        if min(expr.shape) > 1:
            raise DiagramError(f"block {name!r}: fn(t) must give a scalar or a column, "
                               f"got shape {expr.shape}")
        others = [s.name() for s in ca.symvar(expr) if not ca.is_equal(s, t)]
        if others:
            raise DiagramError(f"block {name!r}: fn(t) uses symbol(s) {', '.join(others)} "
                               "besides t; a TimeFunction may depend on time only")
        # math.sin(t) or float(t) silently give NaN on a symbol: catch the constant NaN it leaves
        if not ca.depends_on(expr, t) and not np.all(np.isfinite(np.array(ca.evalf(expr)))):
            raise DiagramError(f"block {name!r}: fn(t) gives the non-finite constant "
                               f"{np.array(ca.evalf(expr)).ravel()}; use casadi operations "
                               "(ca.sin, ca.if_else, ...) on t, not math or numpy")
        self._fn = fn
        self.add_output("y", expr.numel(), unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        return {"y": ca.vec(ca.SX(self._fn(ctx.t)))}


class Inport(Block):
    """An external input of the diagram: a source whose value comes from the step's ``u``.

    ``default`` is the value a simulation uses when no input is given (in ``unit``). External
    inputs are sampled: held over each sample like any sampled signal.
    """

    kind = "Inport"

    def __init__(self, name: str, width: int = 1, *, default=0.0, unit: str = "",
                 labels: Sequence[str] = (), description: str = ""):
        super().__init__(name)
        self.add_output("y", width, unit=unit, labels=labels, description=description)
        self.default = _broadcast(default, self.outputs["y"].width)
        if self.default.size != self.outputs["y"].width:
            raise DiagramError(f"block {name!r}: default has {self.default.size} values for "
                               f"width {width}")

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        raise DiagramError(f"Inport {self.name!r} takes its value from the diagram's external "
                           "input; it is evaluated by Diagram.flatten(), not on its own")


class Outport(Block):
    """An external output of the diagram: a sink whose input becomes part of the step's ``y``."""

    kind = "Outport"

    def __init__(self, name: str, width: int = 1, *, unit: str = "",
                 labels: Sequence[str] = (), description: str = ""):
        super().__init__(name)
        self.add_input("u", width, unit=unit, labels=labels, description=description)


# --------------------------------------------------------------------------------------- math
class Gain(_Stateless):
    """``y = k u``: a scalar gain on a ``width``-wide signal, or a matrix gain (``k`` is m x n).

    ``k`` is a tunable parameter (a matrix is stored column-major). ``unit`` is the output's unit.
    """

    kind = "Gain"

    def __init__(self, name: str, k, *, width: int | None = None, unit: str = "",
                 input_unit: str = "", labels: Sequence[str] = (), description: str = "",
                 continuous_time: bool = False):
        super().__init__(name, continuous_time)
        k = np.asarray(k, dtype=float)
        if k.ndim == 0 or k.size == 1:
            self._shape = None
            n = m = 1 if width is None else width
            value = k.ravel()
        elif k.ndim == 2:
            m, n = k.shape
            if width is not None and width != n:
                raise DiagramError(f"block {name!r}: matrix gain is {m}x{n}, so its input is "
                                   f"{n} wide, but width={width} was given")
            self._shape = (m, n)
            value = k.ravel(order="F")
        else:
            raise DiagramError(f"block {name!r}: k must be a scalar or a matrix, got shape "
                               f"{k.shape} (write a vector gain as np.diag(v))")
        self.add_input("u", n, unit=input_unit)
        self.add_param("k", value, description="gain (matrix gains column-major)")
        self.add_output("y", m, unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        k = ctx.p["k"]
        if self._shape is None:
            return {"y": k * ctx.u["u"]}
        return {"y": ca.mtimes(ca.reshape(k, *self._shape), ctx.u["u"])}


class _ElementwiseFold(_Stateless):
    """``y = u1 op1 u2 op2 ...`` element-wise, one operator character per input."""

    OPERATORS = ""
    INITIAL = 0.0

    def __init__(self, name: str, ops: str, width: int, input_unit: str, unit: str,
                 labels: Sequence[str], description: str, continuous_time: bool):
        super().__init__(name, continuous_time)
        if not isinstance(ops, str) or not ops or set(ops) - set(self.OPERATORS):
            allowed = " and ".join(repr(c) for c in self.OPERATORS)
            raise DiagramError(f"block {name!r}: {self.ARG} must be a non-empty string of "
                               f"{allowed}, got {ops!r}")
        self.ops = ops
        for port in _numbered("u", len(ops)):
            self.add_input(port, width, unit=input_unit)
        self.add_output("y", width, unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        acc = self.INITIAL * ca.SX.ones(self.outputs["y"].width)
        for op, port in zip(self.ops, self.inputs):
            acc = self.apply(op, acc, ctx.u[port])
        return {"y": acc}


class Sum(_ElementwiseFold):
    """``y = ±u1 ± u2 ± ...`` with one sign character per input (``signs="+-"``: u1 - u2)."""

    kind = "Sum"
    OPERATORS, INITIAL, ARG = "+-", 0.0, "signs"

    def __init__(self, name: str, signs: str = "++", *, width: int = 1, unit: str = "",
                 labels: Sequence[str] = (), description: str = "",
                 continuous_time: bool = False):
        super().__init__(name, signs, width, unit, unit, labels, description, continuous_time)
        self.signs = signs

    @staticmethod
    def apply(op: str, acc: ca.SX, value: ca.SX) -> ca.SX:
        return acc + value if op == "+" else acc - value


class Product(_ElementwiseFold):
    """Element-wise ``y = u1 * u2 / u3 ...``: one operator per input, ``*`` or ``/``.

    The first operator applies to 1 (``ops="/"`` gives ``1/u1``). Division by zero gives inf,
    which a simulation reports as a non-finite state where it reaches one.
    """

    kind = "Product"
    OPERATORS, INITIAL, ARG = "*/", 1.0, "ops"

    def __init__(self, name: str, ops: str = "**", *, width: int = 1, unit: str = "",
                 labels: Sequence[str] = (), description: str = "",
                 continuous_time: bool = False):
        super().__init__(name, ops, width, "", unit, labels, description, continuous_time)

    @staticmethod
    def apply(op: str, acc: ca.SX, value: ca.SX) -> ca.SX:
        return acc * value if op == "*" else acc / value


class Saturation(_Stateless):
    """``y = min(max(u, lower), upper)`` element-wise (limits tunable, in ``unit``)."""

    kind = "Saturation"

    def __init__(self, name: str, lower, upper, *, width: int | None = None, unit: str = "",
                 labels: Sequence[str] = (), description: str = "",
                 continuous_time: bool = False):
        super().__init__(name, continuous_time)
        width = width or _width_of(name, "lower and upper", lower, upper)
        lo, hi = _broadcast(lower, width), _broadcast(upper, width)
        if lo.size != width or hi.size != width:
            raise DiagramError(f"block {name!r}: limits must be scalars or {width} long")
        if np.any(lo > hi):
            raise DiagramError(f"block {name!r}: lower limit {lo} exceeds upper limit {hi}")
        self.add_input("u", width, unit=unit)
        self.add_param("lower", lo, unit=unit, description="lower limit")
        self.add_param("upper", hi, unit=unit, description="upper limit")
        self.add_output("y", width, unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        return {"y": ca.fmin(ca.fmax(ctx.u["u"], ctx.p["lower"]), ctx.p["upper"])}


class Switch(_Stateless):
    """``y = u1`` where ``ctrl >= threshold`` (or ``>`` with ``strict=True``), else ``u2``.

    ``ctrl`` is scalar (switches all components) or as wide as the data inputs (per component).
    """

    kind = "Switch"

    def __init__(self, name: str, threshold: float = 0.0, *, width: int = 1,
                 ctrl_width: int = 1, strict: bool = False, unit: str = "",
                 labels: Sequence[str] = (), description: str = "",
                 continuous_time: bool = False):
        super().__init__(name, continuous_time)
        if ctrl_width not in (1, width):
            raise DiagramError(f"block {name!r}: ctrl_width must be 1 or width={width}, "
                               f"got {ctrl_width}")
        self.strict = bool(strict)
        self.add_input("u1", width, unit=unit, description="passed when ctrl meets threshold")
        self.add_input("ctrl", ctrl_width, description="control signal")
        self.add_input("u2", width, unit=unit, description="passed otherwise")
        self.add_param("threshold", threshold, description="switching threshold of ctrl")
        self.add_output("y", width, unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        ctrl, thr = ctx.u["ctrl"], ctx.p["threshold"]
        first = ctrl > thr if self.strict else ctrl >= thr
        if ctrl.numel() == 1 and self.outputs["y"].width > 1:
            return {"y": ca.if_else(first, ctx.u["u1"], ctx.u["u2"])}
        ys = [ca.if_else(first[i], ctx.u["u1"][i], ctx.u["u2"][i])
              for i in range(self.outputs["y"].width)]
        return {"y": ca.vertcat(*ys)}


# ------------------------------------------------------------------------------------ routing
class Mux(_Stateless):
    """Stack inputs ``u1, u2, ...`` of the given ``widths`` into one output ``y``."""

    kind = "Mux"

    def __init__(self, name: str, widths: Sequence[int] = (1, 1), *,
                 unit: str | Sequence[str] = "", labels: Sequence[str] = (),
                 description: str = "", continuous_time: bool = False):
        super().__init__(name, continuous_time)
        if not widths:
            raise DiagramError(f"block {name!r}: a Mux needs at least one input width")
        for port, w in zip(_numbered("u", len(widths)), widths):
            self.add_input(port, w)
        self.add_output("y", int(sum(widths)), unit=unit, labels=labels,
                        description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        return {"y": ca.vertcat(*(ctx.u[p] for p in self.inputs))}


class Demux(_Stateless):
    """Split input ``u`` into outputs ``y1, y2, ...`` of the given ``widths``."""

    kind = "Demux"

    def __init__(self, name: str, widths: Sequence[int] = (1, 1), *, unit: str = "",
                 continuous_time: bool = False):
        super().__init__(name, continuous_time)
        if not widths:
            raise DiagramError(f"block {name!r}: a Demux needs at least one output width")
        total = 0
        for w in widths:
            if isinstance(w, bool) or not isinstance(w, (int, np.integer)) or w < 1:
                raise DiagramError(f"block {name!r}: widths must be positive integers, "
                                   f"got {list(widths)}")
            total += int(w)
        self.add_input("u", total, unit=unit)
        for port, w in zip(_numbered("y", len(widths)), widths):
            self.add_output(port, w, unit=unit)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        out, start = {}, 0
        for port, decl in self.outputs.items():
            out[port] = ctx.u["u"][start:start + decl.width]
            start += decl.width
        return out


# ---------------------------------------------------------------------------- discrete, continuous
class UnitDelay(Block):
    """``y[k] = u[k-1]``, ``y[0] = initial``: one sample of delay (no direct feedthrough)."""

    kind = "UnitDelay"

    def __init__(self, name: str, initial=0.0, *, width: int | None = None, unit: str = "",
                 labels: Sequence[str] = (), description: str = ""):
        super().__init__(name)
        initial = _initial(name, initial, width)
        width = initial.size
        self.add_input("u", width, unit=unit)
        self.add_discrete_state("x", initial, unit=unit, labels=labels,
                                description="the held previous input")
        self.add_output("y", width, unit=unit, labels=labels, description=description,
                        depends_on=[])

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        return {"y": ctx.xd["x"]}

    def update(self, ctx: Context) -> dict[str, ca.SX]:
        return {"x": ctx.u["u"]}


class RateTransition(_Stateless):
    """``y = u`` across two sample rates of a multi-rate diagram (``Diagram.set_sample_time``).

    It runs at the slower of the rates it joins, so a slow block reading a fast one through it
    sees the fast value at the slow block's own sample instant, and a fast block reading a
    slow one sees the slow value held between the slow instants (zero-order hold). A
    connection between blocks of two different sample rates must pass through one of these
    (``docs/solvers.md``).
    """

    kind = "RateTransition"

    def __init__(self, name: str, width: int = 1, *, unit: str = "", labels: Sequence[str] = (),
                 description: str = ""):
        super().__init__(name)
        self.add_input("u", width, unit=unit)
        self.add_output("y", width, unit=unit, labels=labels, description=description)

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        return {"y": ctx.u["u"]}


class Integrator(Block):
    """Continuous integrator ``dx/dt = u``, ``y = x``, ``x(0) = initial`` (in ``unit``).

    ``unit`` is the unit of ``x`` and ``y``; the input is in ``unit`` per second.
    """

    kind = "Integrator"

    def __init__(self, name: str, initial=0.0, *, width: int | None = None, unit: str = "",
                 input_unit: str = "", labels: Sequence[str] = (), description: str = ""):
        super().__init__(name)
        initial = _initial(name, initial, width)
        width = initial.size
        self.add_input("u", width, unit=input_unit or (f"{unit}/s" if unit else ""))
        self.add_continuous_state("x", initial, unit=unit, labels=labels,
                                  description="integral of the input")
        self.add_output("y", width, unit=unit, labels=labels, description=description,
                        depends_on=[])

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        return {"y": ctx.xc["x"]}

    def derivative(self, ctx: Context) -> dict[str, ca.SX]:
        return {"x": ctx.u["u"]}


__all__ = ["Constant", "Step", "TimeFunction", "Inport", "Outport", "Gain", "Sum", "Product",
           "Saturation", "Switch", "Mux", "Demux", "UnitDelay", "RateTransition", "Integrator"]
