"""``toolkit linearize``: (A, B, C, D) of a model or diagram about a point, optionally trimmed.

::

    toolkit linearize cart_pole --at theta=0,F=0
    toolkit linearize cart_pole:balance --outputs plant.state
    toolkit linearize cart_pole.py:cart_pole --at theta=0.1 --trim F=0,x=0 --out build/linear
    toolkit linearize loop.py:first_order --outputs x.y --params gains.toml

MODEL is a model or diagram of an installed package (``NAME`` or ``PACKAGE:NAME``, see ``toolkit
list``) or ``FILE.py:FACTORY``, a function of no arguments in a Python file that returns a
finalized Model (linearized in continuous time) or a Diagram / FlatDiagram (linearized as the
sampled system of one step), or ``FILE.fmu``, the FMU of a model or a diagram exported by the
toolkit (glass-box: it carries its casadi Functions, so the Jacobians are exact, not finite
differences). ``--at NAME=VALUE,...`` sets states and inputs (the rest keep their
start values); ``--params`` a model's parameter set name, or a TOML file with a
``[parameters]`` table (a model's parameter file, or a diagram's ``"block.param" = value``
keys). ``--trim NAME[=VALUE],...`` first finds an equilibrium holding the named states and
inputs (at VALUE, else at their ``--at`` or start value) and solving for all others; ``--trim``
alone holds nothing. Prints the operating point,
A, B, C, D with row and column names and the poles; ``--out DIR`` also writes the pole-zero map,
step response and Bode plot (python-control extra; a system without inputs gets its pole map
only, and the command says so) and the printed text.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

# diagram_parameters: imported from here by code written before it moved to _common.
from toolkit.commands._common import (add_option, add_params_argument,  # noqa: F401
                                      diagram_options, diagram_parameter_file,
                                      diagram_parameters)
from toolkit.errors import LinearizationError
from toolkit.paths import atomic_write, writable_dir


def resolve_model(spec: str, options=None):
    """The model or diagram that MODEL names: ``NAME`` or ``PACKAGE:NAME`` of an installed model
    package (see ``toolkit list``; a diagram is built for its default experiment, with its
    diagram ``options``), or ``FILE.py:FACTORY``, a function in a Python file returning a model
    or a diagram, or ``FILE.fmu``, a glass-box FMU the toolkit exported (its exact casadi
    Functions; :func:`toolkit.packages.resolve`)."""
    from toolkit.packages import resolve

    return resolve(spec, ("model", "diagram")).build(options=options)


def parse_assignments(text: str, option: str, values_required: bool = True) -> dict:
    """``"a=1,b=0.5"`` -> ``{"a": 1.0, "b": 0.5}``; without ``values_required`` a bare ``name``
    maps to None."""
    out: dict[str, float | None] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, raw = item.partition("=")
        name = name.strip()
        if not name or (values_required and not sep):
            raise LinearizationError(f"{option} {text!r}: expected NAME=VALUE[,NAME=VALUE...], "
                                     f"got {item!r}")
        if not sep:
            out[name] = None
            continue
        try:
            out[name] = float(raw)
        except ValueError:
            raise LinearizationError(f"{option}: {name} = {raw.strip()!r} is not a number") \
                from None
    return out


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit linearize`` with parsed ``args``."""
    from toolkit.diagram import Diagram
    from toolkit.linearization import figures_skipped, linearize, split_point, trim, write_figures

    if not math.isfinite(args.time):
        raise LinearizationError(f"--time {args.time}: give a finite time in seconds")
    if args.out is not None:
        writable_dir(args.out, LinearizationError)
    system = resolve_model(args.model, diagram_options(args, LinearizationError))
    if isinstance(system, Diagram):
        system = system.flatten()  # once, not once per call below
    params = None
    if args.params is not None:
        if hasattr(system, "with_parameters"):
            system = system.with_parameters(args.params)
        else:
            params = diagram_parameter_file(args.params, system, LinearizationError)
    x0, u0 = split_point(system, parse_assignments(args.at or "", "--at"))
    texts = []
    if args.trim is not None:
        point = trim(system, parse_assignments(args.trim, "--trim", values_required=False),
                     x0, u0, params, t=args.time)
        texts.append(point.text())
        x0, u0, params = point.x, point.u, point.p
    outputs = [o.strip() for o in args.outputs.split(",") if o.strip()] if args.outputs else None
    lin = linearize(system, x0, u0, params, outputs=outputs, t=args.time)
    texts.append(lin.text())
    text = "\n\n".join(texts)
    print(text)
    if args.out is not None:
        paths = write_figures(lin, args.out)
        report = Path(args.out) / f"{lin.name}_linearization.txt"
        atomic_write(report, (text + "\n").encode())
        for path in [report, *paths]:
            print(f"wrote {path}")
        if figures_skipped(lin):
            print(figures_skipped(lin))
    return 0


def register(subparsers) -> None:
    """Add the ``linearize`` subcommand."""
    p = subparsers.add_parser(
        "linearize", help="A, B, C, D and poles of a model or diagram about a point (or trim)",
        description="Linearize a finalized model (continuous time) or a diagram (the sampled "
        "step) about an operating point with CasADi's exact Jacobians; optionally find the "
        "equilibrium first (--trim). Prints A, B, C, D with names and the poles; --out writes "
        "pole-zero, step and Bode figures (needs the python-control extra).")
    p.add_argument("model", metavar="MODEL",
                   help="NAME or PACKAGE:NAME of a registered model or diagram (toolkit list), "
                   "FILE.py:FACTORY returning a finalized Model or a Diagram, or FILE.fmu "
                   "exported by the toolkit")
    p.add_argument("--at", default=None, metavar="NAME=VALUE,...",
                   help="states and inputs of the point (others: their start values)")
    add_params_argument(p)
    add_option(p, "--option")
    p.add_argument("--trim", nargs="?", const="", default=None, metavar="NAME[=VALUE],...",
                   help="find the equilibrium holding these states/inputs (at VALUE, else "
                   "their --at value) and solving for the rest; alone: hold nothing")
    p.add_argument("--outputs", default=None, metavar="NAME,...",
                   help="rows of C and D: outputs, states or (diagrams) block signals "
                   "(default: all outputs)")
    p.add_argument("--time", type=float, default=0.0, metavar="SECONDS",
                   help="time t of the point (default: 0)")
    add_option(p, "--out", "write the figures and the printed text into it")
    p.set_defaults(func=run)
