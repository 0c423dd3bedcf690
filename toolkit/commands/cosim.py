"""``toolkit cosim``: co-simulate FMUs from any tool with diagrams from packages.

::

    toolkit cosim loop.toml                 # a connection file: participants and wiring
    toolkit cosim plant.fmu --duration 2    # one FMU alone, inputs held at their start values
    toolkit cosim loop.ssp                  # an SSP 1.0 system (toolkit.fmi.ssp)
    toolkit cosim E4 --controller enn-fpd   # a package's own spelling (the wheeled robot's)
    toolkit cosim E3 --controller pd --fmi 2 --controller-as fmu --duration 2

**Connection file** (format: :mod:`toolkit.fmi.connections`): the participants (FMUs made by
any tool, Co-Simulation or Model Exchange, and diagrams from packages or ``FILE.py:FACTORY``) run
in the fixed-step master of :mod:`toolkit.fmi.cosim`; then the same setup is packed into an
fmucontainer container (each diagram exported as an FMU) and simulated with fmpy, and the
largest difference of every signal between the two is printed. A setup fmucontainer cannot run
with the master's ordering (a Model Exchange FMU, a foreign FMU with feedthrough) says why and
runs in the master only; ``--no-container`` skips it. Real, Integer and Boolean values (FMI 3.0:
every numeric type) are carried and recorded, FMI 3.0 arrays element by element (``y[1]``, ...);
outputs it cannot record (String, Binary) are named in one line. Writes
``<out>/<file>_cosim.npz`` and ``.csv`` (the master's run), default ``<out>`` = ``build/runs``. A participant that asks to
terminate (the Reference FMUs' Stair at 9 s) ends the run there: one line says which one and
when, the results so far are written, and the container is not run.

**A package's own spelling** (anything else): a package may answer to names of its own
(``ModelPackage.commands["cosim"]``), with options of its own, and runs them itself; the
wheeled robot's scenarios (``toolkit cosim E4 --controller enn-fpd``) export the plant as a
Co-Simulation FMU, close it around the controller and print the agreement with the monolithic
run (:func:`difference_table`).
"""

from __future__ import annotations

import argparse

import tomllib
from pathlib import Path

from toolkit.commands._common import add_option, add_run_arguments
from toolkit.errors import FmiError
from toolkit.names import did_you_mean
from toolkit.packages import add_package_options, handler_of, hooks_of, refuse_foreign_options
from toolkit.paths import FileSet, build_dir, writable_dir
from toolkit.result import SimResult
from toolkit.runs import difference_table, output_stem, publish_run, record_run  # noqa: F401
from toolkit.viz.rerun import add_rerun_arguments

#: Top-level keys that make a TOML file a connection file (:mod:`toolkit.fmi.connections`).
CONNECTION_KEYS = ("participant", "connection", "step_size", "stop_time")
#: What the positional argument may be besides a package's own spelling.
SETUP_HELP = ("a connection file (.toml with [[participant]] tables), an SSP system (.ssp) or "
              "an .fmu file")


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
    """``fmu``, ``ssp``, ``connections`` or ``package``: what the positional argument names.

    An ``.fmu`` file is an FMU, an ``.ssp`` file an SSP system; a TOML file with ``[[participant]]`` or ``[[connection]]``
    tables, or a connection file's ``step_size`` or ``stop_time``, is a connection file;
    anything else is for a package's own spelling (a name, or a TOML file in a package's
    format, whose reader names the file and line at fault).
    """
    path = Path(target)
    if path.suffix.lower() in (".fmu", ".ssp"):
        return path.suffix.lower()[1:]
    if path.suffix.lower() == ".toml" and path.is_file():
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError, OSError):
            return "package"
        # the keys only a connection file has: one without [[participant]] is still one (its
        # reader says what it lacks), not a package's scenario
        if any(key in data for key in CONNECTION_KEYS):
            return "connections"
    return "package"


def run_setup(args: argparse.Namespace, kind: str) -> int:
    """``toolkit cosim FILE.toml`` / ``FILE.fmu``: master, container, agreement."""
    from toolkit.fmi.connections import fmu_setup, load_connections, open_setup, run_master
    from toolkit.packages import build_diagram

    what = {"fmu": "an FMU", "ssp": "an SSP"}.get(kind, "a connection file")
    refuse_foreign_options(args, None, f"{args.target} ({what})", FmiError)
    if args.set is not None:
        raise FmiError(f"{args.target}: --set applies to a package's own spellings (e.g. a "
                       f"scenario), not to {what}; set values in the connection file instead")
    if args.no_validate and kind != "fmu":
        raise FmiError(f"{args.target}: --no-validate applies to an FMU alone; in a "
                       "connection file write validate = false in the FMU's [[participant]]")
    finder = build_diagram
    if kind == "ssp":
        from toolkit.fmi.ssp import load_ssp, ssp_diagrams

        setup = load_ssp(args.target)
        finder = ssp_diagrams(setup)
    else:
        setup = (fmu_setup(args.target, stop_time=args.duration, validate=not args.no_validate)
                 if kind == "fmu" else load_connections(args.target))
    if args.duration is not None and kind != "fmu":
        from dataclasses import replace

        setup = replace(setup, stop_time=setup.start_time + args.duration)
    from toolkit.simulation import step_count

    step_count(setup.step_size, duration=setup.duration, error=FmiError)
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "runs", FmiError)
    stem = output_stem(out_dir, Path(args.target).stem, "cosim")
    opened = open_setup(setup, finder)
    names = ", ".join(f"{p.name} ({p.kind})" for p in opened.participants)
    print(f"{setup.path.name}: {names}; {setup.duration:g} s in macro steps of "
          f"{setup.step_size * 1e3:g} ms", flush=True)
    for line in unrecorded_lines(opened.participants):
        print(line, flush=True)
    files = FileSet(stem)
    with files:   # the run's files are published together, or the old set stays whole
        master = record_run(args, files, lambda on_chunk: run_master(
            opened, progress=not args.no_progress, on_chunk=on_chunk))
        terminated = master.metadata.get("terminated")
        if terminated is not None:
            print(terminated["line"], flush=True)
        # The container runs before anything is written: a failure there leaves no files.
        _run_container(args, setup, opened, master, stem)
        written = publish_run(files, master)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def unrecorded_lines(participants) -> list[str]:
    """One line per FMU participant with outputs the master can neither carry nor record
    (String, Binary, Clock), saying which and whether anything of it is recorded, or with no
    outputs at all."""
    lines = []
    for p in participants:
        skipped = {n: t for n, t in getattr(p, "unexchanged", {}).items()
                   if p.variables[n].causality == "output"}
        if not skipped:
            if hasattr(p, "unexchanged") and not p.outputs:
                lines.append(f"participant {p.name!r}: {p.path.name} declares no outputs; "
                             "nothing of it is recorded")
            continue
        listed = ", ".join(f"{n} ({t})" for n, t in skipped.items())
        rest = (f"its other {len(p.outputs)} output(s) are" if p.outputs
                else "nothing of it is")
        lines.append(f"participant {p.name!r}: output(s) {listed} not recorded (the master "
                     f"carries Real, Integer and Boolean values only); {rest} recorded")
    return lines


def _run_container(args, setup, opened, master: SimResult, stem: Path) -> None:
    """The same setup in an fmucontainer container, and its agreement with the master's run
    (or why it does not run)."""
    from toolkit.fmi.connections import container_obstacle, open_setup, run_container

    terminated = master.metadata.get("terminated")
    if args.no_container:
        print("fmucontainer: skipped (--no-container)")
    elif terminated is not None:
        print(f"fmucontainer: not run: participant {terminated['participant']!r} ended the run "
              f"at t = {terminated['time']:.9g} s, which a container reports as a failed step; "
              "the master's result stands alone")
    elif (why := container_obstacle(opened)) is not None:
        print(f"fmucontainer: not run: {why}; the master's result stands alone")
    else:
        version = int(args.fmi) if args.fmi is not None else None
        container = run_container(open_setup(setup, opened.find_diagram),
                                  build_dir() / "cosim" / stem.name,
                                  fmi_version=version)
        from toolkit.fmi.connections import agreement

        print(f"fmucontainer ({container.metadata['container']}):")
        print(agreement_table(agreement(master, container), master, "fmucontainer"))


def _spellings() -> tuple[str, list[str]]:
    """(``package: name, ...`` per package, every name) of the installed packages' cosim
    hooks."""
    hooks = [(pkg, hook) for pkg, hook in hooks_of("cosim") if hook.names]
    text = "; ".join(f"{pkg.name}: {', '.join(hook.names)}" for pkg, hook in hooks)
    return text, [name for _, hook in hooks for name in hook.names]


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit cosim`` with parsed ``args``; returns the exit code."""
    kind = kind_of(args.target)
    if kind != "package":
        return run_setup(args, kind)
    handler = handler_of("cosim", args)
    if handler is not None:
        pkg, hook = handler
        refuse_foreign_options(args, pkg.name, args.target, FmiError)
        return int(hook.run(args) or 0)
    if Path(args.target).suffix.lower() == ".toml" and Path(args.target).is_file():
        # No package reads it: the connection-file reader says what it lacks, with the line.
        return run_setup(args, "connections")
    text, names = _spellings()
    raise FmiError(f"SETUP {args.target!r} is not {SETUP_HELP}"
                   + (f", nor a name a model package answers to ({text})" if names else "")
                   + did_you_mean(args.target, names))


def register(subparsers) -> None:
    """Add the ``cosim`` subcommand."""
    p = subparsers.add_parser(
        "cosim",
        help="co-simulate FMUs and diagrams wired by a connection file (or a package's own "
        "spelling, e.g. a scenario)",
        description="SETUP is a connection file (TOML with [[participant]] and "
        "[[connection]] tables: FMUs from any tool, Co-Simulation or Model Exchange, and "
        "package diagrams), an SSP 1.0 system (.ssp, e.g. from toolkit export-ssp), an .fmu file "
        "(run alone), or a package's own spelling. A connection "
        "file runs in the fixed-step master and in an fmucontainer container, and the agreement "
        "of the two is printed; writes <out>/<name>_cosim.npz and .csv. Model packages may add "
        "spellings and options of their own (listed below).",
    )
    own = _spellings()[0]
    p.add_argument("target", metavar="SETUP",
                   help=SETUP_HELP + ", or a package's own spelling" + (f" ({own})" if own else ""))
    add_run_arguments(p, set_help="one of a package's spelling's settings, e.g. --set "
                      "enn_learning_rate=0.005; a connection file sets its values itself")
    add_option(p, "--fmi", "the FMUs' (connection file: the container's, default the "
               "lowest of its FMUs; a package's spelling: its default)")
    p.add_argument("--no-container", action="store_true",
                   help="connection file or FMU: run the master only, not fmucontainer")
    p.add_argument("--no-validate", action="store_true",
                   help="FMU alone: run it even if fmpy's validator rejects it")
    add_rerun_arguments(p)
    add_package_options(p, "cosim")
    p.set_defaults(func=run)


__all__ = ["register", "run", "difference_table", "agreement_table", "kind_of", "run_setup"]
