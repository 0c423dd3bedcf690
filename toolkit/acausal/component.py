"""Acausal components: connectors with potential and flow variables, equations, sub-components.

A connector type lists its variables::

    class Pin(Connector):
        '''Electrical pin.'''
        v = Potential("V", description="electric potential")
        i = Flow("A", description="current into the component")

A component declares parameters, variables and connectors as class attributes and gives its
equations (``==`` or a residual expression, with ``der()`` of any variable or expression)::

    class OnePort(Component):
        p, n = Pin(), Pin()
        v = Variable("V", description="voltage drop p.v - n.v")
        i = Variable("A", description="current from p to n")

        def equations(self):
            return [self.v == self.p.v - self.n.v, self.p.i + self.n.i, self.i == self.p.i]

    class Capacitor(OnePort):
        C = Parameter(1.0, "F", min=0.0, description="capacitance")

        def equations(self):
            return super().equations() + [self.i == self.C * der(self.v)]

Inside a component every declared name is a CasADi SX symbol (``self.v``, ``self.p.i``);
causal signals (:class:`RealInput`, :class:`RealOutput`) are symbols too. Instances take
modifiers: ``Capacitor(C=1e-3, v=2.0)`` sets a parameter value and a variable's start value
(fixed: an initial condition), ``Capacitor(v=guess(2.0))`` only an iteration guess, and a
parameter given a symbolic expression of the parent's parameters is bound to it (Modelica's
``Resistor r(R=2*R0)``). Sub-components are attributes (``self.r = Resistor(R=2)``) or
:meth:`Component.add`; :meth:`Component.connect` joins connectors. A connected set of physical
connectors gives Modelica's connection equations: potentials equal, flows sum to zero (a flow
counts positive into a sub-component's connector, negative into the component's own); a
sub-component's connector connected nowhere gets zero flow.

Events, as Modelica's ``when``: a component returns :class:`When` records from
:meth:`Component.events` (beside :meth:`Component.equations`), or adds them with
:meth:`Component.when`; a :func:`Discrete` declaration is a variable that only a ``reinit``
changes (Modelica's ``discrete Real``)::

    class Ball(Component):
        h = Variable("m", start=1.0, fixed=True)
        v = Variable("m/s")

        def equations(self):
            return [der(self.h) == self.v, der(self.v) == -9.81]

        def events(self):
            return [When(self.h, direction="falling", reinit={self.v: -0.7 * self.v},
                         name="bounce")]

A relation (``a < b``) inside an ``if_else`` of an equation is locked between events and its
switching instant is an event (see :mod:`toolkit.acausal.compile`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca

from toolkit.errors import ModelError
from toolkit.names import check_name, did_you_mean

#: Modelica's StateSelect, in increasing preference of the variable being a state.
STATE_SELECT = ("never", "avoid", "default", "prefer", "always")


@dataclass(frozen=True)
class Start:
    """A start value; ``fixed`` makes it an initial condition, else it is a guess."""

    value: float
    fixed: bool = True


def guess(value: float) -> Start:
    """A start value that is only a guess for the initial-value and Newton solvers."""
    return Start(float(value), fixed=False)


def fixed(value: float) -> Start:
    """A start value that is an initial condition (the default for a number given as modifier)."""
    return Start(float(value), fixed=True)


@dataclass(frozen=True)
class Variable:
    """Declaration of a continuous variable of a component.

    ``start`` is the initial value (an initial condition when ``fixed``, else a guess);
    ``nominal`` its magnitude for solver scaling; ``state_select`` Modelica's hint
    (``never``, ``avoid``, ``default``, ``prefer``, ``always``) for the choice of states.
    """

    unit: str = ""
    start: float = 0.0
    fixed: bool = False
    nominal: float = 1.0
    min: float = -math.inf
    max: float = math.inf
    description: str = ""
    state_select: str = "default"

    def __post_init__(self):
        if self.state_select not in STATE_SELECT:
            raise ModelError(f"state_select must be one of {', '.join(STATE_SELECT)}, "
                             f"got {self.state_select!r}")
        if not (isinstance(self.nominal, (int, float)) and self.nominal > 0):
            raise ModelError(f"nominal must be a positive number, got {self.nominal!r}")


@dataclass(frozen=True)
class Discrete:
    """Declaration of a discrete variable: constant between events, changed only by a
    :class:`When`'s ``reinit`` (Modelica's ``discrete Real``; a relay's state). ``start`` is
    its value at the start of a run."""

    unit: str = ""
    start: float = 0.0
    min: float = -math.inf
    max: float = math.inf
    description: str = ""


@dataclass(frozen=True)
class When:
    """A state event of a component, as Modelica's ``when``: where ``indicator`` (an
    expression of the component's symbols) crosses zero in ``direction`` (``"falling"``,
    ``"rising"`` or ``"both"``), each variable in ``reinit`` takes the value of its
    expression evaluated just before the instant (Modelica's ``pre()``), and ``terminate``
    ends the run. ``name`` (default ``event1``, ``event2``, ... in the order of
    :meth:`Component.events`) is prefixed with the component's path: ``ball.bounce``."""

    indicator: Any
    direction: str = "falling"
    reinit: Any = None
    terminate: bool = False
    name: str | None = None


@dataclass(frozen=True)
class Parameter:
    """Declaration of a parameter: default ``value`` in ``unit``, bounds, description."""

    value: float
    unit: str = ""
    min: float = -math.inf
    max: float = math.inf
    description: str = ""


@dataclass(frozen=True)
class Quantity:
    """A variable of a connector type: ``kind`` is ``potential``, ``flow`` or ``signal``."""

    kind: str
    unit: str = ""
    description: str = ""
    start: float = 0.0
    nominal: float = 1.0


def Potential(unit: str = "", *, description: str = "", start: float = 0.0,
              nominal: float = 1.0) -> Quantity:
    """A potential (across) variable of a connector: equal at every connected connector."""
    return Quantity("potential", unit, description, start, nominal)


def Flow(unit: str = "", *, description: str = "", start: float = 0.0,
         nominal: float = 1.0) -> Quantity:
    """A flow (through) variable of a connector, positive into the component; sums to zero."""
    return Quantity("flow", unit, description, start, nominal)


# ------------------------------------------------------------------------------- the registry
@dataclass
class VarInfo:
    """What the flattener knows of one symbol: its owner, local name and attributes."""

    sym: ca.SX
    owner: Any                     # the Component (or ConnectorInstance) that declared it
    local: str                     # name within its owner (``v``, ``p.i``)
    kind: str                      # variable | potential | flow | input | output | parameter
    unit: str = ""
    description: str = ""
    start: float = 0.0
    fixed: bool = False
    nominal: float = 1.0
    min: float = -math.inf
    max: float = math.inf
    state_select: str = "default"
    value: Any = None              # parameters: a number or a bound expression
    connector: Any = None          # for signal connectors: the ConnectorInstance-like record
    der: ca.SX | None = None       # the symbol of der(sym), created on first use


#: Every symbol a component declared, by CasADi's element hash. Entries keep their symbol
#: alive, so a hash is never reused for another symbol while it is registered.
_REGISTRY: dict[int, VarInfo] = {}
TIME = ca.SX.sym("time")


def info_of(sym) -> VarInfo | None:
    """The registry entry of a declared scalar symbol, or None."""
    if isinstance(sym, ca.SX):
        try:
            return _REGISTRY.get(sym.element_hash())
        except RuntimeError:      # not a scalar
            return None
    return None


def _register(info: VarInfo) -> ca.SX:
    _REGISTRY[info.sym.element_hash()] = info
    return info.sym


def _as_sx(expr, where: str) -> ca.SX:
    if isinstance(expr, ca.MX):
        raise ModelError(f"{where} is a casadi MX expression; components are written with the SX "
                         "symbols of their declarations")
    if isinstance(expr, ca.SX):
        return expr
    try:
        return ca.SX(expr)
    except (NotImplementedError, TypeError, RuntimeError, ValueError):
        raise ModelError(f"{where} must be a number or a casadi SX expression, got "
                         f"{type(expr).__name__} {expr!r:.60}") from None


def der(expr) -> ca.SX:
    """The time derivative of a variable or of an expression of variables (chain rule).

    Parameters have zero derivative, :data:`time` has derivative one; an input signal has none
    the model could know, so differentiating one is refused.
    """
    e = _as_sx(expr, "der()'s argument")
    if e.numel() != 1:
        return ca.vertcat(*(der(e[k]) for k in range(e.numel())))
    info = info_of(e)
    if info is not None:
        return _der_symbol(info)
    syms = ca.symvar(e)
    if not syms:
        return ca.SX(0)
    ders = []
    for s in syms:
        if ca.is_equal(s, TIME):
            ders.append(ca.SX(1))
            continue
        i = info_of(s)
        if i is None:
            raise ModelError(f"der({str(e):.60}): the symbol {s.name()!r} is not a declared "
                             "variable, parameter or connector of a component")
        ders.append(_der_symbol(i))
    return ca.jtimes(e, ca.vertcat(*syms), ca.vertcat(*ders))


def _der_symbol(info: VarInfo) -> ca.SX:
    if info.kind in ("parameter", "discrete"):  # a discrete variable is constant between events
        return ca.SX(0)
    if info.kind == "input":
        raise ModelError(f"der({info.local}): {info.local} is an input signal, whose derivative "
                         "is not known; differentiate the signal where it is made (a source of "
                         "time) or model the dynamics that produce it")
    if info.der is None:
        info.der = ca.SX.sym(f"der({info.sym.name()})")
    return info.der


def _equation(eq, where: str) -> ca.SX:
    """A residual from ``lhs == rhs`` (CasADi's OP_EQ node) or a residual expression."""
    if isinstance(eq, bool):
        raise ModelError(f"{where}: the equation is the Python bool {eq}: a comparison of two "
                         "numbers, not of symbols; write it with the component's symbols")
    e = _as_sx(eq, where)
    if e.numel() != 1:
        raise ModelError(f"{where}: an equation must be scalar, got shape {e.shape}")
    if e.is_op(ca.OP_EQ):
        return e.dep(0) - e.dep(1)
    return e


# ------------------------------------------------------------------------------- connectors
class Connector:
    """Base of connector types. Subclasses declare :func:`Potential` and :func:`Flow`
    variables as class attributes; a declaration ``p = Pin()`` in a component class gives
    each component instance its own connector."""

    _quantities: dict[str, Quantity] = {}

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        q: dict[str, Quantity] = {}
        for base in reversed(cls.__mro__):
            for k, v in vars(base).items():
                if isinstance(v, Quantity):
                    q[k] = v
        cls._quantities = q

    def __init__(self, description: str = "", **starts: float):
        self.description = description
        self._starts = dict(starts)
        for k in starts:
            if k not in self._quantities:
                raise ModelError(f"connector {type(self).__name__} has no variable {k!r}"
                                 + did_you_mean(k, self._quantities))

    @classmethod
    def potentials(cls) -> list[str]:
        return [k for k, q in cls._quantities.items() if q.kind == "potential"]

    @classmethod
    def flows(cls) -> list[str]:
        return [k for k, q in cls._quantities.items() if q.kind == "flow"]


class ConnectorInstance:
    """A connector of one component instance: its variables are SX symbols (``pin.v``)."""

    def __init__(self, decl: Connector, owner: "Component", name: str):
        self.type = type(decl)
        self.owner = owner
        self.name = name
        self.description = decl.description
        self.symbols: dict[str, ca.SX] = {}
        for k, q in self.type._quantities.items():
            sym = ca.SX.sym(f"{name}.{k}")
            self.symbols[k] = _register(VarInfo(
                sym, owner, f"{name}.{k}", q.kind, q.unit, q.description or q.kind,
                float(decl._starts.get(k, q.start)), False, q.nominal))

    def __getattr__(self, item):
        symbols = self.__dict__.get("symbols", {})
        if item in symbols:
            return symbols[item]
        raise AttributeError(f"connector {self.__dict__.get('name', '?')} "
                             f"({self.__dict__.get('type', type(None)).__name__}) has no "
                             f"variable {item!r}" + did_you_mean(item, symbols))

    def path(self) -> str:
        return f"{self.owner.path()}.{self.name}" if self.owner.path() else self.name

    def __repr__(self):
        return f"<{self.type.__name__} connector {self.path()}>"


@dataclass(frozen=True)
class _Signal:
    """Declaration of a causal signal connector (RealInput / RealOutput)."""

    causality: str
    unit: str = ""
    description: str = ""
    start: float = 0.0
    nominal: float = 1.0
    min: float = -math.inf
    max: float = math.inf


def RealInput(unit: str = "", *, description: str = "", start: float = 0.0,
              nominal: float = 1.0, min: float = -math.inf, max: float = math.inf) -> _Signal:
    """A causal input signal; left unconnected it becomes an input of the finalized model."""
    return _Signal("input", unit, description, start, nominal, min, max)


def RealOutput(unit: str = "", *, description: str = "", start: float = 0.0,
               nominal: float = 1.0) -> _Signal:
    """A causal output signal, computed by the component's equations."""
    return _Signal("output", unit, description, start, nominal)


# ------------------------------------------------------------------------------- components
@dataclass
class Connection:
    """One ``connect(a, b)`` of a component, as given (for messages: ``where``)."""

    a: Any
    b: Any
    where: str


class Component:
    """Base of acausal components; see the module documentation."""

    _declarations: dict[str, Any] = {}

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        decls: dict[str, Any] = {}
        for base in reversed(cls.__mro__):
            for k, v in vars(base).items():
                if isinstance(v, (Parameter, Variable, Connector, _Signal, Discrete)):
                    decls[k] = v
                elif k in decls and not k.startswith("_"):
                    del decls[k]          # a subclass redefined the name as something else
        cls._declarations = decls

    def __init__(self, name: str | None = None, **modifiers):
        object.__setattr__(self, "_name", None)
        object.__setattr__(self, "_parent", None)
        object.__setattr__(self, "_children", {})
        object.__setattr__(self, "_connectors", {})
        object.__setattr__(self, "_own", {})
        object.__setattr__(self, "_extra_equations", [])
        object.__setattr__(self, "_extra_events", [])
        object.__setattr__(self, "_connections", [])
        if name is not None:
            check_name(name, "component")
            object.__setattr__(self, "_name", name)
        kind_name = type(self).__name__
        unknown = [k for k in modifiers if k not in self._declarations]
        if unknown:
            raise ModelError(f"{kind_name} has no parameter or variable {unknown[0]!r}"
                             + did_you_mean(unknown[0], self._declarations)
                             + f"; it declares: {', '.join(self._declarations) or '(nothing)'}")
        for k, decl in self._declarations.items():
            mod = modifiers.get(k)
            if isinstance(decl, Parameter):
                self._declare_parameter(k, decl, mod)
            elif isinstance(decl, Variable):
                self._declare_variable(k, decl, mod)
            elif isinstance(decl, Discrete):
                self._declare_discrete(k, decl, mod)
            elif isinstance(decl, Connector):
                if mod is not None:
                    raise ModelError(f"{kind_name}({k}=...): {k} is a connector; connect it "
                                     "instead of giving it a value")
                inst = ConnectorInstance(decl, self, k)
                self._connectors[k] = inst
                object.__setattr__(self, k, inst)
            else:
                self._declare_signal(k, decl, mod)

    # -------------------------------------------------------------------- declarations
    def _declare_parameter(self, k: str, decl: Parameter, mod) -> None:
        value: Any = decl.value
        if mod is not None:
            if isinstance(mod, (int, float)) and not isinstance(mod, bool):
                value = float(mod)
            elif isinstance(mod, ca.SX):
                value = _as_sx(mod, f"{type(self).__name__}({k}=...)")
            else:
                raise ModelError(f"{type(self).__name__}({k}=...): a parameter takes a number or "
                                 f"an SX expression of other parameters, got {mod!r:.60}")
        if isinstance(value, float) and not (math.isfinite(value)
                                             and decl.min <= value <= decl.max):
            raise ModelError(f"{type(self).__name__}: parameter {k} = {value:g} is not a finite "
                             f"number within [{decl.min:g}, {decl.max:g}] ({decl.unit})")
        sym = _register(VarInfo(ca.SX.sym(k), self, k, "parameter", decl.unit, decl.description,
                                min=decl.min, max=decl.max, value=value))
        self._own[k] = sym
        object.__setattr__(self, k, sym)

    def _declare_variable(self, k: str, decl: Variable, mod) -> None:
        start, fix = decl.start, decl.fixed
        if mod is not None:
            if isinstance(mod, Start):
                start, fix = mod.value, mod.fixed
            elif isinstance(mod, (int, float)) and not isinstance(mod, bool):
                start, fix = float(mod), True
            else:
                raise ModelError(f"{type(self).__name__}({k}=...): a variable takes a start value "
                                 f"(a number, fixed(x) or guess(x)), got {mod!r:.60}")
        if not math.isfinite(start):
            raise ModelError(f"{type(self).__name__}: start of {k} must be finite, got {start}")
        sym = _register(VarInfo(ca.SX.sym(k), self, k, "variable", decl.unit, decl.description,
                                float(start), bool(fix), decl.nominal, decl.min, decl.max,
                                decl.state_select))
        self._own[k] = sym
        object.__setattr__(self, k, sym)

    def _declare_discrete(self, k: str, decl: Discrete, mod) -> None:
        start = decl.start
        if mod is not None:
            if isinstance(mod, Start):
                mod = mod.value
            if not isinstance(mod, (int, float)) or isinstance(mod, bool):
                raise ModelError(f"{type(self).__name__}({k}=...): a discrete variable takes a "
                                 f"start value, got {mod!r:.60}")
            start = float(mod)
        if not math.isfinite(start):
            raise ModelError(f"{type(self).__name__}: start of {k} must be finite, got {start}")
        sym = _register(VarInfo(ca.SX.sym(k), self, k, "discrete", decl.unit, decl.description,
                                float(start), True, 1.0, decl.min, decl.max))
        self._own[k] = sym
        object.__setattr__(self, k, sym)

    def _declare_signal(self, k: str, decl: _Signal, mod) -> None:
        start = decl.start
        if mod is not None:
            if not isinstance(mod, (int, float)) or isinstance(mod, bool):
                raise ModelError(f"{type(self).__name__}({k}=...): a signal takes a start value, "
                                 f"got {mod!r:.60}")
            start = float(mod)
        info = VarInfo(ca.SX.sym(k), self, k, decl.causality, decl.unit, decl.description,
                       float(start), False, decl.nominal, decl.min, decl.max)
        info.connector = decl
        sym = _register(info)
        self._own[k] = sym
        object.__setattr__(self, k, sym)

    # ------------------------------------------------------------------ structure
    def __setattr__(self, key, value):
        if isinstance(value, Component):
            self._adopt(key, value)
        if key in self.__dict__ and key in self._declarations:
            raise ModelError(f"{type(self).__name__}.{key} is a declaration; give its value as a "
                             f"modifier: {type(self).__name__}({key}=...)")
        object.__setattr__(self, key, value)

    def _adopt(self, key: str, child: "Component") -> None:
        check_name(key, "component")
        ancestor = self
        while ancestor is not None:
            if ancestor is child:
                raise ModelError(f"{self.describe()}: cannot contain {key!r}, which is itself or "
                                 "one of its parents (a component hierarchy is a tree)")
            ancestor = ancestor._parent
        if child._parent is not None and child._parent is not self:
            raise ModelError(f"component {child.path()} already belongs to "
                             f"{child._parent.path() or child._parent.kind_name()}; create "
                             "another instance")
        if key in self._children and self._children[key] is not child:
            raise ModelError(f"{self.path() or self.kind_name()} already has a sub-component "
                             f"{key!r}")
        if key in self._declarations:
            raise ModelError(f"{self.kind_name()}: {key!r} is already a declared name")
        object.__setattr__(child, "_name", key)
        object.__setattr__(child, "_parent", self)
        self._children[key] = child

    def add(self, *components: "Component", **named: "Component") -> "Component":
        """Add sub-components: named by keyword, or by the name given at construction.
        Returns the last one added."""
        last = None
        for c in components:
            if not isinstance(c, Component):
                raise ModelError(f"add() takes components, got {type(c).__name__}")
            if c._name is None:
                raise ModelError(f"add(): the {c.kind_name()} has no name; give it one "
                                 f"({c.kind_name()}('name', ...)) or add it by keyword")
            setattr(self, c._name, c)
            last = c
        for k, c in named.items():
            if not isinstance(c, Component):
                raise ModelError(f"add({k}=...) takes a component, got {type(c).__name__}")
            setattr(self, k, c)
            last = c
        return last

    def connect(self, a, b, *more) -> None:
        """Join connectors: physical connectors of one type, or a RealOutput to RealInputs."""
        ends = [a, b, *more]
        for x, y in zip(ends, ends[1:]):
            self._check_pair(x, y)
            self._connections.append(Connection(x, y, f"connect({_label(x)}, {_label(y)})"))

    def equation(self, *eqs) -> None:
        """Add equations (``lhs == rhs`` or residuals) besides those of :meth:`equations`."""
        for eq in eqs:
            self._extra_equations.append(eq)

    def equations(self) -> list:
        """The component's own equations (override in subclasses): ``lhs == rhs`` or residuals."""
        return []

    def when(self, indicator, *, direction: str = "falling", reinit=None,
             terminate: bool = False, name: str | None = None) -> None:
        """Add a :class:`When` event besides those of :meth:`events`."""
        self._extra_events.append(When(indicator, direction, reinit, terminate, name))

    def events(self) -> list:
        """The component's own :class:`When` events (override in subclasses)."""
        return []

    # -------------------------------------------------------------------- naming
    def kind_name(self) -> str:
        return type(self).__name__

    def path(self) -> str:
        """Hierarchical name below the root (the root's own path is empty)."""
        if self._parent is None:
            return ""
        parent = self._parent.path()
        return f"{parent}.{self._name}" if parent else self._name

    def describe(self) -> str:
        """``path (Kind)`` for messages."""
        p = self.path()
        return f"{p} ({self.kind_name()})" if p else f"{self._name or 'the system'} " \
               f"({self.kind_name()})"

    def __getattr__(self, item):
        # only reached for missing attributes
        if item.startswith("_"):
            raise AttributeError(item)
        names = list(self.__dict__.get("_children", {})) + list(type(self)._declarations)
        raise AttributeError(f"{type(self).__name__} {self.__dict__.get('_name') or ''} has no "
                             f"sub-component, connector or variable {item!r}"
                             + did_you_mean(item, names))

    # -------------------------------------------------------------------- checks
    def _check_pair(self, a, b) -> None:
        ka, kb = _end_kind(a), _end_kind(b)
        if ka is None or kb is None:
            bad = a if ka is None else b
            raise ModelError(f"{self.describe()}: connect() takes connectors or RealInput/"
                             f"RealOutput signals, got {_label(bad)}")
        for end in (a, b):
            owner = end.owner if isinstance(end, ConnectorInstance) else info_of(end).owner
            if owner is not self and owner._parent is not self:
                raise ModelError(f"{self.describe()}: connect({_label(a)}, {_label(b)}): "
                                 f"{_label(end)} is neither a connector of this component nor "
                                 "of one of its direct sub-components; connect it in the "
                                 "component that holds both ends")
        if ka == "physical" and kb == "physical":
            if a.type is not b.type and (
                    a.type._quantities.keys() != b.type._quantities.keys()
                    or any(q.kind != b.type._quantities[k].kind
                           for k, q in a.type._quantities.items())):
                raise ModelError(f"connect({_label(a)}, {_label(b)}): connector types differ: "
                                 f"{_label(a)} is a {a.type.__name__}, {_label(b)} a "
                                 f"{b.type.__name__}")
            for k, q in a.type._quantities.items():
                qb = b.type._quantities[k]
                if q.unit != qb.unit:
                    raise ModelError(f"connect({_label(a)}, {_label(b)}): {k} is in {q.unit!r} at "
                                     f"{_label(a)} but in {qb.unit!r} at {_label(b)}")
            return
        if ka == "physical" or kb == "physical":
            raise ModelError(f"connect({_label(a)}, {_label(b)}): a physical connector "
                             f"({_label(a) if ka == 'physical' else _label(b)}) cannot be joined "
                             "to a signal; use a sensor or a source component between them")
        ia, ib = info_of(a), info_of(b)
        # a signal without a unit (the blocks of Modelica.Blocks) takes any unit, as in Modelica
        if ia.unit != ib.unit and ia.unit and ib.unit:
            raise ModelError(f"connect({_label(a)}, {_label(b)}): the signal is in {ia.unit!r} at "
                             f"{_label(a)} but in {ib.unit!r} at {_label(b)}")


def _end_kind(end) -> str | None:
    if isinstance(end, ConnectorInstance):
        return "physical"
    info = info_of(end)
    if info is not None and info.kind in ("input", "output"):
        return "signal"
    return None


def _label(end) -> str:
    if isinstance(end, ConnectorInstance):
        return end.path() or end.name
    info = info_of(end)
    if info is not None:
        owner = info.owner.path() if isinstance(info.owner, Component) else ""
        return f"{owner}.{info.local}" if owner else info.local
    return f"{type(end).__name__} {end!r:.40}"


class System(Component):
    """A component assembled in place: ``s = System("Circuit"); s.add(r=Resistor(R=2), ...)``.

    :meth:`finalize` compiles any component (a System or a user's Component class) into a
    :class:`toolkit.model.FinalizedModel`.
    """

    def __init__(self, name: str, description: str = ""):
        super().__init__()
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "description", description)


#: The compiler of components, registered by :mod:`toolkit.acausal.compile` when the package is
#: imported (the compiler depends on this module, never the other way round).
COMPILER: list = []


def _finalize(self, name: str | None = None, **options):
    """Compile this component into a :class:`toolkit.model.FinalizedModel` (see
    :func:`toolkit.acausal.compile.compile_component` for the options)."""
    if not COMPILER:
        raise ModelError("the acausal compiler is not loaded: import toolkit.acausal")
    return COMPILER[0](self, name=name, **options)


Component.finalize = _finalize  # type: ignore[attr-defined]

__all__ = ["Component", "Connector", "ConnectorInstance", "Potential", "Flow", "Variable",
           "Parameter", "Discrete", "When", "RealInput", "RealOutput", "System", "Start", "guess",
           "fixed", "der", "TIME", "STATE_SELECT", "info_of"]
