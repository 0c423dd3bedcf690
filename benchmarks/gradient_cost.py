"""What does the gradient of a run metric cost, in runs? Forward vs adjoint vs finite differences.

Measured side by side on one diagram (a PD servo of a mass–spring–damper with a bank of ``n``
first-order filters of the error whose outputs are weighted into the force: ``2 n + 9`` runtime
parameters, ``n + 2`` states, RK4): the metric ``ise(e.y[0])`` and its gradient with respect to
the first 1, 10 and 100 filter weights, by

* **one run**: ``toolkit.simulate`` of the same compiled step, recording the metric's signal;
* **adjoint**: ``toolkit.sensitivity`` in adjoint mode (a forward pass storing the states, one
  backward pass);
* **forward**: ``toolkit.sensitivity`` in forward mode (tangent passes of up to 8 directions);
* **central FD**: two ``toolkit.simulate`` runs per parameter.

Compilation is excluded (every library is built before timing; the cold compile times are
printed separately). Best of ``--repeats`` alternating rounds.

    python benchmarks/gradient_cost.py [--filters 100] [--steps 5000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from toolkit import Model
from toolkit.blocks import Constant, Gain, Integrator, PlantBlock, Product, Sum
from toolkit.diagram import Diagram
from toolkit.sensitivity import Run, parse_metric, sensitivity
from toolkit.simulation import simulate

METRIC = "ise(e.y[0])"


def servo_with_filter_bank(n: int) -> Diagram:
    """PD control of a mass–spring–damper plus Σ w_i z_i, dz_i/dt = −a_i z_i + e_x."""
    m = Model("MassSpringDamper")
    mass, c, s = m.parameter("m", 1.0), m.parameter("c", 0.4), m.parameter("s", 2.0)
    x, v, f = m.state("x", start=0.2), m.state("v"), m.input("f")
    m.der(x, v)
    m.der(v, (f - c * v - s * x) / mass)
    d = Diagram("gradient_cost_servo", 1e-3)
    d.add(PlantBlock("plant", m.finalize(), inputs={"f": ["f"]}, outputs={"state": ["x", "v"]}),
          Constant("r", [1.0, 0.0]), Sum("e", "+-", width=2), Gain("K", [[6.0, 2.5]]),
          Gain("ex", [[1.0, 0.0]], continuous_time=True),
          Gain("spread", np.ones((n, 1)), continuous_time=True),
          Constant("rates", np.linspace(0.5, 5.0, n)),
          Product("decay", "**", width=n, continuous_time=True),
          Sum("filter_in", "+-", width=n, continuous_time=True),
          Integrator("bank", np.zeros(n)), Gain("w", np.full((1, n), 0.1 / n)),
          Sum("force", "++"))
    d.connect("r.y", "e.u1")
    d.connect("plant.state", "e.u2")
    d.connect("e.y", "K.u", "ex.u")
    d.connect("ex.y", "spread.u")
    d.connect("rates.y", "decay.u1")
    d.connect("bank.y", "decay.u2", "w.u")
    d.connect("spread.y", "filter_in.u1")
    d.connect("decay.y", "filter_in.u2")
    d.connect("filter_in.y", "bank.u")
    d.connect("K.y", "force.u1")
    d.connect("w.y", "force.u2")
    d.connect("force.y", "plant.f")
    return d


def best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--filters", type=int, default=100)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    os.environ.setdefault("TOOLKIT_BUILD_DIR", tempfile.mkdtemp(prefix="gradient_cost_"))
    flat = servo_with_filter_bank(args.filters).flatten()
    run = Run.of(flat, args.steps)
    metric = parse_metric(METRIC)
    counts = [c for c in (1, 10, 100) if c <= args.filters]
    names = {c: [f"w.k[{i}]" for i in range(c)] for c in counts}

    def one_run(p=run.p):
        res = simulate(flat, run.n_steps, p=p, record=[metric.signal], progress=False)
        return metric.evaluate(res[metric.signal], flat.sample_time, res.time)[0]

    def fd(count):
        for i in flat.params.locate("w.k")[1] + np.arange(count):
            h = 1e-6
            up, down = run.p.copy(), run.p.copy()
            up[i] += h
            down[i] -= h
            one_run(up), one_run(down)

    compile_times = {}
    for mode, count in (("adjoint", 1), ("forward", 1), ("forward", 10)):
        start = time.perf_counter()
        sensitivity(run, METRIC, names[count], mode=mode)
        compile_times[f"{mode} ({min(count, 8)} dir.)"] = time.perf_counter() - start
    start = time.perf_counter()
    one_run()
    compile_times["plain run"] = time.perf_counter() - start

    check_adj = sensitivity(run, METRIC, names[counts[-1]], mode="adjoint").gradient
    check_fwd = sensitivity(run, METRIC, names[counts[-1]], mode="forward").gradient
    agree = float(np.max(np.abs(check_adj - check_fwd)) / np.max(np.abs(check_adj)))

    t_run = best(one_run, args.repeats)
    rows = []
    for count in counts:
        t_adj = best(lambda: sensitivity(run, METRIC, names[count], mode="adjoint"),
                     args.repeats)
        t_fwd = best(lambda: sensitivity(run, METRIC, names[count], mode="forward"),
                     args.repeats)
        t_fd = best(lambda: fd(count), max(1, args.repeats // 2))
        rows.append((count, t_fwd / t_run, t_adj / t_run, t_fd / t_run))

    print(f"diagram {flat.name}: {flat.nx} states, {flat.n_params} runtime parameters, "
          f"{flat.step.n_instructions()} step instructions; {args.steps} samples; metric "
          f"{METRIC}; one run (toolkit.simulate) {t_run * 1e3:.2f} ms; best of {args.repeats}")
    print()
    print("| parameters | forward / run | adjoint / run | central FD / run |")
    print("|---:|---:|---:|---:|")
    for count, fwd, adj, fdr in rows:
        print(f"| {count} | {fwd:.1f} | {adj:.1f} | {fdr:.1f} |")
    print()
    print(f"forward and adjoint gradients (w.r.t. {counts[-1]} parameters) agree to "
          f"{agree:.1e} (relative)")
    print("cold compile + first call [s]: " + ", ".join(f"{k} {v:.2f}"
                                                          for k, v in compile_times.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
