"""How the acausal pipeline scales: a chain of N masses and springs and an RC ladder of N
sections, for N = 10, 100, 1,000, 10,000 (each size in its own process, for its peak memory).

Prints, per system and N: the seconds of each step (flatten, aliases, matching, index
reduction, state selection, BLT and solving, building the Model, finalize, generating C of the
ODE, compiling it cold: what a simulation needs), the C size of the ODE and of every variable
as an output (generated, not compiled: gcc takes minutes for one function of megabytes), the
peak memory, and
the growth of each column against the previous N (a ratio near 10 per 10x N is linear). At
N = 1,000 the chain's compiled run is timed against the same ODE written by hand with the
Model API, side by side (best of alternating repeats)::

    .venv/bin/python benchmarks/acausal_scaling.py                 # N up to 10,000
    .venv/bin/python benchmarks/acausal_scaling.py --sizes 10 100  # quick
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

STEPS = ("flatten", "aliases", "matching", "index_reduction", "state_selection",
         "blt_and_solve", "model", "finalize", "generate_c", "compile")


def chain(n: int):
    """Fixed — spring — mass — spring — mass … — mass — force (N masses, N springs)."""
    from toolkit.acausal import System
    from toolkit.acausal.library import translational as T
    s = System(f"Chain{n}")
    s.add(fixed=T.Fixed(), force=T.Force())
    prev = s.fixed.flange
    for k in range(n):
        spring = s.add(**{f"spring{k}": T.Spring(c=100.0 + k % 7)})
        mass = s.add(**{f"mass{k}": T.Mass(m=1.0 + (k % 3) * 0.1)})
        s.connect(prev, spring.flange_a)
        s.connect(spring.flange_b, mass.flange_a)
        prev = mass.flange_b
    s.connect(prev, s.force.flange)
    return s


def ladder(n: int):
    """A voltage source feeding N sections of series resistor and capacitor to ground."""
    from toolkit.acausal import System
    from toolkit.acausal.library import electrical as E
    s = System(f"Ladder{n}")
    s.add(src=E.SignalVoltage(), ground=E.Ground())
    s.connect(s.src.n, s.ground.p)
    prev = s.src.p
    for k in range(n):
        r = s.add(**{f"r{k}": E.Resistor(R=10.0)})
        c = s.add(**{f"c{k}": E.Capacitor(C=1e-3)})
        s.connect(prev, r.p)
        s.connect(r.n, c.p)
        s.connect(c.n, s.ground.p)
        prev = r.n
    return s


def hand_chain(n: int):
    """The chain's ODE written by hand with the Model API (the same parameters)."""
    from toolkit import Model
    m = Model(f"HandChain{n}")
    f = m.input("f", unit="N")
    cs = [m.parameter(f"c{k}", 100.0 + k % 7) for k in range(n)]
    ms = [m.parameter(f"m{k}", 1.0 + (k % 3) * 0.1) for k in range(n)]
    s = [m.state(f"s{k}") for k in range(n)]
    v = [m.state(f"v{k}") for k in range(n)]
    for k in range(n):
        pull = -cs[k] * (s[k] - (s[k - 1] if k else 0))
        if k + 1 < n:
            pull = pull + cs[k + 1] * (s[k + 1] - s[k])
        else:
            pull = pull + f
        m.der(s[k], v[k])
        m.der(v[k], pull / ms[k])
    return m.finalize()


def one(kind: str, n: int) -> dict:
    """Build one system and return its timings (run in a fresh process)."""
    os.environ["TOOLKIT_BUILD_DIR"] = tempfile.mkdtemp(prefix="acausal_bench_")
    from toolkit.codegen import compile_shared, default_opt_flags, generate_c
    from toolkit.paths import build_dir
    system = (chain if kind == "chain" else ladder)(n)
    import toolkit.model as tm
    real = tm.Model.finalize
    spent = {}

    def timed_finalize(self):
        t0 = time.perf_counter()
        out = real(self)
        spent["finalize"] = time.perf_counter() - t0
        return out

    tm.Model.finalize = timed_finalize
    model = system.finalize()
    tm.Model.finalize = real
    row = dict(model.structure.timings)
    row["model"] = row.get("model", 0.0)
    row.update(spent)
    t0 = time.perf_counter()
    code = generate_c([model.ode], model.name, build_dir() / "bench")
    row["generate_c"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    flags = default_opt_flags([model.ode])
    compile_shared([code.c_file], model.name, opt_flags=flags)
    row["flags"] = " ".join(flags)
    row["compile"] = time.perf_counter() - t0
    row["c_bytes"] = code.c_file.stat().st_size
    outputs = generate_c([model.out], f"{model.name}_out", build_dir() / "bench")
    row["out_c_bytes"] = outputs.c_file.stat().st_size
    row["states"] = model.nx
    row["outputs"] = model.ny
    row["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return row


def run_speed(n: int, repeats: int) -> tuple[float, float]:
    """Seconds of the compiled run (10 s at 1 ms) of the acausal chain and the hand ODE."""
    from toolkit.open_loop import simulate_model
    models = [chain(n).finalize(outputs="none"), hand_chain(n)]
    inputs = [{"force.f": 1.0}, {"f": 1.0}]
    best = [float("inf")] * 2
    for _ in range(repeats):
        for k in (0, 1):
            simulate_model(models[k], duration=0.01, sample_time=1e-3, inputs=inputs[k])
            t0 = time.perf_counter()
            simulate_model(models[k], duration=10.0, sample_time=1e-3, inputs=inputs[k])
            best[k] = min(best[k], time.perf_counter() - t0)
    return best[0], best[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--speed-n", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--one", nargs=2, metavar=("KIND", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(one(args.one[0], int(args.one[1]))))
        return 0
    for kind in ("chain", "ladder"):
        print(f"\n{kind} (seconds per step; x = growth against the previous N)\n")
        head = ["N", "states", *STEPS, "total", "C kB", "cc flags", "outputs", "outputs C kB",
                "peak MB"]
        print("| " + " | ".join(head) + " |")
        print("|" + "---|" * len(head))
        prev = None
        for n in args.sizes:
            out = subprocess.run([sys.executable, __file__, "--one", kind, str(n)],
                                 capture_output=True, text=True)
            if out.returncode != 0:
                print(f"| {n:,} | failed: {out.stderr.strip().splitlines()[-1:]} |")
                continue
            row = json.loads(out.stdout.strip().splitlines()[-1])
            total = sum(row.get(s, 0.0) for s in STEPS)
            cells = [f"{n:,}", f"{row['states']:,}"]
            for s in STEPS:
                v = row.get(s, 0.0)
                grow = f" ({v / prev[s]:.0f}x)" if prev and prev.get(s, 0) > 1e-3 else ""
                cells.append(f"{v:.3f}{grow}")
            cells += [f"{total:.2f}", f"{row['c_bytes'] / 1e3:,.0f}", row["flags"],
                      f"{row['outputs']:,}", f"{row['out_c_bytes'] / 1e3:,.0f}",
                      f"{row['peak_mb']:,.0f}"]
            print("| " + " | ".join(cells) + " |", flush=True)
            prev = row
    if args.speed_n:
        a, h = run_speed(args.speed_n, args.repeats)
        print(f"\nchain N = {args.speed_n:,}, 10 s at 1 ms: acausal {a:.3f} s, hand-written Model "
              f"{h:.3f} s, ratio {a / h:.2f} (goal <= 1.2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
