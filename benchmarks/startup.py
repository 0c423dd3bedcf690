"""Start-up time of the ``toolkit`` command, side by side with importing CasADi and numpy.

Each command runs in a fresh process, the commands alternating round by round so that the
numbers of one table come from the same moment of a (noisy, shared) machine; the table gives
the best and the median wall time of ``--repeats`` rounds. ``import casadi, numpy`` is the
floor: every command that builds a model imports both. The warm ``simulate`` is the cart–pole
balance run of ``initial_tilt`` with its library already compiled (a first round compiles it,
untimed)::

    .venv/bin/python benchmarks/startup.py [--repeats 10]

Where the time goes: ``python -X importtime -c "from toolkit.cli import main; main(['list'])"``.
"""

from __future__ import annotations

import argparse
import os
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


def wall_time(argv: list[str], cwd: Path, env: dict[str, str]) -> float:
    """Seconds from starting ``argv`` to its exit; it must succeed."""
    start = time.perf_counter()
    res = subprocess.run(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - start
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({res.returncode}):\n{res.stderr}")
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10, help="rounds (best and median are kept)")
    args = ap.parse_args()
    toolkit = toolkit_command()
    with tempfile.TemporaryDirectory(prefix="toolkit-startup-") as tmp:
        tmp = Path(tmp)
        env = dict(os.environ)
        env.setdefault("TOOLKIT_BUILD_DIR", str(tmp / "build"))
        rows = {
            "toolkit --help": toolkit + ["--help"],
            "toolkit list": toolkit + ["list"],
            'python -c "import casadi, numpy"': [sys.executable, "-c", "import casadi, numpy"],
            "toolkit simulate balance initial_tilt (warm)":
                toolkit + ["simulate", "balance", "initial_tilt", "--out", str(tmp / "runs"),
                           "--no-progress"],
        }
        for argv in rows.values():   # compile the run's library, fill the OS's file cache
            wall_time(argv, tmp, env)
        times: dict[str, list[float]] = {name: [] for name in rows}
        for _ in range(args.repeats):
            for name, argv in rows.items():
                times[name].append(wall_time(argv, tmp, env))
    print(f"Start-up, {args.repeats} rounds, {sys.platform}, Python {sys.version.split()[0]}\n")
    print("| command | best [s] | median [s] |")
    print("|---|---:|---:|")
    for name, values in times.items():
        print(f"| `{name}` | {min(values):.3f} | {statistics.median(values):.3f} |")


if __name__ == "__main__":
    main()
