"""An SVG picture of a :class:`toolkit.diagram.Diagram`, drawn from its real wiring.

Plain SVG text, no drawing library: blocks are laid out in columns by signal flow (longest path
from the sources, feedback wires ignored for the layering: the outputs of plants, delays and
integrators close the loops), ordered within a column to follow their predecessors, and coloured
by category. Wires run in orthogonal segments with one lane per source port; wires that skip
columns pass above the blocks, feedback wires below. Every wire carries a ``<title>`` ``"a.y -> b.u"`` (shown as
a tooltip), every block its name, kind and ports.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING
from xml.sax.saxutils import escape, quoteattr

from toolkit.graph import depth_first, longest_paths, strong_components
from toolkit.paths import atomic_write

if TYPE_CHECKING:
    from toolkit.diagram import Diagram

BOX_W, COL_GAP, ROW_GAP, MARGIN, PORT_PITCH, HEAD, LANE = 160, 100, 44, 40, 22, 34, 8
FILL = {"source": "#e3f4e1", "sink": "#eeeeee", "function": "#ffffff", "sampled": "#e1ecf7",
        "continuous": "#fbe9d7"}


def _columns(d: "Diagram") -> dict[str, int]:
    """Column of each block: longest path over the wiring with feedback edges removed.

    Outputs of dynamic blocks (blocks with inputs whose outputs never feed through: plants,
    delays, integrators) are taken as the feedback of the loops they close, so such a block
    sits after its inputs and its outputs run back; other loops are cut where a depth-first
    walk from the sources meets them.
    """
    dynamic = {b for b, blk in d.blocks.items()
               if blk.inputs and blk.outputs and not any(blk.feedthrough(o) for o in blk.outputs)}
    # successor lists as insertion-ordered sets (dicts): one wire or many, one edge
    succ: dict[str, dict[str, None]] = {b: {} for b in d.blocks}
    for c in d.connections:
        if c.src.block not in dynamic:
            succ[c.src.block][c.dst.block] = None
    roots = [b for b, blk in d.blocks.items() if not blk.inputs] + list(d.blocks)
    forward: dict[str, dict[str, None]] = {b: {} for b in d.blocks}
    for kind, src, dst, _ in depth_first(succ, roots):
        if kind != "back":
            forward[src][dst] = None
    # a dynamic block still comes after what it feeds, when it can: unless that closes a loop,
    # which only a wire inside one strong component of all the wiring can do
    every = {b: {**nexts} for b, nexts in forward.items()}
    for c in d.connections:
        if c.src.block in dynamic:
            every[c.src.block][c.dst.block] = None
    comp = strong_components(every)
    for c in d.connections:
        if c.src.block in dynamic and c.dst.block not in forward[c.src.block]:
            if not _reaches(forward, c.dst.block, c.src.block, comp):
                forward[c.src.block][c.dst.block] = None
    return longest_paths(forward)


def _reaches(graph: dict[str, dict[str, None]], start: str, goal: str, comp: dict) -> bool:
    """Whether ``start`` reaches ``goal`` in ``graph``, searched inside their strong component
    ``comp`` of a graph holding ``graph`` (a path between them never leaves it)."""
    if comp[start] != comp[goal]:
        return False
    seen, todo = {start}, [start]
    while todo:
        node = todo.pop()
        if node == goal:
            return True
        for n in graph[node]:
            if n not in seen and comp[n] == comp[goal]:
                seen.add(n)
                todo.append(n)
    return False


def _height(block) -> int:
    return max(56, HEAD + PORT_PITCH * max(len(block.inputs), len(block.outputs), 1))


def svg_text(d: "Diagram") -> str:
    """The SVG document (deterministic text) picturing ``d``."""
    col = _columns(d)
    n_cols = max(col.values(), default=0) + 1
    columns: list[list[str]] = [[] for _ in range(n_cols)]
    for b in d.blocks:
        columns[col[b]].append(b)
    preds: dict[str, list[str]] = {b: [] for b in d.blocks}
    for c in d.connections:
        preds[c.dst.block].append(c.src.block)
    rank: dict[str, float] = {}
    for k, members in enumerate(columns):
        first = {b: i for i, b in enumerate(members)}
        mean_pred = {}
        for b in members:
            ps = [rank[p] for p in preds[b] if p in rank and col[p] < k]
            mean_pred[b] = sum(ps) / len(ps) if ps else first[b]
        members.sort(key=lambda b: (mean_pred[b], first[b]))
        for i, b in enumerate(members):
            rank[b] = i

    # Wires run in orthogonal segments. Vertical segments use lanes in the gap between two
    # columns: "out" lanes (one per source port, shared by its fan-out) right of a column,
    # "in" lanes (one per source port and destination column) left of the next. Wires that
    # skip columns cross above the blocks, feedback wires below, one channel per source port.
    out_lanes: dict[tuple[int, str], int] = {}
    in_lanes: dict[tuple[int, str], int] = {}
    over: dict[str, int] = {}
    under: dict[str, int] = {}
    lane_count = dict.fromkeys(range(-1, n_cols), 0)  # out and in lanes of each gap
    n_out = dict.fromkeys(range(n_cols), 0)
    n_in = dict.fromkeys(range(-1, n_cols), 0)
    for c in d.connections:
        cs, cd, src = col[c.src.block], col[c.dst.block], c.src.port_name
        if (cs, src) not in out_lanes:
            out_lanes[(cs, src)] = n_out[cs]
            n_out[cs] += 1
            lane_count[cs] += 1
        if cd != cs + 1:
            if (cd - 1, src) not in in_lanes:
                in_lanes[(cd - 1, src)] = n_in[cd - 1]
                n_in[cd - 1] += 1
                lane_count[cd - 1] += 1
            channel = over if cd > cs else under
            channel.setdefault(src, len(channel))
    gap = {g: max(COL_GAP, 32 + LANE * lane_count[g]) for g in range(-1, n_cols)}
    left = MARGIN + (LANE * lane_count[-1] + 16 if lane_count[-1] else 0)
    col_x = [left]
    for k in range(1, n_cols):
        col_x.append(col_x[-1] + BOX_W + gap[k - 1])
    top = MARGIN + LANE * len(over)
    pos: dict[str, tuple[int, int]] = {}
    bottom = top
    for k, members in enumerate(columns):
        y = top
        for b in members:
            pos[b] = (col_x[k], y)
            y += _height(d.blocks[b]) + ROW_GAP
        bottom = max(bottom, y - ROW_GAP)

    def port_y(b: str, port: str, side: str) -> int:
        blk = d.blocks[b]
        names = list(blk.inputs if side == "in" else blk.outputs)
        return pos[b][1] + HEAD + PORT_PITCH * names.index(port) + PORT_PITCH // 2 - 4

    def out_x(g: int, src: str) -> int:
        return col_x[g] + BOX_W + 14 + LANE * out_lanes[(g, src)]

    def in_x(g: int, src: str) -> int:
        right = col_x[g + 1] if g + 1 < n_cols else col_x[-1] + BOX_W + gap[g]
        return right - 14 - LANE * in_lanes[(g, src)]

    parts: list[str] = []
    for c in d.connections:
        src = c.src.port_name
        sx, sy = pos[c.src.block][0] + BOX_W, port_y(c.src.block, c.src.port, "out")
        dx, dy = pos[c.dst.block][0], port_y(c.dst.block, c.dst.port, "in")
        cs, cd = col[c.src.block], col[c.dst.block]
        ox = out_x(cs, src)
        cls = "wire"
        if cd == cs + 1:
            path = f"M{sx},{sy} H{ox} V{dy} H{dx}"
        else:
            if cd > cs:
                lane_y = top - 14 - LANE * over[src]
            else:
                lane_y, cls = bottom + 20 + LANE * under[src], "wire feedback"
            path = f"M{sx},{sy} H{ox} V{lane_y} H{in_x(cd - 1, src)} V{dy} H{dx}"
        label = f"{c.src} -> {c.dst}"
        width = f'<text class="width" x="{sx + 4}" y="{sy - 4}">{c.src.width}</text>' \
            if c.src.width > 1 else ""
        parts.append(f'<g class={quoteattr(cls)} data-src={quoteattr(str(c.src))} '
                     f'data-dst={quoteattr(str(c.dst))}><title>{escape(label)}</title>'
                     f'<path d="{path}" marker-end="url(#arrow)"/>{width}</g>')
    for b, blk in d.blocks.items():
        x, y = pos[b]
        h = _height(blk)
        fill = FILL.get(blk.category, "#ffffff")
        items = [f'<g class="block" data-name={quoteattr(b)} data-kind={quoteattr(blk.kind)}>',
                 f'<title>{escape(b)} ({escape(blk.kind)}, {escape(blk.category)})</title>',
                 f'<rect x="{x}" y="{y}" width="{BOX_W}" height="{h}" rx="6" fill="{fill}"/>',
                 f'<text class="name" x="{x + BOX_W // 2}" y="{y + 15}">{escape(b)}</text>',
                 f'<text class="kind" x="{x + BOX_W // 2}" y="{y + 28}">{escape(blk.kind)}</text>']
        for port in blk.inputs:
            py = port_y(b, port, "in")
            items.append(f'<text class="port in" x="{x + 5}" y="{py + 4}">'
                         f'{escape(port)}</text>')
        for port in blk.outputs:
            py = port_y(b, port, "out")
            items.append(f'<text class="port out" x="{x + BOX_W - 5}" y="{py + 4}">'
                         f'{escape(port)}</text>')
        items.append("</g>")
        parts.append("".join(items))
    width = col_x[-1] + BOX_W + gap[n_cols - 1] + MARGIN
    height = bottom + 30 + LANE * len(under) + MARGIN
    title = f"{d.name} (sample time {d.sample_time:g} s)"
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">\n'
            f'<title>{escape(title)}</title>\n'
            '<defs><marker id="arrow" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="7" '
            'markerHeight="7" orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" '
            'fill="#333"/></marker></defs>\n'
            '<style>rect{stroke:#333;stroke-width:1.2}.wire path{fill:none;stroke:#333;'
            'stroke-width:1.2}.feedback path{stroke-dasharray:5 3}.name{font-weight:bold;'
            'text-anchor:middle}.kind{fill:#555;text-anchor:middle;font-style:italic}'
            '.port.out{text-anchor:end}.width{fill:#777;font-size:9px}</style>\n'
            f'<text x="{MARGIN}" y="{MARGIN - 16}" font-size="13" font-weight="bold">'
            f'{escape(title)}</text>\n')
    return head + "\n".join(parts) + "\n</svg>\n"


def write_svg(d: "Diagram", path: Path | str) -> Path:
    """Write :func:`svg_text` of ``d`` to ``path`` atomically; returns the path."""
    path = Path(path)
    atomic_write(path, svg_text(d).encode())
    return path


__all__ = ["svg_text", "write_svg"]
