"""Wiring cost of a block diagram against its size: N copies of a small closed loop.

Each copy is the README's PI position loop around a first-order plant, made of library blocks
(9 blocks, 11 connections): ``ref -> e(+-) -> kp, ki -> int -> pi(++) -> plant`` where the plant
``x' = (u - x) / tau`` is a Sum, a Gain and an Integrator, and ``x`` closes both loops. For
N = 10, 100 and 1,000 copies in one diagram the script times building it (blocks, ``add``,
``connect``), ``check()``, ``connection_table()``, ``render_svg`` and ``flatten()`` (which
checks again), and prints each per copy: the per-copy times of a linear implementation stay
flat as N grows (ratio ~1), a quadratic one grows with N::

    .venv/bin/python benchmarks/diagram_scaling.py [--copies 10 100 1000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

from toolkit.blocks import Constant, Gain, Integrator, Sum
from toolkit.diagram import Diagram

#: blocks and connections of one copy
BLOCKS_PER_COPY, CONNECTIONS_PER_COPY = 9, 11
STAGES = ("build", "check", "table", "svg", "flatten")


def add_copy(d: Diagram, k: int) -> None:
    """Add copy ``k`` of the PI + first-order plant loop to ``d``."""
    n = f"c{k}_"
    d.add(Constant(n + "ref", 0.1), Sum(n + "e", "+-"), Gain(n + "kp", 4.0),
          Gain(n + "ki", 2.0), Integrator(n + "int"), Sum(n + "pi", "++"),
          Sum(n + "dx", "+-", continuous_time=True), Gain(n + "tau", 1 / 0.5, continuous_time=True),
          Integrator(n + "x"))
    d.connect(n + "ref.y", n + "e.u1")
    d.connect(n + "x.y", n + "e.u2", n + "dx.u2")
    d.connect(n + "e.y", n + "kp.u", n + "ki.u")
    d.connect(n + "ki.y", n + "int.u")
    d.connect(n + "kp.y", n + "pi.u1")
    d.connect(n + "int.y", n + "pi.u2")
    d.connect(n + "pi.y", n + "dx.u1")
    d.connect(n + "dx.y", n + "tau.u")
    d.connect(n + "tau.y", n + "x.u")


def loops(copies: int) -> Diagram:
    """One diagram holding ``copies`` independent copies of the loop."""
    d = Diagram(f"loops_{copies}", sample_time=1e-3)
    for k in range(copies):
        add_copy(d, k)
    return d


def measure(copies: int, repeats: int) -> dict[str, float]:
    """Best-of-``repeats`` seconds of each stage for ``copies`` copies."""
    best = dict.fromkeys(STAGES, math.inf)
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            times = {}
            t0 = time.perf_counter()
            d = loops(copies)
            times["build"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            d.check()
            times["check"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            d.connection_table()
            times["table"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            d.render_svg(Path(tmp) / "loops.svg")
            times["svg"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            flat = d.flatten()
            times["flatten"] = time.perf_counter() - t0
            assert flat.nx == 2 * copies and len(d.connections) == CONNECTIONS_PER_COPY * copies
            best = {s: min(best[s], times[s]) for s in STAGES}
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--repeats", type=int, default=3, help="timed builds per size (best)")
    args = parser.parse_args(argv)
    loops(1).flatten()  # imports and CasADi's first Function outside the timings
    rows = []
    for copies in args.copies:
        print(f"{copies} copies ...", file=sys.stderr, flush=True)
        rows.append((copies, measure(copies, args.repeats)))
    print(f"N copies of a PI + first-order plant loop ({BLOCKS_PER_COPY} blocks, "
          f"{CONNECTIONS_PER_COPY} connections each) in one diagram; seconds, best of "
          f"{args.repeats}, and ms per copy. `flatten` checks the diagram again.\n")
    print("| copies | blocks | connections | " + " | ".join(STAGES) + " | "
          + " | ".join(f"{s} / copy" for s in STAGES) + " |")
    print("|---:" * (3 + 2 * len(STAGES)) + "|")
    for copies, t in rows:
        print(f"| {copies:,} | {BLOCKS_PER_COPY * copies:,} | {CONNECTIONS_PER_COPY * copies:,} | "
              + " | ".join(f"{t[s]:.3f} s" for s in STAGES) + " | "
              + " | ".join(f"{t[s] / copies * 1e3:.2f} ms" for s in STAGES) + " |")
    print()
    for (a, ta), (b, tb) in zip(rows, rows[1:]):
        ratios = ", ".join(f"{s} {(tb[s] / b) / (ta[s] / a):.2f}x" for s in STAGES)
        print(f"{a:,} -> {b:,} copies ({b / a:g}x): time per copy {ratios} "
              "(1x: linear; the size ratio: quadratic)")
    if len(rows) > 1:
        (a, ta), (b, tb) = rows[0], rows[-1]
        stage = max(STAGES, key=lambda s: (tb[s] / b) / (ta[s] / a))
        print(f"\nlargest growth of the time per copy from {a:,} to {b:,} copies: {stage} "
              f"{(tb[stage] / b) / (ta[stage] / a):.2f}x (linear: about 1x, quadratic: "
              f"{b / a:g}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
