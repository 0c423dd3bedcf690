"""``toolkit export-fmu``: export a finalized model or a closed diagram as an FMU.

::

    toolkit export-fmu wheeled_robot --fmi 3                 # build/fmu/WheeledRobot_fmi3.fmu
    toolkit export-fmu wheeled_robot --variant paper --params paper_tableI --fmi 2 --out dist/
    toolkit export-fmu fig1 --scenario E4 --controller enn_fpd   # the closed loop, sampled
    toolkit export-fmu fig1_controller --scenario E4           # the controller alone, sampled
    toolkit export-fmu path/to/my_models.py:pendulum        # FMI 2.0 and 3.0

MODEL is a registered name or ``FILE.py:FACTORY``, a function of no arguments in a Python file
that returns a FinalizedModel (Model Exchange + Co-Simulation FMU) or a Diagram / FlatDiagram
(sampled system: Co-Simulation FMU, one step per sample). Registered names: ``wheeled_robot``
(the plant; ``--variant``, ``--params``), ``fig1`` (the paper's Fig. 1 closed loop of a
scenario; ``--scenario``, ``--controller``) and ``fig1_controller`` (Fig. 1 without its plant:
inputs ``Z`` and ``wheel_rates``, output ``tau`` and the controller's signals — the FMU that
co-simulates with the plant FMU). Every FMU is checked with fmpy's validator after it is built.

Options apply where they mean something and are refused by name elsewhere: ``--variant`` and
``--params`` set the plant of ``wheeled_robot`` and ``fig1`` (``--params`` also a
FILE.py:FACTORY model's parameters), ``--scenario`` and ``--controller`` the closed loop of
``fig1`` and ``fig1_controller``, ``--fixed-step`` the Co-Simulation step of a continuous-time
model (at most ``--stop-time``). A closed diagram's FMU outputs are its Outports and its
recorded signals (``fig1``: pose, reference, forces, torques, S, gains, clearances).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
from pathlib import Path

from toolkit.errors import FmiError, ToolkitError
from toolkit.names import did_you_mean


#: Defaults of the options that only some models take (None on the command line: not given).
OPTION_DEFAULTS = {"variant": "derived", "scenario": "E4", "controller": "enn_fpd",
                   "fixed_step": 1e-3}
#: Command-line spelling of each option a model may or may not take.
OPTION_FLAGS = {"variant": "--variant", "params": "--params", "scenario": "--scenario",
                "controller": "--controller", "fixed_step": "--fixed-step"}


def _option(args: argparse.Namespace, name: str):
    value = getattr(args, name, None)
    return OPTION_DEFAULTS.get(name) if value is None else value


def _wheeled_robot(args: argparse.Namespace):
    from toolkit.models.wheeled_robot.plant import DEFAULT_PARAMETER_SET, wheeled_robot_plant

    return wheeled_robot_plant(_option(args, "variant"), args.params or DEFAULT_PARAMETER_SET)


def _fig1_overrides(args: argparse.Namespace) -> dict:
    """The plant options of a closed loop: --variant and --params become scenario options."""
    overrides = {}
    if args.variant is not None:
        overrides["plant_variant"] = args.variant
    if args.params is not None:
        overrides["plant_params"] = str(args.params)
    return overrides


def _fig1(args: argparse.Namespace):
    from toolkit.models.wheeled_robot.fig1 import build_diagram

    return build_diagram(_option(args, "scenario"), _option(args, "controller"),
                         overrides=_fig1_overrides(args))


def _fig1_controller(args: argparse.Namespace):
    from toolkit.models.wheeled_robot.cosim import controller_diagram
    from toolkit.models.wheeled_robot.fig1 import assemble

    return controller_diagram(assemble(_option(args, "scenario"), _option(args, "controller")))


#: Models known by name: (factory of the parsed arguments, the options it takes).
NAMED_MODELS = {
    "wheeled_robot": (_wheeled_robot, ("variant", "params", "fixed_step")),
    "fig1": (_fig1, ("variant", "params", "scenario", "controller")),
    "fig1_controller": (_fig1_controller, ("scenario", "controller")),
}
#: Why an option does not apply, by option (shown when it is given anyway).
NOT_APPLICABLE = {
    "variant": "it selects the wheeled robot's plant variant (wheeled_robot, fig1)",
    "params": "it sets the parameters of a model (wheeled_robot, fig1, or a FILE.py:FACTORY "
              "returning a finalized model)",
    "scenario": "it selects the scenario of the closed loop (fig1, fig1_controller)",
    "controller": "it selects the controller of the closed loop (fig1, fig1_controller)",
    "fixed_step": "it is the RK4 step of a continuous-time model's Co-Simulation; a sampled "
                  "diagram steps once per sample time",
}


def _refuse_options(args: argparse.Namespace, takes: tuple[str, ...], what: str) -> None:
    """FmiError for the first option given on the command line that ``what`` does not take."""
    for name, flag in OPTION_FLAGS.items():
        if name not in takes and getattr(args, name, None) is not None:
            raise FmiError(f"{flag} does not apply to {what}: {NOT_APPLICABLE[name]}; remove it")


def load_factory(spec: str):
    """The object returned by ``FILE.py:FACTORY()`` (a model, diagram or FMU system)."""
    file_part, _, factory_name = spec.rpartition(":")
    path = Path(file_part)
    if not file_part or not factory_name or path.suffix != ".py":
        raise FmiError(f"MODEL {spec!r} is neither a known model ({', '.join(NAMED_MODELS)}) nor "
                       "FILE.py:FACTORY" + did_you_mean(spec, NAMED_MODELS))
    if not path.is_file():
        raise FmiError(f"MODEL {spec!r}: file {path} does not exist")
    module_spec = importlib.util.spec_from_file_location(f"toolkit_user_model_{path.stem}", path)
    module = importlib.util.module_from_spec(module_spec)
    try:
        module_spec.loader.exec_module(module)
    except Exception as exc:  # the user's file: report where it failed, not our traceback
        raise FmiError(f"MODEL {spec!r}: importing {path} failed: "
                       f"{type(exc).__name__}: {exc}") from exc
    factory = getattr(module, factory_name, None)
    if not callable(factory):
        names = [n for n, v in vars(module).items() if callable(v) and not n.startswith("_")]
        raise FmiError(f"MODEL {spec!r}: {path} has no function {factory_name!r}"
                       + did_you_mean(factory_name, names))
    try:
        return factory()
    except ToolkitError:
        raise
    except Exception as exc:
        raise FmiError(f"MODEL {spec!r}: {factory_name}() failed: "
                       f"{type(exc).__name__}: {exc}") from exc


def resolve_model(args: argparse.Namespace):
    """The model or diagram named by ``args.model``, with the options that apply to it applied.

    An option given for a model that does not take it is an :class:`FmiError` naming the option
    (never silently ignored). ``--params`` applies to a FILE.py:FACTORY that returns a finalized
    model (a registered set name or a TOML file, see ``FinalizedModel.with_parameters``).
    """
    from toolkit.model import FinalizedModel

    if args.model in NAMED_MODELS:
        factory, takes = NAMED_MODELS[args.model]
        _refuse_options(args, takes, args.model)
        return factory(args)
    source = load_factory(args.model)
    continuous = isinstance(source, FinalizedModel)
    kind = "a finalized model" if continuous else f"a {type(source).__name__}"
    _refuse_options(args, ("params", "fixed_step") if continuous else (),
                    f"{args.model} ({kind})")
    if continuous and args.params is not None:
        source = source.with_parameters(args.params)
    return source


def _check_times(args: argparse.Namespace) -> None:
    """--fixed-step and --stop-time: finite, > 0, and the step no longer than the stop time."""
    for flag, value in (("--fixed-step", args.fixed_step), ("--stop-time", args.stop_time)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise FmiError(f"{flag} must be a finite number of seconds > 0, got {value!r}")
    step = _option(args, "fixed_step")
    if step is not None and step > args.stop_time:
        raise FmiError(f"--fixed-step {step:g} s is longer than --stop-time {args.stop_time:g} s "
                       "(the default experiment would not take one step); give a smaller "
                       "--fixed-step or a larger --stop-time")


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit export-fmu`` with parsed ``args``."""
    from toolkit.fmi.description import as_system
    from toolkit.fmi.export import build_fmu, validate_fmu

    _check_times(args)
    # Converted (a diagram flattened, its warnings given) once for every FMI version.
    source = as_system(resolve_model(args))
    versions = sorted({int(v) for v in (args.fmi or ["2", "3"])})
    for version in versions:
        build = build_fmu(source, version, args.out, fixed_step=_option(args, "fixed_step"),
                          stop_time=args.stop_time, model_identifier=args.identifier, cc=args.cc)
        problems = validate_fmu(build.path)
        if problems:
            raise FmiError(f"{build.path} fails fmpy's validation: " + "; ".join(problems))
        md = build.description
        sizes = md.sizes
        print(f"{build.path}  FMI {version}.0, {' + '.join(md.interfaces)}, "
              f"{sizes['nx']} states, {sizes['nu']} inputs, {sizes['ny']} outputs, "
              f"{sizes['np']} parameters, {build.path.stat().st_size} bytes; "
              "fmpy validation: no problems")
    return 0


def register(subparsers) -> None:
    """Add the ``export-fmu`` subcommand."""
    p = subparsers.add_parser(
        "export-fmu", help="export a model or closed diagram as an FMI 2.0 / 3.0 FMU",
        description="Export a finalized model (Model Exchange + Co-Simulation) or a closed "
        "diagram (sampled: Co-Simulation) as an FMI 2.0 / 3.0 FMU with sources/ and a linux64 "
        "binary, checked by fmpy's validator. See fmu/README.md for the semantics.")
    p.add_argument("model", metavar="MODEL",
                   help="wheeled_robot, fig1, fig1_controller, or FILE.py:FACTORY returning a "
                   "FinalizedModel or Diagram")
    p.add_argument("--fmi", action="append", choices=["2", "3"], metavar="2|3",
                   help="FMI version; repeat for both (default: both)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: build/fmu)")
    p.add_argument("--variant", choices=("derived", "paper"), default=None,
                   help="wheeled_robot, fig1: plant variant (default: derived)")
    p.add_argument("--params", default=None, metavar="NAME|FILE.toml",
                   help="wheeled_robot, fig1, or a FILE.py:FACTORY returning a model: parameter "
                   "set name or TOML file (default: the model's own)")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE.toml",
                   help="fig1, fig1_controller: scenario (E1..E4, ... or a TOML file; default: E4)")
    p.add_argument("--controller", default=None, metavar="NAME",
                   help="fig1, fig1_controller: pd, fpd, enn_pd or enn_fpd (default: enn_fpd)")
    p.add_argument("--fixed-step", type=float, default=None, metavar="SECONDS",
                   help="continuous-time models: default RK4 step of Co-Simulation, a parameter "
                   "of the FMU, at most the stop time (default: 1e-3)")
    p.add_argument("--stop-time", type=float, default=10.0, metavar="SECONDS",
                   help="stop time of the default experiment (default: 10)")
    p.add_argument("--identifier", default=None, metavar="NAME",
                   help="model identifier (binary name; default: the model's name)")
    p.add_argument("--cc", default=None, metavar="CC",
                   help="C compiler command (default: $CC, else cc)")
    p.set_defaults(func=run)
