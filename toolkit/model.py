"""Modelica-style symbolic models on CasADi SX.

Declare parameters, states, inputs and outputs, give one ``der()`` equation per state, then
``finalize()``: the model is checked and frozen into named ``casadi.Function`` objects with the
toolkit-wide argument order ``(t, x, u, p)``::

    m = Model("Pendulum")
    g = m.parameter("g", 9.81, unit="m/s2", min=0.0, description="gravity")
    th = m.state("theta", start=0.1, unit="rad")
    om = m.state("omega", unit="rad/s")
    m.der(th, om); m.der(om, -g * casadi.sin(th))
    m.output("theta_deg", th * 180 / casadi.pi, unit="deg")
    pend = m.finalize()
    pend.ode(0, [0.1, 0], [], pend.p)  # -> xdot

Every variable list, start value and unit used elsewhere (C headers, FMU XML, reports) comes from
the finalized model: it is the single source of truth.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import casadi as ca
import numpy as np

from toolkit.errors import ModelError, ParameterError, ToolkitWarning
# did_you_mean and the name checks live in toolkit.names; re-exported for older imports
from toolkit.names import check_name, check_prefix_name, check_variable_name, did_you_mean
from toolkit.parameters import check_values, load_parameter_file

#: Kinds of model variables, in the order they appear in generated artefacts.
KINDS = ("parameter", "state", "input", "output")


@dataclass(frozen=True)
class Variable:
    """One declared model variable.

    ``value`` is the parameter value (parameters only); ``start`` the initial value (states) or the
    default value (inputs). ``index`` is the position in its kind's vector (x, u, y or p).
    """

    name: str
    kind: str
    index: int
    unit: str = ""
    description: str = ""
    start: float = 0.0
    value: float = 0.0
    min: float = -math.inf
    max: float = math.inf

    def bounds_text(self) -> str:
        """The declared bounds as ``[min, max]`` for messages."""
        return f"[{self.min:g}, {self.max:g}]"


#: ``Model.when`` directions by name, and the number the solvers know each by.
DIRECTIONS = {"falling": -1, "rising": 1, "both": 0}


@dataclass(frozen=True)
class Event:
    """A state event of a finalized model: where its indicator crosses zero in ``direction``
    (-1 falling, 1 rising, 0 both), the states in ``reinit`` take new values computed from
    those just before, and ``terminate`` ends the run. ``source`` is ``"when"`` for a
    declared event, ``"relation"`` for the switching instant of a relation (``x > 1`` inside
    an ``if_else``) found in the equations: it only stops the solver there."""

    name: str
    index: int
    direction: int
    reinit: tuple[str, ...] = ()
    terminate: bool = False
    source: str = "when"


class Model:
    """A symbolic model under construction. Call :meth:`finalize` to check and freeze it."""

    def __init__(self, name: str, description: str = ""):
        check_prefix_name(name, "model")
        self.name = name
        self.description = description
        self._vars: dict[str, Variable] = {}
        self._sym: dict[str, ca.SX] = {}
        self._order: dict[str, list[str]] = {k: [] for k in KINDS}
        self._der: dict[str, ca.SX] = {}
        self._out_expr: dict[str, ca.SX] = {}
        self._param_sets: dict[str, Path | Mapping[str, float]] = {}
        self._validators: list[Callable[[Mapping[str, float]], list[str]]] = []
        self._finalized = False
        self._t = ca.SX.sym("t")
        self._by_hash: dict[int, str] = {}
        self._events: list[dict] = []
        self._discrete: list[str] = []

    @property
    def time(self) -> ca.SX:
        """The symbol of time [s], for equations that depend on it explicitly."""
        return self._t

    # ----------------------------------------------------------------------------- declarations
    def _declare(self, name: str, kind: str, **attrs) -> ca.SX:
        if self._finalized:
            raise ModelError(f"model {self.name} is finalized: cannot add {kind} {name!r}")
        check_variable_name(name, kind)
        if name in self._vars:
            other = self._vars[name].kind
            raise ModelError(f"model {self.name}: {kind} {name!r} is already declared as a {other}")
        var = Variable(name=name, kind=kind, index=len(self._order[kind]), **attrs)
        for bound in ("min", "max"):
            if not isinstance(getattr(var, bound), (int, float)):
                raise ModelError(f"model {self.name}: {kind} {name!r}: {bound} must be a number")
        if var.min > var.max:
            raise ModelError(
                f"model {self.name}: {kind} {name!r} has min {var.min:g} > max {var.max:g}"
            )
        sym = ca.SX.sym(name)
        self._vars[name] = var
        self._sym[name] = sym
        self._by_hash[sym.element_hash()] = name
        self._order[kind].append(name)
        return sym

    def parameter(self, name: str, value: float, *, unit: str = "", min: float = -math.inf,
                  max: float = math.inf, description: str = "") -> ca.SX:
        """Declare a parameter with its default ``value`` (in ``unit``) and bounds."""
        return self._declare(name, "parameter", value=float(value), unit=unit, min=min, max=max,
                             description=description)

    def state(self, name: str, *, start: float = 0.0, unit: str = "", min: float = -math.inf,
              max: float = math.inf, description: str = "") -> ca.SX:
        """Declare a continuous state with its initial value ``start``."""
        return self._declare(name, "state", start=float(start), unit=unit, min=min, max=max,
                             description=description)

    def input(self, name: str, *, start: float = 0.0, unit: str = "", min: float = -math.inf,
              max: float = math.inf, description: str = "") -> ca.SX:
        """Declare an input; ``start`` is its default value (used e.g. as an FMU start value)."""
        return self._declare(name, "input", start=float(start), unit=unit, min=min, max=max,
                             description=description)

    def discrete(self, name: str, *, start: float = 0.0, unit: str = "", min: float = -math.inf,
                 max: float = math.inf, description: str = "") -> ca.SX:
        """Declare a discrete variable: constant between events, changed only by a
        :meth:`when`'s ``reinit`` (Modelica's ``discrete Real``; a relay's state, a counter).
        It is a state whose derivative is 0, so every solver and export carries it."""
        sym = self.state(name, start=start, unit=unit, min=min, max=max,
                         description=description)
        self._der[name] = ca.SX(0)
        self._discrete.append(name)
        return sym

    def when(self, indicator, *, direction: str = "falling", reinit: Mapping | None = None,
             terminate: bool = False, name: str | None = None) -> None:
        """A state event where ``indicator`` (an expression) crosses zero in ``direction``
        (``"falling"``, ``"rising"`` or ``"both"``), as Modelica's ``when``: at that instant
        each state (or discrete variable) in ``reinit`` takes the value of its expression,
        evaluated with the values just before the event (Modelica's ``pre()``); ``terminate``
        ends the run there. A bouncing ball::

            m.when(h, direction="falling", reinit={v: -e * v})

        Variable-step solvers locate the instant (``toolkit.solvers``); a fixed-step run of a
        model with events is refused.
        """
        if self._finalized:
            raise ModelError(f"model {self.name} is finalized: cannot add an event")
        label = name or f"event{len(self._events) + 1}"
        check_variable_name(label, "event")  # hierarchical names too: ball.bounce
        if any(e["name"] == label for e in self._events):
            raise ModelError(f"model {self.name}: event {label!r} is declared twice")
        if direction not in DIRECTIONS:
            raise ModelError(f"model {self.name}: event {label!r}: direction {direction!r} is "
                             f"not one of {', '.join(DIRECTIONS)}"
                             + did_you_mean(str(direction), DIRECTIONS))
        expr = self._expression(indicator, f"event {label!r}'s indicator")
        if expr.numel() != 1:
            raise ModelError(f"model {self.name}: event {label!r}: the indicator must be "
                             f"scalar, got {expr.shape}")
        resets = {}
        for target, value in (reinit or {}).items():
            state = target if isinstance(target, str) else self._name_of(target)
            if state not in self._vars or self._vars[state].kind != "state":
                raise ModelError(
                    f"model {self.name}: event {label!r} reinitialises {state!r}, which is not "
                    "a state or discrete variable" + did_you_mean(state, self._order["state"]))
            value = self._expression(value, f"event {label!r}: the reinit of {state!r}")
            if value.numel() != 1:
                raise ModelError(f"model {self.name}: event {label!r}: the reinit of "
                                 f"{state!r} must be scalar")
            resets[state] = value
        if not resets and not terminate:
            raise ModelError(f"model {self.name}: event {label!r} neither reinitialises a state "
                             "nor terminates the run; give reinit={state: expression} or "
                             "terminate=True")
        self._events.append({"name": label, "indicator": expr, "direction": direction,
                             "reinit": resets, "terminate": bool(terminate)})

    def _expression(self, expr, where: str) -> ca.SX:
        """``expr`` as SX; an MX expression or a non-number is refused with a clear message."""
        if isinstance(expr, ca.MX):
            raise ModelError(
                f"model {self.name}: {where} is a casadi MX expression; a Model is built from SX: "
                "write it with the SX symbols that parameter(), state(), input() and output() "
                "return instead of MX symbols")
        if isinstance(expr, ca.SX):
            return expr      # SX expressions are values: no copy (thousands of outputs)
        try:
            return ca.SX(expr)
        except (NotImplementedError, TypeError, RuntimeError, ValueError):
            raise ModelError(
                f"model {self.name}: {where} must be a number or a casadi SX expression of the "
                f"model's symbols, got {type(expr).__name__} {expr!r:.60}") from None

    def output(self, name: str, expr, *, unit: str = "", description: str = "") -> ca.SX:
        """Declare an output equal to ``expr`` (an SX expression of declared variables).

        The returned symbol may be used in later outputs and in ``der()`` equations, as in
        Modelica; :meth:`finalize` substitutes the output's expression for it.
        """
        expr = self._expression(expr, f"output {name!r}")
        if expr.numel() != 1:
            raise ModelError(f"model {self.name}: output {name!r} must be scalar, got {expr.shape}")
        sym = self._declare(name, "output", unit=unit, description=description)
        self._out_expr[name] = expr
        return sym

    def der(self, state: ca.SX | str, expr) -> None:
        """Set the time derivative of ``state`` (exactly one ``der`` per state)."""
        if isinstance(state, ca.MX):
            raise ModelError(f"model {self.name}: der() needs a state symbol returned by "
                             "state(), got a casadi MX expression")
        name = state if isinstance(state, str) else self._name_of(state)
        if name not in self._vars or self._vars[name].kind != "state":
            raise ModelError(
                f"model {self.name}: der() needs a declared state, got {name!r}"
                + did_you_mean(name, self._order["state"])
            )
        if name in self._der:
            raise ModelError(f"model {self.name}: state {name!r} already has a derivative")
        expr = self._expression(expr, f"der({name})")
        if expr.numel() != 1:
            raise ModelError(f"model {self.name}: der({name}) must be scalar, got {expr.shape}")
        self._der[name] = expr

    def parameter_set(self, name: str, source: Path | str | Mapping[str, float]) -> None:
        """Register a named parameter set: a TOML file or a mapping of parameter values."""
        check_name(name, "parameter set")
        self._param_sets[name] = Path(source) if isinstance(source, (str, Path)) else dict(source)

    def validator(self, fn: Callable[[Mapping[str, float]], list[str]]) -> None:
        """Register a physical-plausibility check: ``fn(values) -> [warning, ...]``.

        Each returned message is emitted as a :class:`ToolkitWarning` whenever parameter values are
        applied. Hard errors (bounds) are declared with ``min``/``max`` instead.
        """
        self._validators.append(fn)

    def symbol(self, name: str) -> ca.SX:
        """The SX symbol of a declared variable."""
        try:
            return self._sym[name]
        except KeyError:
            raise ModelError(
                f"model {self.name} has no variable {name!r}" + did_you_mean(name, self._sym)
            ) from None

    def _name_of(self, sym) -> str:
        sym = self._expression(sym, "der()'s state")
        if sym.shape == (1, 1) and sym.is_symbolic() and sym.element_hash() in self._by_hash:
            return self._by_hash[sym.element_hash()]
        raise ModelError(f"model {self.name}: {sym} is not a declared variable of this model")

    # ------------------------------------------------------------------------------- finalize
    def finalize(self) -> "FinalizedModel":
        """Check the model and freeze it into casadi Functions.

        Checks: every state has exactly one derivative; every expression uses only this model's
        variables (outputs used in later outputs and in der() are substituted); parameter values
        and state starts lie within their bounds.
        """
        states = self._order["state"]
        if not states:
            raise ModelError(f"model {self.name} has no states: declare at least one with state()")
        missing = [s for s in states if s not in self._der]
        if missing:
            raise ModelError(
                f"model {self.name}: derivative missing for state(s): {', '.join(missing)}; "
                "give each one der(state, expression)"
            )
        self._check_symbols()
        self._resolve_outputs()
        for name in self._order["parameter"]:
            v = self._vars[name]
            if not (math.isfinite(v.value) and v.min <= v.value <= v.max):
                raise ModelError(
                    f"model {self.name}: parameter {name!r} value {v.value:g} is not a finite "
                    f"number within its bounds {v.bounds_text()}; fix the value or the bounds"
                )
        for name in self._order["state"] + self._order["input"]:
            v = self._vars[name]
            if not (v.min <= v.start <= v.max):
                raise ModelError(
                    f"model {self.name}: {v.kind} {name!r} start {v.start:g} is outside its "
                    f"bounds {v.bounds_text()}"
                )
        self._finalized = True
        return FinalizedModel._build(self)

    def _equations(self) -> list[tuple[str, ca.SX]]:
        return [(f"der({k})", e) for k, e in self._der.items()] + [
            (f"output {k!r}", e) for k, e in self._out_expr.items()] + [
            (f"event {ev['name']!r}", e) for ev in self._events
            for e in (ev["indicator"], *ev["reinit"].values())]

    def _check_symbols(self) -> None:
        """Every symbol of every equation is one of this model's (not just named like one)."""
        equations = self._equations()
        if not equations:
            return
        mine = {s.element_hash() for s in self._sym.values()} | {self._t.element_hash()}
        everything = ca.vertcat(*(e for _, e in equations))
        strangers = [s for s in ca.symvar(everything) if s.element_hash() not in mine]
        if not strangers:
            return
        s = strangers[0]
        where = next(w for w, e in equations if ca.depends_on(e, s))
        sname = s.name()
        if sname in self._vars:
            kind = self._vars[sname].kind
            raise ModelError(
                f"model {self.name}: {where} uses a symbol named {sname!r} that is not "
                f"this model's {kind} {sname!r} but a different symbol with the same "
                f"name (from another Model or casadi.SX.sym); use the symbol that "
                f"{kind}({sname!r}, ...) returned, or m.symbol({sname!r})")
        raise ModelError(
            f"model {self.name}: {where} uses the symbol {sname!r}, which is not "
            "declared in this model" + did_you_mean(sname, self._vars)
            + "; declare it as a parameter, state, input or output, or substitute it")

    def _resolve_outputs(self) -> None:
        """Substitute outputs used in later outputs and in der() by their expressions.

        An output can only use outputs declared before it (its own symbol does not exist yet
        when its expression is given), so one sequential substitution in declaration order
        resolves every chain (linear in the size of the expressions).
        """
        names = self._order["output"]
        if not names:
            return
        syms = [self._sym[n] for n in names]
        exprs = [self._out_expr[n] for n in names]
        ders = list(self._der)
        event_exprs = [e for ev in self._events for e in (ev["indicator"], *ev["reinit"].values())]
        resolved, (xdot, events) = ca.substitute_inplace(
            syms, exprs, [_vec([self._der[k] for k in ders]), _vec(event_exprs)], False)
        self._out_expr = dict(zip(names, resolved))
        self._der = {k: xdot[i] for i, k in enumerate(ders)}
        at = 0
        for ev in self._events:
            ev["indicator"] = events[at]
            ev["reinit"] = {k: events[at + 1 + i] for i, k in enumerate(ev["reinit"])}
            at += 1 + len(ev["reinit"])


def _vec(syms: list[ca.SX]) -> ca.SX:
    return ca.vertcat(*syms) if syms else ca.SX(0, 1)


#: CasADi's comparison operations: a relation ``a < b`` (or ``<=``) switches where b - a = 0.
_RELATIONS = (ca.OP_LT, ca.OP_LE)


def _lock_relations(expr: ca.SX, args: list[ca.SX], varying: list[ca.SX]):
    """``expr`` with each relation ``a < b`` / ``a <= b`` (``>`` and ``>=`` are these with the
    sides swapped) that depends on ``varying`` (time, inputs, continuous states) replaced by a
    mode symbol; returns (the locked expression, the switching functions ``b - a``, whether
    each is strict (``<``), the mode symbols). One mode per distinct switching function. The
    expression graph is rebuilt instruction by instruction (CasADi has no graph substitution
    for SX); a graph that calls other Functions is left unlocked."""
    fn = ca.Function("relations", args, [expr])
    inputs = fn.sx_in()
    varying = ca.vertcat(*(v for v in varying if v.numel()))
    work: dict[int, ca.SX] = {}
    out = [None] * expr.numel()
    switches, strict, modes, known = [], [], [], {}
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins, outs = fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_INPUT:
            value = inputs[ins[0]][ins[1]]
        elif op == ca.OP_OUTPUT:
            out[outs[1]] = work[ins[0]]
            continue
        elif op == ca.OP_CONST:
            value = ca.SX(fn.instruction_constant(k))
        elif op in _RELATIONS and ca.depends_on(work[ins[1]] - work[ins[0]], varying):
            switch = ca.simplify(work[ins[1]] - work[ins[0]])
            key = (str(switch), op)
            if key not in known:
                known[key] = ca.SX.sym(f"mode{len(modes)}")
                switches.append(switch)
                strict.append(op == ca.OP_LT)
                modes.append(known[key])
            value = known[key]
        elif len(ins) == 1:
            value = ca.SX.unary(op, work[ins[0]])
        elif len(ins) == 2:
            value = ca.SX.binary(op, work[ins[0]], work[ins[1]])
        else:  # a call node: keep the graph as it is (no locking)
            return expr, [], [], ca.SX(0, 1)
        work[outs[0]] = value
    if not modes:
        return expr, [], [], ca.SX(0, 1)
    # the map gives the inputs' own symbols back: rewrite onto the model's symbols
    locked = ca.substitute(_vec(out), ca.vertcat(*(i for i in inputs if i.numel())),
                           ca.vertcat(*(a for a in args if a.numel())))
    found = ca.substitute(_vec(switches), ca.vertcat(*(i for i in inputs if i.numel())),
                          ca.vertcat(*(a for a in args if a.numel())))
    return locked, [found[i] for i in range(found.numel())], strict, _vec(modes)


@dataclass(frozen=True)
class Hybrid:
    """A model's events as a variable-step solver sees them (:meth:`FinalizedModel.hybrid`):
    every expression of ``(t, x, u, p_ext)`` with ``p_ext`` = the parameters then the modes of
    the locked relations."""

    events: tuple[Event, ...]
    p_ext: ca.SX
    xdot: ca.SX              # the state equations with the relations locked
    g: ca.SX                 # the event indicators
    fired: ca.SX             # symbol: 1 for each event that fires
    x_plus: ca.SX            # the states after an instant, from those before and ``fired``
    switches: ca.SX          # the relations' switching functions (the last indicators)
    strict: tuple[bool, ...]  # per relation: ``<`` (True) or ``<=``

    @property
    def n_modes(self) -> int:
        return len(self.strict)

    def modes(self, values: np.ndarray) -> np.ndarray:
        """The modes from the switching functions' values (a relation holds where its
        switching function is positive, or zero for ``<=``)."""
        v = np.asarray(values, dtype=float).ravel()
        return np.array([float(x > 0 or (x == 0 and not s)) for x, s in zip(v, self.strict)])


class FinalizedModel:
    """A checked, frozen model: variable tables, parameter values and casadi Functions.

    Functions (all with inputs ``t, x, u, p``):

    * ``ode``  → ``xdot``; ``out`` → ``y``;
    * ``ode_jac`` → ``(dxdot_dx, dxdot_du)``; ``out_jac`` → ``(dy_dx, dy_du)``;
    * ``ode_fwd(t, x, u, p, dx, du)`` → ``dxdot`` and ``out_fwd`` → ``dy`` (forward mode AD);
    * ``ode_adj(t, x, u, p, xdot_bar)`` → ``(x_bar, u_bar)`` and ``out_adj`` (reverse mode AD).

    Each Function is named ``<Model>_<kind>`` so several models link into one program.
    """

    def __init__(self):  # use Model.finalize()
        raise TypeError("create a FinalizedModel with Model(...).finalize()")

    @classmethod
    def _build(cls, m: Model) -> "FinalizedModel":
        self = object.__new__(cls)
        self.name = m.name
        self.description = m.description
        self.variables = {n: v for n, v in m._vars.items()}
        self.states = tuple(m._vars[n] for n in m._order["state"])
        self.inputs = tuple(m._vars[n] for n in m._order["input"])
        self.outputs = tuple(m._vars[n] for n in m._order["output"])
        self.parameters = {n: m._vars[n] for n in m._order["parameter"]}
        self.parameter_sets = dict(m._param_sets)
        self._validators = list(m._validators)
        self.parameter_set_name = "default"
        self.p = np.array([v.value for v in self.parameters.values()], dtype=float)

        t = m._t
        x = _vec([m._sym[n] for n in m._order["state"]])
        u = _vec([m._sym[n] for n in m._order["input"]])
        p = _vec([m._sym[n] for n in m._order["parameter"]])
        xdot = _vec([m._der[n] for n in m._order["state"]])
        y = _vec([m._out_expr[n] for n in m._order["output"]])
        self.symbols = {"t": t, "x": x, "u": u, "p": p, "xdot": xdot, "y": y}
        args, names = [t, x, u, p], ["t", "x", "u", "p"]
        self.ode = ca.Function(f"{m.name}_ode", args, [xdot], names, ["xdot"])
        self.out = ca.Function(f"{m.name}_out", args, [y], names, ["y"])
        # the derivative functions are built on first use (shared by with_parameters copies):
        # a model with thousands of outputs need not pay for dy/dx unless someone asks
        self._derivatives = {}
        self.events = tuple(Event(ev["name"], i, DIRECTIONS[ev["direction"]],
                                  tuple(ev["reinit"]), ev["terminate"])
                            for i, ev in enumerate(m._events))
        self.discrete = tuple(m._discrete)
        self._event_exprs = [(ev["indicator"], dict(ev["reinit"])) for ev in m._events]
        return self

    def hybrid(self) -> "Hybrid":
        """What a variable-step solver needs for this model's events (built on first use).

        The relations of the state equations (``x > y`` inside an ``if_else``) are locked
        between events, as Modelica does: each becomes a mode (0 or 1) appended to the
        parameter vector, the equations are smooth within a step, and the relation's switching
        function (``y - x``) is an event indicator whose crossing flips the mode. The events:
        the declared ones, then one per relation.
        """
        cache = self._derivatives
        if "hybrid" not in cache:
            sym = self.symbols
            args = [sym["t"], sym["x"], sym["u"], sym["p"]]
            continuous = [sym["x"][v.index] for v in self.states if v.name not in self.discrete]
            xdot, switches, strict, modes = _lock_relations(
                sym["xdot"], args, [sym["t"], sym["u"], *continuous])
            events = self.events + tuple(
                Event(f"relation{k + 1}", len(self.events) + k, 0, (), False, "relation")
                for k in range(len(switches)))
            g = _vec([e for e, _ in self._event_exprs] + switches)
            fired = ca.SX.sym("fired", len(events))
            x_plus = []
            for j, state in enumerate(self.states):
                value = sym["x"][j]
                for i in reversed(range(len(self.events))):
                    reinit = self._event_exprs[i][1]
                    if state.name in reinit:
                        value = ca.if_else(fired[i] > 0.5, reinit[state.name], value)
                x_plus.append(value)
            cache["hybrid"] = Hybrid(events, ca.vertcat(sym["p"], modes), xdot, g, fired,
                                     _vec(x_plus), _vec(switches), tuple(strict))
        return cache["hybrid"]

    def _derivative(self, kind: str) -> ca.Function:
        cache = self._derivatives
        if kind in cache:
            return cache[kind]
        sym = self.symbols
        t, x, u, p, xdot, y = (sym[k] for k in ("t", "x", "u", "p", "xdot", "y"))
        args, names = [t, x, u, p], ["t", "x", "u", "p"]
        fn = lambda ins, outs, inames, onames: ca.Function(  # noqa: E731
            f"{self.name}_{kind}", ins, outs, inames, onames)
        expr = xdot if kind.startswith("ode") else y
        xu = ca.vertcat(x, u)
        if kind.endswith("_jac"):
            f = fn(args, [ca.jacobian(expr, x), ca.jacobian(expr, u)], names,
                   ["dxdot_dx", "dxdot_du"] if kind == "ode_jac" else ["dy_dx", "dy_du"])
        elif kind.endswith("_fwd"):
            dx, du = ca.SX.sym("dx", x.numel()), ca.SX.sym("du", u.numel())
            f = fn(args + [dx, du], [ca.jtimes(expr, xu, ca.vertcat(dx, du))],
                   names + ["dx", "du"], ["dxdot" if kind == "ode_fwd" else "dy"])
        else:
            bar_name = "xdot_bar" if kind == "ode_adj" else "y_bar"
            bar = ca.SX.sym(bar_name, expr.numel())
            adj = ca.jtimes(expr, xu, bar, True)
            nx = x.numel()
            f = fn(args + [bar], [adj[:nx], adj[nx:]], names + [bar_name], ["x_bar", "u_bar"])
        cache[kind] = f
        return f

    ode_jac = property(lambda self: self._derivative("ode_jac"),
                       doc="``(t, x, u, p) -> (dxdot_dx, dxdot_du)``")
    out_jac = property(lambda self: self._derivative("out_jac"),
                       doc="``(t, x, u, p) -> (dy_dx, dy_du)``")
    ode_fwd = property(lambda self: self._derivative("ode_fwd"),
                       doc="``(t, x, u, p, dx, du) -> dxdot`` (forward mode)")
    out_fwd = property(lambda self: self._derivative("out_fwd"),
                       doc="``(t, x, u, p, dx, du) -> dy`` (forward mode)")
    ode_adj = property(lambda self: self._derivative("ode_adj"),
                       doc="``(t, x, u, p, xdot_bar) -> (x_bar, u_bar)`` (reverse mode)")
    out_adj = property(lambda self: self._derivative("out_adj"),
                       doc="``(t, x, u, p, y_bar) -> (x_bar, u_bar)`` (reverse mode)")

    def feedthrough(self) -> ca.Sparsity:
        """The structure of dy/du: which outputs depend directly on which inputs."""
        return ca.jacobian_sparsity(self.symbols["y"], self.symbols["u"])

    # --------------------------------------------------------------------------------- tables
    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nu(self) -> int:
        return len(self.inputs)

    @property
    def ny(self) -> int:
        return len(self.outputs)

    @property
    def x0(self) -> np.ndarray:
        """Initial state vector from the declared start values."""
        return np.array([v.start for v in self.states], dtype=float)

    @property
    def u0(self) -> np.ndarray:
        """Default input vector from the declared start values."""
        return np.array([v.start for v in self.inputs], dtype=float)

    def functions(self) -> dict[str, ca.Function]:
        """Every generated Function by short kind name (``ode``, ``out``, ``ode_jac``, ...)."""
        kinds = ("ode", "out", "ode_jac", "out_jac", "ode_fwd", "out_fwd", "ode_adj", "out_adj")
        return {k: getattr(self, k) for k in kinds}

    def parameter_values(self) -> dict[str, float]:
        """The current parameter values by name."""
        return {n: float(v) for n, v in zip(self.parameters, self.p)}

    def index(self, name: str) -> int:
        """Position of a state, input, output or parameter in its vector."""
        try:
            return self.variables[name].index
        except KeyError:
            raise ModelError(
                f"model {self.name} has no variable {name!r}" + did_you_mean(name, self.variables)
            ) from None

    # ----------------------------------------------------------------------------- parameters
    def with_parameters(self, source: str | Path | Mapping[str, float]) -> "FinalizedModel":
        """A copy of this model with other parameter values (functions are shared, not rebuilt).

        ``source`` is the name of a registered parameter set, a path to a TOML parameter file, or
        a mapping ``{name: value}`` that overrides some parameters. Values are checked against the
        declared bounds; plausibility warnings are emitted as :class:`ToolkitWarning`.
        """
        label: str
        if isinstance(source, Mapping):
            values, label, where = dict(source), self.parameter_set_name + "+overrides", "overrides"
        elif isinstance(source, str) and source in self.parameter_sets:
            registered = self.parameter_sets[source]
            label = source
            if isinstance(registered, Path):
                values, where = load_parameter_file(registered, self), str(registered)
            else:
                values, where = dict(registered), f"parameter set {source!r}"
        elif isinstance(source, (str, Path)) and (
            str(source).endswith(".toml") or Path(source).exists()
        ):
            values, where = load_parameter_file(Path(source), self), str(source)
            label = Path(source).stem
        else:
            raise ParameterError(
                f"model {self.name}: unknown parameter set {str(source)!r}; known sets: "
                f"{', '.join(sorted(self.parameter_sets)) or '(none)'}, or give a path to a .toml file"
                + did_you_mean(str(source), self.parameter_sets)
            )
        check_values(values, self, where)
        new = object.__new__(FinalizedModel)
        new.__dict__.update(self.__dict__)
        new.p = self.p.copy()
        for n, v in values.items():
            new.p[self.parameters[n].index] = float(v)
        new.parameter_set_name = label
        for fn in self._validators:
            for msg in fn(new.parameter_values()):
                warnings.warn(f"{self.name} parameters ({label}): {msg}", ToolkitWarning,
                              stacklevel=2)
        return new

    # ----------------------------------------------------------------------------- evaluation
    def evaluate_ode(self, x, u=None, t: float = 0.0) -> np.ndarray:
        """xdot at (t, x, u) with the current parameter values (symbolic evaluation)."""
        u = self.u0 if u is None else u
        return np.asarray(self.ode(t, x, u, self.p)).ravel()

    def evaluate_out(self, x, u=None, t: float = 0.0) -> np.ndarray:
        """y at (t, x, u) with the current parameter values (symbolic evaluation)."""
        u = self.u0 if u is None else u
        return np.asarray(self.out(t, x, u, self.p)).ravel()

    def summary(self) -> str:
        """A short human-readable table of the model's variables."""
        lines = [f"model {self.name}: {self.nx} states, {self.nu} inputs, {self.ny} outputs, "
                 f"{len(self.parameters)} parameters (set: {self.parameter_set_name})"]
        named = list(self.variables.values())
        width = max((len(v.name) for v in named), default=0) + 1
        units = max((len(v.unit) + 3 for v in named if v.unit), default=0) + 1
        for kind, vs in (("state", self.states), ("input", self.inputs), ("output", self.outputs)):
            for v in vs:
                unit = f" [{v.unit}]" if v.unit else ""
                lines.append(f"  {kind:<9} {v.name:<{width}}{unit:<{units}} {v.description}")
        for (n, v), val in zip(self.parameters.items(), self.p):
            unit = f" [{v.unit}]" if v.unit else ""
            lines.append(f"  parameter {n:<{width}}{unit:<{units}} = {val:<10.6g} {v.description}")
        return "\n".join(lines)


__all__ = ["Model", "FinalizedModel", "Variable", "check_name", "check_prefix_name",
           "did_you_mean"]
