"""``toolkit report``: reproduce the paper's experiments and write the reproduction report.

Builds the plant first (``toolkit build-plant``: generated C, shared library, FMI 2.0 and 3.0
FMUs under ``build/plant/derived``), then runs every experiment (each scenario with the four
controllers, the ENN learning-rate sweep),
shows one line and a progress status per run, writes ``reports/paper-reproduction.md`` with its
figures, ``metrics.csv`` and ``metrics.json`` (replacing the folder atomically, only when
everything succeeded), one Rerun recording per scenario under ``build/rerun/report`` and prints the
Tier A and Tier B summary. Tier B (the paper's claims) never changes the exit status; a failing
Tier A check (implementation correctness) does.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from toolkit.errors import ReportError
from toolkit.paths import writable_dir
from toolkit.report import FAIL, Check, check_destination, tally_text

#: Default report folder, relative to the working directory (the repository root).
DEFAULT_OUT = Path("reports")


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


def _summary_lines(title: str, checks: list[Check]) -> list[str]:
    lines = [f"{title}: {tally_text(checks)}"]
    for check in checks:
        lines.append(f"  {check.id:<4} {check.status:<6} {check.claim}")
    return lines


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit report`` with parsed ``args``; 1 if a Tier A check failed."""
    from toolkit.models.wheeled_robot import reproduction

    scale = reproduction.QUICK_SCALE if args.quick else args.duration_scale

    def notify(text: str) -> None:
        print(f"toolkit report: {text}", file=sys.stderr, flush=True)

    # Before minutes of simulation, not after: the folder may be replaced, and its parent
    # takes the staging folder.
    writable_dir(check_destination(args.out).parent, ReportError)
    started = time.perf_counter()
    from toolkit.commands.build_plant import build_plant

    plant = build_plant()
    kinds = [a["kind"] for a in plant.manifest["artefacts"]]
    notify(f"plant {plant.plant.name} built in {plant.out_dir}: "
           f"{kinds.count('fmu')} FMUs, C sources and library (manifest.json)")
    rep = reproduction.reproduce(scale, progress=True, notify=notify)
    written = reproduction.write_report(args.out, rep, rerun=not args.no_rerun, notify=notify,
                                        mc_runs=args.mc_runs)
    elapsed = time.perf_counter() - started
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


def register(subparsers) -> None:
    """Add the ``report`` subcommand."""
    p = subparsers.add_parser(
        "report",
        help="reproduce the paper's experiments and write reports/paper-reproduction.md",
        description="Build the plant and its FMUs, run every experiment of the paper reproduction (all scenarios, four "
        "controllers, ENN learning-rate sweep), compute the metrics, evaluate the Tier A and "
        "Tier B checks and write the report folder with figures, metrics.csv and metrics.json. "
        "Exits 1 if a Tier A check fails on the full durations.",
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"report folder, replaced atomically (default: {DEFAULT_OUT})")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--duration-scale", type=_scale, default=1.0, metavar="F",
                        help="scale every run's duration by F in (0, 1] (default 1: the spec's "
                        "durations)")
    length.add_argument("--quick", action="store_true",
                        help="shortened runs for a smoke test (duration scale 0.2)")
    p.add_argument("--no-rerun", action="store_true",
                   help="do not write Rerun recordings or the viewer screenshot")
    p.add_argument("--mc-runs", type=_positive_int, default=None, metavar="N",
                   help="samples per controller of the robustness Monte Carlo of E3 and E4 "
                   "(default 1000; 20 with --quick)")
    p.set_defaults(func=run)
