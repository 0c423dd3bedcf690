"""The wheeled robot's own spellings of the toolkit's commands (declared in ``package.py``).

The generic commands hand these calls to the package (its hooks, :mod:`toolkit.packages`):

* ``toolkit simulate SCENARIO --controller pd|fpd|enn-pd|enn-fpd`` (and ``toolkit simulate
  fig1 SCENARIO``): a scenario through the compiled Fig. 1 diagram; writes
  ``<out>/<scenario>_<controller>.npz`` and ``.csv``, prints the key metrics of spec §7.3
  (:func:`.reproduction.metrics.summarize`), streams into ``.rrd`` with ``--rerun``;
* ``toolkit cosim SCENARIO --controller ... [--fmi 2|3] [--controller-as compiled|fmu]``: the
  plant as an FMU closed around the controller, compared with the monolithic run
  (:func:`run_cosim`);
* ``toolkit export-fmu wheeled_robot|fig1|fig1_controller`` with ``--variant``,
  ``--experiment`` (a scenario; ``--scenario``, its old spelling, still works) and
  ``--controller``;
* ``toolkit report`` (no PACKAGE: this package's report is the default): the paper
  reproduction, see :func:`run_report`;
* ``toolkit build-plant``: the plant's build, a command of the package's own.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping

from toolkit.errors import ReportError, ScenarioError
from toolkit.metrics import format_metric
# sha256_of: for code that imports it with build_plant (toolkit.commands.build_plant forwards).
from toolkit.model_build import (ModelBuild, build_model, collect_warnings,  # noqa: F401
                                 sha256_of, summary_text)
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.model.body import SUMMARY_UNITS as BODY_UNITS
from toolkit.models.wheeled_robot.model.body import body_clearance
from toolkit.models.wheeled_robot.model.body import summary as body_summary
from toolkit.models.wheeled_robot.reproduction.metrics import summarize, summary_units
from toolkit.models.wheeled_robot.reproduction.rerun_layout import LAYOUT as ROBOT_LAYOUT
from toolkit.models.wheeled_robot.model.plant import (DEFAULT_PARAMETER_SET, VARIANTS,
                                                      wheeled_robot_plant)
from toolkit.models.wheeled_robot.model.scenario import available
from toolkit.packages import CosimHook, ExportHook, Option, ReportHook, SimulateHook
from toolkit.paths import FileSet, build_dir, writable_dir
from toolkit.result import SimResult
from toolkit.runs import (completed, difference_table, output_stem, overrides_from, publish_run,
                          record_run)
from toolkit.simulation import step_count

PACKAGE = "wheeled_robot"

# ------------------------------------------------------------------------------- simulate
#: Metrics printed after a run, in this order (those a run cannot define are left out).
KEY_METRICS = ("IAE_x", "IAE_y", "IAE_phi", "ess_norm", "e_final_xy", "IAE_F_x", "IAE_F_y",
               "ess_F_norm", "tau_max", "effort", "rho_min", "rho_err", "collision",
               "rho_min_wheel", "rho_min_body", "body_collision", "t_zone", "switches", "v_max",
               "path_length")
#: What the clearance and collision lines measure: the avoidance protects the task point only,
#: the body's lines say what the wheels and the footprint did (:mod:`.body`, as the report).
METRIC_NOTES = {"rho_min": "task point", "rho_err": "task point", "collision": "task point",
                "rho_min_wheel": "nearer wheel contact point",
                "rho_min_body": "footprint circle, radius {radius:g} m",
                "body_collision": "a wheel or the footprint circle"}
#: Controller spellings on the command line (hyphens; underscores are accepted too).
CONTROLLER_CHOICES = tuple(c.replace("_", "-") for c in fig1.CONTROLLERS)
DEFAULT_CONTROLLER = "enn-fpd"
#: The closed loop's diagram names: ``toolkit simulate fig1 SCENARIO`` is a scenario run.
LOOP_NAMES = ("fig1", f"{PACKAGE}:fig1")
CONTROLLER_HELP = ("controller configuration: pd (Table III gains), fpd (fuzzy PD), enn-pd (PD "
                   "+ Elman compensators), enn-fpd (fuzzy PD + Elman compensators, the paper's "
                   "method; default)")


def metrics_text(result: SimResult) -> str:
    """The key metrics of a run as aligned ``name  value unit  note`` lines: the task point's
    clearance and collision (what the avoidance protects) beside the body's (wheel contact
    points and footprint circle, :func:`.body.summary`), each line saying which it is."""
    summary, units = summarize(result), summary_units(result)
    notes = dict(METRIC_NOTES)
    if "q" in result and "l" in (result.metadata.get("robot") or {}):
        summary.update(body_summary(result))
        units.update(BODY_UNITS)
        notes["rho_min_body"] = notes["rho_min_body"].format(
            radius=body_clearance(result).body_radius)
    duration = summary.get("duration")
    rows = []
    for key in KEY_METRICS:
        if key not in summary:
            continue
        text = format_metric(key, summary[key], duration)
        if text == "n/a":
            continue
        rows.append((key, text, units.get(key, ""), notes.get(key, "")))
    width = max((len(k) for k, *_ in rows), default=0)
    vwidth = max((len(v) for _, v, *_ in rows), default=0)
    uwidth = max((len(u) for _, _, u, n in rows if n), default=0)
    return "\n".join(f"  {k:<{width}}  {v:>{vwidth}} {u:<{uwidth}}  {n}".rstrip()
                     for k, v, u, n in rows)


def run_duration(args: argparse.Namespace, scenario) -> float:
    """The run's duration [s]: ``--duration`` or the scenario's, checked to be a whole number of
    samples before anything runs or is printed (ScenarioError otherwise)."""
    duration = args.duration if args.duration is not None else scenario.duration
    step_count(scenario.sample_time, duration=duration, error=ScenarioError)
    return duration


#: The robot's ``--controller``, one meaning in simulate, cosim and export-fmu.
CONTROLLER = Option("--controller", "wheeled-robot scenarios (and fig1, fig1_controller): "
                    + CONTROLLER_HELP, metavar="|".join(CONTROLLER_CHOICES),
                    refusal="it selects the controller of a wheeled-robot scenario")
#: The plant variant of the robot's export-fmu and build-plant.
VARIANT_HELP = ("plant variant: derived ((x, y) = axle midpoint, default) or paper ((x, y) = "
                "point P_d, eq. 11)")
#: The robot's option of ``toolkit simulate``: ``--controller``.
SIMULATE_OPTIONS = (CONTROLLER,)


def simulates(args: argparse.Namespace) -> bool:
    """Whether a ``toolkit simulate`` call is a scenario run: a shipped scenario's name, a
    scenario TOML file, or the Fig. 1 diagram (the scenario then is EXPERIMENT)."""
    target = args.target
    return target in LOOP_NAMES or target in available() or (
        target.endswith(".toml") and args.experiment is None)


def run_simulate(args: argparse.Namespace) -> int:
    """``toolkit simulate SCENARIO --controller ...``; returns the exit code."""
    if args.target in LOOP_NAMES:
        scenario_ref = args.experiment or "E4"
    elif args.experiment is not None:
        raise ScenarioError(f"scenario {args.target} is run by its own diagram: give no "
                            f"EXPERIMENT ({args.experiment}), or run `toolkit simulate fig1 "
                            f"{args.experiment}`")
    else:
        scenario_ref = args.target
    controller = fig1.check_controller(args.controller or DEFAULT_CONTROLLER)
    overrides = overrides_from(args.set, ScenarioError)
    if getattr(args, "params", None) is not None:   # the plant's parameter set, as elsewhere
        overrides.setdefault("plant_params", str(args.params))
    # Load and check everything before anything runs or is written.
    build = fig1.assemble(scenario_ref, controller, overrides)
    scenario = build.scenario
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "runs",
                           ScenarioError)
    stem = output_stem(out_dir, scenario.name, controller)
    duration = run_duration(args, scenario)
    print(f"{scenario.name}, {controller}: {fig1.CONTROLLER_DESCRIPTIONS[controller]}; "
          f"{duration:g} s at {scenario.sample_time * 1e3:g} ms", flush=True)
    with FileSet(stem) as files:   # published together, or the old set stays whole
        result = record_run(args, files, lambda on_chunk: fig1.run(
            build, controller, duration=args.duration, progress=not args.no_progress,
            on_chunk=on_chunk), ROBOT_LAYOUT)
        written = publish_run(files, result)
    print(metrics_text(result))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


# --------------------------------------------------------------------------------- cosim
#: Defaults of the robot's co-simulation options (None on the command line: not given).
COSIM_DEFAULTS = {"controller": DEFAULT_CONTROLLER, "fmi": "3", "controller_as": "compiled"}
#: The robot's options of ``toolkit cosim``: ``--controller`` and ``--controller-as``.
COSIM_OPTIONS = (
    SIMULATE_OPTIONS[0],
    Option("--controller-as", "scenarios of the wheeled robot: run the controller compiled in "
           "process (default) or as a second FMU", metavar="compiled|fmu",
           refusal="it selects how a wheeled-robot scenario's controller runs (compiled or "
           "as an FMU)"),
)


def cosims(args: argparse.Namespace) -> bool:
    """Whether a ``toolkit cosim`` call is a scenario's: a shipped scenario's name or a TOML
    file that is not a connection file (the scenario reader names what is wrong with it)."""
    return args.target in available() or args.target.endswith(".toml")


def run_cosim(args: argparse.Namespace) -> int:
    """``toolkit cosim SCENARIO [--controller ...] [--fmi 2|3] [--controller-as compiled|fmu]``:
    the plant is exported as a Co-Simulation FMU and stepped through fmpy by the master; the
    controller (every other Fig. 1 block) runs compiled in process or as a second FMU. Then the
    monolithic simulation of the same scenario runs and the largest absolute difference of every
    recorded signal is printed: with the master's ordering both compute the same thing, so the
    differences are round-off. Writes ``<out>/<scenario>_<controller>_cosim.npz`` and ``.csv``;
    with ``--rerun`` the co-simulation streams into ``<out>/<scenario>_<controller>_cosim.rrd``
    chunk by chunk. Returns the exit code."""
    from toolkit.models.wheeled_robot.control import cosim

    options = {k: getattr(args, k) if getattr(args, k, None) is not None else default
               for k, default in COSIM_DEFAULTS.items()}
    controller = fig1.check_controller(options["controller"])
    how = cosim.check_controller_as(options["controller_as"])
    version = cosim.check_fmi_version(options["fmi"])
    overrides = overrides_from(args.set)
    # Load and check everything before anything is built, run or written.
    scenario = fig1.assemble(args.target, controller, overrides).scenario
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "runs",
                           ScenarioError)
    stem = output_stem(out_dir, scenario.name, f"{controller}_cosim")
    duration = run_duration(args, scenario)
    side = "compiled in process" if how == "compiled" else f"an FMU (FMI {version}.0)"
    print(f"{scenario.name}, {controller}: co-simulation of the plant FMU (FMI {version}.0) "
          f"with the controller {side}; {duration:g} s at {scenario.sample_time * 1e3:g} ms",
          flush=True)
    run_options = dict(duration=args.duration, overrides=overrides,
                       progress=not args.no_progress)
    with FileSet(stem) as files:   # published together, or the old set stays whole
        result = record_run(args, files, lambda on_chunk: cosim.run(
            scenario, controller, fmi_version=version, controller_as=how, on_chunk=on_chunk,
            **run_options), ROBOT_LAYOUT)
        # Before any file is published: a Ctrl-C during the monolithic run writes none.
        monolithic = completed(fig1.run(scenario, controller, **run_options))
        written = publish_run(files, result)
    print(difference_table(result, monolithic))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


# ---------------------------------------------------------------------------- build-plant
MANIFEST_FORMAT = "toolkit.PlantBuild/1"


@dataclass
class PlantBuild(ModelBuild):
    """The result of :func:`build_plant`: a :class:`ModelBuild` of one plant ``variant``."""

    variant: str = "derived"


def default_out_dir(variant: str) -> Path:
    """``build/plant/<variant>``: each variant keeps its own files and manifest."""
    return build_dir() / "plant" / variant


def build_plant(variant: str = "derived",
                params: str | Path | Mapping[str, float] = DEFAULT_PARAMETER_SET,
                out_dir: Path | str | None = None, cc: str | None = None) -> PlantBuild:
    """Generate C for every plant Function, compile it (cached), write it and a manifest.

    ``out_dir`` defaults to ``build/plant/<variant>``. Every input is checked (variant, parameter
    set, compiler) before anything is written; files are staged and moved into place only when
    the build succeeded, so a failed build leaves no half-written artefact. Other steps can add
    artefacts to the same manifest (``build.add_artefact(kind, path)``,
    ``build.write_manifest()``).
    """
    t0 = time.perf_counter()
    plant, notes = collect_warnings(lambda: wheeled_robot_plant(variant, params))
    timings = {"model": time.perf_counter() - t0}
    if isinstance(params, Mapping):
        source = "overrides of " + DEFAULT_PARAMETER_SET
    else:
        source = str(Path(plant.parameter_sets.get(str(params), params)).resolve())
    head = {
        "model": {"name": plant.name, "variant": variant, "description": plant.description},
        "parameter_set": {"name": plant.parameter_set_name, "source": source,
                          "values": plant.parameter_values()},
    }
    out = Path(out_dir) if out_dir is not None else default_out_dir(variant)
    build = build_model(plant, out, cc=cc, head=head, notes=notes, timings=timings,
                        manifest_format=MANIFEST_FORMAT)
    return PlantBuild(build.plant, build.out_dir, build.manifest, build.timings,
                      build.warnings, variant)


def run_build_plant(args: argparse.Namespace) -> int:
    """Run ``toolkit build-plant`` with parsed ``args``."""
    build = build_plant(args.variant, args.params, args.out, args.cc)
    for note in build.warnings:
        print(f"toolkit build-plant: warning: {note}", file=sys.stderr)
    print(summary_text(build))
    return 0


def register_build_plant(subparsers) -> None:
    """Add the ``build-plant`` subcommand."""
    p = subparsers.add_parser(
        "build-plant",
        help="generate and compile the wheeled-robot plant, export its FMUs, write a manifest",
        description="Generate C for the wheeled-robot plant (ode, out and their derivatives), "
        "compile it into a shared library (cached by content hash), export it as an FMI 2.0 and "
        "an FMI 3.0 FMU (Model Exchange and Co-Simulation) and write manifest.json.",
    )
    p.add_argument("--variant", choices=VARIANTS, default="derived", help=VARIANT_HELP)
    p.add_argument("--params", default=DEFAULT_PARAMETER_SET, metavar="NAME|FILE.toml",
                   help="parameter values: a parameter set name or a TOML parameter file; "
                   f"the plant's sets: consistent, paper_tableI (default: "
                   f"{DEFAULT_PARAMETER_SET})")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder; default: build/plant/VARIANT")
    p.add_argument("--cc", default=None, metavar="CC",
                   help="C compiler command (default: $CC, else cc)")
    p.set_defaults(func=run_build_plant)


# ----------------------------------------------------------------------------- export-fmu
#: Defaults of the robot's export options (None on the command line: not given).
EXPORT_DEFAULTS = {"variant": "derived", "experiment": "E4", "controller": "enn_fpd"}
#: The robot's options of ``toolkit export-fmu``: --variant, --controller (and --scenario, the
#: old spelling of the command's --experiment).
EXPORT_OPTIONS = (
    Option("--variant", VARIANT_HELP, choices=VARIANTS,
           refusal="it selects the wheeled robot's plant variant (wheeled_robot, fig1)"),
    Option("--scenario", "fig1, fig1_controller: the scenario, E1..E4, ... or a TOML file; "
           "default: E4", metavar="NAME|FILE.toml", alias_of="--experiment"),
    replace(CONTROLLER,
            refusal="it selects the controller of the closed loop (fig1, fig1_controller)"),
)


def _export_option(args: argparse.Namespace, name: str):
    value = getattr(args, name, None)
    return EXPORT_DEFAULTS.get(name) if value is None else value


def _export_plant(args: argparse.Namespace):
    return wheeled_robot_plant(_export_option(args, "variant"),
                               args.params or DEFAULT_PARAMETER_SET)


def _fig1_overrides(args: argparse.Namespace) -> dict:
    """The plant options of a closed loop: --variant and --params become scenario options."""
    overrides = {}
    if args.variant is not None:
        overrides["plant_variant"] = args.variant
    if args.params is not None:
        overrides["plant_params"] = str(args.params)
    return overrides


def _export_fig1(args: argparse.Namespace):
    return fig1.build_diagram(_export_option(args, "experiment"),
                              _export_option(args, "controller"),
                              overrides=_fig1_overrides(args))


def _export_fig1_controller(args: argparse.Namespace):
    from toolkit.models.wheeled_robot.control.cosim import controller_diagram

    return controller_diagram(fig1.assemble(_export_option(args, "experiment"),
                                            _export_option(args, "controller")))


#: Models known by name: (factory of the parsed arguments, the options it takes).
NAMED_MODELS = {
    "wheeled_robot": (_export_plant, ("variant", "params", "fixed_step")),
    "fig1": (_export_fig1, ("variant", "params", "experiment", "controller")),
    "fig1_controller": (_export_fig1_controller, ("experiment", "controller")),
}


def _export_name(args: argparse.Namespace) -> str:
    return args.model.removeprefix(f"{PACKAGE}:")


def exports(args: argparse.Namespace) -> bool:
    """Whether ``toolkit export-fmu MODEL`` names one of :data:`NAMED_MODELS`."""
    return _export_name(args) in NAMED_MODELS


def export_takes(args: argparse.Namespace) -> tuple[str, ...]:
    """The options (generic and the robot's) the named model takes; the command refuses the
    others by name."""
    return NAMED_MODELS[_export_name(args)][1]


def export_source(args: argparse.Namespace):
    """The model or diagram to export, the options that apply to it applied."""
    return NAMED_MODELS[_export_name(args)][0](args)


# -------------------------------------------------------------------------------- report
#: Default report folder, relative to the working directory (the repository root).
DEFAULT_REPORT_OUT = Path("reports")


def _scale(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"duration scale {text!r} is not a number") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(
            f"duration scale {value:g} must lie in (0, 1]: 1 runs the spec's durations")
    return value


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"--mc-runs {text!r} must be a whole number >= 1")
    return int(text)


#: The reproduction report's options: --duration-scale | --quick, --no-rerun, --mc-runs.
REPORT_OPTIONS = (
    Option("--duration-scale", "scale every run's duration by F in (0, 1] (default 1: the "
           "spec's durations)", type=_scale, default=1.0, metavar="F", exclusive="length",
           refusal="it scales the wheeled robot's reproduction runs"),
    Option("--quick", "shortened runs for a smoke test (duration scale 0.2)", switch=True,
           exclusive="length", refusal="it shortens the wheeled robot's reproduction runs"),
    Option("--no-rerun", "do not write Rerun recordings or the viewer screenshot", switch=True,
           refusal="it leaves out the wheeled robot's Rerun recordings"),
    Option("--mc-runs", "samples per controller of the robustness Monte Carlo of E3 and E4 "
           "(default 1000; 20 with --quick)", type=_positive_int, metavar="N",
           refusal="it sizes the wheeled robot's robustness Monte Carlo"),
)


def _summary_lines(title: str, checks) -> list[str]:
    from toolkit.report import tally_text

    lines = [f"{title}: {tally_text(checks)}"]
    for check in checks:
        lines.append(f"  {check.id:<4} {check.status:<6} {check.claim}")
    return lines


def run_report(args: argparse.Namespace) -> int:
    """``toolkit report``: build the plant and its FMUs (``build/plant/derived``), run every
    experiment of the paper reproduction (each scenario with the four controllers, the ENN
    learning-rate sweep) with one line and a progress status per run, write
    ``reports/paper-reproduction.md`` with its figures, ``metrics.csv`` and ``metrics.json``
    (replacing the folder atomically, only when everything succeeded), one Rerun recording per
    scenario under ``build/rerun/report``, and print the Tier A and Tier B summary. Tier B (the
    paper's claims) never changes the exit status; a failing Tier A check on the full
    durations does (1)."""
    from toolkit.models.wheeled_robot.reproduction import reproduce as reproduction
    from toolkit.report import FAIL, check_destination

    out = args.out if args.out is not None else DEFAULT_REPORT_OUT
    scale = reproduction.QUICK_SCALE if args.quick else args.duration_scale

    def notify(text: str) -> None:
        print(f"toolkit report: {text}", file=sys.stderr, flush=True)

    # Before minutes of simulation, not after: the folder may be replaced, and its parent
    # takes the staging folder.
    writable_dir(check_destination(out).parent, ReportError)
    started = time.perf_counter()
    plant = build_plant()
    kinds = [a["kind"] for a in plant.manifest["artefacts"]]
    notify(f"plant {plant.plant.name} built in {plant.out_dir}: "
           f"{kinds.count('fmu')} FMUs, C sources and library (manifest.json)")
    timings = {"plant and FMUs": time.perf_counter() - started}
    rep = reproduction.reproduce(scale, progress=True, notify=notify)
    timings["runs"] = time.perf_counter() - started - timings["plant and FMUs"]
    written = reproduction.write_report(out, rep, rerun=not args.no_rerun, notify=notify,
                                        mc_runs=args.mc_runs, timings=timings)
    elapsed = time.perf_counter() - started
    notify(f"wall times (not in the report; also in {reproduction.timings_file()}): "
           + ", ".join(f"{name} {seconds:.1f} s" for name, seconds in written.timings.items()))
    lines = [f"plant: {plant.out_dir} (C, shared library, FMI 2.0 and 3.0 FMUs)",
             f"report: {written.markdown}"]
    if written.recordings is not None:
        lines.append(f"Rerun recordings: {reproduction.recordings_dir()}")
        if written.recordings.message:
            lines.append(written.recordings.message)
    lines += _summary_lines("Tier A (must pass)", rep.tier_a)
    lines += _summary_lines("Tier B (paper claims, not gating)", rep.tier_b)
    lines.append(f"{len(rep.specs) + 1} runs in {elapsed:.1f} s"
                 + (f" (durations scaled by {scale:g})" if scale < 1.0 else ""))
    print("\n".join(lines))
    return 1 if any(c.status == FAIL for c in rep.tier_a) and scale == 1.0 else 0


# --------------------------------------------------------------------------------- hooks
def command_hooks() -> dict:
    """The package's hook per generic command (:data:`toolkit.packages.HOOK_TYPES`)."""
    return {
        "simulate": SimulateHook(run=run_simulate, handles=simulates, options=SIMULATE_OPTIONS,
                                 names=tuple(available())),
        "cosim": CosimHook(run=run_cosim, handles=cosims, options=COSIM_OPTIONS,
                           names=tuple(available())),
        "export-fmu": ExportHook(target=export_source, handles=exports, options=EXPORT_OPTIONS,
                                 takes=export_takes, names=tuple(NAMED_MODELS)),
        "report": ReportHook(write=run_report, options=REPORT_OPTIONS, default=True),
    }


__all__ = ["command_hooks", "register_build_plant", "build_plant", "PlantBuild",
           "metrics_text", "KEY_METRICS", "run_duration",
           "run_simulate", "run_cosim", "export_source", "run_report", "NAMED_MODELS"]
