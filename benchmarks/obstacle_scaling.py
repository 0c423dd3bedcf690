"""Build cost and step cost of the Fig. 1 closed loop against the number of obstacles.

E4 (hybrid control along the planned path, ENN+fuzzy) with 1, 10, 100 and 1,000 obstacles on a
grid beside the route, so a path exists (the straight line) and every obstacle is still in the
force field's table. Each size is built cold, in its own empty build folder: plan the path and
wire the diagram, flatten it into one step Function, generate C and compile it; then the
compiled loop runs and the time per sample is the best of a few runs. The build must not grow
faster than the number of obstacles (the per-obstacle work is one mapped Function, a loop in
the generated C, and the path's segments are parameter tables)::

    .venv/bin/python benchmarks/obstacle_scaling.py [--counts 1 10 100 1000] [--steps 2000]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from dataclasses import replace

from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.model import force_field
from toolkit.models.wheeled_robot.model.scenario import Obstacle, load_scenario
from toolkit.simulation import compile_step, simulate


def obstacle_grid(count: int) -> tuple[Obstacle, ...]:
    """``count`` obstacles of radius 2 cm on an 8 cm grid below the start-goal line."""
    side = math.ceil(math.sqrt(count))
    return tuple(Obstacle(1.0 + 0.08 * (k % side), -0.6 - 0.08 * (k // side), 0.02)
                 for k in range(count))


def measure(count: int, steps: int, repeats: int, unrolled: bool = False) -> dict:
    """Cold build times [s] of each stage, C size [bytes] and µs per sample for ``count``
    obstacles; ``unrolled``: the field unrolled into the step whatever the count (as before
    issue 11) instead of the toolkit's choice (a loop beyond ``INLINE_OBSTACLES``)."""
    default_inline = force_field.INLINE_OBSTACLES
    force_field.INLINE_OBSTACLES = math.inf if unrolled else default_inline
    try:
        return _measure(count, steps, repeats) | {"unrolled": unrolled}
    finally:
        force_field.INLINE_OBSTACLES = default_inline


def _measure(count: int, steps: int, repeats: int) -> dict:
    scenario = replace(load_scenario("E4"), name=f"E4_{count}_obstacles",
                       obstacles=obstacle_grid(count))
    with tempfile.TemporaryDirectory() as build:
        os.environ["TOOLKIT_BUILD_DIR"] = build
        fig1._FLAT_CACHE.clear()
        started = time.perf_counter()
        build_ = fig1.assemble(scenario, "enn_fpd")
        assembled = time.perf_counter()
        exp = fig1.experiment(scenario, "enn_fpd")   # flattens (assemble again: cheap)
        flattened = time.perf_counter()
        compiled = compile_step(exp.flat)
        done = time.perf_counter()
        flatten_time = flattened - assembled - (assembled - started)
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            simulate(exp.flat, steps, x0=exp.x0, p=exp.p, progress=False)
            best = min(best, time.perf_counter() - t0)
        return {"count": count, "assemble": assembled - started, "flatten": flatten_time,
                "compile": done - flattened, "build": done - started,
                "c_bytes": compiled.code.c_file.stat().st_size,
                "instructions": exp.flat.step.n_instructions(),
                "us_per_sample": best / steps * 1e6, "n_params": exp.flat.n_params,
                "lines": build_.diagram.blocks["reference"].path_rows[0]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 10, 100, 1000])
    parser.add_argument("--steps", type=int, default=2000, help="samples per timed run")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per size (best)")
    parser.add_argument("--unrolled-up-to", type=int, default=100,
                        help="also build the unrolled field (as before) up to this count")
    args = parser.parse_args(argv)
    rows, unrolled = [], []
    for count in args.counts:
        print(f"building with {count} obstacles ...", file=sys.stderr, flush=True)
        rows.append(measure(count, args.steps, args.repeats))
        if force_field.INLINE_OBSTACLES < count <= args.unrolled_up_to:
            unrolled.append(measure(count, args.steps, args.repeats, unrolled=True))
    print(f"Field unrolled up to {force_field.INLINE_OBSTACLES} obstacles, one loop beyond "
          "(rows marked 'unrolled': the field unrolled whatever the count, as before).\n")
    print("| obstacles | field | parameters | step instructions | C source | plan + wire | "
          "flatten | generate + compile | build (cold) | µs per sample |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in sorted(rows + unrolled, key=lambda r: (r["count"], r["unrolled"])):
        field = ("unrolled" if r["unrolled"] or r["count"] <= force_field.INLINE_OBSTACLES
                 else "loop")
        print(f"| {r['count']:,} | {field} | {r['n_params']:,} | {r['instructions']:,} | "
              f"{r['c_bytes'] / 1e3:,.0f} kB | {r['assemble']:.2f} s | {r['flatten']:.2f} s | "
              f"{r['compile']:.2f} s | {r['build']:.2f} s | {r['us_per_sample']:.1f} |")
    print()
    worst = 0.0
    for a, b in zip(rows, rows[1:]):
        growth, size = b["build"] / a["build"], b["count"] / a["count"]
        worst = max(worst, growth / size)
        print(f"{a['count']:,} -> {b['count']:,} obstacles ({size:g}x): build {growth:.2f}x, "
              f"step {b['us_per_sample'] / a['us_per_sample']:.2f}x")
    for u in unrolled:
        r = next(r for r in rows if r["count"] == u["count"])
        print(f"{u['count']:,} obstacles, loop against unrolled: build "
              f"{r['build'] / u['build']:.2f}x, step {r['us_per_sample'] / u['us_per_sample']:.2f}x")
    verdict = "holds" if worst <= 1.0 else "FAILS"
    print(f"\nbuild time grows no faster than the number of obstacles: {verdict} (largest "
          f"build growth / obstacle growth = {worst:.2f})")
    return 0 if worst <= 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
