"""Graph walks over ``{node: successors}`` mappings, shared by the diagram checks (algebraic
loops, evaluation order) and the diagram drawing (columns).

A bottom module: it imports nothing from the toolkit. Every walk is linear in the nodes and
edges it visits.
"""

from __future__ import annotations

from typing import Hashable, Iterable, Iterator, Mapping


def depth_first(graph: Mapping, roots: Iterable) -> Iterator[tuple[str, object, object, list]]:
    """Walk ``graph`` (node -> successors) depth-first from each unvisited root, in order.

    Yields every edge as ``(kind, src, dst, path)``: ``"tree"`` (dst first reached), ``"back"``
    (dst is on ``path``, the current DFS path ending at src: the edge closes the cycle
    ``path[on_path(path, dst):]``) or ``"other"`` (dst already finished). ``path`` is live: copy
    it to keep it.
    """
    state: dict = {}
    for root in roots:
        if root in state:
            continue
        state[root] = 1
        path, stack = [root], [iter(graph[root])]
        while stack:
            node, nxt = path[-1], next(stack[-1], None)
            if nxt is None:
                state[node] = 2
                stack.pop()
                path.pop()
            elif nxt not in state:
                yield "tree", node, nxt, path
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(graph[nxt]))
            else:
                yield ("back" if state[nxt] == 1 else "other"), node, nxt, path


def on_path(path: list, node: Hashable) -> int:
    """Where ``node`` is on the DFS ``path`` of a back edge, searched from the end (the cost
    of the cycle it closes, not of the path before it)."""
    for k in range(len(path) - 1, -1, -1):
        if path[k] == node:
            return k
    raise ValueError(f"{node!r} is not on the path")


def longest_paths(graph: Mapping) -> dict:
    """``{node: edges on the longest path into it}`` of a DAG, in Kahn's order (a node on a
    cycle, and what follows it, keeps the longest path from the nodes before the cycle)."""
    indeg = dict.fromkeys(graph, 0)
    for succ in graph.values():
        for n in succ:
            indeg[n] += 1
    length = dict.fromkeys(graph, 0)
    ready = [n for n, k in indeg.items() if k == 0]
    while ready:
        n = ready.pop()
        for m in graph[n]:
            length[m] = max(length[m], length[n] + 1)
            indeg[m] -= 1
            if indeg[m] == 0:
                ready.append(m)
    return length


def strong_components(graph: Mapping) -> dict:
    """``{node: component number}``: nodes with one number reach each other (Tarjan's
    algorithm, iterative)."""
    index: dict = {}
    low: dict = {}
    comp: dict = {}
    stack: list = []
    count = 0
    for root in graph:
        if root in index:
            continue
        index[root] = low[root] = len(index)
        stack.append(root)
        work = [(root, iter(graph[root]))]
        while work:
            node, nexts = work[-1]
            nxt = next(nexts, None)
            if nxt is None:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    while True:
                        member = stack.pop()
                        comp[member] = count
                        if member == node:
                            break
                    count += 1
            elif nxt not in index:
                index[nxt] = low[nxt] = len(index)
                stack.append(nxt)
                work.append((nxt, iter(graph[nxt])))
            elif nxt not in comp:  # on the stack
                low[node] = min(low[node], index[nxt])
    return comp


__all__ = ["depth_first", "on_path", "longest_paths", "strong_components"]
