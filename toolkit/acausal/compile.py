"""From a component hierarchy to a :class:`toolkit.model.FinalizedModel`.

The pipeline, each step linear (or N log N) in the size of the system:

1. :func:`toolkit.acausal.flatten.flatten`: hierarchical variables, equations, connection
   equations.
2. Alias elimination: ``a = ±b`` and ``a = known`` (parameters, inputs, time) leave the
   system; the aliases stay outputs.
3. Structural check: a maximum matching of equations to variables (a differentiated variable
   counts once); a structurally singular system is refused with the under-determined
   variables and the redundant equations named per component.
4. Pantelides' index reduction: the equations that constrain differentiated variables are
   differentiated symbolically until every highest derivative can be matched.
5. Dummy derivatives (Mattsson–Söderlind): per differentiation level a non-singular set of
   derivatives becomes algebraic, chosen by ``state_select`` and, among equals, by pivoting the
   Jacobian at the start values; the remaining differentiated variables are the states. The
   constraints are kept as equations and solved at every evaluation, so they cannot drift.
6. Matching and Tarjan's sort of the index-1 system into blocks (BLT); a block is torn,
   its torn variables computed in sequence, its tearing variables solved symbolically when the
   block is linear and by Newton's method otherwise (a fixed number of iterations unrolled into
   the generated C, from the start values, refusing (NaN) a solve that has not converged).
7. Consistent initial values from the start values and ``fixed`` attributes.
8. A :class:`toolkit.model.Model` with the selected states, every variable as an output under
   its hierarchical name, the parameters as runtime parameters; finalized as usual.

Events: a relation (``a < b``, ``a <= b``; ``>`` and ``>=`` are these swapped) of the unknowns
inside an equation is locked between events, as in Modelica: after step 2 it is replaced by a
mode (a discrete variable of the model, 1 while the relation holds, named
``<component>.relation<k>``) that the equations treat as known, so every mode gives a smooth
system (a piecewise-linear characteristic stays a linear block); the relation's switching
function ``b - a`` (mapped onto the states like every other variable) becomes a pair of events
``<...>.relation<k>.true`` / ``.false`` that set the mode where it crosses zero, and the
solver stops there. The start modes are iterated with the initial values until they agree.
A component's ``When`` events and ``Discrete`` variables become :meth:`Model.when` and
:meth:`Model.discrete`; a ``reinit`` must address a selected state (through its aliases).
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from toolkit.acausal.component import COMPILER, STATE_SELECT, TIME, Component, VarInfo
from toolkit.acausal.flatten import Equation, FlatSystem, flatten
from toolkit.acausal.structure import (IndexReductionError, dm_parts, max_matching,
                                       pantelides, tarjan)
from toolkit.errors import ModelError
from toolkit.model import FinalizedModel, Model, _lock_relations


@dataclass
class Unknown:
    """One variable of the index space: a flat variable or one of its derivatives."""

    sym: ca.SX
    name: str            # hierarchical name of the base variable
    order: int           # 0 for the variable itself, k for its k-th derivative
    base: int            # index of the order-0 variable
    info: VarInfo
    der: int = -1        # index of the derivative, -1 for none
    integral: int = -1   # index of the variable this is the derivative of

    def label(self) -> str:
        return self.name if self.order == 0 else f"der{'' if self.order == 1 else self.order}" \
                                                   f"({self.name})"


@dataclass
class Structure:
    """What the pipeline decided, for reports and run-time diagnosis."""

    n_flat_variables: int = 0
    n_flat_equations: int = 0
    n_aliases: int = 0
    n_differentiated: int = 0
    states: list[str] = field(default_factory=list)
    dummy_derivatives: list[str] = field(default_factory=list)
    blocks: list[dict] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def timed(self, step: str):
        """Add the seconds of the ``with`` body to ``timings[step]``."""
        started = time.perf_counter()
        try:
            yield
        finally:
            self.timings[step] = self.timings.get(step, 0.0) + time.perf_counter() - started

    def summary(self) -> str:
        sizes = [b["size"] for b in self.blocks]
        nonlinear = sum(1 for b in self.blocks if b["kind"] == "newton")
        return (f"{self.n_flat_variables} variables, {self.n_flat_equations} equations; "
                f"{self.n_aliases} aliases eliminated; {self.n_differentiated} equations "
                f"differentiated (index reduction); {len(self.states)} states; "
                f"{len(self.blocks)} blocks (largest {max(sizes, default=0)}, "
                f"{nonlinear} solved by Newton)")


# ------------------------------------------------------------------------------- helpers
def _vec(xs) -> ca.SX:
    xs = list(xs)
    return ca.vertcat(*xs) if xs else ca.SX(0, 1)


def _rows_of(sp: ca.Sparsity) -> list[list[int]]:
    """Column indices per row of a sparsity pattern (CSR from CasADi's CCS)."""
    n_rows = sp.size1()
    rows: list[list[int]] = [[] for _ in range(n_rows)]
    colind, row = sp.colind(), sp.row()
    for c in range(sp.size2()):
        for k in range(colind[c], colind[c + 1]):
            rows[row[k]].append(c)
    return rows


def _owner_label(flat: FlatSystem, name: str) -> str:
    return name.rsplit(".", 1)[0] if "." in name else "(the system itself)"


def _group(items: list[tuple[str, str]]) -> str:
    """``owner: a, b; owner2: c`` from (owner, text) pairs, in order of appearance."""
    by: dict[str, list[str]] = {}
    for owner, text in items:
        by.setdefault(owner, []).append(text)
    return "; ".join(f"{o}: {', '.join(ts)}" for o, ts in by.items())


# ------------------------------------------------------------------------------- aliases
class _Aliases:
    """Union-find of ``a = sign * root`` with an optional known binding of each root."""

    def __init__(self, n: int, rank: list[tuple]):
        self.parent = list(range(n))
        self.sign = [1.0] * n
        self.binding: list[ca.SX | None] = [None] * n
        self.rank = rank

    def resolve(self, a: int) -> tuple[int, float]:
        s = 1.0
        while self.parent[a] != a:
            s *= self.sign[a]
            a = self.parent[a]
        return a, s

    def union(self, a: int, b: int, k: float) -> bool:
        """Record ``a = k * b``; False when it adds nothing or contradicts (keep the equation)."""
        ra, sa = self.resolve(a)
        rb, sb = self.resolve(b)
        if ra == rb:
            return False
        if self.binding[ra] is not None and self.binding[rb] is not None:
            return False
        # sa*ra = k*sb*rb
        if self.rank[ra] >= self.rank[rb]:
            self.parent[rb], self.sign[rb] = ra, sa / (k * sb)
            if self.binding[rb] is not None:
                self.binding[ra] = self.binding[rb] * (k * sb / sa)
        else:
            self.parent[ra], self.sign[ra] = rb, k * sb / sa
            if self.binding[ra] is not None:
                self.binding[rb] = self.binding[ra] * (sa / (k * sb))
        return True

    def bind(self, a: int, expr: ca.SX) -> bool:
        ra, sa = self.resolve(a)
        if self.binding[ra] is not None:
            return False
        self.binding[ra] = expr / sa
        return True


def _eliminate_aliases(flat: FlatSystem, known: tuple):
    """Aliases out. Returns (kept variable indices, kept equations, substitution lists).

    Connection equations arrive as alias records and go straight into the union-find; the
    other equations are examined in bulk (a handful of CasADi calls for the whole system, not
    a few per equation): a row with one or two unknowns, no derivative, constant coefficients
    and a constant (or known) remainder is an alias or a binding.
    """
    uv = [fv.info for fv in flat.unknowns]
    n = len(uv)
    syms = [i.sym for i in uv]
    index = {s.element_hash(): j for j, s in enumerate(syms)}
    differentiated = [i.der is not None for i in uv]
    rank = [(differentiated[j], STATE_SELECT.index(uv[j].state_select), uv[j].fixed, -j)
            for j in range(n)]
    al = _Aliases(n, rank)
    kept_eqs: list[Equation] = []
    general: list[Equation] = []
    for q in flat.equations:
        if q.alias is None:
            general.append(q)
            continue
        a, b, k = q.alias
        ja = index.get(a.element_hash())
        if b is None:
            done = ja is not None and al.bind(ja, ca.SX(k))
        else:
            jb = index.get(b.element_hash())
            done = ja is not None and jb is not None and al.union(ja, jb, k)
        if not done:
            kept_eqs.append(q.materialize())
    if general:
        kept_eqs += _bulk_aliases(general, syms, uv, differentiated, al, known)
    kept = []
    sub_from, sub_to = [], []
    alias_of: dict[int, tuple[int, float]] = {}
    bound_of: dict[int, ca.SX] = {}
    for j in range(n):
        r, s = al.resolve(j)
        b = al.binding[r]
        if b is not None:
            bound_of[j] = s * b
        elif r != j:
            alias_of[j] = (r, s)
        else:
            kept.append(j)
    # a root inheriting a differentiated member becomes differentiated
    for j, (r, s) in alias_of.items():
        if uv[j].der is not None and uv[r].der is None:
            uv[r].der = ca.SX.sym(f"der({syms[r].name()})")
    for j, (r, s) in alias_of.items():
        sub_from.append(syms[j])
        sub_to.append(syms[r] if s == 1.0 else s * syms[r])
        if uv[j].der is not None:
            sub_from.append(uv[j].der)
            sub_to.append(uv[r].der if s == 1.0 else s * uv[r].der)
    for j, b in bound_of.items():
        sub_from.append(syms[j])
        sub_to.append(b)
        if uv[j].der is not None:
            sub_from.append(uv[j].der)
            sub_to.append(ca.jacobian(b, TIME) if ca.depends_on(b, TIME) else ca.SX(0))
    if sub_from and kept_eqs:
        new = ca.substitute([_vec(q.residual for q in kept_eqs)], [_vec(sub_from)],
                            [_vec(sub_to)])[0]
        for q, r in zip(kept_eqs, ca.vertsplit(new)):
            q.residual = r
    return kept, kept_eqs, sub_from, sub_to, alias_of, bound_of


def _bulk_aliases(eqs: list[Equation], syms: list, uv: list, differentiated: list,
                  al: "_Aliases", known: tuple) -> list[Equation]:
    """The equations of ``eqs`` that are not aliases or bindings (those go into ``al``)."""
    x = _vec(syms)
    ders = _vec(i.der for i in uv if i.der is not None)
    kvec = _vec([known[0], known[1], known[2]])
    res = _vec(q.residual for q in eqs)
    rows = _rows_of(ca.jacobian_sparsity(res, x))
    drows = _rows_of(ca.jacobian_sparsity(res, ders)) if ders.numel() else [[]] * len(rows)
    cand = [r for r in range(len(eqs)) if not drows[r] and 1 <= len(rows[r]) <= 2]
    if not cand:
        return list(eqs)
    rc = res[cand]
    jc = ca.jacobian(rc, x)
    rest = rc - ca.mtimes(jc, x)
    everything = _vec([x, ders, kvec])
    jnz = jc.nz[:] if jc.nnz() else ca.SX(0, 1)
    jdep = _rows_of(ca.jacobian_sparsity(jnz, everything)) if jc.nnz() else []
    rdep_x = _rows_of(ca.jacobian_sparsity(rest, _vec([x, ders])))
    rdep_k = _rows_of(ca.jacobian_sparsity(rest, kvec))
    zeros = ca.DM.zeros(everything.numel())
    coefficients = ca.Function("alias_coefficients", [everything], [jnz])
    jval = np.array(coefficients(zeros)).ravel() if jc.nnz() else np.zeros(0)
    rval = np.array(ca.Function("alias_remainders", [everything], [rest])(zeros)).ravel()
    sp = jc.sparsity()
    colind, rowidx = sp.colind(), sp.row()
    coef: dict[int, list[tuple[int, float, bool]]] = {}
    for c in range(sp.size2()):
        for k in range(colind[c], colind[c + 1]):
            coef.setdefault(rowidx[k], []).append((c, float(jval[k]), not jdep[k]))
    keep = set(range(len(eqs)))
    for i, r in enumerate(cand):
        terms = coef.get(i, [])
        if rdep_x[i] or not terms or not all(const for _, _, const in terms):
            continue
        done = False
        if len(terms) == 2:
            (ja, ca_, _), (jb, cb, _) = terms
            unit = abs(ca_) == 1.0 and abs(cb) == 1.0
            if unit and not rdep_k[i] and rval[i] == 0.0:
                done = al.union(ja, jb, -cb / ca_)
        elif len(terms) == 1:
            ja, c0, _ = terms[0]
            if c0 != 0.0:
                depends_on_input = bool(rdep_k[i]) and known[1].numel() and any(
                    1 <= k <= known[1].numel() for k in rdep_k[i])
                if not (differentiated[ja] and depends_on_input):
                    value = ca.SX(-rval[i] / c0) if not rdep_k[i] else -rest[i] / c0
                    done = al.bind(ja, value)
        if done:
            keep.discard(r)
    return [eqs[r] for r in sorted(keep)]




# ------------------------------------------------------------------------------- compile
def compile_component(root: Component, name: str | None = None, *, description: str | None = None,
                      outputs="all", newton_iterations: int = 20,
                      newton_tolerance: float = 1e-9) -> FinalizedModel:
    """Compile ``root`` into a :class:`FinalizedModel` named ``name`` (default: the root's name
    or class name); see the module documentation for the steps.

    ``outputs``: ``"all"`` (every variable by its hierarchical name, as a Modelica result file
    holds them), ``"none"`` (the states only), or a list of hierarchical names.
    ``newton_iterations`` Newton steps are unrolled for each nonlinear block; a block whose last
    step is larger than ``newton_tolerance`` (relative to the variable's magnitude or nominal
    value) yields NaN, which stops a run with the time and the block's variables.
    """
    if not isinstance(root, Component):
        raise ModelError(f"compile_component needs a Component, got {type(root).__name__}")
    t_start = time.perf_counter()
    name = name or root._name or type(root).__name__
    desc = description if description is not None else (
        getattr(root, "description", "") or (type(root).__doc__ or "").strip().split("\n")[0])
    flat = flatten(root, name, desc)
    st = Structure(n_flat_variables=len(flat.unknowns), n_flat_equations=len(flat.equations))
    st.timings["flatten"] = time.perf_counter() - t_start
    c = _Compiler(flat, st, newton_iterations, newton_tolerance)
    model = c.run(outputs)
    st.timings["total"] = time.perf_counter() - t_start
    fm = model.finalize()
    fm.structure = st
    fm.diagnose = c.diagnose_function(fm)
    return fm


class _Compiler:
    def __init__(self, flat: FlatSystem, st: Structure, iterations: int, tolerance: float):
        self.flat, self.st = flat, st
        self.iterations, self.tolerance = int(iterations), float(tolerance)
        self.u = _vec(fv.sym for fv in flat.inputs)
        self.p = _vec(fv.sym for fv in flat.parameters + flat.discretes)
        self.known = (TIME, self.u, self.p)
        self.modes: list[dict] = []

    def _p0(self) -> list[float]:
        """The values of ``self.p``: the parameters, the discretes' starts, the modes."""
        return ([float(fv.info.value) for fv in self.flat.parameters]
                + [fv.info.start for fv in self.flat.discretes]
                + [md["value"] for md in self.modes])

    # ---------------------------------------------------------------------- main
    def run(self, outputs) -> Model:
        flat, st = self.flat, self.st
        with st.timed("aliases"):
            kept, eqs, sub_from, sub_to, alias_of, bound_of = _eliminate_aliases(
                flat, (TIME, self.u, self.p))
            st.n_aliases = len(alias_of) + len(bound_of)
            self.alias_from, self.alias_to = sub_from, sub_to
            self.alias_of, self.bound_of = alias_of, bound_of
        with st.timed("matching"):
            self._index_space(kept)
            self.eqs = eqs
            self._lock_modes()
            self._check_structure()
        with st.timed("index_reduction"):
            self._reduce_index()
        with st.timed("state_selection"):
            self._select_states()
        with st.timed("blt_and_solve"):
            self._sort_and_solve()
        with st.timed("model"):
            return self._model(outputs)

    # ---------------------------------------------------------------------- relations
    def _lock_modes(self) -> None:
        """Lock the relations of the unknowns in the equations as modes (module docs)."""
        cand = [q for q in self.eqs if "<" in str(q.residual)]   # cheap: most have none
        if not cand:
            return
        res = _vec(q.residual for q in cand)
        varying = [v.sym for v in self.vars]
        locked, switches, strict, modes = _lock_relations(res, [_vec(ca.symvar(res))], varying)
        if not switches:
            return
        for q, r in zip(cand, ca.vertsplit(locked)):
            q.residual = r
        per_owner: dict[str, int] = {}
        for k, sym in enumerate(ca.vertsplit(modes)):
            owner = next(q.owner for q in cand if ca.depends_on(q.residual, sym))
            per_owner[owner] = per_owner.get(owner, 0) + 1
            label = f"relation{per_owner[owner]}"
            self.modes.append(dict(sym=sym, switch=switches[k], strict=strict[k], value=0.0,
                                   name=f"{owner}.{label}" if owner else label))
        self.p = _vec(list(ca.vertsplit(self.p)) + [md["sym"] for md in self.modes])
        self.known = (TIME, self.u, self.p)

    def _event_expressions(self) -> list[ca.SX]:
        """The switching functions of the modes, then each event's indicator and reinits."""
        out = [md["switch"] for md in self.modes]
        for ev in self.flat.events:
            out += [ev.indicator] + [v for _, v in ev.reinit]
        return out

    def _mode_values(self, switches: np.ndarray) -> list[float]:
        return [float(g > 0 or (g == 0 and not md["strict"]))
                for g, md in zip(switches, self.modes)]

    def _reinit_target(self, ev, target: ca.SX, msym: dict) -> tuple[ca.SX, float]:
        """The model symbol a reinit of ``target`` sets and the factor of its value."""
        flat, h = self.flat, target.element_hash()
        if h in msym:                      # a discrete variable, or a state itself
            return msym[h], 1.0
        index = {fv.sym.element_hash(): j for j, fv in enumerate(flat.unknowns)}
        j = index.get(h)
        sign = 1.0
        if j in self.alias_of:
            j, sign = self.alias_of[j]
        root = flat.unknowns[j].sym.element_hash() if j is not None else None
        states = {self.vars[k].sym.element_hash() for k in self.states}
        if root in states:
            return msym[root], 1.0 / sign
        raise ModelError(
            f"{flat.name}: {ev.origin} reinitialises {flat.name_of(target)}, which is not a "
            f"state after index reduction and state selection (the states: "
            f"{', '.join(self.st.states) or '(none)'}); declare it with "
            "state_select='always' to make it a state, or reinitialise a state")

    # ---------------------------------------------------------------------- index space
    def _index_space(self, kept: list[int]) -> None:
        flat = self.flat
        self.vars: list[Unknown] = []
        for j in kept:
            fv = flat.unknowns[j]
            k = len(self.vars)
            self.vars.append(Unknown(fv.sym, fv.name, 0, k, fv.info))
            if fv.info.der is not None:
                d = len(self.vars)
                self.vars.append(Unknown(fv.info.der, fv.name, 1, k, fv.info, integral=k))
                self.vars[k].der = d

    def _incidence(self, exprs: list[ca.SX], cols: list[int]) -> list[list[int]]:
        if not exprs:
            return []
        sp = ca.jacobian_sparsity(_vec(exprs), _vec(self.vars[j].sym for j in cols))
        return [[cols[c] for c in row] for row in _rows_of(sp)]

    def _check_structure(self) -> None:
        """Equations against variable classes (a variable and its derivatives count once)."""
        flat = self.flat
        cols = list(range(len(self.vars)))
        self.rows = self._incidence([q.residual for q in self.eqs], cols)
        bases = sorted({v.base for v in self.vars})
        pos = {b: i for i, b in enumerate(bases)}
        class_rows = [sorted({pos[self.vars[c].base] for c in row}) for row in self.rows]
        m = max_matching(class_rows, len(bases))
        unmatched_rows = [r for r, c in enumerate(m.match_row) if c == -1]
        unmatched_cols = [c for c, r in enumerate(m.match_col) if r == -1]
        empty = [r for r, row in enumerate(class_rows) if not row]
        if not unmatched_rows and not unmatched_cols:
            return
        over_r, over_c, under_r, under_c = dm_parts(class_rows, len(bases), m)
        parts = []
        if unmatched_cols:
            names = [self.vars[bases[c]].name for c in sorted(under_c)]
            parts.append(f"under-determined: no equation determines "
                         f"{len(unmatched_cols)} of the variables "
                         + _group([(_owner_label(flat, n), n.rsplit('.', 1)[-1]) for n in names]))
        if unmatched_rows:
            eqtexts = [(self.eqs[r].owner or "(the system itself)",
                        f"{self.eqs[r].origin} [{self.eqs[r].text(50)} = 0]")
                       for r in sorted(over_r)]
            extra = f" ({len(empty)} of them involve no unknown at all)" if empty else ""
            parts.append(f"over-determined: {len(unmatched_rows)} equation(s) too many among "
                         + _group(eqtexts) + extra)
        raise ModelError(f"{flat.name} is structurally singular ({len(self.eqs)} equations, "
                         f"{len(bases)} unknowns): " + " | ".join(parts)
                         + "; add the missing equations or connections, or remove the "
                         "redundant ones (a ground, a fixed flange, a second source)")

    # ---------------------------------------------------------------------- Pantelides
    def _reduce_index(self) -> None:
        flat = self.flat
        self.eq_order = [0] * len(self.eqs)
        self.eq_parent = [-1] * len(self.eqs)
        var_der = [v.der for v in self.vars]

        def new_var(j: int) -> int:
            v = self.vars[j]
            if v.der != -1:
                return v.der
            d = len(self.vars)
            sym = ca.SX.sym(f"der{v.order + 1}({v.name})")
            self.vars.append(Unknown(sym, v.name, v.order + 1, v.base, v.info, integral=j))
            v.der = d
            var_der.append(-1)
            return d

        def new_eq(r: int) -> int:
            q = self.eqs[r]
            row = self.rows[r]
            e = q.residual
            if self.u.numel() and ca.depends_on(e, self.u):
                used = [fv.name for fv in flat.inputs if ca.depends_on(e, fv.sym)]
                raise ModelError(
                    f"{flat.name}: index reduction must differentiate {q.origin} "
                    f"[{q.text(50)} = 0], which uses the input(s) {', '.join(used)} whose "
                    "derivatives are unknown; drive that part through a dynamic element (a "
                    "filter, an inertia, a spring) or prescribe it as a function of time")
            syms = _vec(self.vars[j].sym for j in row)
            ders = _vec(self.vars[self.vars[j].der].sym for j in row)
            de = ca.jtimes(e, syms, ders) if row else ca.SX(0)
            if ca.depends_on(e, TIME):
                de = de + ca.jacobian(e, TIME)
            d = len(self.eqs)
            self.eqs.append(Equation(de, q.owner, f"d/dt of {q.origin}"))
            self.rows.append(sorted(set(row) | {self.vars[j].der for j in row}))
            self.eq_order.append(self.eq_order[r] + 1)
            self.eq_parent.append(r)
            self.st.n_differentiated += 1
            return d

        try:
            self.matching, self.eq_der = pantelides(self.rows, var_der, new_var, new_eq,
                                                    max_rounds=4 * max(1, len(self.eqs)))
        except IndexReductionError as exc:
            q = self.eqs[exc.row]
            raise ModelError(f"{flat.name}: index reduction found no way to determine the "
                             f"variables of {q.origin} [{q.text(50)} = 0]; the system is "
                             "singular") from None
        for v, d in zip(self.vars, var_der):
            v.der = d

    # ---------------------------------------------------------------------- dummy derivatives
    def _start_point(self) -> tuple[ca.SX, np.ndarray]:
        syms = _vec(v.sym for v in self.vars)
        vals = np.array([v.info.start if v.order == 0 else 0.0 for v in self.vars])
        return syms, vals

    def _numeric(self, exprs: ca.SX, wrt: ca.SX) -> np.ndarray:
        syms, vals = self._start_point()
        u0 = [fv.info.start for fv in self.flat.inputs]
        p0 = self._p0()
        f = ca.Function("dummy_selection", [syms, self.u, self.p, TIME], [ca.jacobian(exprs, wrt)])
        return np.array(f(vals, u0, p0, 0.0))

    def _select_states(self) -> None:
        flat = self.flat
        differentiated = [r for r in range(len(self.eqs)) if self.eq_order[r] > 0]
        dummies: set[int] = set()
        if differentiated:
            h = [r for r in range(len(self.eqs))
                 if self.eq_order[r] > 0 and self.eq_der[r] == -1]
            cand = sorted({c for r in h for c in self.rows[r]
                           if self.vars[c].order > 0 and self.vars[c].der == -1})
            while h:
                g = self._numeric(_vec(self.eqs[r].residual for r in h),
                                  _vec(self.vars[c].sym for c in cand))
                chosen = self._choose_columns(g, cand, [self.eqs[r] for r in h])
                dummies |= set(chosen)
                h = [self.eq_parent[r] for r in h if self.eq_order[self.eq_parent[r]] > 0]
                cand = sorted({self.vars[c].integral for c in chosen
                               if self.vars[self.vars[c].integral].order > 0})
        self.dummies = dummies
        self.states = [j for j, v in enumerate(self.vars) if v.der != -1 and v.der not in dummies]
        always = [v for v in self.vars if v.order == 0 and v.info.state_select == "always"
                  and v.der != -1]
        lost = [v.name for v in always if v.der in dummies]
        if lost:
            raise ModelError(f"{flat.name}: {', '.join(lost)} cannot all be states "
                             "(state_select='always'): the constraints between them leave fewer "
                             "degrees of freedom; relax state_select on one of them")
        self.st.states = [self._state_name(j) for j in self.states]
        self.st.dummy_derivatives = [self.vars[j].label() for j in sorted(dummies)]

    def _choose_columns(self, g: np.ndarray, cand: list[int], eqs: list[Equation]) -> list[int]:
        """``g.shape[0]`` linearly independent columns, those most suited to be dummies first:
        by state_select (never, avoid, default, prefer; never 'always'), then by magnitude."""
        m = g.shape[0]
        order = sorted(range(len(cand)), key=lambda k: (
            STATE_SELECT.index(self.vars[self.vars[cand[k]].base].info.state_select),
            -np.linalg.norm(g[:, k])))
        basis: list[np.ndarray] = []
        chosen: list[int] = []
        scale = max(np.abs(g).max(initial=0.0), 1e-300)
        for k in order:
            if self.vars[self.vars[cand[k]].base].info.state_select == "always":
                continue
            col = g[:, k].astype(float).copy()
            for b in basis:
                col -= b * (b @ col)
            nrm = np.linalg.norm(col)
            if nrm > 1e-9 * scale:
                basis.append(col / nrm)
                chosen.append(cand[k])
                if len(chosen) == m:
                    return chosen
        raise ModelError(
            f"{self.flat.name}: at the start values the constraints "
            + "; ".join(f"{q.origin} [{q.text(40)} = 0]" for q in eqs[:4])
            + f" do not determine any {m} of the derivatives "
            + ", ".join(self.vars[c].label() for c in cand)
            + " (their Jacobian is singular there); give start values (guess(...)) that satisfy "
            "the constraints, away from the singular configuration")

    def _state_name(self, j: int) -> str:
        v = self.vars[j]
        if v.order == 0:
            return v.name
        head, _, last = v.name.rpartition(".")
        stem = f"der{'' if v.order == 1 else v.order}_{last}"
        return f"{head}.{stem}" if head else stem

    # ---------------------------------------------------------------------- BLT and solving
    def _sort_and_solve(self) -> None:
        flat = self.flat
        state_set = set(self.states)
        w = [j for j in range(len(self.vars)) if j not in state_set]
        if len(w) != len(self.eqs):
            raise ModelError(f"{flat.name}: after index reduction {len(self.eqs)} equations "
                             f"remain for {len(w)} unknowns; please report this system")
        wpos = {j: k for k, j in enumerate(w)}
        rows = self._incidence([q.residual for q in self.eqs], w)
        rows_w = [[wpos[c] for c in row] for row in rows]
        m = max_matching(rows_w, len(w))
        if any(c == -1 for c in m.match_row):
            over_r, _, _, under_c = dm_parts(rows_w, len(w), m)
            raise ModelError(
                f"{flat.name}: with the states {', '.join(self.st.states) or '(none)'} the "
                "equations "
                + "; ".join(f"{self.eqs[r].origin}" for r in sorted(over_r)[:6])
                + " do not determine "
                + ", ".join(self.vars[w[c]].label() for c in sorted(under_c)[:6])
                + "; the system is singular")
        # equation r depends on the equations matched to the other variables it uses
        succ = [[m.match_col[c] for c in row if c != m.match_row[r]] for r, row in
                enumerate(rows_w)]
        blocks = tarjan(len(self.eqs), succ)
        # the coefficient of each equation in its matched variable, for all equations at once
        # (one Jacobian instead of one per block), and which of them vary with the unknowns
        wsyms = _vec(self.vars[j].sym for j in w)
        diag_rows = list(range(len(self.eqs)))
        diag_cols = [m.match_row[r] for r in diag_rows]
        jac = ca.jacobian(_vec(q.residual for q in self.eqs), wsyms)
        sp = jac.sparsity()
        nz = [sp.get_nz(r, c) for r, c in zip(diag_rows, diag_cols)]
        jnz = jac.nz[:] if jac.nnz() else ca.SX(0, 1)
        own = _vec([jnz[k] if k >= 0 else ca.SX(0) for k in nz])
        varies = _rows_of(ca.jacobian_sparsity(own, wsyms)) if own.numel() else []
        self._coefficient = {r: (own[i], bool(varies[i]), wpos[w[diag_cols[i]]] in varies[i])
                             for i, r in enumerate(diag_rows)}
        self.defs_syms: list[ca.SX] = []
        self.defs_exprs: list[ca.SX] = []
        self.block_info: list[dict] = []
        for blk in blocks:
            eq_ids = blk
            var_ids = [w[m.match_row[r]] for r in blk]
            self._solve_block(eq_ids, var_ids, rows_w, w, wpos)
        self.st.blocks = [{k: b[k] for k in ("size", "kind", "variables")}
                          for b in self.block_info]

    def _solve_block(self, eq_ids, var_ids, rows_w, w, wpos) -> None:
        syms = [self.vars[j].sym for j in var_ids]
        res = [self.eqs[r].residual for r in eq_ids]
        names = [self.vars[j].label() for j in var_ids]
        if len(var_ids) == 1:
            e, s = res[0], syms[0]
            coef, varying, nonlinear = self._coefficient[eq_ids[0]]
            if not nonlinear:
                e0 = ca.substitute(e, s, ca.SX(0))
                self._define(s, -e0 / coef if not coef.is_one() else -e0)
                # a coefficient of other unknowns may vanish at run time (diagnosis)
                self.block_info.append(dict(size=1, kind="explicit", variables=names,
                                            eqs=eq_ids, vars=var_ids, varying=varying))
                return
        # tearing: solve what can be solved in sequence, tear the rest
        block_vars = set(range(len(var_ids)))
        local_rows = []
        pos = {j: k for k, j in enumerate(var_ids)}
        for r in eq_ids:
            local_rows.append({pos[w[c]] for c in rows_w[r] if w[c] in pos})
        unknown = set(block_vars)
        unsolved = set(range(len(eq_ids)))
        sequence: list[tuple[int, int, ca.SX]] = []
        tears: list[int] = []
        while unknown:
            progress = False
            for r in sorted(unsolved):
                left = local_rows[r] & unknown
                if len(left) != 1:
                    continue
                k = next(iter(left))
                e, s = res[r], syms[k]
                coef = ca.jacobian(e, s)
                if ca.depends_on(coef, s) or coef.is_zero():
                    continue
                e0 = ca.substitute(e, s, ca.SX(0))
                sequence.append((r, k, -e0 / coef))
                unknown.discard(k)
                unsolved.discard(r)
                progress = True
                break
            if not progress:
                counts = {k: sum(1 for r in unsolved if k in local_rows[r]) for k in unknown}
                k = max(sorted(unknown), key=lambda k: counts[k])
                tears.append(k)
                unknown.discard(k)
        resid_rows = sorted(unsolved)
        if len(resid_rows) != len(tears):
            raise ModelError(f"{self.flat.name}: the block of {', '.join(names)} could not be "
                             "torn consistently; please report this system")
        tear_syms = [syms[k] for k in tears]
        torn_syms = [syms[k] for _, k, _ in sequence]
        torn_defs = [d for _, _, d in sequence]
        if not tears:
            for s, d in zip(torn_syms, torn_defs):
                self._define(s, d)
            self.block_info.append(dict(size=len(var_ids), kind="explicit", variables=names,
                                        eqs=eq_ids, vars=var_ids, varying=True))
            return
        r_exprs = [res[r] for r in resid_rows]
        if torn_syms:
            _, (rv,) = ca.substitute_inplace(torn_syms, list(torn_defs), [_vec(r_exprs)], False)
        else:
            rv = _vec(r_exprs)
        tv = _vec(tear_syms)
        jac = ca.jacobian(rv, tv)
        if not ca.depends_on(jac, tv):
            r0 = ca.substitute(rv, tv, ca.DM.zeros(tv.numel()))
            sol = ca.solve(jac, -r0)
            kind = "linear"
        else:
            sol = self._newton(rv, tv, [self.vars[var_ids[k]] for k in tears])
            kind = "newton"
        for k, s in enumerate(tear_syms):
            self._define(s, sol[k])
        for s, d in zip(torn_syms, torn_defs):
            self._define(s, d)
        self.block_info.append(dict(size=len(var_ids), kind=kind, variables=names, eqs=eq_ids,
                                    vars=var_ids, tears=[names[k] for k in tears],
                                    varying=True))

    def _newton(self, rv: ca.SX, tv: ca.SX, unknowns: list[Unknown]) -> ca.SX:
        free = [s for s in ca.symvar(rv) if not any(ca.is_equal(s, t) for t in
                                                    ca.vertsplit(tv))]
        z = _vec(free)
        f = ca.Function("newton_block", [tv, z], [rv, ca.jacobian(rv, tv)])
        guess = ca.DM([v.info.start if v.order == 0 else 0.0 for v in unknowns])
        nominal = ca.DM([max(v.info.nominal, 1e-300) for v in unknowns])
        x = ca.SX(guess)
        step = ca.SX.zeros(tv.numel())
        for _ in range(self.iterations):
            r, jac = f(x, z)
            step = ca.solve(jac, r)
            x = x - step
        ok = ca.SX(1)
        for k in range(tv.numel()):
            ok = ca.logic_and(ok, ca.fabs(step[k]) <= self.tolerance * (ca.fabs(x[k])
                                                                           + nominal[k]))
        return ca.if_else(ok, x, ca.SX.nan(tv.numel()))

    def _define(self, s: ca.SX, expr: ca.SX) -> None:
        self.defs_syms.append(s)
        self.defs_exprs.append(expr)

    # ---------------------------------------------------------------------- the model
    def _model(self, outputs) -> Model:
        flat, st = self.flat, self.st
        m = Model(flat.name, flat.description)
        msym = {}
        for fv in flat.parameters:
            i = fv.info
            msym[fv.sym.element_hash()] = m.parameter(fv.name, float(i.value), unit=i.unit,
                                                      min=i.min, max=i.max,
                                                      description=i.description)
        for fv in flat.inputs:
            i = fv.info
            msym[fv.sym.element_hash()] = m.input(fv.name, start=i.start, unit=i.unit,
                                                  min=i.min, max=i.max,
                                                  description=i.description)
        # every flat variable as an expression of states, inputs, parameters and time
        state_syms = [self.vars[j].sym for j in self.states]
        xdot = [self.vars[self.vars[j].der].sym for j in self.states]
        every = []
        for fv in flat.unknowns:
            every.append(fv.sym)
        n_every = len(every)
        targets = _vec(every + self._event_expressions())
        if self.alias_from:
            targets = ca.substitute([targets], [_vec(self.alias_from)], [_vec(self.alias_to)])[0]
        if self.defs_syms:
            _, (xdot_e, targets) = ca.substitute_inplace(
                self.defs_syms, list(self.defs_exprs), [_vec(xdot), targets], False)
        else:
            xdot_e = _vec(xdot)
        self.xdot_expr, self.all_expr = xdot_e, targets
        x0 = self._initial_values(state_syms, targets)
        if self.modes:   # the start modes: those the relations give at the initial values
            n_modes = len(self.modes)
            switches = ca.Function("start_modes", [_vec(state_syms), self.u, self.p, TIME],
                                   [targets[n_every:n_every + n_modes]])
            u0 = [fv.info.start for fv in flat.inputs]
            for _ in range(10):
                values = self._mode_values(np.array(switches(x0, u0, self._p0(), 0.0)).ravel())
                if values == [md["value"] for md in self.modes]:
                    break
                for md, value in zip(self.modes, values):
                    md["value"] = value
                x0 = self._initial_values(state_syms, targets)
        for j, k in zip(self.states, range(len(self.states))):
            v = self.vars[j]
            unit = v.info.unit if v.order == 0 else _der_unit(v.info.unit, v.order)
            msym[v.sym.element_hash()] = m.state(
                self._state_name(j), start=float(x0[k]), unit=unit,
                description=v.info.description if v.order == 0 else
                f"derivative of {v.name}")
        discretes = [(fv.sym, fv.name, fv.info) for fv in flat.discretes] + [
            (md["sym"], md["name"], None) for md in self.modes]
        for (sym, dname, info), start in zip(discretes, self._p0()[len(flat.parameters):]):
            msym[sym.element_hash()] = m.discrete(
                dname, start=start, unit=info.unit if info else "",
                min=info.min if info else -math.inf, max=info.max if info else math.inf,
                description=info.description if info else "1 while the relation holds")
        self.discrete_syms = [sym for sym, _, _ in discretes]
        src = _vec(list(state_syms) + [fv.sym for fv in flat.inputs]
                   + [fv.sym for fv in flat.parameters] + self.discrete_syms + [TIME])
        dst = _vec([msym[s.element_hash()] for s in state_syms]
                   + [msym[fv.sym.element_hash()] for fv in flat.inputs]
                   + [msym[fv.sym.element_hash()] for fv in flat.parameters]
                   + [msym[s.element_hash()] for s in self.discrete_syms] + [m.time])
        xdot_m, all_m = ca.substitute([xdot_e, targets], [src], [dst])
        for k, j in enumerate(self.states):
            m.der(msym[self.vars[j].sym.element_hash()], xdot_m[k])
        self._events(m, all_m[n_every:], msym)
        wanted = self._wanted_outputs(outputs)
        state_names = set(st.states)
        for k, fv in enumerate(flat.unknowns):
            if fv.name in state_names or fv.name not in wanted:
                continue
            i = fv.info
            m.output(fv.name, all_m[k], unit=i.unit, description=i.description)
        self.state_syms_model = [msym[s.element_hash()] for s in state_syms]
        self.discrete_syms_model = [msym[s.element_hash()] for s in self.discrete_syms]
        return m

    def _events(self, m: Model, exprs: ca.SX, msym: dict) -> None:
        """The components' events and the modes' switching events onto the model."""
        at = list(ca.vertsplit(exprs)) if exprs.numel() else []
        n_modes = len(self.modes)
        for ev in self.flat.events:
            indicator = at[n_modes]
            values = at[n_modes + 1:n_modes + 1 + len(ev.reinit)]
            del at[n_modes:n_modes + 1 + len(ev.reinit)]
            reinit = {}
            for (target, _), value in zip(ev.reinit, values):
                sym, factor = self._reinit_target(ev, target, msym)
                reinit[sym] = value if factor == 1.0 else factor * value
            m.when(indicator, direction=ev.direction, reinit=reinit, terminate=ev.terminate,
                   name=ev.name)
        for md, switch in zip(self.modes, at):
            mode = msym[md["sym"].element_hash()]
            m.when(switch, direction="rising", reinit={mode: 1.0}, name=f"{md['name']}.true")
            m.when(switch, direction="falling", reinit={mode: 0.0}, name=f"{md['name']}.false")

    def _wanted_outputs(self, outputs) -> set[str]:
        names = [fv.name for fv in self.flat.unknowns]
        if isinstance(outputs, str):
            if outputs == "all":
                return set(names)
            if outputs == "none":
                return set()
            outputs = [outputs]
        wanted = set()
        for o in outputs:
            if o not in names:
                from toolkit.names import did_you_mean
                raise ModelError(f"{self.flat.name}: outputs lists {o!r}, which is no variable of "
                                 "the system" + did_you_mean(o, names))
            wanted.add(o)
        return wanted

    # ---------------------------------------------------------------------- initialization
    def _initial_values(self, state_syms: list[ca.SX], every: ca.SX) -> np.ndarray:
        """States satisfying the ``fixed`` starts of every variable (at t = 0, with the
        default parameters); states not determined by them start at their start values."""
        flat = self.flat
        ns = len(state_syms)
        xs = _vec(state_syms)
        start = np.array([self.vars[j].info.start if self.vars[j].order == 0 else 0.0
                          for j in self.states])
        fixed_rows, fixed_names = [], []
        for k, fv in enumerate(flat.unknowns):
            if fv.info.fixed:
                fixed_rows.append(every[k] - fv.info.start)
                fixed_names.append(f"{fv.name} = {fv.info.start:g}")
        u0 = [fv.info.start for fv in flat.inputs]
        p0 = self._p0()
        if ns == 0:
            self._check_fixed(fixed_rows, fixed_names, xs, np.zeros(0), u0, p0)
            return np.zeros(0)
        # states no fixed start determines keep their start values
        g = _vec(fixed_rows)
        rows = _rows_of(ca.jacobian_sparsity(g, xs)) if fixed_rows else []
        m = max_matching(rows, ns)
        extra = [k for k in range(ns) if m.match_col[k] == -1]
        eq = list(fixed_rows) + [xs[k] - start[k] for k in extra]
        names = fixed_names + [f"{st} = {start[k]:g} (its start value)" for k, st in
                               ((k, self._state_name(self.states[k])) for k in extra)]
        gv = _vec(eq)
        f = ca.Function("init", [xs, self.u, self.p, TIME], [gv])
        # every state is matched to one fixed start or its own start value: a square system
        # (redundant fixed starts are only checked), solved by Newton with a sparse LU
        square = [r for r in range(len(eq)) if r >= len(fixed_rows) or m.match_row[r] != -1]
        solve = ca.rootfinder("initial_values", "newton",
                              ca.Function("g", [xs, _vec([self.u, self.p, TIME])],
                                          [gv[square]]),
                              {"linear_solver": "csparse", "error_on_fail": False,
                               "abstol": 1e-13, "max_iter": 100})
        x = np.array(solve(start, ca.vertcat(u0, p0, 0.0))).ravel()
        r = np.array(f(x, u0, p0, 0.0)).ravel()
        scale = 1e-8 * (1 + np.abs([self._start_of(n) for n in names]))
        bad = [k for k in range(len(r)) if not (abs(r[k]) <= scale[k])]
        if bad:
            # name the fixed starts that compete for the same states
            involved = set(bad)
            shared = {c for k in bad if k < len(rows) for c in rows[k]}
            involved |= {k for k in range(len(fixed_rows)) if shared & set(rows[k])}
            raise ModelError(f"{flat.name}: the fixed start values "
                             f"{', '.join(names[k] for k in sorted(involved))} conflict (no "
                             "state satisfies them all together with the equations); fix fewer "
                             "of them (guess(...) instead of a number) or make them consistent")
        return x

    @staticmethod
    def _start_of(text: str) -> float:
        try:
            return float(text.split(" = ", 1)[1].split(" ")[0])
        except (IndexError, ValueError):
            return 0.0

    def _check_fixed(self, rows, names, xs, x, u0, p0) -> None:
        if not rows:
            return
        f = ca.Function("fixed", [xs, self.u, self.p, TIME], [_vec(rows)])
        r = np.array(f(x, u0, p0, 0.0)).ravel()
        bad = [n for n, v in zip(names, r) if not abs(v) <= 1e-8 * (1 + abs(self._start_of(n)))]
        if bad:
            raise ModelError(f"{self.flat.name}: the fixed start values {', '.join(bad)} "
                             "contradict the equations (the system has no states to adjust); "
                             "remove them or make them consistent")

    # ---------------------------------------------------------------------- diagnosis
    def diagnose_function(self, fm: FinalizedModel):
        """``diagnose(t, x, u, p)``: in words, the block of equations that fails or nearly
        fails at that point: a solution that is not finite (a Newton solve that did not
        converge, a division by zero) or a Jacobian that has become (nearly) singular compared
        with the start values. None when every block is well determined there."""
        blocks = [b for b in self.block_info if b["kind"] != "explicit" or b["varying"]]
        cache: dict[str, ca.Function] = {}
        name = self.flat.name
        s = fm.symbols

        def function() -> ca.Function:
            if "f" not in cache:
                jacs = [ca.densify(ca.vec(ca.jacobian(
                    _vec(self.eqs[r].residual for r in b["eqs"]),
                    _vec(self.vars[j].sym for j in b["vars"])))) for b in blocks]
                _, out = ca.substitute_inplace(self.defs_syms, list(self.defs_exprs),
                                               [_vec(self.defs_syms)] + jacs, False)
                src = _vec([self.vars[j].sym for j in self.states]
                           + [fv.sym for fv in self.flat.inputs]
                           + [fv.sym for fv in self.flat.parameters]
                           + self.discrete_syms + [TIME])
                dst = _vec(list(self.state_syms_model) + list(ca.vertsplit(s["u"]))
                           + list(ca.vertsplit(s["p"])) + self.discrete_syms_model
                           + [s["t"]])
                out = ca.substitute(out, [src], [dst])
                cache["f"] = ca.Function("diagnose", [s["t"], s["x"], s["u"], s["p"]], out)
                cache["ref"] = None
            return cache["f"]

        def smallest(jv: np.ndarray, size: int) -> float:
            m = np.asarray(jv, dtype=float).reshape(size, size, order="F")
            if not np.all(np.isfinite(m)):
                return math.nan
            return float(np.linalg.svd(m, compute_uv=False).min())

        def describe(b: dict, t: float, how: str) -> str:
            eqs = "; ".join(self.eqs[r].origin for r in b["eqs"][:4])
            hint = ""
            if self.dummies:
                hint = ("; the selected states " + ", ".join(self.st.states) + " no longer "
                        "determine the other variables there (the motion left the region where "
                        "that choice is valid): make other variables states with "
                        "state_select='prefer', or start elsewhere")
            return (f"{name}: at t = {t:.9g} s {how} {', '.join(b['variables'])} ({eqs}){hint}")

        def diagnose(t, x, u, p) -> str | None:
            f = function()
            vals, *jacs = (np.array(a).ravel() for a in f.call([t, x, u, p]))
            if cache["ref"] is None:
                ref = [np.array(a).ravel() for a in f.call([0.0, fm.x0, fm.u0, fm.p])[1:]]
                cache["ref"] = [smallest(j, len(b["vars"])) for j, b in zip(ref, blocks)]
            k = 0
            for b in self.block_info:
                n = len(b["vars"])
                if not np.all(np.isfinite(vals[k:k + n])):
                    return describe(b, float(t), "the equations have no finite solution for")
                k += n
            worst, which = math.inf, None
            for b, jv, ref in zip(blocks, jacs, cache["ref"]):
                sv = smallest(jv, len(b["vars"]))
                ratio = sv / ref if ref and math.isfinite(ref) and ref > 0 else sv
                if not math.isfinite(ratio) or ratio < worst:
                    worst, which = (ratio if math.isfinite(ratio) else -1.0), b
            if which is not None and worst < 1e-2:
                return describe(which, float(t), "the Jacobian is (nearly) singular for")
            return None

        return diagnose


def _der_unit(unit: str, order: int) -> str:
    if not unit:
        return f"1/s{order if order > 1 else ''}"
    return f"{unit}/s{order if order > 1 else ''}"


COMPILER[:] = [compile_component]

__all__ = ["compile_component", "Structure"]
