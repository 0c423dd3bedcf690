"""Start-up time of the ``toolkit`` command, side by side with importing CasADi and numpy.

Each command runs in a fresh process, the commands alternating round by round so that the
numbers of one table come from the same moment of a (noisy, shared) machine; the table gives
the best and the median wall time of ``--repeats`` rounds, and the best CPU time (user +
system: what a busy shared machine inflates least). Python writes and reuses its bytecode
caches, as in a user's shell (``PYTHONDONTWRITEBYTECODE`` is dropped for the runs: without the
caches every run compiles the toolkit's modules again, some 0.4 s). ``import casadi, numpy`` is the
floor: every command that builds a model imports both. The warm ``simulate`` is the cart–pole
balance run of ``initial_tilt`` with its library already compiled (a first round compiles it,
untimed)::

    .venv/bin/python benchmarks/startup.py [--repeats 10]

Where the time goes: ``python -X importtime -c "from toolkit.cli import main; main(['list'])"``.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def toolkit_command() -> list[str]:
    """The installed ``toolkit`` script beside this interpreter (as a user runs it), else
    ``python -m toolkit.cli``."""
    script = Path(sys.executable).with_name("toolkit")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "toolkit.cli"]


def timed(argv: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, float]:
    """(wall, CPU) seconds of running ``argv`` to its exit; it must succeed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    res = subprocess.run(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({res.returncode}):\n{res.stderr}")
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10, help="rounds (best and median are kept)")
    args = ap.parse_args()
    toolkit = toolkit_command()
    with tempfile.TemporaryDirectory(prefix="toolkit-startup-") as tmp:
        tmp = Path(tmp)
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env.setdefault("TOOLKIT_BUILD_DIR", str(tmp / "build"))
        rows = {
            "toolkit --help": toolkit + ["--help"],
            "toolkit list": toolkit + ["list"],
            'python -c "import casadi, numpy"': [sys.executable, "-c", "import casadi, numpy"],
            "toolkit simulate balance initial_tilt (warm)":
                toolkit + ["simulate", "balance", "initial_tilt", "--out", str(tmp / "runs"),
                           "--no-progress"],
        }
        for argv in rows.values():   # compile the run's library, fill the caches
            timed(argv, tmp, env)
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in rows}
        for _ in range(args.repeats):
            for name, argv in rows.items():
                times[name].append(timed(argv, tmp, env))
    print(f"Start-up, {args.repeats} rounds, {sys.platform}, Python {sys.version.split()[0]}\n")
    print("| command | wall, best [s] | wall, median [s] | CPU, best [s] |")
    print("|---|---:|---:|---:|")
    for name, values in times.items():
        wall, cpu = zip(*values)
        print(f"| `{name}` | {min(wall):.3f} | {statistics.median(wall):.3f} | {min(cpu):.3f} |")


if __name__ == "__main__":
    main()
