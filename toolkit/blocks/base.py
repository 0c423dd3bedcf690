"""The Block contract: named, sized ports, parameters, states, and symbolic behaviour.

A block declares its interface in ``__init__`` and implements up to three symbolic methods, all
on CasADi SX so a whole diagram compiles to one Function:

* ``output(ctx)``     -> ``{output_port: SX}``    outputs at the sample time ``t_k``;
* ``update(ctx)``     -> ``{discrete_state: SX}`` discrete state at ``t_k+1`` (sampled blocks);
* ``derivative(ctx)`` -> ``{continuous_state: SX}`` time derivatives (continuous blocks).

``ctx`` (a :class:`Context`) gives ``ctx.t``, ``ctx.dt`` (the diagram's sample time),
``ctx.u[port]``, ``ctx.xd[state]``, ``ctx.xc[state]`` and ``ctx.p[param]`` as SX column vectors.

Feedthrough: ``add_output(..., depends_on=[...])`` lists the inputs an output depends on
*directly* (at the same instant). ``None`` means all inputs. The diagram uses it to detect
algebraic loops per port, and verifies it against the symbolic expressions.

Timing: a block with continuous states is *continuous*; its states are integrated by the
diagram's fixed-step integrator and its inputs driven by sampled blocks are held (zero-order hold)
over the sample. Every other block is *sampled*: evaluated once per sample, in dependency order;
``update`` runs after every block's ``output`` of that sample (so: forward pass -> control ->
weight update). A stateless block may opt into continuous time (``continuous_time = True``): it is
then re-evaluated at every integrator stage, so math between two continuous blocks is exact.

Kinds (bdsim's grouping, see :attr:`Block.category`): *source* (no inputs), *sink* (no outputs),
*function* (stateless), *sampled* (discrete states), *continuous* (continuous states).

Testing a block alone: :meth:`Block.evaluate_output`, :meth:`Block.evaluate_update` and
:meth:`Block.evaluate_derivative` evaluate it numerically at given inputs, states and parameters,
with the same checks a diagram applies (:meth:`Block.symbolic`).

Code shape: by default a block's SX expressions are substituted into the diagram's one step
(every scalar operation becomes a line of C, which is fastest for small blocks). A sampled block
whose work is linear algebra on wide vectors may instead return ``True`` from
:meth:`Block.called`: the diagram then evaluates its ``output``/``update`` once on MX symbols
(:meth:`Block.function`; ``ca.mtimes`` on MX becomes a loop in C) and puts that Function into
an MX step (its graph expanded there; a block overriding ``function`` with an SX or external
Function is called), so the generated C grows with the block's structure, not with its size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from toolkit.errors import DiagramError
from toolkit.layout import per_component_units
from toolkit.names import check_name, check_variable_name, component_labels, did_you_mean


@dataclass(frozen=True)
class Port:
    """An input or output port: ``width`` scalars, with per-component labels and units."""

    name: str
    width: int
    unit: str | tuple[str, ...] = ""
    description: str = ""
    labels: tuple[str, ...] = ()
    depends_on: tuple[str, ...] | None = None  # outputs only: direct feedthrough inputs

    def units(self) -> tuple[str, ...]:
        """One unit per component."""
        return per_component_units(self.unit, self.width)

    def components(self) -> tuple[str, ...]:
        """One label per component (``""`` for a scalar, ``"0".."n-1"`` when none given)."""
        return component_labels(self.labels, self.width)


@dataclass(frozen=True)
class StateDecl:
    """A discrete or continuous state vector with its initial value.

    ``unit`` is one unit for every component or one unit per component.
    """

    name: str
    initial: np.ndarray
    unit: str | tuple[str, ...] = ""
    description: str = ""
    labels: tuple[str, ...] = ()

    @property
    def width(self) -> int:
        return int(self.initial.size)

    def units(self) -> tuple[str, ...]:
        """One unit per component."""
        return per_component_units(self.unit, self.width)

    def components(self) -> tuple[str, ...]:
        """One label per component (``""`` for a scalar, ``"0".."n-1"`` when none given)."""
        return component_labels(self.labels, self.width)


@dataclass(frozen=True)
class ParamDecl:
    """A block parameter: a runtime-tunable numeric vector (an input of the compiled step)."""

    name: str
    value: np.ndarray
    unit: str | tuple[str, ...] = ""  # one unit for all components, or one per component
    description: str = ""

    @property
    def width(self) -> int:
        return int(self.value.size)

    def units(self) -> tuple[str, ...]:
        """One unit per component."""
        return per_component_units(self.unit, self.width)

    def components(self) -> tuple[str, ...]:
        """``""`` for a scalar, ``"0".."n-1"`` for a vector."""
        return component_labels((), self.width)


@dataclass
class Context:
    """Symbolic values a block sees during one evaluation.

    ``shared`` is a scratch dict of this evaluation: ``output`` and ``update`` run on the same
    Context, so a called block may keep work both need there (an MX graph is not deduplicated).
    """

    t: ca.SX
    dt: float
    u: Mapping[str, ca.SX] = field(default_factory=dict)
    xd: Mapping[str, ca.SX] = field(default_factory=dict)
    xc: Mapping[str, ca.SX] = field(default_factory=dict)
    p: Mapping[str, ca.SX] = field(default_factory=dict)
    shared: dict = field(default_factory=dict)


class Block:
    """Base class of every block. Subclasses declare ports/states/parameters in ``__init__``."""

    #: Short kind name shown in connection tables and diagram pictures.
    kind = "block"
    #: A stateless block with ``continuous_time = True`` is evaluated at every integrator stage
    #: (like the continuous blocks it connects) instead of once per sample and held.
    continuous_time = False

    def __init__(self, name: str):
        check_name(name, "block")
        self.name = name
        self.inputs: dict[str, Port] = {}
        self.outputs: dict[str, Port] = {}
        self.discrete_states: dict[str, StateDecl] = {}
        self.continuous_states: dict[str, StateDecl] = {}
        self.params: dict[str, ParamDecl] = {}

    # ---------------------------------------------------------------------------- declaration
    def _check_new(self, name: str, what: str) -> None:
        # a parameter may carry a model's hierarchical name (plant.motor.R)
        check = check_variable_name if what == "parameter" else check_name
        check(name, f"{what} of block {self.name!r}")
        taken = (self.inputs, self.outputs, self.discrete_states, self.continuous_states,
                 self.params)
        if any(name in d for d in taken):
            raise DiagramError(f"block {self.name!r}: name {name!r} is already used")

    def add_input(self, name: str, width: int = 1, *, unit: str | Sequence[str] = "",
                  description: str = "", labels: Sequence[str] = ()) -> None:
        """Declare an input port of ``width`` scalars."""
        self._check_new(name, "input")
        width = self._check_width(name, width, unit, labels)
        self.inputs[name] = Port(name, width, _unit(unit), description, tuple(labels))

    def add_output(self, name: str, width: int = 1, *, unit: str | Sequence[str] = "",
                   description: str = "", labels: Sequence[str] = (),
                   depends_on: Sequence[str] | None = None) -> None:
        """Declare an output port; ``depends_on`` lists its direct-feedthrough inputs."""
        self._check_new(name, "output")
        width = self._check_width(name, width, unit, labels)
        if isinstance(depends_on, str):
            raise DiagramError(
                f"block {self.name!r}: output {name!r}: depends_on must be a list of input names, "
                f"got the string {depends_on!r} (write depends_on=[{depends_on!r}])")
        if depends_on is not None:
            for d in depends_on:
                if d not in self.inputs:
                    raise DiagramError(
                        f"block {self.name!r}: output {name!r} depends on unknown input {d!r}; "
                        "declare inputs before outputs")
        deps = None if depends_on is None else tuple(depends_on)
        self.outputs[name] = Port(name, width, _unit(unit), description, tuple(labels), deps)

    def add_discrete_state(self, name: str, initial, *, unit: str | Sequence[str] = "",
                           description: str = "", labels: Sequence[str] = ()) -> None:
        """Declare a discrete state vector updated once per sample by :meth:`update`."""
        self._check_new(name, "discrete state")
        initial = self._check_values(name, initial, "initial value")
        self._check_width(name, initial.size, unit, labels)
        self.discrete_states[name] = StateDecl(name, initial, _unit(unit), description,
                                               tuple(labels))

    def add_continuous_state(self, name: str, initial, *, unit: str | Sequence[str] = "",
                             description: str = "", labels: Sequence[str] = ()) -> None:
        """Declare a continuous state vector integrated using :meth:`derivative`."""
        self._check_new(name, "continuous state")
        initial = self._check_values(name, initial, "initial value")
        self._check_width(name, initial.size, unit, labels)
        self.continuous_states[name] = StateDecl(name, initial, _unit(unit), description,
                                                 tuple(labels))

    def add_param(self, name: str, value, *, unit: str | Sequence[str] = "",
                  description: str = "") -> None:
        """Declare a tunable parameter (changing it needs no recompilation).

        ``unit`` is one unit for every component or a sequence with one unit per component.
        """
        self._check_new(name, "parameter")
        value = self._check_values(name, value, "value")
        if not isinstance(unit, str):
            unit = tuple(unit)
            if len(unit) != value.size:
                raise DiagramError(f"block {self.name!r}: parameter {name!r} has {value.size} "
                                   f"components but {len(unit)} units")
        self.params[name] = ParamDecl(name, value, unit, description)

    def _check_width(self, name: str, width, unit, labels) -> int:
        if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or width < 1:
            raise DiagramError(
                f"block {self.name!r}: {name!r} must have a positive integer width, got {width!r}")
        width = int(width)
        if labels and len(labels) != width:
            raise DiagramError(
                f"block {self.name!r}: {name!r} has {len(labels)} labels for width {width}; "
                "give one label per component")
        if not isinstance(unit, str) and len(unit) != width:
            raise DiagramError(
                f"block {self.name!r}: {name!r} has {len(unit)} units for width {width}; "
                "give one unit, or one per component")
        return width

    def _check_values(self, name: str, value, what: str) -> np.ndarray:
        try:
            vec = _vec(value)
        except (TypeError, ValueError):
            raise DiagramError(
                f"block {self.name!r}: {what} of {name!r} must be numeric, got {value!r}") from None
        if vec.size == 0:
            raise DiagramError(f"block {self.name!r}: {what} of {name!r} is empty")
        if not np.all(np.isfinite(vec)):
            raise DiagramError(f"block {self.name!r}: {what} of {name!r} is not finite: {vec}")
        return vec

    # ------------------------------------------------------------------------------ behaviour
    @property
    def is_continuous(self) -> bool:
        """True when the block has continuous states."""
        return bool(self.continuous_states)

    @property
    def is_continuous_time(self) -> bool:
        """True when the block is evaluated at integrator stages (continuous, or opted in)."""
        return self.is_continuous or bool(self.continuous_time)

    @property
    def category(self) -> str:
        """``"continuous"``, ``"sampled"``, ``"source"``, ``"sink"`` or ``"function"``."""
        if self.continuous_states:
            return "continuous"
        if self.discrete_states:
            return "sampled"
        if not self.inputs:
            return "source"
        if not self.outputs:
            return "sink"
        return "function"

    def feedthrough(self, output: str) -> tuple[str, ...]:
        """The inputs ``output`` depends on directly."""
        deps = self.outputs[output].depends_on
        return tuple(self.inputs) if deps is None else deps

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        """Symbolic outputs at ``ctx.t``. Blocks without outputs need not override this."""
        if self.outputs:
            raise NotImplementedError(f"{type(self).__name__} declares outputs but no output()")
        return {}

    def update(self, ctx: Context) -> dict[str, ca.SX]:
        """Next value of every discrete state (default: hold)."""
        return {n: ctx.xd[n] for n in self.discrete_states}

    def derivative(self, ctx: Context) -> dict[str, ca.SX]:
        """Time derivative of every continuous state."""
        if self.continuous_states:
            raise NotImplementedError(
                f"{type(self).__name__} declares continuous states but no derivative()")
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    # ---------------------------------------------------------------------------- code shape
    def called(self) -> bool:
        """True: the diagram evaluates this block through :meth:`function` (MX: loops in C)
        instead of substituting its SX expressions into the step. Default False."""
        return False

    def function(self, dt: float, name: str) -> ca.Function:
        """The block's behaviour as one Function called ``name``, built on MX symbols.

        Inputs ``t``, then the block's inputs, discrete states and parameters by name; outputs
        the block's outputs, then the next value of every discrete state (same names as the
        states). ``output``/``update`` see MX in ``ctx`` (a block that overrides
        :meth:`called` writes them for both SX and MX). Checks, as :meth:`symbolic` does, that
        every value has its declared width, that no symbol is foreign and that no output depends
        on an input its ``depends_on`` leaves out; only sampled blocks may be called (a block
        with continuous states or ``continuous_time`` is integrated, hence always inlined).
        ``dt`` is the sample time [s].
        """
        if self.is_continuous_time:
            raise DiagramError(f"block {self.name!r}: a continuous-time block cannot be called "
                               "as a Function (it is re-evaluated at every integrator stage); "
                               "make called() return False")
        sym = lambda kind, decls: {  # noqa: E731
            n: ca.MX.sym(f"{self.name}.{kind}.{n}", d.width) for n, d in decls.items()}
        t = ca.MX.sym(f"{self.name}.t")
        u, xd, p = sym("u", self.inputs), sym("xd", self.discrete_states), sym("p", self.params)
        ctx = Context(t=t, dt=float(dt), u=dict(u), xd=dict(xd), p=dict(p))
        outputs = _collect_mx(self, "output()", "output", self.output(ctx),
                              {n: q.width for n, q in self.outputs.items()})
        updates = _collect_mx(self, "update()", "discrete state", self.update(ctx),
                              {n: s.width for n, s in self.discrete_states.items()})
        for out, expr in outputs.items():
            declared = self.feedthrough(out)
            hidden = [i for i, s in u.items() if i not in declared and ca.depends_on(expr, s)]
            if hidden:
                raise DiagramError(
                    f"block {self.name!r}: output {out!r} depends directly on input(s) "
                    f"{', '.join(hidden)} but declares depends_on={list(declared)}")
        symbols = {"t": t, **u, **xd, **p}
        try:
            # next states carry their state's name, which is also an input name
            return ca.Function(name, list(symbols.values()),
                               [*outputs.values(), *updates.values()],
                               list(symbols), [*outputs, *updates],
                               {"allow_duplicate_io_names": True})
        except RuntimeError as exc:
            raise DiagramError(f"block {self.name!r}: its output()/update() on MX do not form "
                               f"a Function (a symbol that is not an input, state, parameter or "
                               f"ctx.t?): {str(exc).splitlines()[-1]}") from None

    # -------------------------------------------------------------------- checked evaluation
    def symbolic(self, dt: float) -> "BlockExpressions":
        """Evaluate the block once on fresh symbols and check what it returns.

        Checks (each a :class:`DiagramError` naming the block and port or state): every declared
        output/state gets exactly one value of the declared width; no expression uses a symbol
        that is not an input, state, parameter or ``t`` of the block; no output depends on an
        input its ``depends_on`` leaves out. ``dt`` is the sample time [s] the block sees.
        """
        return BlockExpressions.build(self, float(dt))

    def evaluate_output(self, *, t: float = 0.0, u=None, xd=None, xc=None, p=None,
                        dt: float = 1e-3) -> dict[str, np.ndarray]:
        """Numeric outputs at time ``t`` [s]; unspecified inputs are 0, states their initial
        values, parameters their declared values. ``dt`` is the sample time [s]."""
        return self.symbolic(dt).evaluate("output", t, u, xd, xc, p)

    def evaluate_update(self, *, t: float = 0.0, u=None, xd=None, xc=None, p=None,
                        dt: float = 1e-3) -> dict[str, np.ndarray]:
        """Numeric next discrete states (same defaults as :meth:`evaluate_output`)."""
        return self.symbolic(dt).evaluate("update", t, u, xd, xc, p)

    def evaluate_derivative(self, *, t: float = 0.0, u=None, xd=None, xc=None, p=None,
                            dt: float = 1e-3) -> dict[str, np.ndarray]:
        """Numeric time derivatives of the continuous states [state unit / s]."""
        return self.symbolic(dt).evaluate("derivative", t, u, xd, xc, p)


@dataclass
class BlockExpressions:
    """A block's behaviour as SX expressions of its own local symbols (see :meth:`Block.symbolic`).

    ``instantiate`` substitutes diagram-level values for the local symbols; what is not given is
    left out of the substitution, which is legal only for symbols the expressions do not use.
    """

    block: Block
    t: ca.SX
    u: dict[str, ca.SX]
    xd: dict[str, ca.SX]
    xc: dict[str, ca.SX]
    p: dict[str, ca.SX]
    outputs: dict[str, ca.SX]
    updates: dict[str, ca.SX]
    derivatives: dict[str, ca.SX]
    #: the Functions :meth:`instantiate` evaluates, by expressions and symbols substituted
    _substitutions: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def build(cls, block: Block, dt: float) -> "BlockExpressions":
        b = block.name
        sym = lambda kind, decls: {  # noqa: E731
            n: ca.SX.sym(f"{b}.{kind}.{n}", d.width) for n, d in decls.items()}
        t = ca.SX.sym(f"{b}.t")
        u, xd = sym("u", block.inputs), sym("xd", block.discrete_states)
        xc, p = sym("xc", block.continuous_states), sym("p", block.params)
        ctx = Context(t=t, dt=dt, u=dict(u), xd=dict(xd), xc=dict(xc), p=dict(p))
        widths = lambda decls: {n: d.width for n, d in decls.items()}  # noqa: E731
        outputs = _collect(block, "output()", "output", block.output(ctx), widths(block.outputs))
        updates = _collect(block, "update()", "discrete state", block.update(ctx),
                           widths(block.discrete_states))
        derivatives = _collect(block, "derivative()", "continuous state",
                               block.derivative(ctx), widths(block.continuous_states))
        self = cls(block, t, u, xd, xc, p, outputs, updates, derivatives)
        self._check_symbols()
        self._check_feedthrough()
        return self

    def local_symbols(self) -> list[ca.SX]:
        """Every local symbol: ``t``, inputs, discrete states, continuous states, parameters."""
        return [self.t, *self.u.values(), *self.xd.values(), *self.xc.values(),
                *self.p.values()]

    def _check_symbols(self) -> None:
        for what, exprs in (("output()", self.outputs), ("update()", self.updates),
                            ("derivative()", self.derivatives)):
            if not exprs:
                continue
            f = ca.Function("check", self.local_symbols(), list(exprs.values()),
                            {"allow_free": True})
            if f.has_free():
                names = ", ".join(sorted({s.name() for s in f.free_sx()}))
                raise DiagramError(
                    f"block {self.block.name!r}: {what} uses symbol(s) {names} that are not its "
                    "inputs, states, parameters or ctx.t; declare them with add_param/"
                    "add_discrete_state/add_input instead of creating SX symbols in the block")

    def _check_feedthrough(self) -> None:
        for out, expr in self.outputs.items():
            declared = self.block.feedthrough(out)
            hidden = [i for i, s in self.u.items() if i not in declared and ca.depends_on(expr, s)]
            if hidden:
                raise DiagramError(
                    f"block {self.block.name!r}: output {out!r} depends directly on input(s) "
                    f"{', '.join(hidden)} but declares depends_on={list(declared)}; add them to "
                    "depends_on, or remove the direct dependence from output()")

    def instantiate(self, exprs: Sequence[ca.SX], *, t=None, u: Mapping[str, ca.SX] = {},
                    xd: Mapping[str, ca.SX] = {}, xc: Mapping[str, ca.SX] = {},
                    p: Mapping[str, ca.SX] = {}) -> list[ca.SX]:
        """``exprs`` with the given values substituted for the local symbols.

        What ``ca.substitute`` does (evaluate a Function of the symbols on the values), keeping
        the Function: a diagram instantiates a block at every integrator stage.
        """
        syms, vals, names = [], [], [t is not None]
        if t is not None:
            syms.append(self.t)
            vals.append(_sx(t))
        for local, given in ((self.u, u), (self.xd, xd), (self.xc, xc), (self.p, p)):
            names.append(tuple(given))
            for n, v in given.items():
                syms.append(local[n])
                vals.append(_sx(v))
        if not exprs:
            return []
        if not syms:
            return list(exprs)
        key = (tuple(map(id, exprs)), tuple(names))
        if key not in self._substitutions:
            # the entry keeps the expressions alive, so no other object takes their ids
            self._substitutions[key] = (tuple(exprs), ca.Function(
                "substitute", syms, list(exprs), {"allow_free": True}))
        return list(self._substitutions[key][1].call(vals, True))

    def evaluate(self, what: str, t, u, xd, xc, p) -> dict[str, np.ndarray]:
        """Numeric values of ``what`` (``output``, ``update``, ``derivative``) at given values."""
        blk = self.block
        exprs = {"output": self.outputs, "update": self.updates,
                 "derivative": self.derivatives}[what]
        values = [np.array([float(t)])]
        for local, given, decls, kind in (
                (self.u, u, blk.inputs, "input"),
                (self.xd, xd, blk.discrete_states, "discrete state"),
                (self.xc, xc, blk.continuous_states, "continuous state"),
                (self.p, p, blk.params, "parameter")):
            given = dict(given or {})
            for n in given:
                if n not in local:
                    raise DiagramError(f"block {blk.name!r} has no {kind} {n!r}"
                                       + did_you_mean(n, local))
            for n, d in decls.items():
                default = (np.zeros(d.width) if kind == "input" else
                           d.value if kind == "parameter" else d.initial)
                v = np.atleast_1d(np.asarray(given.get(n, default), dtype=float)).ravel()
                if v.size != d.width:
                    raise DiagramError(f"block {blk.name!r}: {kind} {n!r} is {d.width} wide, "
                                       f"got {v.size} values")
                values.append(v)
        if not exprs:
            return {}
        # a fixed name: a block name such as "gain_" would make an illegal CasADi name
        f = ca.Function(f"block_{what}", self.local_symbols(), list(exprs.values()))
        res = f(*values)
        res = [res] if len(exprs) == 1 else res
        return {n: np.asarray(r, dtype=float).ravel() for n, r in zip(exprs, res)}


def _collect(block: Block, method: str, kind: str, returned, widths: Mapping[str, int],
             ) -> dict[str, ca.SX]:
    """Check the dict a block method returned: exactly the declared names and widths."""
    if not isinstance(returned, Mapping):
        raise DiagramError(f"block {block.name!r}: {method} must return a dict "
                           f"{{{kind} name: value}}, got {type(returned).__name__}")
    missing = [n for n in widths if n not in returned]
    extra = [n for n in returned if n not in widths]
    if missing:
        raise DiagramError(f"block {block.name!r}: {method} returned no value for {kind}(s) "
                           f"{', '.join(missing)}")
    if extra:
        raise DiagramError(
            f"block {block.name!r}: {method} returned undeclared {kind}(s) "
            f"{', '.join(map(str, extra))}" + did_you_mean(str(extra[0]), widths))
    out = {}
    for n, width in widths.items():
        try:
            v = _as_sx(returned[n])
        except (NotImplementedError, TypeError, ValueError, RuntimeError):
            raise DiagramError(
                f"block {block.name!r}: {method} value of {kind} {n!r} is not an SX expression "
                f"or a number: {type(returned[n]).__name__}") from None
        if v.numel() != width or min(v.shape) > 1:
            raise DiagramError(f"block {block.name!r}: {method} gives {kind} {n!r} shape "
                               f"{v.shape}, declared width {width}")
        out[n] = ca.reshape(ca.densify(v), width, 1)
    return out


def _collect_mx(block: Block, method: str, kind: str, returned, widths: Mapping[str, int],
                ) -> dict[str, ca.MX]:
    """:func:`_collect` for a called block: MX column vectors of the declared widths."""
    if not isinstance(returned, Mapping) or set(returned) != set(widths):
        got = sorted(returned) if isinstance(returned, Mapping) else type(returned).__name__
        raise DiagramError(f"block {block.name!r}: {method} on MX must return exactly the "
                           f"{kind}s {sorted(widths)}, got {got}")
    out = {}
    for n, width in widths.items():
        v = returned[n]
        try:
            v = v if isinstance(v, ca.MX) else ca.MX(ca.DM(np.asarray(v, dtype=float)))
        except (NotImplementedError, TypeError, ValueError, RuntimeError):
            raise DiagramError(f"block {block.name!r}: {method} value of {kind} {n!r} on MX is "
                               f"not an MX expression or a number: {type(v).__name__}") from None
        if v.numel() != width or min(v.shape) > 1:
            raise DiagramError(f"block {block.name!r}: {method} gives {kind} {n!r} shape "
                               f"{v.shape}, declared width {width}")
        out[n] = ca.reshape(ca.densify(v), width, 1)
    return out


def _as_sx(value) -> ca.SX:
    """An SX from an SX, a number, a numpy array, a DM, or a list of these (stacked)."""
    if isinstance(value, ca.SX):
        return value
    if isinstance(value, ca.MX):
        raise TypeError("MX is not supported: blocks are built from SX")
    if isinstance(value, (list, tuple)):
        return ca.vertcat(*[_as_sx(v) for v in value])
    if isinstance(value, ca.DM):
        return ca.SX(value)
    return ca.SX(ca.DM(np.asarray(value, dtype=float)))


def _sx(value) -> ca.SX:
    """``value`` as SX (an SX as it is: converting one again costs more than the substitution
    it goes into)."""
    return value if isinstance(value, ca.SX) else ca.SX(value)


def _vec(value) -> np.ndarray:
    return np.atleast_1d(np.asarray(value, dtype=float)).ravel()


def _unit(unit) -> str | tuple[str, ...]:
    return unit if isinstance(unit, str) else tuple(unit)
