"""N runs of one package diagram four ways, side by side in one run: what batching and dask buy.

(a) a shell-style loop: one process per run, each loading the diagram, running it with its
    parameters through ``toolkit.simulate`` and writing the result (few runs; per run);
(b) one process calling ``toolkit.simulation.simulate`` once per run (and measuring it);
(c) ``toolkit sweep`` batched in this process (``--workers 0``);
(d) ``toolkit sweep`` batched on a running LocalCluster of 2 workers (and, for scale, the
    whole call that starts and stops its own cluster);
(e) two plain processes batching half of the runs each at the same time: no dask, the
    machine's own ceiling for two busy cores (a shared host's cores slow down when both work).

The sweep draws every scalar parameter of the diagram with a non-zero value uniformly within
±20 % (or the keys given with ``--key``). "Compute of one run" is a run's own work: its time
inside the C batch loop and its metrics (the table's ``wall_time``); the issue's targets are
(d) ≤ 1.25 × that × N / 2 cores, and (d) ≥ 1.8 × faster than (c) on 2 cores. (c) and (d)
alternate, best of ``--repeats`` each, and must give the same table (checked)::

    python benchmarks/sweep_speed.py --diagram cart_pole:balance --experiment initial_tilt
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _flat(diagram: str, experiment: str | None):
    from toolkit.diagram import Diagram
    from toolkit.packages import resolve

    found = resolve(diagram, ("diagram",))
    exp = found.package.experiment(experiment) if experiment else None
    d = found.package.diagram(found.name, exp)
    return (d.flatten() if isinstance(d, Diagram) else d), exp, found.package


def sweep_text(flat, keys: list[str] | None, runs: int, duration: float
               ) -> tuple[str, list[str]]:
    """A sweep file: each key (default: every non-zero scalar parameter) uniform within ±20 %;
    and the keys."""
    if not keys:
        keys = [s.name for s in flat.params if s.width == 1 and flat.p0[s.start] != 0.0]
    lines = [f"duration = {duration!r}", f"runs = {runs}", "seed = 1", ""]
    for key in keys:
        lines += [f'[random."{key}"]', 'distribution = "uniform"', "low = -0.2", "high = 0.2",
                  'around = "scale"', ""]
    return "\n".join(lines), keys


def single_run(diagram: str, experiment: str | None, values: dict[str, float], out: Path
               ) -> dict:
    """One run the way a script per run does it: diagram, simulate, metrics, file."""
    from toolkit.simulation import simulate

    flat, exp, package = _flat(diagram, experiment)
    res = simulate(flat, duration=exp.duration if exp else 1.0, p=values, progress=False)
    res.save(out)
    return package.metrics(res) if package.metrics else {}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--diagram", default="cart_pole:balance")
    parser.add_argument("--experiment", default="initial_tilt")
    parser.add_argument("--runs", type=int, default=200, help="runs of (b), (c), (d)")
    parser.add_argument("--shell-runs", type=int, default=4, help="runs of (a), one process each")
    parser.add_argument("--key", action="append", help="a parameter to perturb (repeatable)")
    parser.add_argument("--repeats", type=int, default=2,
                        help="alternating runs of (c) and (d); the best of each is shown")
    parser.add_argument("--single", help=argparse.SUPPRESS)   # (a): one run in this process
    parser.add_argument("--half", nargs=3, help=argparse.SUPPRESS)   # (e): SWEEP OUT SEED
    args = parser.parse_args(argv)
    if args.half:
        from toolkit.packages import resolve_run
        from toolkit.sweep.run import SweepSettings, run_sweep

        sweep, out, seed = args.half
        run_sweep(SweepSettings(*resolve_run(args.diagram, args.experiment), Path(sweep), Path(out),
                                runs=args.runs // 2, seed=int(seed), workers=0, progress=False))
        return 0
    if args.single:
        import json

        spec = json.loads(args.single)
        single_run(args.diagram, args.experiment or None, spec["values"], Path(spec["out"]))
        return 0

    import pyarrow.parquet as pq

    from toolkit.packages import resolve_run
    from toolkit.simulation import simulate
    from toolkit.sweep.run import SweepSettings, run_sweep

    flat, exp, package = _flat(args.diagram, args.experiment)
    duration = exp.duration if exp else 1.0
    tmp = Path(tempfile.mkdtemp(prefix="sweep_speed_", dir=Path("build").resolve()
                                if Path("build").is_dir() else None))
    sweep = tmp / "sweep.toml"
    text, keys = sweep_text(flat, args.key, args.runs, duration)
    sweep.write_text(text)

    def sweep_with(workers: int | None, name: str, scheduler: str | None = None):
        started = time.perf_counter()
        outcome = run_sweep(SweepSettings(*resolve_run(args.diagram, args.experiment), sweep,
                                          tmp / name,
                                          workers=workers, scheduler=scheduler,
                                          progress=False))
        return outcome, time.perf_counter() - started

    # (c) first: it compiles (cached for the others) and gives the values every way runs
    sweep_with(0, "warm")
    _, d_cold = sweep_with(2, "cold")   # a LocalCluster started and stopped by the sweep
    from dask.distributed import LocalCluster

    # (c) and (d) alternate, best of --repeats each (the machine's speed drifts by tens of per
    # cent within a minute); (d) on a running cluster whose workers have run a sweep once
    # (imports, library loaded), as a long sweep's batches find them after the first
    c = d = None
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0",
                      silence_logs=40) as cluster:
        sweep_with(None, "warm_cluster", cluster.scheduler_address)
        for i in range(args.repeats):
            c_i, c_wall_i = sweep_with(0, f"batched{i}")
            d_i, d_wall_i = sweep_with(None, f"cluster{i}", cluster.scheduler_address)
            if c is None or c_i.seconds < c.seconds:
                c, c_wall = c_i, c_wall_i
            if d is None or d_i.seconds < d.seconds:
                d, d_wall = d_i, d_wall_i
            # (e) the machine's own two-core ceiling: two plain processes, no dask, each
            # batching half of the runs at the same time
            halves = [tmp / f"half{i}{h}" for h in "ab"]
            procs = [subprocess.Popen([sys.executable, __file__, "--diagram", args.diagram,
                                       "--experiment", args.experiment or "", "--runs",
                                       str(args.runs), "--half", str(sweep), str(out), str(h)])
                     for h, out in enumerate(halves)]
            if any(p.wait() for p in procs):
                raise SystemExit("(e): a plain process failed")
            busy = float(np.mean(np.concatenate([pq.read_table(out / "results.parquet").column(
                "wall_time").to_numpy() for out in halves])))
            e_busy = busy if i == 0 else min(e_busy, busy)
    table = pq.read_table(c.table_path)
    rows = table.to_pylist()
    compute = float(np.mean(table.column("wall_time").to_numpy()))
    target_compute = c.targets[next(iter(c.targets))]
    per_run_c = c.seconds / args.runs
    same = [{k: v for k, v in r.items() if k != "wall_time"} for r in rows] == \
        [{k: v for k, v in r.items() if k != "wall_time"}
         for r in pq.read_table(d.table_path).to_pylist()]

    started = time.perf_counter()   # (b)
    for r in rows:
        res = simulate(flat, duration=duration, p={k: r[k] for k in keys}, progress=False)
        if package.metrics:
            package.metrics(res)
    b = time.perf_counter() - started

    import json

    started = time.perf_counter()   # (a)
    for i, r in enumerate(rows[:args.shell_runs]):
        spec = json.dumps({"values": {k: r[k] for k in keys}, "out": str(tmp / f"a{i}.npz")})
        subprocess.run([sys.executable, __file__, "--diagram", args.diagram, "--experiment",
                        args.experiment or "", "--single", spec], check=True)
    a = (time.perf_counter() - started) / max(args.shell_runs, 1)

    n = args.runs
    ideal = compute * n / 2
    print(f"{args.diagram} {args.experiment or ''}: {n} runs of {target_compute.n_steps} samples "
          f"({flat.nx} states), {len(keys)} parameters drawn ±20 %")
    print(f"compute of one run (the compiled loop and its metrics): {compute * 1e3:.3f} ms; "
          f"(c) and (d) best of {args.repeats} alternating")
    print()
    print(f"{'way':<44}{'per run [ms]':>14}{'N runs [s]':>12}{'vs (c)':>9}")
    for label, per_run in (("(a) one process per run (shell loop)", a),
                           ("(b) simulate() per run, one process", b / n),
                           ("(c) batched, this process", per_run_c),
                           ("(d) batched, LocalCluster of 2 workers", d.seconds / n)):
        print(f"{label:<44}{per_run * 1e3:>14.3f}{per_run * n:>12.2f}"
              f"{per_run / per_run_c:>9.2f}")
    d_busy = float(np.mean(pq.read_table(d.table_path).column("wall_time").to_numpy()))
    print()
    print(f"(d) against the ideal compute x N / 2 cores ({ideal:.2f} s): "
          f"{d.seconds / ideal:.2f} (target <= 1.25)")
    print(f"(d) speed-up over (c): {c.seconds / d.seconds:.2f} (target >= 1.8 on 2 cores)")
    print(f"compute of one run with both cores busy: {d_busy * 1e3:.3f} ms in (d)'s workers, "
          f"{e_busy * 1e3:.3f} ms in (e) two plain processes without dask (alone: "
          f"{compute * 1e3:.3f} ms)")
    print(f"so the machine's two-core ceiling is {2 * compute / e_busy:.2f}x; (d) spends "
          f"{d.seconds / (d_busy * n / 2):.2f}x the compute its workers did (dask's own "
          f"overhead: scheduling, idle tail, the client's writes)")
    print(f"whole calls incl. compile check: (c) {c_wall:.2f} s, (d) {d_wall:.2f} s, (d) with "
          f"its own cold LocalCluster (start, imports, stop) {d_cold:.2f} s; tables of (c) and "
          f"(d) {'equal' if same else 'DIFFER'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
