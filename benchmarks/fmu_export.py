"""Cold, warm and second-placement cost of ``toolkit export-fmu fig1`` (FMI 2.0 + 3.0).

Two pipelines side by side, each in fresh processes against its own empty build folder:

* **new**: ``toolkit export-fmu fig1`` as shipped. The model code is generated under the
  structure's code name in two units (model code at -O1, forward and reverse AD at -O0), each
  compiled once into an object cached by content; every FMU compiles only ``fmu_core.c`` and
  links it with the cached objects and the FMI version's cached layer.
* **old**: the export before issue 11 item 3, rebuilt here from the same pieces: one
  translation unit named after the FMU's identifier holding every Function, compiled with the
  runtime into one shared library at -O1 per FMI version (cache key: all of it), so FMI 2.0
  and 3.0 compile the model code twice and another placement compiles it again; and fmpy's
  validator as it is, which parses every variable name of every FMU with its Earley parser
  (the new export runs that grammar check once per list of names).

Each pipeline is timed three times, one process each: cold (empty cache), warm (the same export
again) and E4 with its first obstacle moved by 2 cm (a scenario file of another name: another
model identifier, the same structure). Times include starting Python, building the diagram,
generating C, compiling, zipping and fmpy's validation::

    .venv/bin/python benchmarks/fmu_export.py
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
E4 = ROOT / "models" / "wheeled_robot" / "scenarios" / "E4.toml"


def moved_scenario(folder: Path) -> Path:
    """E4 with its first obstacle 2 cm further in x, as ``E4_moved.toml`` in ``folder``."""
    text = E4.read_text()
    text = re.sub(r'^name = "E4"', 'name = "E4_moved"', text, count=1, flags=re.MULTILINE)
    text, n = re.subn(r"(\[\[obstacle\]\]\s*\nx = )0\.6\b", r"\g<1>0.62", text, count=1)
    if n != 1:
        raise SystemExit(f"{E4}: the first obstacle is no longer at x = 0.6; update "
                         "benchmarks/fmu_export.py")
    path = folder / "E4_moved.toml"
    path.write_text(text)
    return path


def old_export(scenario: str, out: Path) -> None:
    """The export before issue 11 item 3, for FMI 2.0 and 3.0 (see the module docstring)."""
    from fmpy.validation import validate_fmu as fmpy_validate_fmu

    from toolkit.codegen import compile_shared, generate_c
    from toolkit.fmi import export as ex
    from toolkit.fmi.c_header import render_build_description, render_model_header
    from toolkit.fmi.description import as_system, describe, render_fmi2_xml, render_fmi3_xml
    from toolkit.fmu_runtime import runtime_dir
    from toolkit.models.wheeled_robot.control.fig1 import build_diagram
    from toolkit.paths import atomic_write, build_dir

    system = as_system(build_diagram(scenario))
    for version in (2, 3):
        md = describe(system, fixed_step=1e-3, stop_time=10.0, tolerance=1e-6)
        ident = md.model_identifier
        sources = build_dir() / "old" / f"{ident}_fmi{version}" / "sources"
        sources.mkdir(parents=True, exist_ok=True)
        functions = ex.fmu_functions(system, ident)
        code = generate_c(list(functions.values()), f"{ident}_functions", sources)
        slots = {slot: fn.name() for slot, fn in functions.items()} | {
            "header": code.h_file.name}
        work = {key: max(getattr(fn, key)() for fn in functions.values())
                for key in ("sz_arg", "sz_res", "sz_iw", "sz_w")}
        (sources / "fmu_model.h").write_text(render_model_header(md, slots, work))
        for name in ex.CORE_FILES + (ex.RUNTIME_SOURCES[version],):
            (sources / name).write_bytes((runtime_dir() / name).read_bytes())
        for name in ex.FMI_HEADERS[version]:
            (sources / name).write_bytes((ex.fmi_headers_dir() / name).read_bytes())
        c_files = [ex.RUNTIME_SOURCES[version], "fmu_core.c", code.c_file.name]
        if version == 3:
            (sources / "buildDescription.xml").write_text(render_build_description(md, c_files))
        library = compile_shared([sources / f for f in c_files], ident, include_dirs=[sources],
                                 extra_flags=ex.VISIBILITY_FLAGS)
        xml = render_fmi2_xml(md, c_files) if version == 2 else render_fmi3_xml(md)
        entries = {"modelDescription.xml": xml.encode(),
                   f"binaries/{ex._platform(version)}/{ident}.so": library.path.read_bytes()}
        entries |= {f"sources/{p.name}": p.read_bytes() for p in sorted(sources.iterdir())}
        target = out / f"{ident}_fmi{version}.fmu"
        atomic_write(target, ex._zip_bytes(entries))
        problems = fmpy_validate_fmu(str(target))   # fmpy's own: every name parsed, each time
        if problems:
            raise SystemExit(f"{target}: {problems}")


def timed(argv: list[str], build: Path) -> float:
    """Wall time [s] of one process ``argv`` using the build folder ``build``."""
    env = dict(os.environ, TOOLKIT_BUILD_DIR=str(build))
    started = time.perf_counter()
    res = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed:\n{res.stdout}\n{res.stderr}")
    return seconds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old-worker", nargs=2, metavar=("SCENARIO", "OUT"),
                        help=argparse.SUPPRESS)   # one old-pipeline export, in this process
    args = parser.parse_args(argv)
    if args.old_worker:
        old_export(args.old_worker[0], Path(args.old_worker[1]))
        return 0
    rows = {}
    with tempfile.TemporaryDirectory(prefix="fmu_export_bench_") as tmp:
        tmp = Path(tmp)
        moved = moved_scenario(tmp)
        commands = {
            "old": lambda scenario, out: [sys.executable, __file__, "--old-worker", scenario,
                                          str(out)],
            "new": lambda scenario, out: [sys.executable, "-m", "toolkit.cli", "export-fmu",
                                          "fig1", "--scenario", scenario, "--out", str(out)],
        }
        # Interleaved (old, new, old, new, ...) so that both see the same load of the machine.
        for case, scenario in (("cold", "E4"), ("warm", "E4"), ("moved", str(moved))):
            for pipeline, command in commands.items():
                print(f"{pipeline}: {case} export ...", file=sys.stderr, flush=True)
                rows.setdefault(pipeline, {})[case] = timed(
                    command(scenario, tmp / pipeline / case), tmp / pipeline / "build")
    labels = {"cold": "cold (empty cache), FMI 2.0 + 3.0",
              "warm": "warm (the same export again)",
              "moved": "another placement (obstacle moved 2 cm), after the cold one"}
    print("toolkit export-fmu fig1 (E4, ENN+fuzzy), both FMI versions, one process per export")
    print()
    print("| export | old pipeline [s] | new pipeline [s] | old / new |")
    print("|---|---:|---:|---:|")
    for case, label in labels.items():
        old, new = rows["old"][case], rows["new"][case]
        print(f"| {label} | {old:.1f} | {new:.1f} | {old / new:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
