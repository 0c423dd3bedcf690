"""``toolkit cosim``: co-simulate a wheeled-robot scenario with the plant as an FMU.

::

    toolkit cosim E4 --controller enn-fpd          # plant FMU (FMI 3.0), compiled controller
    toolkit cosim E3 --controller pd --fmi 2 --controller-as fmu --duration 2
    toolkit cosim E4 --controller fpd --rerun spawn  # stream each chunk to a viewer

The plant is exported as a Co-Simulation FMU and stepped through fmpy by the fixed-step master
of :mod:`toolkit.fmi.cosim`; the controller (every other Fig. 1 block) runs compiled in process
or as a second FMU. Then the monolithic simulation of the same scenario runs (``toolkit
simulate``) and the largest absolute difference of every recorded signal is printed: with the
master's ordering both compute the same thing, so the differences are round-off.

Writes ``<out>/<scenario>_<controller>_cosim.npz`` and ``.csv`` (the co-simulated run, like
``toolkit simulate`` writes its run), default ``<out>`` = ``build/runs``; with ``--rerun`` the
co-simulation streams into ``<out>/<scenario>_<controller>_cosim.rrd`` chunk by chunk.
"""

from __future__ import annotations

import argparse
import contextlib

from toolkit.commands.simulate import (add_scenario_arguments, completed, output_stem,
                                       overrides_from, run_duration)
from toolkit.errors import ScenarioError
from toolkit.fmi.cosim import compare_results
from toolkit.models.wheeled_robot import cosim, fig1
from toolkit.paths import build_dir, writable_dir
from toolkit.result import SimResult
from toolkit.viz.rerun import add_rerun_arguments, sink_from_args


def difference_table(cosimulated: SimResult, monolithic: SimResult) -> str:
    """Aligned lines ``signal  max|Δ|  (of max|x|)  units`` for every signal both results hold."""
    diffs = compare_results(cosimulated, monolithic)
    rows = []
    for name, diff in diffs.items():
        peak = float(abs(monolithic[name]).max()) if len(monolithic) else 0.0
        units = monolithic.info[name].units
        unit = units[0] if len(set(units)) == 1 else ", ".join(units)
        rows.append((name, f"{diff:.3g}", f"{peak:.3g}", unit))
    w = [max(len(r[i]) for r in rows) for i in range(3)] if rows else [0, 0, 0]
    head = f"  {'signal':<{w[0]}}  {'max |cosim - monolithic|':>24}  {'max |signal|':>12}  unit"
    return "\n".join([head] + [f"  {n:<{w[0]}}  {d:>24}  {p:>12}  {u}".rstrip()
                               for n, d, p, u in rows])


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit cosim`` with parsed ``args``; returns the exit code."""
    controller = fig1.check_controller(args.controller)
    how = cosim.check_controller_as(args.controller_as)
    version = cosim.check_fmi_version(args.fmi)
    overrides = overrides_from(args.set)
    # Load and check everything before anything is built, run or written.
    scenario = fig1.assemble(args.scenario, controller, overrides).scenario
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "runs",
                           ScenarioError)
    stem = output_stem(out_dir, scenario.name, f"{controller}_cosim")
    duration = run_duration(args, scenario)
    side = "compiled in process" if how == "compiled" else f"an FMU (FMI {version}.0)"
    print(f"{scenario.name}, {controller}: co-simulation of the plant FMU (FMI {version}.0) "
          f"with the controller {side}; {duration:g} s at {scenario.sample_time * 1e3:g} ms",
          flush=True)
    options = dict(duration=args.duration, overrides=overrides, progress=not args.no_progress)
    sink = sink_from_args(args, stem.with_suffix(".rrd"))
    with sink if sink is not None else contextlib.nullcontext():
        result = completed(cosim.run(scenario, controller, fmi_version=version,
                                     controller_as=how,
                                     on_chunk=sink.on_chunk if sink is not None else None,
                                     **options))
    # Before any file is written: a Ctrl-C during the monolithic run writes none.
    monolithic = completed(fig1.run(scenario, controller, **options))
    npz = result.save(stem.with_suffix(".npz"))
    csv = result.to_csv(stem.with_suffix(".csv"))
    print(difference_table(result, monolithic))
    written = [npz, csv] + ([sink.path] if sink is not None else [])
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def register(subparsers) -> None:
    """Add the ``cosim`` subcommand."""
    p = subparsers.add_parser(
        "cosim",
        help="co-simulate a wheeled-robot scenario: plant FMU + controller, vs the monolithic run",
        description="Co-simulate a scenario with the plant as a Co-Simulation FMU stepped "
        "through fmpy by a fixed-step master, and the controller compiled in process or as a "
        "second FMU; then run the monolithic simulation and print the largest difference of "
        "every signal. Writes <out>/<scenario>_<controller>_cosim.npz and .csv.",
    )
    add_scenario_arguments(p)
    p.add_argument("--fmi", default="3", choices=["2", "3"], metavar="2|3",
                   help="FMI version of the FMUs (default 3)")
    p.add_argument("--controller-as", default="compiled", metavar="|".join(cosim.CONTROLLER_AS),
                   help="run the controller compiled in process (default) or as a second FMU")
    add_rerun_arguments(p)
    p.set_defaults(func=run)


__all__ = ["register", "run", "difference_table"]
