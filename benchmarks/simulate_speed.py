"""How fast is ``toolkit.simulate``? Ratios against the limit and the alternatives, in one run.

Measured side by side on the same FlatDiagram:

* **limit**: a plain C ``main`` calling the generated step in a loop (same compiler and flags),
  timing itself with ``clock_gettime``, its signals written into a chunk-sized ring buffer that
  stays in cache; nothing can be faster than the step itself;
* **plain C, all samples kept**: the same loop writing every sample's signals into one freshly
  allocated buffer, as a C program that keeps the whole run must (and as ``simulate`` does);
* **toolkit simulate**: the generated driver loop called per chunk from Python, signals written
  into numpy buffers (compilation excluded: the library is built before timing);
* **python + compiled step**: the compiled step (``casadi.external``) called once per sample;
* **python + SX step**: the symbolic step evaluated once per sample (CasADi's virtual machine);
* **numpy** (optional): a straightforward numpy implementation given through ``--numpy``.

Also: compile time cold (empty cache) and cached (generation + hash + load).

    python benchmarks/simulate_speed.py                    # built-in demo diagram
    python benchmarks/simulate_speed.py --diagram pkg.mod:make_diagram --numpy pkg.mod:run_numpy
    python benchmarks/simulate_speed.py \
        --diagram toolkit.models.wheeled_robot.control.fig1:build_diagram \
        --arg E4 --steps 20000

``make_diagram(*args)`` returns a Diagram or FlatDiagram (``--arg`` values are passed to it);
``run_numpy(flat, n_steps)`` simulates ``n_steps`` samples from ``flat.x0`` with ``flat.p0`` in
numpy and returns its final state (compared with the toolkit's); the demo has one
(:func:`demo_numpy`), the wheeled robot's goes here when written.
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np


def demo_diagram(masses: int = 6):
    """A chain of masses and springs under sampled, saturated state feedback on the tip."""
    from toolkit import Model
    from toolkit.blocks import Gain, PlantBlock, Saturation, Step, Sum
    from toolkit.diagram import Diagram

    m = Model("MassChain")
    k = m.parameter("k", 50.0, unit="N/m", description="spring rate between masses")
    c = m.parameter("c", 0.5, unit="N.s/m", description="damping to ground")
    pos = [m.state(f"x{i}", unit="m") for i in range(masses)]
    vel = [m.state(f"v{i}", unit="m/s") for i in range(masses)]  # state order: x0.., v0..
    force = m.input("F", unit="N")
    for i in range(masses):
        left = pos[i - 1] if i else 0.0
        right = pos[i + 1] if i + 1 < masses else pos[i]
        acc = k * (left - 2 * pos[i] + right) - c * vel[i] + (force if i == masses - 1 else 0)
        m.der(pos[i], vel[i])
        m.der(vel[i], acc + 0.1 * ca.sin(pos[i]))
    plant = m.finalize()
    d = Diagram("mass_chain", 1e-3)
    names = [v.name for v in plant.states]
    # sampled state feedback: F = kr * ref - K x, saturated
    gains = np.zeros((1, plant.nx))
    gains[0, names.index(f"x{masses - 1}")], gains[0, names.index(f"v{masses - 1}")] = 80.0, 20.0
    d.add(PlantBlock("plant", plant, inputs={"F": ["F"]}, outputs={"q": names}),
          Step("ref", 0.1, 0.0, 0.5, unit="m"), Gain("kr", 80.0), Gain("K", gains),
          Sum("law", "+-", unit="N"), Saturation("sat", -50.0, 50.0, unit="N"))
    d.connect("ref.y", "kr.u")
    d.connect("plant.q", "K.u")
    d.connect("kr.y", "law.u1")
    d.connect("K.y", "law.u2")
    d.connect("law.y", "sat.u")
    d.connect("sat.y", "plant.F")
    return d


def demo_numpy(flat, n_steps: int) -> np.ndarray:
    """The demo diagram written straightforwardly in numpy (the --numpy hook's example)."""
    par = flat.params.by_name(flat.p0)
    k, c = par["plant.k"], par["plant.c"]
    gains = np.asarray(par["K.k"], dtype=float)
    step_time, before, after = par["ref.step_time"], par["ref.before"], par["ref.after"]
    lower, upper, kr = par["sat.lower"], par["sat.upper"], par["kr.k"]
    n = flat.nx // 2
    dt = flat.sample_time

    def ode(x, force):
        pos, vel = x[:n], x[n:]
        left = np.concatenate(([0.0], pos[:-1]))
        right = np.concatenate((pos[1:], pos[-1:]))
        acc = k * (left - 2 * pos + right) - c * vel + 0.1 * np.sin(pos)
        acc[-1] += force
        return np.concatenate((vel, acc))

    x = flat.x0.copy()
    for step in range(n_steps):
        t = step * dt
        ref = after if t >= step_time else before
        force = min(max(kr * ref - gains @ x, lower), upper)
        k1 = ode(x, force)
        k2 = ode(x + dt / 2 * k1, force)
        k3 = ode(x + dt / 2 * k2, force)
        k4 = ode(x + dt * k3, force)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _load(spec: str):
    module, _, attr = spec.partition(":")
    if not attr:
        raise SystemExit(f"--diagram/--numpy take 'package.module:function', got {spec!r}")
    return getattr(importlib.import_module(module), attr)


def _c_array(name: str, values: np.ndarray) -> str:
    body = ", ".join(f"{v:.17g}" for v in values) or "0"
    return f"static const double {name}[] = {{{body}}};"


def limit_loop(flat, code, n: int, chunk: int, repeats: int = 1,
               keep_all: bool = False) -> tuple[float, np.ndarray]:
    """Seconds per sample of a plain C loop over the step (best of ``repeats`` runs), and its
    final state. Signals go into a ``chunk``-row ring buffer, or with ``keep_all`` into one
    buffer of every sample (allocated inside the timed region, like a result array)."""
    rows = n if keep_all else chunk
    from toolkit.codegen import DEFAULT_OPT_FLAGS, find_compiler

    main = f"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{flat.c_name}.h"
{_c_array("x0", flat.x0)}
{_c_array("p0", flat.p0)}
{_c_array("u0", flat.u0)}
int main(void) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  {flat.c_name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg > 4 ? sz_arg : 4));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res > 3 ? sz_res : 3));
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw + 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w + 1));
  double xa[{max(flat.nx, 1)}], xb[{max(flat.nx, 1)}], *x = xa, *xn = xb, *tmp, t;
  double* sig;
  long k; int i;
  struct timespec t0, t1;
  for (i = 0; i < {flat.nx}; ++i) x[i] = x0[i];
  clock_gettime(CLOCK_MONOTONIC, &t0);
  sig = malloc(sizeof(double) * {max(flat.n_signals, 1)} * (size_t) {rows}L);
  for (k = 0; k < {n}L; ++k) {{
    t = (double) k * {flat.sample_time!r};
    arg[0] = &t; arg[1] = x; arg[2] = u0; arg[3] = p0;
    res[0] = xn; res[1] = 0; res[2] = sig + (k % {rows}L) * {flat.n_signals};
    {flat.c_name}(arg, res, iw, w, 0);
    tmp = x; x = xn; xn = tmp;
  }}
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%.9f\\n", (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec));
  for (i = 0; i < {flat.nx}; ++i) printf("%.17g\\n", x[i]);
  return 0;
}}
"""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "limit_main.c")
        src.write_text(main)
        exe = Path(tmp, "limit")
        argv = find_compiler() + list(DEFAULT_OPT_FLAGS) + ["-fPIC", "-std=c99",
                                                            f"-I{code.c_file.parent}",
                                                            str(code.c_file), str(src), "-o",
                                                            str(exe), "-lm"]
        subprocess.run(argv, check=True, capture_output=True, text=True)
        runs = [subprocess.run([str(exe)], check=True, capture_output=True,
                               text=True).stdout.split() for _ in range(repeats)]
    best = min(float(r[0]) for r in runs)
    return best / n, np.array([float(v) for v in runs[-1][1:]])


def best_of(repeats: int, fn):
    """Smallest wall time of ``repeats`` calls of ``fn`` (and its last result)."""
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--diagram", help="'package.module:function' returning a (Flat)Diagram")
    ap.add_argument("--arg", action="append", default=[],
                    help="argument passed to the --diagram function (repeatable)")
    ap.add_argument("--numpy", help="'package.module:function(flat, n_steps) -> final state'")
    ap.add_argument("--steps", type=int, default=20000, help="samples for the compiled runs")
    ap.add_argument("--python-steps", type=int, default=2000,
                    help="samples for the per-sample Python runs (timed per sample)")
    ap.add_argument("--repeats", type=int, default=5, help="best of this many runs")
    args = ap.parse_args(argv)

    # a fresh build dir, so the first compilation is really cold
    os.environ["TOOLKIT_BUILD_DIR"] = tempfile.mkdtemp(prefix="toolkit_bench_")
    from toolkit.diagram import Diagram
    from toolkit.simulation import DEFAULT_CHUNK, compile_step, simulate, simulate_python

    factory = _load(args.diagram) if args.diagram else demo_diagram
    make = lambda: factory(*args.arg)  # noqa: E731
    built = make()
    flat = built.flatten() if isinstance(built, Diagram) else built
    n, n_py = args.steps, min(args.python_steps, args.steps)
    print(f"diagram {flat.name}: {flat.nx} states, {flat.n_signals} signals, "
          f"{flat.step.n_instructions()} SX instructions; {n} samples (python paths: {n_py})")

    cold, compiled = best_of(1, lambda: compile_step(flat))
    again = make()
    flat_again = again.flatten() if isinstance(again, Diagram) else again
    cached, _ = best_of(1, lambda: compile_step(flat_again))
    print(f"compile: cold {cold:.3f} s, cached {cached:.3f} s (cold/cached = {cold / cached:.0f}x)")

    # the machine is shared: alternate the two fast paths and keep the best of each
    limit = t_sim = t_keep = float("inf")
    for _ in range(args.repeats):
        t_limit, x_limit = limit_loop(flat, compiled.code, n, DEFAULT_CHUNK, 1)
        t_all, _ = limit_loop(flat, compiled.code, n, DEFAULT_CHUNK, 1, keep_all=True)
        t_run, res = best_of(1, lambda: simulate(flat, n, progress=False))
        limit, t_sim, t_keep = min(limit, t_limit), min(t_sim, t_run / n), min(t_keep, t_all)
    t_ext, _ = best_of(1, lambda: simulate_python(flat, n_py, function=compiled.external))
    t_sx, _ = best_of(1, lambda: simulate_python(flat, n_py))
    rows = [("plain C loop (limit)", limit), ("plain C, all samples kept", t_keep),
            ("toolkit simulate", t_sim),
            ("python + compiled step", t_ext / n_py), ("python + SX step", t_sx / n_py)]
    run_numpy = _load(args.numpy) if args.numpy else None if args.diagram else demo_numpy
    if run_numpy is not None:
        t_np, x_np = best_of(1, lambda: run_numpy(flat, n_py))
        rows.append(("numpy implementation", t_np / n_py))
        x_ref = simulate(flat, n_py, progress=False, record=[]).metadata["x_final"]
        print(f"numpy final state after {n_py} samples: max |difference| to toolkit "
              f"{np.max(np.abs(np.asarray(x_np) - x_ref)):.3g}")
    same = np.array_equal(np.asarray(res.metadata["x_final"]), x_limit)
    print(f"final state: toolkit simulate {'==' if same else '!='} plain C loop (bitwise)")
    print(f"{'path':<26}{'us/sample':>12}{'x limit':>10}{'x simulate':>12}")
    for name, sec in rows:
        print(f"{name:<26}{sec * 1e6:>12.3f}{sec / limit:>10.2f}{sec / t_sim:>12.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
