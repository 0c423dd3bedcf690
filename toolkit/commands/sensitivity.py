"""``toolkit sensitivity``: ∂metric/∂parameter of a closed-loop run, ranked, with a bar chart.

::

    toolkit sensitivity balance initial_tilt --metric "ise(plant.state.theta)" \\
        --params state_feedback.k,plant.m_pole --out build/sens
    toolkit sensitivity loop.py:loop --duration 10 --metric "peak(k.y)" --params k.k --mode forward

DIAGRAM is a registered diagram (``NAME``, ``PACKAGE:NAME``) or ``FILE.py:FACTORY``, or a model:
it runs alone, driven by its inputs, as block ``plant`` (parameters ``plant.NAME``, signals
``plant.out_NAME``); EXPERIMENT one of its package's experiments or a ``.toml`` file (without
one, ``--duration`` is needed).
Each ``--metric`` (repeatable) is ``KIND(SIGNAL[, option=value])`` (see
:mod:`toolkit.sensitivity`); ``--params`` the runtime parameters ``block.param`` to
differentiate by; ``--values FILE.toml`` sets parameter values first (a ``[parameters]`` table,
e.g. what ``toolkit tune`` wrote). Prints, per metric, the parameters ranked by relative
sensitivity p/J·∂J/∂p; ``--out DIR`` also writes one bar chart per metric and the tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from toolkit.errors import SensitivityError
from toolkit.paths import atomic_write, writable_dir


def apply_values(run, path: Path):
    """``run`` with the parameter values of the TOML file ``path`` applied (checked)."""
    from toolkit.commands.linearize import diagram_parameters
    from toolkit.errors import LinearizationError

    import numpy as np

    from toolkit.parameters import key_line

    try:
        values = diagram_parameters(path, run.flat)
    except LinearizationError as exc:
        raise SensitivityError(str(exc)) from None
    for key, value in values.items():
        bad = ~np.isfinite(np.asarray(value, dtype=float))
        if bad.any():
            line = key_line(path.read_text(), key, "parameters") or key_line(
                path.read_text(), key.rsplit(".", 1)[-1], "parameters")
            what = "not a number (NaN)" if np.isnan(np.asarray(value, dtype=float)).any() \
                else "not finite"
            raise SensitivityError(f"{path}:{line or '?'}: parameter {key!r} = {value} is "
                                   f"{what}; give a finite value")
    return run.with_parameters(run.flat.params.vector(run.p, values))


def package_run(diagram: str, experiment: str | None = None, duration: float | None = None,
                base=None, note=None):
    """``(label, Run, diagram)`` of a registered diagram (``NAME``, ``PACKAGE:NAME`` or
    ``FILE.py:FACTORY``) for ``experiment`` (one of the package's, or a ``.toml`` file; None:
    the diagram's default), ``duration`` [s] overriding the experiment's. Relative files are
    taken relative to the folder ``base`` when given. A model runs alone in its open-loop
    diagram (:meth:`toolkit.packages.Found.runnable`); ``note(text)`` is then told how that
    diagram names the model's parameters and signals. The names are resolved here; the run
    is made of the objects by :func:`toolkit.sensitivity.experiment_run`."""
    from toolkit.experiment import load_experiment
    from toolkit.packages import find_runnable
    from toolkit.sensitivity import experiment_run

    head, sep, tail = diagram.rpartition(":")
    if sep and head.endswith(".py") and base is not None and not Path(head).is_absolute():
        diagram = f"{Path(base) / head}:{tail}"
    found = find_runnable(diagram)
    if found.kind == "model" and note is not None:
        note(found.model_note())
    if experiment is None:
        exp = None
    elif experiment.endswith(".toml"):
        file = Path(experiment)
        exp = load_experiment(file if base is None or file.is_absolute() else Path(base) / file)
    else:
        exp = found.package.experiment(experiment)
    built = found.runnable(exp)
    label, run = experiment_run(built, exp, duration, owner=f"{found.kind} {found.name!r}")
    return label, run, built


def _note(text: str) -> None:
    import sys

    print(text, file=sys.stderr, flush=True)


def _safe(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in text).strip("_")


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit sensitivity`` with parsed ``args``."""
    from toolkit.diagram import Diagram
    from toolkit.sensitivity import sensitivity

    if args.out is not None:
        writable_dir(args.out, SensitivityError)
    if not args.metric:
        raise SensitivityError("give at least one --metric KIND(SIGNAL), e.g. --metric "
                               "'ise(error.y)'")
    params = [p.strip() for p in args.params.split(",") if p.strip()]
    label, sim, diagram = package_run(args.diagram, args.experiment, args.duration,
                                      note=_note)
    if args.values is not None:
        sim = apply_values(sim, args.values)
    result = sensitivity(sim, args.metric, params, mode=args.mode, progress=not args.no_progress,
                         diagram=diagram if isinstance(diagram, Diagram) else None)
    texts = [result.table(i) for i in range(len(result.metrics))]
    texts.append(result.smoothness_text())
    text = "\n\n".join(texts)
    print(text)
    if args.out is not None:
        from toolkit.viz.plots import sensitivity_bars

        out = Path(args.out)
        written = []
        rel = result.relative()
        for i, metric in enumerate(result.metrics):
            saved = sensitivity_bars(result.parameters, rel[i], result.gradient[i],
                                     path=out / f"{_safe(label)}_{_safe(metric.text)}",
                                     metric=metric.text, title=f"{label}: {metric.text}")
            written += list(saved.paths)
        report = out / f"{_safe(label)}_sensitivity.txt"
        atomic_write(report, (text + "\n").encode())
        for path in [report, *written]:
            print(f"wrote {path}")
    return 0


def register(subparsers) -> None:
    """Add the ``sensitivity`` subcommand."""
    p = subparsers.add_parser(
        "sensitivity", help="derivatives of run metrics by the runtime parameters (AD)",
        description="Differentiate scalar metrics of a closed-loop run (IAE, ISE, peaks, soft "
        "extremes, final values) by runtime parameters through the whole compiled simulation "
        "(forward mode for few parameters, adjoint for many) and rank the parameters by "
        "relative sensitivity p/J dJ/dp.")
    p.add_argument("diagram", metavar="DIAGRAM",
                   help="NAME, PACKAGE:NAME or FILE.py:FACTORY of a diagram, or of a model "
                   "(it runs alone, driven by its inputs)")
    p.add_argument("experiment", metavar="EXPERIMENT", nargs="?", default=None,
                   help="an experiment of the diagram's package or a .toml file")
    p.add_argument("--metric", action="append", default=None, metavar="KIND(SIGNAL)",
                   help="metric to differentiate (repeatable), e.g. 'ise(error.y)', "
                   "'softmin(clearance.y, beta=20)', 'peak(force_limit.y)'")
    p.add_argument("--params", required=True, metavar="NAME,...",
                   help="runtime parameters block.param to differentiate by")
    p.add_argument("--mode", default="auto", choices=("auto", "forward", "adjoint"),
                   help="forward mode (few parameters), adjoint (many) or auto (default)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated time [s] (default: the experiment's)")
    p.add_argument("--values", type=Path, default=None, metavar="FILE.toml",
                   help="parameter values to apply first ([parameters] table)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write a bar chart per metric and the tables here")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.set_defaults(func=run)
