"""How the closed loop's generated code and speed grow with the Elman networks' size.

E4 with ENN+fuzzy (two Elman compensators, per-axis outputs) for n hidden neurons each, measured
side by side in one run, every build in its own process with an empty cache:

* **C**: size of the generated step's C source [kB];
* **build**: cold build [s]: assemble and flatten the diagram, generate C, compile (peak RSS of
  that process [MB]);
* **loop**: µs per sample of ``toolkit.simulate`` of the closed loop (best of ``--repeats``);
* **numpy**: µs per sample of numpy (BLAS) evaluating the same network equations for both
  networks, forward pass and learning step, timed alternately with the loop in the same process (z = [u; c; 1], h = tanh(A z), Φ = Φ_max tanh(C ĥ),
  A += δ_a zᵀ, C += δ_y ĥᵀ): the floor for the dense linear algebra alone, without the plant,
  the controller or the integrator.

Shapes (``ElmanCompensator.code_shape``): *inline* substitutes the networks' SX into the one
step (every scalar operation a line of C: today's shape up to 8 neurons); *called* makes each
network an MX graph of matrix loops in an MX step whose other blocks stay SX stages. ``auto`` picks inline up to
``INLINE_MAX_HIDDEN`` neurons. Inline is built only up to 32 neurons (at 80 it took 632 s and
2.4 GB).

    python benchmarks/enn_scaling.py                 # n = 8, 32, 128, 400
    python benchmarks/enn_scaling.py --sizes 8 32 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

#: Largest network built inline (larger ones take minutes and gigabytes to compile).
INLINE_LIMIT = 32


def _one(n: int, shape: str, repeats: int) -> dict:
    """Build and time one configuration (runs in a child process with its own build dir)."""
    os.environ["TOOLKIT_BUILD_DIR"] = tempfile.mkdtemp(prefix="toolkit_enn_")
    from toolkit.models.wheeled_robot.control import fig1
    from toolkit.models.wheeled_robot.control.blocks import ElmanCompensator
    from toolkit.simulation import compile_step, simulate

    ElmanCompensator.INLINE_MAX_HIDDEN = 10**9 if shape == "inline" else 0
    start = time.perf_counter()
    build = fig1.assemble("E4", "enn_fpd", {"enn_hidden": n})
    flat = build.diagram.flatten()
    compiled = compile_step(flat)
    seconds = time.perf_counter() - start
    x0, p = fig1.run_vectors(build, flat)
    record = flat.recorded
    run = lambda steps: simulate(flat, steps, x0=x0, p=p, record=record,  # noqa: E731
                                 progress=False)
    probe = time.perf_counter()
    run(200)
    per_sample = (time.perf_counter() - probe) / 200
    steps = int(min(20000, max(200, 0.3 / per_sample)))
    floor_steps = 200 if n >= 128 else 1000
    # the machine is shared: alternate the loop and its numpy floor, keep the best of each
    best = floor = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(steps)
        best = min(best, (time.perf_counter() - t0) / steps)
        floor = min(floor, numpy_networks(n, floor_steps, 1))
    return {"n": n, "shape": shape, "c_bytes": compiled.code.c_file.stat().st_size,
            "build_s": seconds, "loop_us": best * 1e6, "numpy_us": floor,
            "flags": " ".join(compiled.library.flags)}


def _child(n: int, shape: str, repeats: int) -> dict:
    """:func:`_one` in a fresh process; adds its peak RSS [MB]."""
    proc = subprocess.Popen([sys.executable, __file__, "--one", str(n), shape,
                             "--repeats", str(repeats)], stdout=subprocess.PIPE, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"n = {n} ({shape}) failed with exit code {proc.returncode}")
    row = json.loads(out.strip().splitlines()[-1])
    row["rss_mb"] = usage.ru_maxrss / 1024
    return row


def numpy_networks(n: int, steps: int, repeats: int, *, check: bool = False) -> float:
    """µs per sample of the two networks' equations in numpy (weights packed as the toolkit
    packs them, learning every sample). ``check``: compare one step with the toolkit's."""
    from toolkit.models.wheeled_robot.control.elman import layout_for

    layout = layout_for("per_axis", n)
    n_in, n_o, split = layout.n_in, layout.n_out, n * (layout.n_in + n + 1)
    phi_max, gain = 0.3, 0.002 / 0.3
    rng = np.random.default_rng(1)
    inputs = rng.uniform(-1, 1, (steps, 2, n_in))

    def run(w, c, count):
        # views into the packed vectors: A (n × (n_in+n+1)) and C (n_out × (n+1)), column-major
        A = [wk[:split].reshape((n, n_in + n + 1), order="F") for wk in w]
        C = [wk[split:].reshape((n_o, n + 1), order="F") for wk in w]
        z, h1 = np.ones(n_in + n + 1), np.ones(n + 1)
        for k in range(count):
            for net in range(2):
                u = inputs[k, net]
                z[:n_in], z[n_in:-1] = u, c[net]
                hidden = np.tanh(A[net] @ z)
                h1[:-1] = hidden
                out = np.tanh(C[net] @ h1)
                delta_y = phi_max * (1 - out * out) * (gain * u[:n_o])
                delta_a = (1 - hidden * hidden) * (delta_y @ C[net][:, :n])
                A[net] += np.outer(delta_a, z)
                C[net] += np.outer(delta_y, h1)
                c[net] = hidden
        return w, c

    if check:
        import casadi as ca
        w0 = rng.uniform(-0.5, 0.5, layout.n_weights)
        c0 = rng.uniform(-0.5, 0.5, n)
        w1 = run([w0.copy(), w0.copy()], [c0.copy(), c0.copy()], 1)[0][0]
        sym = [ca.MX.sym(s, k) for s, k in (("w", layout.n_weights), ("u", n_in), ("c", n),
                                             ("g", n_o))]
        step = ca.Function("step", sym, [layout.dense_step(sym[0], sym[1], sym[2], phi_max,
                                                           sym[3])[2]])
        ref = np.asarray(step(w0, inputs[0, 0], c0, gain * inputs[0, 0, :n_o])).ravel()
        return float(np.max(np.abs(ref - w1)))
    best = float("inf")
    for _ in range(repeats):
        w = [rng.uniform(-0.1, 0.1, layout.n_weights) for _ in range(2)]
        c = [np.zeros(n), np.zeros(n)]
        t0 = time.perf_counter()
        run(w, c, steps)
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 32, 128, 400])
    ap.add_argument("--repeats", type=int, default=5, help="best of this many timed runs")
    ap.add_argument("--one", nargs=2, metavar=("N", "SHAPE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(_one(int(args.one[0]), args.one[1], args.repeats)))
        return 0

    from toolkit.models.wheeled_robot.control.blocks import ElmanCompensator

    diff = max(numpy_networks(n, 1, 1, check=True) for n in (8, 32))
    print(f"numpy networks == the toolkit's dense_step after one learning step: max |Δw| "
          f"{diff:.2g}")
    rows = []
    for n in args.sizes:
        shapes = ["inline", "called"] if n <= INLINE_LIMIT else ["called"]
        for shape in shapes:
            print(f"building n = {n} ({shape}) ...", file=sys.stderr, flush=True)
            rows.append(_child(n, shape, args.repeats))
    auto = ElmanCompensator.INLINE_MAX_HIDDEN
    print(f"`auto` (the default) is inline up to {auto} neurons, called above; compiler flags: "
          + "; ".join(sorted({f"{r['shape']} {r['flags'].split()[0]}" for r in rows})))
    head = (f"{'n':>5} {'shape':<7}{'C [kB]':>9}{'build [s]':>11}{'RSS [MB]':>10}"
            f"{'loop [us]':>11}{'numpy [us]':>12}{'loop/numpy':>12}  auto")
    print(head)
    for r in rows:
        chosen = (r["shape"] == "inline") == (r["n"] <= auto)
        print(f"{r['n']:>5} {r['shape']:<7}{r['c_bytes'] / 1e3:>9.1f}{r['build_s']:>11.2f}"
              f"{r['rss_mb']:>10.0f}{r['loop_us']:>11.2f}{r['numpy_us']:>12.2f}"
              f"{r['loop_us'] / r['numpy_us']:>12.2f}  {'*' if chosen else ''}")
    chosen = {r["n"]: r for r in rows if (r["shape"] == "inline") == (r["n"] <= auto)}
    checks = []
    if 400 in chosen:
        r = chosen[400]
        checks.append((f"n = 400: build {r['build_s']:.1f} s <= 10 s", r["build_s"] <= 10))
        checks.append((f"n = 400: C {r['c_bytes'] / 1e6:.2f} MB <= 2 MB", r["c_bytes"] <= 2e6))
    for n, r in sorted(chosen.items()):
        if n >= 128:
            ratio = r["loop_us"] / r["numpy_us"]
            checks.append((f"n = {n}: closed loop {ratio:.2f}x the numpy networks <= 2x",
                           ratio <= 2))
    for text, ok in checks:
        print(f"target {'met' if ok else 'MISSED'}: {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
