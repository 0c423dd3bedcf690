"""Graph walks over ``{node: successors}`` mappings, shared by the diagram checks (algebraic
loops) and the diagram drawing (columns).

A bottom module: it imports nothing from the toolkit.
"""

from __future__ import annotations

from typing import Iterable, Iterator, Mapping


def depth_first(graph: Mapping, roots: Iterable) -> Iterator[tuple[str, object, object, list]]:
    """Walk ``graph`` (node -> successors) depth-first from each unvisited root, in order.

    Yields every edge as ``(kind, src, dst, path)``: ``"tree"`` (dst first reached), ``"back"``
    (dst is on ``path``, the current DFS path ending at src: the edge closes the cycle
    ``path[path.index(dst):]``) or ``"other"`` (dst already finished). ``path`` is live: copy it
    to keep it.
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


__all__ = ["depth_first"]
