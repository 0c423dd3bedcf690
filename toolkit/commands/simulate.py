"""``toolkit simulate``: run any package's diagram, or a model alone, for an experiment.

::

    toolkit simulate cart_pole:balance initial_tilt          # a diagram, set up by an experiment
    toolkit simulate cart_pole heavy_pole --duration 2       # the model alone, driven by its inputs
    toolkit simulate force_disturbance                       # the diagram the experiment names
    toolkit simulate my_loop.py:pi_loop --duration 3 --set kp.k=4 --rerun save
    toolkit simulate E4 --controller enn-fpd                 # a package's own spelling

DIAGRAM_OR_MODEL is ``NAME`` (see ``toolkit list``), ``PACKAGE:NAME`` or ``FILE.py:FACTORY``;
EXPERIMENT is one of its package's experiments or an experiment TOML file; an experiment of a
package alone runs the diagram (or model) it names. A diagram is built
by its package for the experiment; a model alone runs with the experiment's duration, sample
time, start values, parameters and inputs (:func:`toolkit.open_loop.simulate_model`; without an
experiment, give ``--duration``: the sample time is then 1 ms). ``--set NAME=VALUE`` overrides
a diagram parameter or state (``block.name``), or a model's parameter, start value or constant
input; ``--params NAME|FILE.toml`` (as in build, export-fmu and linearize) a model's parameter
set or parameter file, or a diagram's TOML file of ``"block.param" = value`` lines in
``[parameters]``. A package may answer to spellings of its own
(``ModelPackage.commands["simulate"]``, the wheeled robot's ``SCENARIO --controller ...``), with
options of its own.

Writes ``<out>/<name>_<experiment>.npz`` (:meth:`SimResult.save`, self-describing) and ``.csv``
(one column per recorded signal component; a ``#`` header names every column with its meaning
and unit), default ``<out>`` = ``build/runs``, and prints the package's metrics (its
``metrics`` hook, for its diagrams) or the final and peak value of every recorded signal. With
``--rerun`` the run is also streamed chunk by chunk into ``<out>/<name>_<experiment>.rrd`` (and
a viewer, if asked). The files are written aside and published together
(:class:`toolkit.paths.FileSet`): a Ctrl-C or a full disk leaves the previous set whole.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

# parse_setting, positive_seconds, add_run_arguments, output_stem, record_run, publish_run,
# completed, overrides_from: imported from here by code written before they moved.
from toolkit.commands._common import (add_experiment, add_option,  # noqa: F401
                                      add_params_argument, add_run_arguments,
                                      diagram_options, diagram_parameter_file,
                                      merge_experiment, parse_setting, positive_seconds)
from toolkit.errors import SimulationError, ToolkitError
from toolkit.names import did_you_mean
from toolkit.packages import (add_package_options, forwarding_getattr, handler_of, hooks_of,
                              refuse_foreign_options)
from toolkit.paths import FileSet, build_dir, writable_dir
from toolkit.result import SimResult
from toolkit.runs import (completed, output_stem, overrides_from, publish_run,  # noqa: F401
                          record_run)
from toolkit.simulation import SOLVERS, step_count
from toolkit.viz.rerun import add_rerun_arguments

#: The sample time [s] of a model run without an experiment.
DEFAULT_SAMPLE_TIME = 1e-3
#: Signal components whose final and peak values are printed when a package has no metrics.
MAX_PRINTED_COMPONENTS = 24

# Helpers a package's simulate hook defines (e.g. ``metrics_text``), for code that imported
# them from here before the package's spelling moved into the package. Lazy and generic: only a
# name this module lacks loads the installed packages, so importing it imports none of them;
# toolkit/ itself asks it for none (tests/test_registry.py checks the imports).
__getattr__ = forwarding_getattr(__name__, lambda packages: [
    pkg.hook("simulate").run for pkg in packages if pkg.hook("simulate") is not None])


def _target(registry, args: argparse.Namespace):
    """(the model or diagram to run, the experiment's name): DIAGRAM_OR_MODEL, or an experiment
    of an installed package alone when it names the diagram (or model) that runs it."""
    from toolkit.errors import PackageError
    from toolkit.experiment import Experiment
    from toolkit.packages import Found, resolve

    try:
        return resolve(args.target, registry=registry), args.experiment
    except PackageError:
        target = Path(args.target)
        if target.is_dir():
            raise SimulationError(f"{args.target} is a folder, not a model, diagram or scenario: "
                                  "give NAME, PACKAGE:NAME, FILE.py:FACTORY or a scenario "
                                  ".toml file in it") from None
        if target.is_file() and target.suffix not in (".toml", ".py"):
            raise SimulationError(f"{args.target} is not a .toml file: a scenario or "
                                  "experiment file is read only under a name ending in .toml "
                                  "(a model is NAME, PACKAGE:NAME or FILE.py:FACTORY); rename "
                                  "it") from None
        if args.experiment is None:
            for pkg in registry.packages():
                if args.target in pkg.experiment_files():
                    exp = pkg.experiment(args.target)
                    for kind in ("diagram", "model") if isinstance(exp, Experiment) else ():
                        if getattr(exp, kind):
                            return Found(pkg, kind, getattr(exp, kind), args.target), \
                                args.target
        raise


def _check_experiment_target(exp, found) -> None:
    """SimulationError when ``exp`` declares another model (or diagram) than the one run."""
    from toolkit.experiment import Experiment

    for kind in ("model", "diagram") if isinstance(exp, Experiment) else ():
        declared = getattr(exp, kind)
        if kind != found.kind or declared in (None, "", found.name,
                                              f"{found.package.name}:{found.name}"):
            continue
        raise SimulationError(
            f"experiment {exp.name} declares {kind} = {declared!r}, not {found.name!r}: run it "
            f"on its own {kind} (toolkit simulate {declared} {exp.name}), or change {kind} = "
            "in the experiment file")


def _model_settings(model, overrides: dict) -> dict[str, dict]:
    """``--set`` on a model alone: each NAME is a parameter, a state (start) or an input."""
    tables = {"parameters": {}, "start": {}, "inputs": {}}
    kinds = {**{n: "parameters" for n in model.parameters},
             **{v.name: "start" for v in model.states}, **{v.name: "inputs" for v in model.inputs}}
    for key, value in overrides.items():
        if key not in kinds:
            raise SimulationError(f"--set {key}: model {model.name} has no parameter, state or "
                                  f"input {key!r}" + did_you_mean(key, kinds))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SimulationError(f"--set {key}={value!r}: give a number")
        tables[kinds[key]][key] = float(value)
    return tables


def _finite(value) -> bool:
    """Whether ``value`` is a finite number, or a (nested) list of finite numbers."""
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def _diagram_settings(flat, overrides: dict) -> tuple[dict, dict]:
    """``--set`` on a diagram: each ``block.name`` is a parameter or a state: (p, x0)."""
    p, x0 = {}, {}
    for key, value in overrides.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, list)):
            raise SimulationError(f"--set {key}={value!r}: give a number (or a list)")
        if not _finite(value):
            raise SimulationError(f"--set {key}={value!r}: give a finite number (nan and inf "
                                  "would run on as nonsense, e.g. a saturation turns nan into "
                                  "its limit)")
        for layout, table in ((flat.params, p), (flat.states, x0)):
            try:
                layout.locate(key)
            except ToolkitError:
                continue
            table[key] = value
            break
        else:
            names = flat.params.names() + flat.states.names()
            raise SimulationError(f"--set {key}: diagram {flat.name} has no parameter or state "
                                  f"{key!r}" + did_you_mean(key, names)
                                  + "; see its connection table for the names")
    return p, x0


def metrics_lines(values: dict[str, float]) -> str:
    """Aligned ``  name  value`` lines of a metrics dictionary."""
    width = max((len(k) for k in values), default=0)
    return "\n".join(f"  {k:<{width}}  {v:.6g}" for k, v in values.items())


def signal_summary(result: SimResult) -> str:
    """The final and peak |value| of each recorded signal component, with units."""
    rows = []
    for name in result.names:
        info, data = result.info[name], result[name]
        for i in range(info.width):
            column = data[:, i] if data.ndim > 1 else data
            label = name if info.width == 1 else info.column(i)
            rows.append((label, f"{column[-1]:.6g}", f"{np.max(np.abs(column)):.6g}",
                         info.units[i] if i < len(info.units) else ""))
    shown = rows[:MAX_PRINTED_COMPONENTS]
    w = [max([len(r[i]) for r in shown] + [len(h)]) for i, h in
         enumerate(("signal", "final", "max |value|"))]
    lines = [f"  {'signal':<{w[0]}}  {'final':>{w[1]}}  {'max |value|':>{w[2]}}  unit"]
    lines += [f"  {n:<{w[0]}}  {f:>{w[1]}}  {m:>{w[2]}}  {u}".rstrip() for n, f, m, u in shown]
    if len(rows) > len(shown):
        lines.append(f"  ... and {len(rows) - len(shown)} more components (see the .csv)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit simulate`` with parsed ``args``; returns the exit code."""
    from toolkit.diagram import Diagram
    from toolkit.open_loop import simulate_model
    from toolkit.packages import Registry, resolve_experiment
    from toolkit.simulation import simulate

    merge_experiment(args, SimulationError)
    handler = handler_of("simulate", args)
    options = diagram_options(args, SimulationError)
    if handler is not None:
        pkg, hook = handler
        refuse_foreign_options(args, pkg.name, args.target, SimulationError)
        if args.solver != "rk4":
            raise SimulationError(f"--solver does not apply to {args.target}: model package "
                                  f"{pkg.name!r} runs it its own way; remove it, or simulate "
                                  "a diagram or model by name")
        if options:
            raise SimulationError(f"--option does not apply to {args.target}: model package "
                                  f"{pkg.name!r} runs it with options of its own (see toolkit "
                                  "simulate --help); remove it")
        return int(hook.run(args) or 0)
    refuse_foreign_options(args, None, args.target, SimulationError)
    overrides = overrides_from(args.set)
    # Load and check everything before anything runs or is written.
    found, experiment = _target(Registry(), args)
    exp = resolve_experiment(found, experiment, error=SimulationError)
    progress = not args.no_progress
    meta = {"package": found.package.name, "target": f"{found.package.name}:{found.name}"}
    if exp is not None:
        _check_experiment_target(exp, found)
    if found.kind == "model":
        model = found.build(options=options)
        if args.params is not None:
            model = model.with_parameters(args.params)
        if exp is None and args.duration is None:
            raise SimulationError(f"model {found.name!r} alone needs --duration (seconds) or an "
                                  "EXPERIMENT that gives its duration, inputs and start values")
        sample_time = exp.sample_time if exp is not None else DEFAULT_SAMPLE_TIME
        duration = args.duration if args.duration is not None else exp.duration
        step_count(sample_time, duration=duration, error=SimulationError)
        settings = _model_settings(model, overrides)
        if exp is not None:
            exp.check(model)
        what = f"model {model.name} alone"

        def execute(on_chunk):
            return simulate_model(model, exp, duration=duration, sample_time=sample_time,
                                  progress=progress, on_chunk=on_chunk, **settings,
                                  **_solver_options(args))
    else:
        diagram = found.build(exp, options)
        flat = diagram.flatten() if isinstance(diagram, Diagram) else diagram
        if exp is None and args.duration is None:
            raise SimulationError(f"diagram {found.name!r} needs --duration (seconds) or an "
                                  "EXPERIMENT that gives its duration")
        duration = args.duration if args.duration is not None else exp.duration
        sample_time = flat.sample_time
        step_count(sample_time, duration=duration, error=SimulationError)
        p, x0 = _diagram_settings(flat, overrides)
        if args.params is not None:
            p = {**diagram_parameter_file(args.params, flat, SimulationError), **p}
        what = f"diagram {flat.name}"
        if exp is not None:
            meta["experiment"] = exp.name

        def execute(on_chunk):
            return simulate(flat, duration=duration, p=p or None, x0=x0 or None,
                            progress=progress, on_chunk=on_chunk, metadata=meta,
                            **_solver_options(args))
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "runs",
                           SimulationError)
    stem = output_stem(out_dir, found.name, exp.name if exp is not None else "default")
    print(f"{found.package.name}:{found.name}"
          + (f", experiment {exp.name}" if exp is not None else "")
          + f": {what}; {duration:g} s at {sample_time * 1e3:g} ms", flush=True)
    # The run's files are published together: the folder keeps the old set whole until then.
    with FileSet(stem) as files:
        # the package's own layout, else the default one (views by block and unit, events)
        result = record_run(args, files, execute, found.package.rerun_layout)
        written = publish_run(files, result)
    # A package's metrics read its diagrams' signals; a model alone has its variables only.
    metrics = found.package.metrics if found.kind == "diagram" else None
    print(metrics_lines(metrics(result)) if metrics is not None else signal_summary(result))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def add_solver_arguments(p) -> None:
    """``--solver``, ``--rtol``, ``--atol``: how the continuous states are integrated."""
    add_option(p, "--solver", "default rk4, the diagram's integrator at its sample time; "
               "dopri5 and rodas4 integrate between the sample instants", default="rk4",
               choices=SOLVERS)
    add_option(p, "--rtol", "default 1e-6", default=1e-6)
    add_option(p, "--atol", "default 1e-9", default=1e-9)


def _solver_options(args) -> dict:
    if args.solver == "rk4":
        return {}
    return {"solver": args.solver, "rtol": args.rtol, "atol": args.atol}


def register(subparsers) -> None:
    """Add the ``simulate`` subcommand."""
    p = subparsers.add_parser(
        "simulate",
        help="simulate a package's diagram or model (or a package's own spelling, e.g. a "
        "scenario)",
        description="Simulate a diagram or a model alone (NAME, PACKAGE:NAME or "
        "FILE.py:FACTORY; see toolkit list) for an experiment, in compiled code. Writes "
        "<out>/<name>_<experiment>.npz and .csv and prints the run's metrics. Model packages "
        "may add spellings and options of their own (listed below).",
    )
    own = "; ".join(f"{pkg.name}: {', '.join(hook.names)}" for pkg, hook in hooks_of("simulate")
                    if hook.names)
    p.add_argument("target", metavar="DIAGRAM_OR_MODEL",
                   help="NAME, PACKAGE:NAME, FILE.py:FACTORY or glass-box FILE.fmu of a diagram "
                   "or model, or a package's own spelling" + (f" ({own})" if own else ""))
    add_experiment(p, "a diagram is built for it, a model alone runs with its duration, "
                   "inputs and start values")
    add_run_arguments(p, set_help="a diagram parameter or state (block.name=VALUE) or "
                      "a model's parameter, start value or input; a package's "
                      "spelling (e.g. a wheeled-robot scenario, also fig1 SCENARIO) reads its "
                      "own settings instead, e.g. --set enn_learning_rate=0.005")
    add_params_argument(p)
    add_solver_arguments(p)
    add_option(p, "--option")
    add_rerun_arguments(p)
    add_package_options(p, "simulate")
    p.set_defaults(func=run)


__all__ = ["register", "run", "parse_setting", "output_stem", "completed", "overrides_from",
           "record_run", "publish_run",
           "add_run_arguments", "positive_seconds", "metrics_lines",
           "signal_summary"]
