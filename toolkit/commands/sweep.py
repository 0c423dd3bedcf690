"""``toolkit sweep``: many runs of one package diagram, batched, on dask, into a Parquet table.

::

    toolkit sweep balance initial_tilt robust.toml --runs 200 --seed 3 --out build/sweeps/tilt
    toolkit sweep cart_pole:balance robust.toml --scheduler tcp://10.0.0.5:8786
    toolkit sweep balance initial_tilt robust.toml --out build/sweeps/tilt --resume
    toolkit sweep balance initial_tilt robust.toml --keep worst:5,best:5,failed,max_abs_x>0.3

Writes ``OUT/results.parquet`` (one row per run), ``OUT/parts/`` (one file per finished batch),
the kept runs' signals (``OUT/kept/*.npz`` and one Rerun recording overlaying them), figures and
``OUT/summary.md``. See :mod:`toolkit.sweep.spec` for the sweep file. A model (not a diagram)
runs alone in its open-loop diagram (:meth:`toolkit.packages.Found.runnable`): its parameters
are ``plant.NAME``, its start values ``x0:plant.x``, its states and outputs the signals
``plant.out_NAME``, its inputs ``input_NAME.value``. The objective and the ``--keep`` columns
are checked before the first run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from toolkit.commands._common import add_experiment, add_option, merge_experiment


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError("give 0 (this process, no dask) or more workers")
    return n


def register(sub) -> None:
    """Add the ``sweep`` subcommand."""
    p = sub.add_parser("sweep", help="run a parameter sweep or Monte Carlo of a package diagram",
                       usage="toolkit sweep [options] DIAGRAM [EXPERIMENT] SWEEP.toml",
                       description="Many runs of one package diagram, batched, on dask, into a "
                       "Parquet table (one row per run), with figures and a summary.")
    p.add_argument("names", nargs="+", metavar="DIAGRAM [EXPERIMENT] SWEEP.toml",
                   help="the diagram (NAME, PACKAGE:NAME, FILE.py:FACTORY or glass-box "
                   "FILE.fmu; a model runs "
                   "alone, driven by its inputs, as block 'plant'), optionally one of its "
                   "package's experiments, and the sweep file")
    add_experiment(p, positional=False)
    p.add_argument("--runs", type=int, help="draws of the [random.*] axes (overrides runs =)")
    p.add_argument("--seed", type=int, help="random seed (overrides seed =)")
    add_option(p, "--out", "default: build/sweeps/<sweep file>")
    p.add_argument("--workers", type=_workers,
                   help="local dask workers (default: one per core; 0: this process, no dask, "
                   "the faster choice when the whole sweep computes in seconds: starting a "
                   "local cluster takes about 3 s)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler, "
                   "e.g. tcp://127.0.0.1:8786")
    p.add_argument("--resume", action="store_true", help="complete an interrupted sweep in --out")
    p.add_argument("--keep", metavar="SPEC", help="runs whose full signals to keep: "
                   "worst:N, best:N, failed, run:I, METRIC>VALUE or METRIC<VALUE "
                   "(comma-separated; worst and best rank by the sweep file's objective)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from toolkit.packages import resolve_run
    from toolkit.paths import build_dir
    from toolkit.sweep.outputs import keep_spec, write_outputs
    from toolkit.sweep.run import SweepSettings, run_sweep
    from toolkit.sweep.spec import SweepError

    names = list(args.names)
    if not 2 <= len(names) <= 3 or not names[-1].endswith(".toml"):
        raise SweepError("give DIAGRAM [EXPERIMENT] SWEEP.toml (the sweep file last, a .toml), "
                         f"got {' '.join(names)}")
    if args.scheduler and args.workers is not None:
        raise SweepError("--workers sizes a local cluster; with --scheduler the cluster is "
                         "yours: give one of them")
    keep = keep_spec(args.keep) if args.keep else None
    sweep_file = Path(names[-1])
    out = args.out or build_dir() / "sweeps" / sweep_file.stem
    merge_experiment(args, SweepError, names[1] if len(names) == 3 else None)
    found, experiment = resolve_run(names[0], args.experiment, error=SweepError)
    settings = SweepSettings(found, experiment, sweep_file, out,
                             args.runs, args.seed, args.workers, args.scheduler, args.resume,
                             args.keep)
    outcome = run_sweep(settings)
    files = write_outputs(outcome, keep)
    print(f"{outcome.total} runs, {outcome.failed} failed, in {outcome.seconds:.1f} s: "
          f"{outcome.table_path}")
    for f in files:
        print(f"  {f}")
    return 0
