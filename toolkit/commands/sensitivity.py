"""``toolkit sensitivity``: ∂metric/∂parameter of a closed-loop run, ranked, with a bar chart.

::

    toolkit sensitivity balance initial_tilt --metric "ise(plant.state.theta)" \\
        --params state_feedback.k,plant.m_pole --out build/sens
    toolkit sensitivity loop.py:loop --duration 10 --metric "peak(k.y)" --params k.k --mode forward

DIAGRAM is a registered diagram (``NAME``, ``PACKAGE:NAME``) or ``FILE.py:FACTORY``, or a model:
it runs alone, driven by its inputs, as block ``plant`` (parameters ``plant.NAME``, signals
``plant.out_NAME``); EXPERIMENT one of its package's experiments or a ``.toml`` file (without
one, ``--duration`` is needed). DIAGRAM may also be a glass-box ``FILE.fmu`` the toolkit
exported (its exact casadi Functions, as the diagram or model it came from), or a connection
file (``.toml`` with ``[[participant]]`` tables, see :mod:`toolkit.fmi.connections`): its
co-simulation is differentiated in forward mode through the FMUs' directional derivatives
(:mod:`toolkit.fmi.gradients`); metrics then name ``participant.signal`` and ``--wrt``
``participant.block.param``.
Each ``--metric`` (repeatable) is ``KIND(SIGNAL[, option=value])`` (see
:mod:`toolkit.sensitivity`); ``--wrt`` the runtime parameters ``block.param`` to
differentiate by (``--params``, its old spelling, still works and says so); ``--values
FILE.toml`` sets parameter values first (a ``[parameters]`` table, e.g. what ``toolkit tune``
wrote). Prints, per metric, the parameters ranked by relative
sensitivity p/J·∂J/∂p; ``--out DIR`` also writes one bar chart per metric and the tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from toolkit.commands._common import (add_deprecated, add_experiment, add_option,
                                      apply_values, merge_experiment)
from toolkit.errors import SensitivityError
from toolkit.paths import atomic_write, writable_dir


def _note(text: str) -> None:
    import sys

    print(text, file=sys.stderr, flush=True)


def _safe(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in text).strip("_")


def _cosim_result(args: argparse.Namespace, params: list[str]):
    """``(label, CosimSensitivity)`` of the connection file ``args.diagram`` (forward mode)."""
    from toolkit.errors import FmiError
    from toolkit.fmi.connections import load_connections, open_setup
    from toolkit.fmi.gradients import cosim_sensitivity
    from toolkit.packages import build_diagram

    for flag, given in (("--experiment", args.experiment), ("--values", args.values),
                        ("--duration", args.duration)):
        if given is not None:
            raise SensitivityError(f"{flag} does not apply to a connection file "
                                   f"({args.diagram}): set it in the file")
    if args.mode == "adjoint":
        raise SensitivityError("--mode adjoint: a co-simulation is differentiated in forward "
                               "mode (the FMUs give J·v products); use --mode forward or auto")
    try:
        opened = open_setup(load_connections(args.diagram), build_diagram)
    except FmiError as exc:
        raise SensitivityError(str(exc)) from None
    result = cosim_sensitivity(opened, args.metric, params, time_plain_run=True,
                               progress=not args.no_progress)
    return Path(args.diagram).stem, result


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit sensitivity`` with parsed ``args``."""
    from toolkit.diagram import Diagram
    from toolkit.packages import package_run
    from toolkit.sensitivity import sensitivity

    merge_experiment(args, SensitivityError)
    if args.out is not None:
        writable_dir(args.out, SensitivityError)
    if not args.metric:
        raise SensitivityError("give at least one --metric KIND(SIGNAL), e.g. --metric "
                               "'ise(error.y)'")
    if args.wrt is None:
        raise SensitivityError("give --wrt NAME,...: the runtime parameters block.param to "
                               "differentiate by")
    params = [p.strip() for p in args.wrt.split(",") if p.strip()]
    from toolkit.fmi.gradients import is_connection_file

    if is_connection_file(args.diagram):
        label, result = _cosim_result(args, params)
    else:
        label, sim, diagram = package_run(args.diagram, args.experiment, args.duration,
                                          note=_note)
        if args.values is not None:
            sim = apply_values(sim, args.values)
        result = sensitivity(sim, args.metric, params, mode=args.mode,
                             progress=not args.no_progress,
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
                   "(it runs alone, driven by its inputs), a glass-box FILE.fmu, or a "
                   "connection file (a co-simulation, forward mode)")
    add_experiment(p)
    p.add_argument("--metric", action="append", default=None, metavar="KIND(SIGNAL)",
                   help="metric to differentiate (repeatable), e.g. 'ise(error.y)', "
                   "'softmin(clearance.y, beta=20)', 'peak(force_limit.y)'")
    p.add_argument("--wrt", default=None, metavar="NAME,...",
                   help="runtime parameters block.param to differentiate by (required)")
    add_deprecated(p, "--params", "wrt", "--wrt NAME,... (--params means parameter values "
                   "in every command)", metavar="NAME,...")
    p.add_argument("--mode", default="auto", choices=("auto", "forward", "adjoint"),
                   help="forward mode (few parameters), adjoint (many) or auto (default)")
    add_option(p, "--duration", "default: the experiment's")
    add_option(p, "--values")
    add_option(p, "--out", "a bar chart per metric and the tables")
    add_option(p, "--no-progress")
    p.set_defaults(func=run)
