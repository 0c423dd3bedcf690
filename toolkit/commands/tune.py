"""``toolkit tune SPEC.toml``: optimise a diagram's runtime parameters with exact gradients.

::

    toolkit tune servo_tuning.toml --out build/tune
    toolkit tune servo_tuning.toml --values build/tune/servo_tuning_parameters.toml

SPEC is a tuning spec (see :mod:`toolkit.tune`): the diagram (or a glass-box FMU, or a
connection file: a co-simulation differentiated through its FMUs, ``docs/cosim-gradients.md``),
its experiments, the parameters with bounds, a weighted objective, constraints and solver
options. Prints one line per IPOPT iteration (objective, constraint violation) on stderr, then
the before/after table from plain simulations (smoothed metrics also in their exact form), the
constraint checks and where the gradient was a subgradient or smoothed. Writes ``<out>/<spec>_parameters.toml`` (the tuned set,
a ``[parameters]`` table that ``--values`` of ``tune`` and ``sensitivity`` and ``--params`` of
``linearize`` read), ``<out>/<spec>_comparison.txt`` and ``<out>/<spec>_comparison.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from toolkit.commands._common import add_option
from toolkit.errors import SensitivityError
from toolkit.paths import atomic_write, build_dir, writable_dir


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit tune`` with parsed ``args``."""
    from toolkit.commands._common import apply_values
    from toolkit.tune import build_runs, load_spec, tune

    spec = load_spec(args.spec)
    out = writable_dir(args.out if args.out is not None else build_dir() / "tune",
                       SensitivityError)
    runs = build_runs(spec, note=_progress)
    if args.values is not None:
        if any(not hasattr(r, "flat") for _, r, _ in runs):
            raise SensitivityError(f"--values does not apply to the connection file "
                                   f"{spec.diagram}: set the parameters in its "
                                   "[participant.parameters] tables")
        runs = [(label, apply_values(r, args.values), d) for label, r, d in runs]
    result = tune(spec, runs=runs, report=_progress)
    lines = [result.table(), ""]
    for run_label, metric, value, ok, exact, exact_ok in result.constraint_checks:
        line = f"constraint {metric} on {run_label}: {value:.6g} ({'holds' if ok else 'VIOLATED'})"
        if exact is not None:
            line += f"; exact form {exact:.6g} ({'holds' if exact_ok else 'VIOLATED'})"
        lines.append(line)
    lines += [f"note: {n}" for n in result.notes]
    if not result.feasible:
        lines.append(f"no start found a feasible point: the least violating one is written "
                     f"(violation {result.violation:.3g})")
    text = "\n".join(lines).rstrip()
    print(text)
    stem = Path(args.spec).stem
    from toolkit.viz.plots import signal_grid

    results, signals = {}, []
    for check in result.checks:
        results[f"{check.run} before"], results[f"{check.run} after"] = check.results
        signals += [s for s in check.results[0].names if s not in signals]
    figure = signal_grid(results, signals, path=out / f"{stem}_comparison",
                         title=f"{stem}: before and after tuning")
    written = [out / f"{stem}_parameters.toml", out / f"{stem}_comparison.txt", *figure.paths]
    atomic_write(written[0], result.toml().encode())
    atomic_write(written[1], (text + "\n").encode())
    for path in written:
        print(f"wrote {path}")
    return 0


def register(subparsers) -> None:
    """Add the ``tune`` subcommand."""
    p = subparsers.add_parser(
        "tune", help="optimise runtime parameters of a diagram (IPOPT, exact gradients)",
        description="Tune runtime parameters of a diagram over one or several experiments: a "
        "weighted sum of run metrics as objective, constraints on others, bounds on the "
        "parameters; IPOPT with the exact gradient through the simulation, several seeded "
        "starts, a plain-simulation check of the result.")
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help="the tuning spec")
    add_option(p, "--values", "the runs start from them")
    add_option(p, "--out", "default: build/tune")
    p.set_defaults(func=run)
