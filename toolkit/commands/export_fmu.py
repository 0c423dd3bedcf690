"""``toolkit export-fmu``: export a finalized model or a closed diagram as an FMU.

::

    toolkit export-fmu cart_pole --fmi 3                     # build/fmu/CartPole_fmi3.fmu
    toolkit export-fmu cart_pole:balance                     # a package's diagram, sampled
    toolkit export-fmu my_plants:servo --params rig2.toml --fmi 2 --out dist/
    toolkit export-fmu path/to/my_models.py:pendulum         # FMI 2.0 and 3.0
    toolkit export-fmu fig1 --scenario E4 --controller enn_fpd   # a package's own spelling

MODEL is ``NAME`` (a model or diagram of an installed package, see ``toolkit list``),
``PACKAGE:NAME`` or ``FILE.py:FACTORY``, a function of no arguments in a Python file; a
FinalizedModel gives a Model Exchange + Co-Simulation FMU, a Diagram / FlatDiagram (a sampled
system) a Co-Simulation FMU, one step per sample. A package's diagram is built for its default
experiment. A package may answer to names of its own with options of its own
(``ModelPackage.commands["export-fmu"]``; the robot package: ``wheeled_robot``, ``fig1``,
``fig1_controller`` with ``--variant``, ``--scenario``, ``--controller``). Every FMU is checked
with fmpy's validator after it is built.

Options apply where they mean something and are refused by name elsewhere: ``--params`` sets
the parameters of a finalized model (a set name or a TOML file) or of a diagram (a TOML file of
``"block.param" = value`` lines), as in ``simulate`` and ``linearize``; ``--fixed-step`` the
Co-Simulation step of a continuous-time model (at most ``--stop-time``); ``--experiment`` and
``--option`` set up a package's diagram; ``--solver``, ``--rtol`` and ``--atol`` the
variable-step solver of a model with events (``Model.when``), whose Co-Simulation handles its
events inside each doStep (default dopri5 at rtol 1e-6, atol 1e-9; see fmu/README.md). A
closed diagram's FMU outputs are its Outports and its recorded signals.
"""

from __future__ import annotations

import argparse
import difflib
import math

from toolkit.commands._common import (PARAMS_DETAIL, add_option, add_params_argument,
                                      diagram_options)
from toolkit.errors import FmiError, PackageError
from toolkit.names import did_you_mean
from toolkit.packages import (add_package_options, handler_of, refuse_foreign_options,
                              run_factory)

#: Default Co-Simulation step [s] of a continuous-time model.
DEFAULT_FIXED_STEP = 1e-3
#: The generic options that apply to some sources only: dest -> (flag, why it may not apply).
OPTION_REASONS = {
    "params": ("--params", "it sets the parameters of a finalized model or a diagram (a "
                           "package's or a FILE.py:FACTORY returning one)"),
    "fixed_step": ("--fixed-step", "it is the RK4 step of a continuous-time model's "
                                   "Co-Simulation; a sampled diagram steps once per sample time"),
    "experiment": ("--experiment", "it sets up a package's diagram (a model is exported with "
                                   "its own start values, a FILE.py:FACTORY as it returns it)"),
    "option": ("--option", "it passes a diagram option to a package's diagram factory"),
    **{name: (f"--{name}", "it sets the variable-step solver that the Co-Simulation of a "
                           "model with events (Model.when) integrates with")
       for name in ("solver", "rtol", "atol")},
}
#: The options of a model with events only.
EVENT_OPTIONS = ("solver", "rtol", "atol")


def _fixed_step(args: argparse.Namespace) -> float:
    return DEFAULT_FIXED_STEP if args.fixed_step is None else args.fixed_step


def refuse_options(args: argparse.Namespace, takes, what: str, reasons=None) -> None:
    """FmiError for the first option of ``reasons`` (``dest -> (flag, why)``, default the
    generic ones) given on the command line that ``what`` does not take."""
    for name, (flag, why) in (reasons or OPTION_REASONS).items():
        if name not in takes and getattr(args, name, None) is not None:
            raise FmiError(f"{flag} does not apply to {what}: {why}; remove it")


def load_factory(spec: str):
    """The object returned by ``FILE.py:FACTORY()`` (a model, diagram or FMU system)."""
    try:
        return run_factory(spec)[3]
    except PackageError as exc:
        raise FmiError(f"MODEL {spec!r}: {exc}") from exc


def _unknown_model(ref: str, packages) -> FmiError:
    """The error for a MODEL no package offers: the names of the package nearest to it, then
    the others'."""
    offered = {}
    for pkg in packages:
        hook = pkg.hook("export-fmu")
        offered[pkg.name] = list(hook.names) if hook is not None and hook.names else \
            [*pkg.models, *pkg.diagrams]
    every = [n for names in offered.values() for n in names]
    close = difflib.get_close_matches(ref, every, n=1, cutoff=0.6)
    near = next((p for p, names in offered.items() if close and close[0] in names), None)
    shown = offered[near] if near else [f"{p}:{n}" for p, names in offered.items() for n in names]
    others = "; ".join(f"package {p} offers {', '.join(names)}" for p, names in offered.items()
                       if near and p != near and names)
    return FmiError(f"MODEL {ref!r} is neither a known model ({', '.join(shown) or 'none'}) "
                    "nor FILE.py:FACTORY" + did_you_mean(ref, every)
                    + (f"; {others}" if others else "") + " (see toolkit list)")


def resolve_model(args: argparse.Namespace):
    """The model or diagram named by ``args.model``, with the options that apply to it applied.

    A package's own name (its ``export-fmu`` hook) is resolved by the package. An option given
    for a model that does not take it is an :class:`FmiError` naming the option (never
    silently ignored). ``--params`` applies to a finalized model (a registered set name or a
    TOML file, see ``FinalizedModel.with_parameters``).
    """
    from toolkit.model import FinalizedModel
    from toolkit.packages import Registry, resolve, resolve_experiment

    handler = handler_of("export-fmu", args)
    if handler is not None:
        pkg, hook = handler
        refuse_foreign_options(args, pkg.name, args.model, FmiError)
        if hook.takes is not None:
            own = {o.dest: (o.flag, o.refusal or f"it is an option of model package {pkg.name!r}")
                   for o in hook.options if o.alias_of is None}
            refuse_options(args, hook.takes(args), args.model, {**OPTION_REASONS, **own})
        return hook.target(args)
    head, sep, name = args.model.rpartition(":")
    fmu = args.model.lower().endswith(".fmu")   # a glass-box FMU: what it was exported from
    packaged = not (fmu or (sep and head.endswith(".py")))
    if fmu:
        source = resolve(args.model).build()
    elif not packaged:
        source = load_factory(args.model)
    else:
        registry = Registry()
        if not sep:
            packages = registry.packages()
            if not any(name in pkg.models or name in pkg.diagrams for pkg in packages):
                if registry.errors:
                    raise next(iter(registry.errors.values()))
                raise _unknown_model(args.model, packages)
        found = resolve(args.model, registry=registry)
        experiment = None
        if found.kind == "diagram":
            experiment = resolve_experiment(found, args.experiment, error=FmiError)
        source = found.build(experiment, diagram_options(args, FmiError))
    continuous = isinstance(source, FinalizedModel)
    kind = "a finalized model" if continuous else f"a {type(source).__name__}"
    what = f"{args.model} ({kind})"
    # A package's options belong to its own names (its hook), not to its other models.
    refuse_foreign_options(args, None, what, FmiError)
    from toolkit.diagram import Diagram, FlatDiagram

    diagram = isinstance(source, (Diagram, FlatDiagram))
    events = EVENT_OPTIONS if continuous and source.events else ()
    refuse_options(args, ("params", "fixed_step", *events) if continuous else
                   ("params", "experiment", "option") if diagram and packaged else
                   ("params",) if diagram else (), what)
    if continuous and args.params is not None:
        source = source.with_parameters(args.params)
    elif args.params is not None:   # a diagram's "block.param" file: the FMU's start values
        source = _with_parameter_file(source, args.params)
    return source


def _with_parameter_file(source, params: str):
    """The flattened diagram ``source`` with the parameter values of the TOML file ``params``
    as its defaults (``p0``)."""
    from dataclasses import replace

    from toolkit.commands._common import diagram_parameter_file
    from toolkit.diagram import Diagram

    flat = source.flatten() if isinstance(source, Diagram) else source
    p0 = flat.parameter_vector(diagram_parameter_file(params, flat, FmiError))
    p0.flags.writeable = False
    return replace(flat, p0=p0)


def _check_times(args: argparse.Namespace) -> None:
    """--fixed-step and --stop-time: finite, > 0, and the step no longer than the stop time."""
    for flag, value in (("--fixed-step", args.fixed_step), ("--stop-time", args.stop_time)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise FmiError(f"{flag} must be a finite number of seconds > 0, got {value!r}")
    step = _fixed_step(args)
    if step is not None and step > args.stop_time:
        raise FmiError(f"--fixed-step {step:g} s is longer than --stop-time {args.stop_time:g} s "
                       "(the default experiment would not take one step); give a smaller "
                       "--fixed-step or a larger --stop-time")


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit export-fmu`` with parsed ``args``."""
    from toolkit.diagram import Diagram
    from toolkit.fmi.description import as_system
    from toolkit.fmi.export import (DEFAULT_ATOL, DEFAULT_RTOL, DEFAULT_SOLVER, build_fmu,
                                    validate_fmu, warn_idle_inports)

    _check_times(args)
    model = resolve_model(args)
    warn_idle_inports(model)
    # Converted (a diagram flattened, its warnings given) once for every FMI version; the flat
    # diagram goes along for the glass-box files, so the FMU loads back as the diagram.
    flat = model.flatten() if isinstance(model, Diagram) else None
    source = as_system(flat if flat is not None else model)
    versions = sorted({int(v) for v in (args.fmi or ["2", "3"])})
    solver, rtol, atol = (getattr(args, k, None) for k in EVENT_OPTIONS)
    solver, rtol, atol = (solver or DEFAULT_SOLVER, DEFAULT_RTOL if rtol is None else rtol,
                          DEFAULT_ATOL if atol is None else atol)
    for version in versions:
        build = build_fmu(source, version, args.out, fixed_step=_fixed_step(args),
                          stop_time=args.stop_time, model_identifier=args.identifier, cc=args.cc,
                          diagram=flat,
                          **{k: getattr(args, k) for k in EVENT_OPTIONS
                             if getattr(args, k, None) is not None})
        problems = validate_fmu(build.path)
        if problems:
            raise FmiError(f"{build.path} fails fmpy's validation: " + "; ".join(problems))
        md = build.description
        sizes = md.sizes
        print(f"{build.path}  FMI {version}.0, {' + '.join(md.interfaces)}, "
              f"{sizes['nx']} states, {sizes['nu']} inputs, {sizes['ny']} outputs, "
              f"{sizes['np']} parameters, "
              + (f"{md.n_event_indicators} event indicators (Co-Simulation: {solver}, rtol "
                 f"{rtol:g}, atol {atol:g}), " if md.n_event_indicators else "")
              + f"{build.path.stat().st_size} bytes; fmpy validation: no problems")
    return 0


def register(subparsers) -> None:
    """Add the ``export-fmu`` subcommand."""
    p = subparsers.add_parser(
        "export-fmu", help="export a model or closed diagram as an FMI 2.0 / 3.0 FMU",
        description="Export a finalized model (Model Exchange + Co-Simulation) or a closed "
        "diagram (sampled: Co-Simulation) as an FMI 2.0 / 3.0 FMU with sources/ and a linux64 "
        "binary, checked by fmpy's validator. See fmu/README.md for the semantics.")
    p.add_argument("model", metavar="MODEL",
                   help="NAME or PACKAGE:NAME of a packaged model or diagram (toolkit list), "
                   "FILE.py:FACTORY returning a FinalizedModel or Diagram, or a glass-box "
                   "FILE.fmu the toolkit exported")
    add_option(p, "--fmi", "repeat for both (default: both)", action="append")
    add_option(p, "--out", "default: build/fmu")
    add_params_argument(p, PARAMS_DETAIL + ": the FMU's default parameter values (default: the "
                        "model's own)")
    p.add_argument("--fixed-step", type=float, default=None, metavar="SECONDS",
                   help="continuous-time models: default RK4 step of Co-Simulation, a parameter "
                   "of the FMU, at most the stop time (default: 1e-3)")
    add_option(p, "--solver", "a model with events (Model.when): its Co-Simulation integrates "
               "with it, the events handled inside each doStep (default dopri5)",
               choices=("dopri5", "rodas4"))
    add_option(p, "--rtol", "a model with events (default 1e-6)")
    add_option(p, "--atol", "a model with events (default 1e-9)")
    p.add_argument("--stop-time", type=float, default=10.0, metavar="SECONDS",
                   help="stop time of the default experiment (default: 10)")
    p.add_argument("--identifier", default=None, metavar="NAME",
                   help="model identifier (binary name; default: the model's name)")
    add_option(p, "--cc")
    add_option(p, "--experiment", "a package's diagram is built for it (default: its default)")
    add_option(p, "--option", "of a package's diagram")
    add_package_options(p, "export-fmu")
    p.set_defaults(func=run)
