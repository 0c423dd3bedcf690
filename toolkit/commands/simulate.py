"""``toolkit simulate``: run a wheeled-robot scenario through the compiled Fig. 1 diagram.

::

    toolkit simulate E4 --controller enn-fpd
    toolkit simulate my_scenario.toml --controller pd --duration 4 --set enn_learning_rate=0.005
    toolkit simulate E3 --controller fpd --out build/runs/sweep --rerun spawn

Writes ``<out>/<scenario>_<controller>.npz`` (:meth:`SimResult.save`, self-describing) and
``<out>/<scenario>_<controller>.csv`` (one column per recorded signal component; a ``#`` header
names every column with its meaning and unit), default ``<out>`` = ``build/runs``. Prints the
key metrics of spec §7.3 (:func:`toolkit.metrics.summarize`). With ``--rerun`` the run is also
streamed chunk by chunk into ``<out>/<scenario>_<controller>.rrd`` (and a viewer, if asked).
"""

from __future__ import annotations

import argparse
import math
import tomllib
from pathlib import Path

from toolkit.errors import ScenarioError
from toolkit.metrics import format_metric
from toolkit.models.wheeled_robot import fig1
from toolkit.models.wheeled_robot.metrics import summarize, summary_units
from toolkit.paths import build_dir, writable_dir
from toolkit.result import SimResult
from toolkit.simulate import step_count
from toolkit.viz.rerun import add_rerun_arguments, sink_from_args

#: Metrics printed after a run, in this order (those a run cannot define are left out).
KEY_METRICS = ("IAE_x", "IAE_y", "IAE_phi", "ess_norm", "e_final_xy", "IAE_F_x", "IAE_F_y",
               "ess_F_norm", "tau_max", "effort", "rho_min", "rho_err", "collision", "t_zone",
               "switches", "v_max", "path_length")
#: Controller spellings on the command line (hyphens; underscores are accepted too).
CONTROLLER_CHOICES = tuple(c.replace("_", "-") for c in fig1.CONTROLLERS)


def parse_setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` -> (key, value); VALUE is read as TOML (``0.005``, ``false``, ``[0, 0, 0]``),
    anything that is not a TOML value is a string (``plant_variant=paper``)."""
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key or not raw:
        raise argparse.ArgumentTypeError(
            f"--set {text!r}: expected KEY=VALUE, e.g. --set enn_learning_rate=0.005")
    try:
        value = tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def output_stem(out_dir: Path, scenario_name: str, controller: str) -> Path:
    """``<out>/<scenario>_<controller>`` (no suffix) with a file-name-safe scenario name."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in scenario_name)
    return Path(out_dir) / f"{safe or 'scenario'}_{controller}"


def metrics_text(result: SimResult) -> str:
    """The key metrics of a run as aligned ``name  value unit`` lines."""
    summary, units = summarize(result), summary_units(result)
    duration = summary.get("duration")
    rows = []
    for key in KEY_METRICS:
        if key not in summary:
            continue
        text = format_metric(key, summary[key], duration)
        if text == "n/a":
            continue
        rows.append((key, text, units.get(key, "")))
    width = max((len(k) for k, _, _ in rows), default=0)
    vwidth = max((len(v) for _, v, _ in rows), default=0)
    return "\n".join(f"  {k:<{width}}  {v:>{vwidth}} {u}".rstrip() for k, v, u in rows)


def completed(result: SimResult) -> SimResult:
    """``result`` if the run finished; a Ctrl-C that stopped it early writes no result files."""
    if result.metadata.get("interrupted"):
        when = f" at t = {result.time[-1]:g} s" if len(result) else ""
        raise KeyboardInterrupt(f"stopped{when}; no result files (.npz, .csv) were written")
    return result


def overrides_from(settings) -> dict[str, object]:
    """``{key: value}`` of the parsed ``--set KEY=VALUE`` options; a key given twice is an error."""
    overrides: dict[str, object] = {}
    for key, value in settings or ():
        if key in overrides:
            raise ScenarioError(f"--set {key} is given twice; give each option once")
        overrides[key] = value
    return overrides


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit simulate`` with parsed ``args``; returns the exit code."""
    controller = fig1.check_controller(args.controller)
    overrides = overrides_from(args.set)
    # Load and check everything before anything runs or is written.
    build = fig1.assemble(args.scenario, controller, overrides)
    scenario = build.scenario
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "runs",
                           ScenarioError)
    stem = output_stem(out_dir, scenario.name, controller)
    duration = run_duration(args, scenario)
    print(f"{scenario.name}, {controller}: {fig1.CONTROLLER_DESCRIPTIONS[controller]}; "
          f"{duration:g} s at {scenario.sample_time * 1e3:g} ms", flush=True)
    sink = sink_from_args(args, stem.with_suffix(".rrd"))
    if sink is None:
        result = completed(fig1.run(build, controller, duration=args.duration,
                                    progress=not args.no_progress))
    else:
        with sink:
            result = completed(fig1.run(build, controller, duration=args.duration,
                                        progress=not args.no_progress,
                                        on_chunk=sink.on_chunk))
    npz = result.save(stem.with_suffix(".npz"))
    csv = result.to_csv(stem.with_suffix(".csv"))
    print(metrics_text(result))
    written = [npz, csv] + ([sink.path] if sink is not None else [])
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def register(subparsers) -> None:
    """Add the ``simulate`` subcommand."""
    p = subparsers.add_parser(
        "simulate",
        help="run a wheeled-robot scenario through the compiled Fig. 1 diagram",
        description="Simulate a scenario (shipped name such as E4, or a scenario TOML file) "
        "with one of the four Fig. 1 controller configurations, in compiled code. Writes "
        "<out>/<scenario>_<controller>.npz and .csv and prints the key metrics.",
    )
    add_scenario_arguments(p)
    add_rerun_arguments(p)
    p.set_defaults(func=run)


def positive_seconds(text: str) -> float:
    """argparse type of ``--duration``: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: the duration must be a finite number of "
                                         "seconds > 0")
    return value


def run_duration(args: argparse.Namespace, scenario) -> float:
    """The run's duration [s]: ``--duration`` or the scenario's, checked to be a whole number of
    samples before anything runs or is printed (ScenarioError otherwise)."""
    duration = args.duration if args.duration is not None else scenario.duration
    step_count(scenario.sample_time, duration=duration, error=ScenarioError)
    return duration


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of a command that runs a scenario: SCENARIO, ``--controller``,
    ``--duration``, ``--out``, ``--set`` and ``--no-progress``."""
    p.add_argument("scenario", metavar="SCENARIO",
                   help="shipped scenario name (E1, E2, E3, E4, E3rc, E4rc, E3lit) or a "
                   "scenario .toml file")
    p.add_argument("--controller", default="enn-fpd", metavar="|".join(CONTROLLER_CHOICES),
                   help="controller configuration: pd (Table III gains), fpd (fuzzy PD), "
                   "enn-pd (PD + Elman compensators), enn-fpd (fuzzy PD + Elman "
                   "compensators, the paper's method; default)")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                   help="simulated time [s] (default: the scenario's duration)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: build/runs)")
    p.add_argument("--set", type=parse_setting, action="append", default=None,
                   metavar="KEY=VALUE",
                   help="override a scenario option (repeatable), e.g. --set "
                   "enn_learning_rate=0.005 --set h_ff=false --set load=[0,0,0]")
    p.add_argument("--no-progress", action="store_true",
                   help="do not show the progress line on stderr")


__all__ = ["register", "run", "parse_setting", "output_stem", "metrics_text", "KEY_METRICS",
           "completed", "overrides_from", "add_scenario_arguments"]
