"""Fuzz the FMU runtime: random call sequences against sanitized builds of exported FMUs.

The README's mass-spring-damper is exported with :func:`toolkit.fmi.export.export_fmu` (FMI 2.0
and 3.0), each FMU is unzipped and ``tests/fmu_fuzz.c`` is compiled against the sources in its
``sources/`` folder with AddressSanitizer and UndefinedBehaviorSanitizer (the binary inside the
FMU is not sanitized). Each harness runs seeded random call sequences on Model Exchange and
Co-Simulation instances (``fuzz``), the probe of a freed instance (``stale``) and, linked with a
failing RK4 Function, the probe of a failed step (``failstep``); built with ThreadSanitizer, four
threads creating and freeing instances at once (``threads``). Prints a table: sequences,
calls, statuses seen, crashes, sanitizer reports, violations of the standard's rules.

    python benchmarks/fmu_fuzz.py [--sequences 10000] [--seed 1]

``tests/test_fmu_fuzz.py`` runs the same harnesses on 300 sequences per FMU.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HARNESS = ROOT / "tests" / "fmu_fuzz.c"
SANITIZE = ("-fsanitize=address,undefined,float-cast-overflow", "-fno-omit-frame-pointer",
            "-fno-sanitize-recover=undefined", "-g", "-O1")
#: ASan finds every leak too; UBSan aborts on the first report (-fno-sanitize-recover).
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=86",
           "UBSAN_OPTIONS": "print_stacktrace=1:exitcode=87", "TSAN_OPTIONS": "exitcode=88"}
SANITIZER_REPORT = re.compile(r"ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:|"
                              r"WARNING: ThreadSanitizer")


def msd():
    """The README's mass-spring-damper."""
    from toolkit import Model

    m = Model("MassSpringDamper")
    k = m.parameter("k", 4.0, unit="N/m", min=0.0, description="spring stiffness")
    c = m.parameter("c", 0.8, unit="N.s/m", min=0.0, description="viscous damping")
    mass = m.parameter("m", 1.0, unit="kg", min=1e-6, description="mass")
    x = m.state("x", start=0.0, unit="m", description="position")
    v = m.state("v", start=0.0, unit="m/s", description="velocity")
    force = m.input("F", unit="N", description="applied force")
    m.der(x, v)
    m.der(v, (force - k * x - c * v) / mass)
    m.output("position", x, unit="m", description="position of the mass")
    m.output("spring_force", k * x, unit="N", description="force of the spring")
    return m.finalize()


@dataclass
class Harness:
    """A sanitized harness binary for one FMI version; ``wrapped`` has a failing RK4,
    ``threaded`` is built with ThreadSanitizer."""

    version: int
    binary: Path
    wrapped: Path
    threaded: Path


def build_harnesses(work: Path, version: int) -> Harness:
    """Export the mass-spring-damper for FMI ``version``, unzip it into ``work`` and compile
    the harness against its ``sources/`` with the sanitizers."""
    from toolkit.fmi.export import export_fmu

    fmu = export_fmu(msd(), version, work)
    folder = work / f"fmi{version}"
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    sources = folder / "sources"
    c_files = sorted(str(p) for p in sources.glob("*.c"))
    ident = "MassSpringDamper"
    sources_args = ["-I", str(sources), str(HARNESS), *c_files, "-lm", "-pthread"]
    base = ["gcc", f"-DFMI_VERSION={version}", *SANITIZE, *sources_args]
    binary, wrapped = folder / "fuzz", folder / "fuzz_failstep"
    threaded = folder / "fuzz_threads"
    subprocess.run(base + ["-o", str(binary)], check=True)
    rk4 = f"{ident}_fmu_rk4"
    subprocess.run(base + [f"-Wl,--wrap={rk4}", f"-DRK4_REAL=__real_{rk4}",
                           f"-DRK4_WRAP=__wrap_{rk4}", "-o", str(wrapped)], check=True)
    subprocess.run(["gcc", f"-DFMI_VERSION={version}", "-fsanitize=thread", "-g", "-O1",
                    *sources_args, "-o", str(threaded)], check=True)
    return Harness(version, binary, wrapped, threaded)


@dataclass
class Run:
    """The outcome of one harness command."""

    returncode: int
    stdout: str
    stderr: str

    @property
    def sanitizer_reports(self) -> int:
        return len(SANITIZER_REPORT.findall(self.stderr))

    @property
    def crashed(self) -> bool:
        return self.returncode < 0 or self.returncode in (86, 87, 88)

    def counts(self) -> dict[str, int]:
        """``sequences calls ok error violations steps`` of a fuzz run."""
        found = re.search(r"sequences (\d+) calls (\d+) ok (\d+) error (\d+) violations (\d+) "
                          r"steps (\d+)", self.stdout)
        if not found:
            return {}
        return dict(zip(("sequences", "calls", "ok", "error", "violations", "steps"),
                        map(int, found.groups())))


def run(binary: Path, *args: str, timeout: float = 600) -> Run:
    """Run the harness with the sanitizers' options."""
    import os

    done = subprocess.run([str(binary), *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **SAN_ENV})
    return Run(done.returncode, done.stdout, done.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--work", type=Path, default=None,
                        help="folder for the FMUs and harnesses (default: build/fmu_fuzz)")
    args = parser.parse_args(argv)
    if args.work is None:
        from toolkit.paths import build_dir

        args.work = build_dir() / "fmu_fuzz"
    args.work.mkdir(parents=True, exist_ok=True)
    rows, bad = [], False
    for version in (2, 3):
        harness = build_harnesses(args.work, version)
        fuzz = run(harness.binary, "fuzz", str(args.seed), str(args.sequences))
        probes = [run(harness.binary, "stale", kind) for kind in ("ME", "CS")]
        probes.append(run(harness.wrapped, "failstep"))
        probes.append(run(harness.threaded, "threads"))
        counts = fuzz.counts()
        runs = [fuzz, *probes]
        crashes = sum(r.crashed for r in runs)
        reports = sum(r.sanitizer_reports for r in runs)
        failed_probes = sum(r.returncode != 0 for r in probes)
        bad |= bool(crashes or reports or failed_probes or fuzz.returncode)
        rows.append((f"FMI {version}.0 (ME+CS)", counts.get("sequences", 0),
                     counts.get("calls", 0), counts.get("ok", 0), counts.get("error", 0),
                     counts.get("steps", 0), crashes, reports, counts.get("violations", -1),
                     failed_probes))
        if fuzz.returncode or reports:
            print(fuzz.stderr[-4000:], file=sys.stderr)
    head = ("FMU", "sequences", "calls", "OK", "Error", "doSteps OK", "crashes",
            "sanitizer reports", "violations", "failed probes")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(f"{v:,}" if isinstance(v, int) else v for v in row) + " |")
    print("\nStatuses seen: OK and Error only (any other status counts as a violation). "
          "Probes: calls on a freed ME / CS instance, an RK4 evaluation failing inside doStep, "
          "4 threads creating and freeing instances at once (ThreadSanitizer).")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
