"""Run every benchmark once and write their printed tables to ``reports/benchmarks.md``.

Each benchmark measures its alternatives side by side in one run and prints ratios, so the
numbers of one table come from the same moment of the (noisy, shared) machine. This script only
collects them::

    .venv/bin/python benchmarks/run_all.py            # all of them, ~5 minutes
    .venv/bin/python benchmarks/run_all.py --only simulate_speed
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: (script, arguments, what it shows)
BENCHMARKS = (
    ("simulate_speed.py",
     ["--diagram", "toolkit.models.wheeled_robot.control.fig1:build_diagram", "--arg", "E4",
      "--numpy", "numpy_closed_loop:numpy_hook", "--steps", "8000", "--repeats", "7"],
     "E4 with ENN+fuzzy, 8 s at 1 ms (8000 samples): `toolkit.simulate` against a plain C loop "
     "over the same generated step (the limit; and the same loop keeping every sample, as a "
     "result array must), stepping from Python, and a straightforward numpy implementation; "
     "compile time cold and cached. Best of 7 alternating runs."),
    ("enn_scaling.py", ["--repeats", "5"],
     "The Elman compensators' size against generated code and speed: E4 with ENN+fuzzy at "
     "n = 8, 32, 128, 400 hidden neurons per network, cold build (own process, empty cache), "
     "C size, the closed loop's µs per sample, and numpy (BLAS) evaluating both networks' "
     "forward pass and learning step as the floor of the dense linear algebra; the inlined SX "
     "shape beside the called MX one up to 32 neurons. Targets: at 400 a build <= 10 s and "
     "C <= 2 MB; from 128 on the closed loop <= 2x the numpy floor."),
    ("codegen_flags.py", [],
     "Compiler optimisation flags for generated model code: compile time against evaluation "
     "time of the plant's ODE; the reason for the default `-O1`."),
    ("fmu_speed.py", [],
     "The Co-Simulation FMU's doStep called through ctypes against the plain C loop of the same "
     "RK4 step, and `fmpy.simulate_fmu` of our FMU against CasADi's own exported FMU."),
    ("fmu_export.py", [],
     "`toolkit export-fmu fig1` (both FMI versions) cold, warm and for another placement of "
     "the obstacles: model code compiled once per structure against the old per-FMU build."),
    ("obstacle_scaling.py", [],
     "E4 with ENN+fuzzy and 1, 10, 100, 1,000 obstacles beside the route: cold build time "
     "(plan + wire, flatten, generate C + compile) and µs per sample; the build must not grow "
     "faster than the number of obstacles. At 100 obstacles also the field unrolled, as before."),
    ("acausal_scaling.py", [],
     "The acausal pipeline against the size of the system: a chain of N masses and springs and "
     "an RC ladder of N sections, N = 10 to 10,000, each size in its own process: seconds of "
     "every step (flatten, aliases, matching, index reduction, state selection, BLT and solving, "
     "the Model, finalize, C generation, a cold compile), C size and peak memory; and the "
     "N = 1,000 chain's compiled run against the same ODE written by hand with the Model API."),
    ("startup.py", [],
     "Start-up of the command line: `toolkit --help`, `toolkit list` and a warm `simulate` "
     "against `python -c 'import casadi, numpy'`, side by side."),
    ("diagram_scaling.py", [],
     "Wiring a block diagram of N = 10, 100, 1,000 copies of a PI + first-order plant loop "
     "(9 library blocks, 11 connections each): building, `check()`, the connection table, the "
     "SVG and `flatten()`, each per copy; a per-copy ratio near 1 between sizes is linear "
     "growth, one near the size ratio quadratic."),
    ("gradient_cost.py", ["--repeats", "3"],
     "Cost of the gradient of a run metric in runs: forward vs adjoint vs central finite "
     "differences, 1, 10 and 100 parameters (`toolkit.sensitivity`)."),
    ("stiff_solvers.py", ["--repeats", "3"],
     "The stiff solver (`toolkit.solvers`, RODAS4 in C with CasADi's exact Jacobian) against "
     "scipy's `solve_ivp` (Radau, BDF, LSODA) and CasADi's `cvodes` at the same accuracy "
     "(error 1e-6 against Radau at rtol 1e-12, each solver at the loosest tolerance reaching "
     "it): Van der Pol with mu = 1,000 over 3,000 s and Robertson's kinetics over 1e5 s. "
     "Goals: >= 10x faster than scipy, no slower than cvodes."),
    ("fit.py", ["--repeats", "3"],
     "`toolkit fit` (Levenberg-Marquardt, exact Jacobian by one tangent pass per iteration) "
     "against `scipy.optimize.least_squares` with 2-point finite differences and with the exact "
     "Jacobian, on the drivetrain's test-bench step response: runs and wall time to the same "
     "cost, 3 and 7 parameters and 7 with 4 start values. Goal: >= 10x fewer runs than finite differences."),
    ("fit_coverage.py", ["--seeds", "200"],
     "Coverage of `toolkit fit`'s 95 % intervals over 200 noise seeds of the drivetrain "
     "example: the true parameters inside in 95 +- 3 % of the fits."),
    ("rerun_logging.py", ["--result", "build/benchmarks/E4_enn_fpd.npz"],
     "Bulk logging of a finished E4 run with ENN+fuzzy, all signals (`send_columns`), against "
     "per-sample `log`."),
    ("fmu_fuzz.py", [],
     "10,000 random call sequences (legal and illegal calls and arguments, seeded) per FMI "
     "version on Model Exchange and Co-Simulation instances of the README's mass-spring-damper, "
     "the runtime compiled from the FMU's sources with AddressSanitizer and "
     "UndefinedBehaviorSanitizer: statuses seen, crashes, sanitizer reports, violations of the "
     "standard's state machine, and the fixed probes (freed instance, failing doStep)."),
    ("sweep_speed.py", ["--diagram", "cart_pole:balance", "--experiment", "initial_tilt",
                        "--runs", "200", "--shell-runs", "3"],
     "200 cart–pole runs (7 parameters ±20 %) as one process per run, `simulate` per run, "
     "`toolkit sweep` batched in one process and on a LocalCluster of 2 workers."),
    ("sweep_speed.py", ["--diagram", "wheeled_robot:fig1", "--experiment", "E4", "--runs", "1000",
                        "--shell-runs", "3", "--key", "plant.m", "--key", "plant.I",
                        "--key", "plant.r"],
     "1,000 E4 runs with ENN+fuzzy (8 s at 1 ms; mass, inertia and wheel radius ±20 %) the same "
     "four ways: the issue's targets are (d) ≤ 1.25 × the ideal and (d) ≥ 1.8 × faster than (c)."),
)


def run(script: str, args: list[str]) -> tuple[str, float, int]:
    """Run one benchmark script; return its output, wall time and exit code."""
    start = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, str(HERE / script), *args], cwd=ROOT, env=env,
                         capture_output=True, text=True)
    out = res.stdout.strip()
    if res.returncode != 0:
        out += "\n" + res.stderr.strip()
    return out, time.perf_counter() - start, res.returncode


def _heading(script: str, extra: list[str]) -> str:
    """A section's heading: the script, and its arguments where one script runs twice."""
    twice = sum(b[0] == script for b in BENCHMARKS) > 1
    return f"{script} {' '.join(extra)}" if twice else script


def _sections(text: str) -> dict[str, str]:
    """``{script: its section}`` of an earlier benchmarks.md (``## `script.py` `` headings)."""
    found: dict[str, str] = {}
    parts = re.split(r"^## `([^`]+)`$", text, flags=re.M)
    for script, body in zip(parts[1::2], parts[2::2]):
        found[script] = f"## `{script}`" + body.rstrip("\n") + "\n"
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", help="run only this benchmark (repeatable); "
                        "the other sections of an existing --out file are kept as they are")
    parser.add_argument("--out", default=str(ROOT / "reports" / "benchmarks.md"))
    args = parser.parse_args(argv)
    chosen = [b for b in BENCHMARKS if not args.only or b[0].removesuffix(".py") in args.only]
    out_path = Path(args.out)
    earlier = _sections(out_path.read_text()) if args.only and out_path.is_file() else {}
    lines = [
        "# Benchmarks",
        "",
        "Written by `benchmarks/run_all.py`. Every table compares its alternatives in one run "
        "of one script, so the ratios are meaningful even on a noisy machine; the absolute "
        "times are not.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, {platform.platform()}. Each section says when it ran.",
        "",
    ]
    failed = 0
    # the Rerun benchmark logs a real finished run: make it first
    subprocess.run([sys.executable, "-m", "toolkit.cli", "simulate", "E4", "--controller",
                    "enn-fpd", "--out", str(ROOT / "build" / "benchmarks"), "--no-progress"],
                   cwd=ROOT, check=True, capture_output=True)
    for script, extra, what in BENCHMARKS:
        if (script, extra, what) not in chosen:
            section = earlier.get(_heading(script, extra)) or earlier.get(script)
            if section:
                lines += [section]
            continue
        print(f"running {script} ...", file=sys.stderr, flush=True)
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        out, seconds, code = run(script, extra)
        failed += code != 0
        lines += [f"## `{_heading(script, extra)}`", "", what, "", f"`python benchmarks/{script} {' '.join(extra)}`"
                  f" (run on {when}, {seconds:.0f} s{', FAILED' if code else ''}):", "", "```",
                  out, "```", ""]
    out_path.write_text("\n".join(lines))
    print(f"wrote {args.out}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
