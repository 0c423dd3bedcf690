"""Graph algorithms of structural analysis, on integer indices (no CasADi here).

* :func:`augment` / :func:`max_matching`: maximum bipartite matching of equations to
  variables by augmenting paths (iterative depth-first search with visit stamps, so each
  search costs what it visits and hierarchies of any depth cannot overflow the stack);
* :func:`dm_parts`: the over- and under-determined parts of a structurally singular system
  (the coarse Dulmage–Mendelsohn decomposition), for messages;
* :func:`tarjan`: strongly connected components in dependency order (the BLT blocks);
* :func:`pantelides`: Pantelides' index reduction on the structure.
"""

from __future__ import annotations

from typing import Callable, Sequence


class Matcher:
    """Augmenting-path matching of equations (rows) to variables (columns)."""

    def __init__(self, rows: list[list[int]], n_cols: int):
        self.rows = rows
        self.match_row: list[int] = [-1] * len(rows)
        self.match_col: list[int] = [-1] * n_cols
        self.stamp_col: list[int] = [0] * n_cols
        self.stamp_row: list[int] = [0] * len(rows)
        self.stamp = 0
        self.visited_rows: list[int] = []
        self.visited_cols: list[int] = []

    def grow(self, n_rows: int, n_cols: int) -> None:
        self.match_row += [-1] * (n_rows - len(self.match_row))
        self.stamp_row += [0] * (n_rows - len(self.stamp_row))
        self.match_col += [-1] * (n_cols - len(self.match_col))
        self.stamp_col += [0] * (n_cols - len(self.stamp_col))

    def augment(self, root: int, allowed: Callable[[int], bool] | None = None) -> bool:
        """Find an augmenting path from row ``root``; on success the matching grows by one.
        Rows and columns visited by the last search carry the current ``stamp`` (Pantelides'
        colouring)."""
        self.stamp += 1
        st = self.stamp
        rows, mc, mr = self.rows, self.match_col, self.match_row
        vrows, vcols = [root], []
        self.visited_rows, self.visited_cols = vrows, vcols
        # cheap assignment first: a free column in the row itself
        self.stamp_row[root] = st
        for c in rows[root]:
            if mc[c] == -1 and (allowed is None or allowed(c)):
                mc[c], mr[root] = root, c
                self.stamp_col[c] = st
                return True
        # depth-first search for an alternating path, explicit stack of (row, next position)
        stack: list[list[int]] = [[root, 0]]
        path_cols: list[int] = []
        while stack:
            top = stack[-1]
            r, pos = top
            row = rows[r]
            advanced = False
            while pos < len(row):
                c = row[pos]
                pos += 1
                if self.stamp_col[c] == st or (allowed is not None and not allowed(c)):
                    continue
                self.stamp_col[c] = st
                vcols.append(c)
                nxt = mc[c]
                if nxt == -1:
                    top[1] = pos
                    path_cols.append(c)
                    # flip the path
                    for (rr, _), cc in zip(stack, path_cols):
                        mc[cc], mr[rr] = rr, cc
                    return True
                if self.stamp_row[nxt] != st:
                    top[1] = pos
                    self.stamp_row[nxt] = st
                    vrows.append(nxt)
                    path_cols.append(c)
                    stack.append([nxt, 0])
                    advanced = True
                    break
            if not advanced:
                top[1] = pos
                stack.pop()
                if path_cols:
                    path_cols.pop()
        return False


def max_matching(rows: list[list[int]], n_cols: int) -> Matcher:
    """A maximum matching of ``rows`` (each a list of column indices)."""
    m = Matcher(rows, n_cols)
    for r in range(len(rows)):
        m.augment(r)
    return m


def dm_parts(rows: list[list[int]], n_cols: int, m: Matcher) -> tuple[set[int], set[int],
                                                                       set[int], set[int]]:
    """``(over_rows, over_cols, under_rows, under_cols)`` of a maximum matching ``m``.

    Over-determined: rows reachable from an unmatched row by alternating paths (row → its
    columns → the rows matched to them), with their columns. Under-determined: columns
    reachable from an unmatched column (column → rows using it → their matched columns).
    """
    cols_of: list[list[int]] = [[] for _ in range(n_cols)]
    for r, row in enumerate(rows):
        for c in row:
            cols_of[c].append(r)
    over_r, over_c = _alternating(rows, m.match_col,
                                  {r for r in range(len(rows)) if m.match_row[r] == -1})
    under_c, under_r = _alternating(cols_of, m.match_row,
                                    {c for c in range(n_cols) if m.match_col[c] == -1})
    return over_r, over_c, under_r, under_c


def _alternating(edges: list[list[int]], matched_to: list[int], start: set[int]
                 ) -> tuple[set[int], set[int]]:
    """Nodes reachable from ``start`` by alternating paths (a node → its neighbours → the
    nodes matched to them), and the neighbours passed."""
    reached, passed = set(start), set()
    todo = list(start)
    while todo:
        for nb in edges[todo.pop()]:
            if nb not in passed:
                passed.add(nb)
                nxt = matched_to[nb]
                if nxt != -1 and nxt not in reached:
                    reached.add(nxt)
                    todo.append(nxt)
    return reached, passed


def tarjan(n: int, succ: Sequence[Sequence[int]]) -> list[list[int]]:
    """Strongly connected components of the graph ``succ`` (node → nodes it depends on), each
    emitted after every component it depends on (iterative, linear time)."""
    index = [-1] * n
    low = [0] * n
    on_stack = [False] * n
    stack: list[int] = []
    out: list[list[int]] = []
    counter = 0
    for s in range(n):
        if index[s] != -1:
            continue
        work = [(s, 0)]
        index[s] = low[s] = counter
        counter += 1
        stack.append(s)
        on_stack[s] = True
        while work:
            v, pos = work[-1]
            nbrs = succ[v]
            if pos < len(nbrs):
                work[-1] = (v, pos + 1)
                w = nbrs[pos]
                if index[w] == -1:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack[w] = True
                    work.append((w, 0))
                elif on_stack[w]:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                u = work[-1][0]
                low[u] = min(low[u], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack[w] = False
                    comp.append(w)
                    if w == v:
                        break
                out.append(comp)
    return out


class IndexReductionError(Exception):
    """Pantelides' algorithm found no way to match an equation (structurally singular)."""

    def __init__(self, row: int):
        super().__init__(row)
        self.row = row


def pantelides(rows: list[list[int]], var_der: list[int],
               new_var: Callable[[int], int], new_eq: Callable[[int], int],
               max_rounds: int) -> tuple[Matcher, list[int]]:
    """Pantelides' algorithm on the incidence ``rows`` (mutated: rows are appended).

    ``var_der[j]`` is the variable that is the derivative of ``j`` (-1: ``j`` is a highest
    derivative); ``new_var(j)`` creates the derivative of ``j`` and returns its index (appending
    to ``var_der``), ``new_eq(l)`` the derivative of equation ``l`` (appending its incidence to
    ``rows``). Returns the matching of highest-derivative variables to the highest-order
    equations and ``eq_der`` (equation → its derivative, -1 for none).
    """
    eq_der = [-1] * len(rows)
    m = Matcher(rows, len(var_der))
    n_original = len(rows)
    for k in range(n_original):
        i = k
        rounds = 0
        while True:
            if m.augment(i, lambda c: var_der[c] == -1):
                break
            rounds += 1
            if rounds > max_rounds:
                raise IndexReductionError(k)
            colored_cols = list(m.visited_cols)
            colored_rows = list(m.visited_rows)
            for c in colored_cols:
                d = new_var(c)
                var_der[c] = d
            m.grow(len(rows), len(var_der))
            for r in colored_rows:
                d = new_eq(r)
                eq_der.append(-1)
                eq_der[r] = d
            m.grow(len(rows), len(var_der))
            for c in colored_cols:
                r = m.match_col[c]
                if r != -1:
                    m.match_col[var_der[c]] = eq_der[r]
                    m.match_row[eq_der[r]] = var_der[c]
            i = eq_der[i]
    return m, eq_der
