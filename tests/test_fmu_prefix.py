"""Several of our source FMUs in one program: with ``FMI2_FUNCTION_PREFIX`` /
``FMI3_FUNCTION_PREFIX`` defined, every external symbol of an FMU's ``sources/`` (the FMI API,
the runtime's core, the generated casadi code) carries the prefix, so two FMUs, even two of one
structure (the same casadi Function names), link into one executable; the binaries keep the
standard names (tests/test_fmi_export.py)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from fmu_cases import forced_pendulum, pendulum_model
from toolkit.codegen import find_compiler
from toolkit.fmi.export import build_fmu, fmi_headers_dir, unpack_fmu

STEP, STEPS = 0.01, 50

def _long_pendulum():
    return pendulum_model().with_parameters({"L": 2.5})


#: (model identifier, FMI version, system); the first two share one structure (the same
#: generated casadi code) with other parameter values.
CASES = (("PendulumA", 3, pendulum_model), ("PendulumB", 3, _long_pendulum),
         ("Forced", 2, forced_pendulum))


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    return {ident: build_fmu(make(), version, out, model_identifier=ident)
            for ident, version, make in CASES}


def _compile_sources(build, folder: Path, prefix: bool) -> list[Path]:
    """Compile the FMU's sources/ (as listed for a rebuild) into objects in ``folder``."""
    ident, version = build.description.model_identifier, build.fmi_version
    sources = unpack_fmu(build.path, folder / ident) / "sources"
    define = [f"-DFMI{version}_FUNCTION_PREFIX={ident}_"] if prefix else []
    objects = []
    for c_file in sorted(sources.glob("*.c")):
        obj = folder / f"{ident}_{c_file.stem}.o"
        subprocess.run([*find_compiler(), "-std=c99", "-O1", "-c", *define, f"-I{sources}",
                        str(c_file), "-o", str(obj)], check=True, capture_output=True)
        objects.append(obj)
    return objects


def _globals(objects: list[Path]) -> list[str]:
    res = subprocess.run(["nm", "-g", "--defined-only", *map(str, objects)], check=True,
                         capture_output=True, text=True)
    return [line.split()[-1] for line in res.stdout.splitlines()
            if line.strip() and not line.endswith(":")]


def test_every_global_symbol_of_prefixed_sources_carries_the_prefix(fmus, tmp_path):
    seen: dict[str, str] = {}
    for ident, build in fmus.items():
        names = _globals(_compile_sources(build, tmp_path, prefix=True))
        assert len(names) > 100   # the FMI API, the core and the casadi code
        assert [n for n in names if not n.startswith(f"{ident}_")] == []
        clash = sorted(set(names) & set(seen))
        assert clash == [], f"{ident} and {seen[clash[0]]} both define {clash[0]}"
        seen.update(dict.fromkeys(names, ident))


def test_without_the_prefix_the_sources_define_the_standard_names(fmus, tmp_path):
    """What a tool rebuilding the binary from sources/ gets (e.g. fmpy's CMake build)."""
    names = set(_globals(_compile_sources(fmus["PendulumA"], tmp_path, prefix=False)))
    assert {"fmi3DoStep", "fmi3InstantiateCoSimulation", "fmu_do_step",
            "Pendulum_fmu_rk4"} <= names
    assert not any(n.startswith("PendulumA_") for n in names)


_FMI3_PART = """
extern fmi3InstantiateCoSimulationTYPE {p}fmi3InstantiateCoSimulation;
extern fmi3EnterInitializationModeTYPE {p}fmi3EnterInitializationMode;
extern fmi3ExitInitializationModeTYPE {p}fmi3ExitInitializationMode;
extern fmi3SetFloat64TYPE {p}fmi3SetFloat64;
extern fmi3GetFloat64TYPE {p}fmi3GetFloat64;
extern fmi3DoStepTYPE {p}fmi3DoStep;
extern fmi3FreeInstanceTYPE {p}fmi3FreeInstance;
static fmi3Instance {p}start(void) {{
    fmi3Instance s = {p}fmi3InstantiateCoSimulation("{p}", "{token}", NULL, fmi3False,
        fmi3False, fmi3False, fmi3False, NULL, 0, NULL, NULL, NULL);
    if (!s || {p}fmi3EnterInitializationMode(s, fmi3False, 0.0, 0.0, fmi3False, 0.0)
        || {p}fmi3ExitInitializationMode(s)) exit(2);
    return s;
}}
static void {p}step(fmi3Instance s, double t, double *out) {{
    fmi3Boolean event, terminate, early; fmi3Float64 last;
    const fmi3ValueReference vr[] = {{{vrs}}};
    if ({p}fmi3DoStep(s, t, {h!r}, fmi3True, &event, &terminate, &early, &last)
        || {p}fmi3GetFloat64(s, vr, {n}, out, {n})) exit(3);
}}
"""

_FMI2_PART = """
extern fmi2InstantiateTYPE {p}fmi2Instantiate;
extern fmi2SetupExperimentTYPE {p}fmi2SetupExperiment;
extern fmi2EnterInitializationModeTYPE {p}fmi2EnterInitializationMode;
extern fmi2ExitInitializationModeTYPE {p}fmi2ExitInitializationMode;
extern fmi2GetRealTYPE {p}fmi2GetReal;
extern fmi2DoStepTYPE {p}fmi2DoStep;
extern fmi2FreeInstanceTYPE {p}fmi2FreeInstance;
static void {p}log(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {{ (void)e; (void)n; (void)s; (void)c; (void)m; }}
static const fmi2CallbackFunctions {p}callbacks = {{{p}log, calloc, free, NULL, NULL}};
static fmi2Component {p}start(void) {{
    fmi2Component s = {p}fmi2Instantiate("{p}", fmi2CoSimulation, "{token}", NULL,
                                          &{p}callbacks, fmi2False, fmi2False);
    if (!s || {p}fmi2SetupExperiment(s, fmi2False, 0.0, 0.0, fmi2False, 0.0)
        || {p}fmi2EnterInitializationMode(s) || {p}fmi2ExitInitializationMode(s)) exit(2);
    return s;
}}
static void {p}step(fmi2Component s, double t, double *out) {{
    const fmi2ValueReference vr[] = {{{vrs}}};
    if ({p}fmi2DoStep(s, t, {h!r}, fmi2True) || {p}fmi2GetReal(s, vr, {n}, out)) exit(3);
}}
"""

RECORDED = ("theta", "omega", "theta_deg")


def _main_c(fmus) -> str:
    parts = ["#include <stdio.h>", "#include <stdlib.h>", '#include "fmi2FunctionTypes.h"',
             '#include "fmi3FunctionTypes.h"']
    body = []
    for ident, build in fmus.items():
        md, p = build.description, f"{ident}_"
        vrs = ", ".join(str(next(v.value_reference for v in md.variables if v.name == name))
                        for name in RECORDED)
        template = _FMI3_PART if build.fmi_version == 3 else _FMI2_PART
        parts.append(template.format(p=p, token=md.instantiation_token, vrs=vrs,
                                     n=len(RECORDED), h=STEP))
        body.append(f"    void *{p}s = {p}start();")
    parts.append("int main(void) {\n    double out[%d]; int k;" % len(RECORDED))
    parts += body
    parts.append(f"    for (k = 0; k < {STEPS}; k++) {{")
    for ident in fmus:
        parts.append(f'        {ident}_step({ident}_s, k * {STEP!r}, out); printf("{ident}'
                     + ' %.17g %.17g %.17g\\n", out[0], out[1], out[2]);')
    parts.append("    }")
    for ident, build in fmus.items():
        parts.append(f"    {ident}_fmi{build.fmi_version}FreeInstance({ident}_s);")
    parts.append("    return 0;\n}\n")
    return "\n".join(parts)


def test_two_structures_and_two_fmi_versions_step_in_one_executable(fmus, tmp_path):
    objects = [obj for build in fmus.values()
               for obj in _compile_sources(build, tmp_path, prefix=True)]
    main = tmp_path / "main.c"
    main.write_text(_main_c(fmus))
    exe = tmp_path / "three_fmus"
    subprocess.run([*find_compiler(), "-std=c99", "-O1", f"-I{fmi_headers_dir()}", str(main),
                    *map(str, objects), "-lm", "-lpthread", "-o", str(exe)], check=True,
                   capture_output=True)
    lines = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    together: dict[str, list[list[float]]] = {ident: [] for ident in fmus}
    for line in lines.splitlines():
        ident, *values = line.split()
        together[ident].append([float(v) for v in values])
    for ident, build in fmus.items():
        alone = simulate_fmu(str(build.path), fmi_type="CoSimulation", stop_time=STEP * STEPS,
                             output_interval=STEP, output=list(RECORDED))
        expected = np.array([[row[name] for name in RECORDED] for row in alone[1:]])
        got = np.array(together[ident])
        assert got.shape == expected.shape == (STEPS, len(RECORDED))
        # measured: 1.2e-14 at most (theta_deg ~ 30): the program is compiled with other
        # flags than the FMU's binary, so the last bit may differ
        assert np.max(np.abs(got - expected)) <= 1e-13, ident
    # one structure, two FMUs: each ran with its own values
    assert np.max(np.abs(np.subtract(together["PendulumA"], together["PendulumB"]))) > 0.1
