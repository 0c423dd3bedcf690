"""Flatten a component hierarchy into one list of variables and residual equations.

Names are hierarchical, as in a Modelica result file: ``motor.inertia.w``, ``r1.p.v``. Each
``connect`` scope (a component and its direct sub-components) yields the connection equations
of its connection sets; a sub-component's physical connector connected nowhere gets zero flow,
a RealInput connected nowhere becomes an input of the model. A component's ``when`` events
get hierarchical names too (``ball.bounce``); its discrete variables are kept apart from the
unknowns of the equations (only events change them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca

from toolkit.acausal.component import (TIME, Component, ConnectorInstance, VarInfo, When,
                                       _as_sx, _equation, _label, info_of)
from toolkit.errors import ModelError
from toolkit.model import DIRECTIONS
from toolkit.names import did_you_mean


@dataclass
class Equation:
    """A residual equation ``residual == 0`` and where it came from.

    A connection equation between two variables is kept as ``alias = (a, b, k)`` meaning
    ``a = k*b`` (``b`` None: ``a = k``), and becomes an SX residual only if the alias
    elimination cannot use it: building SX expressions is the cost that dominates flattening.
    """

    residual: ca.SX | None
    owner: str                  # the component's hierarchical name ('' for the root)
    origin: str                 # 'equation 2 of R1 (Resistor)', 'connect(a.p, b.n): potentials'
    alias: tuple | None = None

    def materialize(self) -> "Equation":
        """Give an alias equation its residual."""
        if self.residual is None:
            a, b, k = self.alias
            self.residual = a - (k if b is None else k * b)
        return self

    def text(self, width: int = 70) -> str:
        s = str(self.residual)
        return s if len(s) <= width else s[:width - 3] + "..."


@dataclass
class FlatVar:
    """A variable of the flat system with its hierarchical ``name``."""

    name: str
    info: VarInfo

    @property
    def sym(self) -> ca.SX:
        return self.info.sym


@dataclass
class FlatEvent:
    """A ``when`` of a component: ``reinit`` pairs (the variable's symbol, its new value)."""

    name: str                   # hierarchical: 'ball.bounce'
    indicator: ca.SX
    direction: str
    reinit: list[tuple[ca.SX, ca.SX]]
    terminate: bool
    origin: str                 # 'event 1 (bounce) of ball (BouncingBall)'


@dataclass
class FlatSystem:
    """Everything the structural pipeline needs, in declaration order."""

    name: str
    description: str
    unknowns: list[FlatVar] = field(default_factory=list)
    inputs: list[FlatVar] = field(default_factory=list)
    parameters: list[FlatVar] = field(default_factory=list)
    equations: list[Equation] = field(default_factory=list)
    discretes: list[FlatVar] = field(default_factory=list)
    events: list[FlatEvent] = field(default_factory=list)
    names: dict[int, str] = field(default_factory=dict)     # element hash -> full name
    owner_of: dict[int, str] = field(default_factory=dict)  # element hash -> component path

    def name_of(self, sym) -> str:
        return self.names.get(sym.element_hash(), sym.name())


def _components(root: Component) -> list[Component]:
    """Every component, parents before children (iteratively: hierarchies can be deep)."""
    out, stack = [], [root]
    while stack:
        c = stack.pop()
        out.append(c)
        stack.extend(reversed(list(c._children.values())))
    return out


def _full(comp: Component, local: str) -> str:
    p = comp.path()
    return f"{p}.{local}" if p else local


class _UnionFind:
    def __init__(self):
        self.parent: dict[int, int] = {}

    def find(self, k: int) -> int:
        root = k
        while self.parent.setdefault(root, root) != root:
            root = self.parent[root]
        while self.parent[k] != root:
            self.parent[k], k = root, self.parent[k]
        return root

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[rb] = ra


def flatten(root: Component, name: str, description: str = "") -> FlatSystem:
    """The flat system of ``root`` (the model's name is ``name``)."""
    flat = FlatSystem(name, description)
    comps = _components(root)
    bound: list[tuple[ca.SX, ca.SX]] = []
    sinks_in_parent: set[int] = set()
    # connection scopes first: which inputs are driven from their parent
    scope_eqs: list[Equation] = []
    for comp in comps:
        scope_eqs += _scope_equations(comp, comp is root, sinks_in_parent)
    for comp in comps:
        for local, sym in comp._own.items():
            info = info_of(sym)
            full = _full(comp, local)
            fv = FlatVar(full, info)
            flat.names[sym.element_hash()] = full
            flat.owner_of[sym.element_hash()] = comp.path()
            if info.kind == "parameter":
                if isinstance(info.value, ca.SX):
                    bound.append((sym, info.value))
                else:
                    flat.parameters.append(fv)
            elif info.kind == "input" and sym.element_hash() not in sinks_in_parent:
                flat.inputs.append(fv)
            elif info.kind == "discrete":
                flat.discretes.append(fv)
            else:
                flat.unknowns.append(fv)
        for cname, conn in comp._connectors.items():
            for k, sym in conn.symbols.items():
                full = _full(comp, f"{cname}.{k}")
                flat.names[sym.element_hash()] = full
                flat.owner_of[sym.element_hash()] = comp.path()
                flat.unknowns.append(FlatVar(full, info_of(sym)))
        eqs = list(comp.equations() or []) + list(comp._extra_equations)
        for k, eq in enumerate(eqs):
            where = f"equation {k + 1} of {comp.describe()}"
            flat.equations.append(Equation(_equation(eq, where), comp.path(), where))
        whens = list(comp.events() or []) + list(comp._extra_events)
        flat.events += [_event(comp, k, w) for k, w in enumerate(whens)]
    flat.equations += scope_eqs
    if bound:
        syms = [s for s, _ in bound]
        own = [q for q in flat.equations if q.residual is not None]
        vdef, ex = ca.substitute_inplace(syms, [e for _, e in bound],
                                         [ca.vertcat(*(q.residual for q in own))], False)
        for q, r in zip(own, ca.vertsplit(ex[0])):
            q.residual = r
        if flat.events:
            exprs = [e for ev in flat.events for e in (ev.indicator, *(v for _, v in ev.reinit))]
            _, ex = ca.substitute_inplace(syms, [e for _, e in bound], [ca.vertcat(*exprs)],
                                          False)
            at = ca.vertsplit(ex[0])
            for ev in flat.events:
                ev.indicator = at.pop(0)
                ev.reinit = [(target, at.pop(0)) for target, _ in ev.reinit]
    _check_symbols(flat)
    _check_events(flat)
    return flat


def _scope_equations(comp: Component, is_root: bool, sinks: set[int]) -> list[Equation]:
    """Connection equations of the connect() statements of ``comp``."""
    uf = _UnionFind()
    ends: dict[int, Any] = {}
    for c in comp._connections:
        ka, kb = _key(c.a), _key(c.b)
        ends[ka], ends[kb] = c.a, c.b
        uf.union(ka, kb)
    sets: dict[int, list] = {}
    for k, end in ends.items():
        sets.setdefault(uf.find(k), []).append(end)
    eqs: list[Equation] = []
    for members in sets.values():
        members.sort(key=lambda e: _order_key(e, comp))
        if isinstance(members[0], ConnectorInstance):
            eqs += _physical_set(comp, members)
        else:
            eqs += _signal_set(comp, members, sinks)
    connected = {k for k in ends}
    # a sub-component's connector connected nowhere carries no flow; so does the root's own
    holders = list(comp._children.values()) + ([comp] if is_root else [])
    for child in holders:
        for conn in child._connectors.values():
            if id(conn) in connected and child is not comp:
                continue
            for f in conn.type.flows():
                eqs.append(Equation(None, comp.path(),
                                    f"{conn.path() or conn.name} is not connected: zero flow {f}",
                                    alias=(conn.symbols[f], None, 0.0)))
    return eqs


def _key(end) -> int:
    return id(end) if isinstance(end, ConnectorInstance) else end.element_hash()


def _order_key(end, comp) -> tuple:
    return (0 if isinstance(end, ConnectorInstance) and end.owner is comp else 1, _label(end))


def _physical_set(comp: Component, members: list[ConnectorInstance]) -> list[Equation]:
    names = ", ".join(_label(m) for m in members)
    where = f"connect({names})"
    first, eqs = members[0], []
    for pot in first.type.potentials():
        for m in members[1:]:
            eqs.append(Equation(None, comp.path(), f"{where}: equal {pot}",
                                alias=(m.symbols[pot], first.symbols[pot], 1.0)))
    for flow in first.type.flows():
        if len(members) == 2:
            s0, s1 = (-1.0 if m.owner is comp else 1.0 for m in members)
            eqs.append(Equation(None, comp.path(), f"{where}: {flow} sums to zero",
                                alias=(members[1].symbols[flow], first.symbols[flow], -s0 * s1)))
            continue
        total = 0
        for m in members:
            sign = -1 if m.owner is comp else 1
            total = total + sign * m.symbols[flow]
        eqs.append(Equation(ca.SX(total), comp.path(), f"{where}: {flow} sums to zero"))
    return eqs


def _signal_set(comp: Component, members: list, sinks: set[int]) -> list[Equation]:
    """One source drives every sink of a set of causal signals."""
    sources, sink_list = [], []
    for m in members:
        info = info_of(m)
        own = info.owner is comp
        # inside the component its own input is a source and its own output a sink
        is_source = (info.kind == "input") == own
        (sources if is_source else sink_list).append(m)
    names = ", ".join(_label(m) for m in members)
    if len(sources) != 1:
        what = "no signal source (an output)" if not sources else \
            f"{len(sources)} sources ({', '.join(_label(s) for s in sources)})"
        raise ModelError(f"{comp.describe()}: connect({names}) has {what}; a signal set needs "
                         "exactly one RealOutput (or the component's own RealInput) driving it")
    src = sources[0]
    eqs = []
    for s in sink_list:
        info = info_of(s)
        if info.kind == "input":
            sinks.add(s.element_hash())
        eqs.append(Equation(None, comp.path(), f"connect({_label(src)}, {_label(s)})",
                            alias=(s, src, 1.0)))
    return eqs


def _event(comp: Component, k: int, w) -> FlatEvent:
    """The flat record of the k-th ``When`` of ``comp``, checked."""
    label = w.name if isinstance(w, When) and w.name else f"event{k + 1}"
    where = f"event {k + 1} ({label}) of {comp.describe()}"
    if not isinstance(w, When):
        raise ModelError(f"{where}: events() must return When(...) records, got "
                         f"{type(w).__name__}")
    if w.direction not in DIRECTIONS:
        raise ModelError(f"{where}: direction {w.direction!r} is not one of "
                         f"{', '.join(DIRECTIONS)}" + did_you_mean(str(w.direction), DIRECTIONS))
    indicator = _as_sx(w.indicator, f"{where}: the indicator")
    if indicator.numel() != 1:
        raise ModelError(f"{where}: the indicator must be scalar, got {indicator.shape}")
    reinit = []
    for target, value in dict(w.reinit or {}).items():
        info = info_of(target) if isinstance(target, ca.SX) else None
        if info is None or info.kind in ("parameter", "input"):
            what = f"the {info.kind} {info.local}" if info is not None else repr(target)[:40]
            raise ModelError(f"{where} reinitialises {what}, which is not a variable or a "
                             "Discrete of a component; reinit a state (a Variable whose der() "
                             "appears) or a Discrete")
        value = _as_sx(value, f"{where}: the reinit of {info.local}")
        if value.numel() != 1:
            raise ModelError(f"{where}: the reinit of {info.local} must be scalar")
        reinit.append((target, value))
    if not reinit and not w.terminate:
        raise ModelError(f"{where} neither reinitialises a variable nor terminates the run; "
                         "give reinit={variable: expression} or terminate=True")
    return FlatEvent(_full(comp, label), indicator, w.direction, reinit, bool(w.terminate),
                     where)


def _check_events(flat: FlatSystem) -> None:
    """Every event uses this system's symbols and has its own name."""
    seen: set[str] = set()
    known = set(flat.names) | {TIME.element_hash()}
    for ev in flat.events:
        if ev.name in seen:
            raise ModelError(f"{flat.name}: two events are named {ev.name!r}; give each "
                             "When of a component its own name")
        seen.add(ev.name)
        for e in (ev.indicator, *(v for _, v in ev.reinit)):
            strangers = [s for s in ca.symvar(e) if s.element_hash() not in known]
            if strangers:
                raise ModelError(f"{flat.name}: {ev.origin} uses the symbol "
                                 f"{strangers[0].name()!r}, which is not part of {flat.name}; "
                                 "use the symbols of components in the system")
        for target, _ in ev.reinit:
            if target.element_hash() not in flat.names:
                raise ModelError(f"{flat.name}: {ev.origin} reinitialises "
                                 f"{target.name()!r}, which is not part of {flat.name}")


def _check_symbols(flat: FlatSystem) -> None:
    """Every symbol of every equation belongs to this system."""
    known = set(flat.names) | {TIME.element_hash()} | {
        fv.info.der.element_hash() for fv in flat.unknowns if fv.info.der is not None}
    own = [q.residual for q in flat.equations if q.residual is not None]
    allres = ca.vertcat(*own) if own else ca.SX(0, 1)
    strangers = [s for s in ca.symvar(allres) if s.element_hash() not in known]
    if not strangers:
        return
    s = strangers[0]
    for q in flat.equations:
        if q.residual is not None and ca.depends_on(q.residual, s):
            info = info_of(s)
            whose = ""
            if info is not None and isinstance(info.owner, Component):
                whose = f" (declared by a {info.owner.kind_name()} that is not part of {flat.name})"
            raise ModelError(f"{flat.name}: {q.origin} uses the symbol {s.name()!r}{whose}; add "
                             "that component to the system, or use this component's own symbols")
    raise ModelError(f"{flat.name}: an equation uses the unknown symbol {s.name()!r}")
