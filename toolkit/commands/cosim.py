"""``toolkit cosim``: co-simulate FMUs from any tool with diagrams from packages.

::

    toolkit cosim loop.toml                 # a connection file: participants and wiring
    toolkit cosim plant.fmu --duration 2    # one FMU alone, inputs held at their start values
    toolkit cosim E4 --controller enn-fpd   # the wheeled robot: plant FMU + its controller
    toolkit cosim E3 --controller pd --fmi 2 --controller-as fmu --duration 2

**Connection file** (format: :mod:`toolkit.fmi.connections`): the participants (FMUs made by
any tool, Co-Simulation or Model Exchange, and diagrams from packages or ``FILE.py:FACTORY``) run
in the fixed-step master of :mod:`toolkit.fmi.cosim`; then the same setup is packed into an
fmucontainer container (each diagram exported as an FMU) and simulated with fmpy, and the
largest difference of every signal between the two is printed. A setup fmucontainer cannot run
with the master's ordering (a Model Exchange FMU, a foreign FMU with feedthrough) says why and
runs in the master only; ``--no-container`` skips it. Writes ``<out>/<file>_cosim.npz`` and
``.csv`` (the master's run), default ``<out>`` = ``build/runs``.

**A scenario of the robot** (anything else): the plant is exported as a Co-Simulation FMU and
stepped through fmpy by the master; the controller (every other Fig. 1 block) runs compiled in
process or as a second FMU. Then the monolithic simulation of the same scenario runs and the
largest absolute difference of every recorded signal is printed: with the master's ordering
both compute the same thing, so the differences are round-off. Writes
``<out>/<scenario>_<controller>_cosim.npz`` and ``.csv``; with ``--rerun`` the co-simulation
streams into ``<out>/<scenario>_<controller>_cosim.rrd`` chunk by chunk.
"""

from __future__ import annotations

import argparse
import contextlib

import tomllib
from pathlib import Path

from toolkit.commands.simulate import (add_scenario_arguments, completed, output_stem,
                                       overrides_from, run_duration)
from toolkit.errors import FmiError, ScenarioError
from toolkit.fmi.cosim import compare_results
from toolkit.models.wheeled_robot import cosim, fig1, rerun_layout
from toolkit.paths import build_dir, writable_dir
from toolkit.result import SimResult
from toolkit.viz.rerun import add_rerun_arguments, sink_from_args

#: Defaults of the scenario form, applied there only (the connection-file form refuses them).
SCENARIO_DEFAULTS = {"controller": "enn-fpd", "fmi": "3", "controller_as": "compiled"}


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


def agreement_table(diffs: dict[str, float], reference: SimResult, against: str) -> str:
    """Aligned lines ``signal  max|Δ|  (of max|x|)`` of ``diffs`` (``against``: the other run)."""
    rows = [(name, f"{diff:.3g}",
             f"{float(abs(reference[name]).max()) if len(reference) else 0.0:.3g}")
            for name, diff in diffs.items()]
    head = f"max |master - {against}|"
    w = [max([len(r[i]) for r in rows] + [len(h)]) for i, h in enumerate(("signal", head))]
    return "\n".join([f"  {'signal':<{w[0]}}  {head:>{w[1]}}  max |signal|"]
                     + [f"  {n:<{w[0]}}  {d:>{w[1]}}  {p:>12}" for n, d, p in rows])


def kind_of(target: str) -> str:
    """``fmu``, ``connections`` or ``scenario``: what the positional argument names.

    An ``.fmu`` file is an FMU; a TOML file with ``[[participant]]`` or ``[[connection]]``
    tables is a connection file; anything else is a robot scenario (a name or a scenario file).
    """
    path = Path(target)
    if path.suffix.lower() == ".fmu":
        return "fmu"
    if path.suffix.lower() == ".toml" and path.is_file():
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError, OSError):
            return "scenario"  # the scenario reader names the file and line at fault
        if "participant" in data or "connection" in data:
            return "connections"
    return "scenario"


def run_setup(args: argparse.Namespace, kind: str) -> int:
    """``toolkit cosim FILE.toml`` / ``FILE.fmu``: master, container, agreement."""
    from toolkit.fmi.connections import (container_obstacle, fmu_setup, load_connections,
                                         open_setup, run_container, run_master)

    given = [f"--{k.replace('_', '-')}" for k in ("controller", "controller_as", "set", "rerun")
             if getattr(args, k, None) is not None]
    if given:
        raise FmiError(f"{args.scenario}: {', '.join(given)} apply to robot scenarios, not to "
                       f"{'an FMU' if kind == 'fmu' else 'a connection file'}; set values in the "
                       "connection file instead")
    if args.no_validate and kind != "fmu":
        raise FmiError(f"{args.scenario}: --no-validate applies to an FMU alone; in a "
                       "connection file write validate = false in the FMU's [[participant]]")
    setup = (fmu_setup(args.scenario, stop_time=args.duration, validate=not args.no_validate)
             if kind == "fmu" else load_connections(args.scenario))
    if args.duration is not None and kind != "fmu":
        from dataclasses import replace

        setup = replace(setup, stop_time=setup.start_time + args.duration)
    from toolkit.simulate import step_count

    step_count(setup.step_size, duration=setup.duration, error=FmiError)
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "runs", FmiError)
    stem = output_stem(out_dir, Path(args.scenario).stem, "cosim")
    opened = open_setup(setup)
    names = ", ".join(f"{p.name} ({p.kind})" for p in opened.participants)
    print(f"{setup.path.name}: {names}; {setup.duration:g} s in macro steps of "
          f"{setup.step_size * 1e3:g} ms", flush=True)
    master = completed(run_master(opened, progress=not args.no_progress))
    # The container runs before anything is written: a failure there leaves no files.
    if args.no_container:
        print("fmucontainer: skipped (--no-container)")
    elif (why := container_obstacle(opened)) is not None:
        print(f"fmucontainer: not run: {why}; the master's result stands alone")
    else:
        version = int(args.fmi) if args.fmi is not None else None
        container = run_container(open_setup(setup), build_dir() / "cosim" / stem.name,
                                  fmi_version=version)
        from toolkit.fmi.connections import agreement

        print(f"fmucontainer ({container.metadata['container']}):")
        print(agreement_table(agreement(master, container), master, "fmucontainer"))
    npz = master.save(stem.with_suffix(".npz"))
    csv = master.to_csv(stem.with_suffix(".csv"))
    print("wrote " + ", ".join(str(p) for p in (npz, csv)))
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit cosim`` with parsed ``args``; returns the exit code."""
    kind = kind_of(args.scenario)
    if kind != "scenario":
        return run_setup(args, kind)
    for key, default in SCENARIO_DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, default)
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
    sink = sink_from_args(args, stem.with_suffix(".rrd"), layout=rerun_layout.LAYOUT)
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
        help="co-simulate FMUs and diagrams wired by a connection file (or a robot scenario)",
        description="SCENARIO is a connection file (TOML with [[participant]] and "
        "[[connection]] tables: FMUs from any tool, Co-Simulation or Model Exchange, and "
        "package diagrams), an .fmu file (run alone), or a robot scenario. A connection file "
        "runs in the fixed-step master and in an fmucontainer container, and the agreement of "
        "the two is printed; a robot scenario runs with the plant as an FMU and is compared "
        "with the monolithic run. Writes <out>/<name>_cosim.npz and .csv.",
    )
    add_scenario_arguments(p)
    for action in p._actions:  # the positional takes more here than a scenario
        if action.dest == "scenario":
            action.help = ("a connection file (.toml with [[participant]] tables), an .fmu "
                           "file, or a robot scenario (E1 ... E4, E3rc, E4rc, E3lit, or its "
                           ".toml file)")
    p.set_defaults(controller=None)
    p.add_argument("--fmi", default=None, choices=["2", "3"], metavar="2|3",
                   help="FMI version of the FMUs (default 3; for a connection file: the "
                   "container's, default the lowest of its FMUs)")
    p.add_argument("--controller-as", default=None, metavar="compiled|fmu",
                   help="run the controller compiled in process (default) or as a second FMU")
    p.add_argument("--no-container", action="store_true",
                   help="connection file or FMU: run the master only, not fmucontainer")
    p.add_argument("--no-validate", action="store_true",
                   help="FMU alone: run it even if fmpy's validator rejects it")
    add_rerun_arguments(p)
    p.set_defaults(func=run)


__all__ = ["register", "run", "difference_table", "agreement_table", "kind_of", "run_setup"]
