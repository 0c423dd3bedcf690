"""The FMU export compiles the model code once per structure (issue 11, item 3).

FMI 2.0 and 3.0 of one structure share the compiled model code, and an FMU of the same structure
with other numbers (a servo loop with another gain) compiles none of it: only ``fmu_core.c``
(this FMU's values and tables) is compiled and linked with cached objects. One FMU, given
another diagram's numbers as parameter start values, reproduces that diagram's toolkit run.
The robot's cases (another placement of the obstacles) are in test_wr_fmu_export_cache.py.
"""

import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

import toolkit.codegen
from fmu_cases import servo_diagram
from toolkit.fmi.export import DERIVATIVE_OPT_FLAGS, build_fmu, validate_fmu
from toolkit.simulation import simulate

STEPS = 300


def _compiled_files(monkeypatch, allowed=("fmu_core.c",)):
    """Record the C files every compiler call compiles; a model or runtime-layer source that
    is not in ``allowed`` fails the call (the test fails instead of waiting for gcc)."""
    calls: list[list[str]] = []
    real_run = subprocess.run

    def watching(argv, *args, **kwargs):
        if "--version" in argv:
            return real_run(argv, *args, **kwargs)
        sources = [a.rsplit("/", 1)[-1] for a in argv if a.endswith(".c")]
        calls.append(sources)
        if any(s not in allowed for s in sources):
            raise AssertionError(f"the compiler was called for {sources}: {argv}")
        return real_run(argv, *args, **kwargs)

    monkeypatch.setattr(toolkit.codegen.subprocess, "run", watching)
    return calls


def test_another_gain_compiles_no_model_code(tmp_path, monkeypatch):
    """The servo loop with another gain is the same structure: its FMU is fmu_core.c (this FMU's
    values and tables) linked with the cached model objects."""
    first = build_fmu(servo_diagram(), 2, tmp_path / "first")
    other_diagram = servo_diagram(kp=9.0, name="servo_kp9")
    calls = _compiled_files(monkeypatch)
    other = build_fmu(other_diagram, 2, tmp_path / "other")
    assert other.description.model_identifier == "servo_kp9"
    start = assert_linked_from_cached_code(calls, first, other)
    # the values differ: the other gain is a parameter start value of the new FMU
    assert (float(start[first]["kp.k"]), float(start[other]["kp.k"])) == (4.0, 9.0)


def assert_linked_from_cached_code(calls, first, other) -> dict:
    """``other`` (an FMU of ``first``'s structure) compiled only fmu_core.c, validates and holds
    ``first``'s model code under its own file names; returns both FMUs' start values by name."""
    assert calls == [["fmu_core.c"]]   # the link: no model code, no FMI layer
    assert validate_fmu(other.path) == []
    ident = {b: b.description.model_identifier for b in (first, other)}
    for unit in ("functions", "derivatives"):
        # the same model code in both archives, under each FMU's own file names
        code = {b: zipfile.ZipFile(b.path).read(f"sources/{ident[b]}_{unit}.c") for b in ident}
        assert code[first] == code[other]
    return {b: {v.name: v.start for v in read_model_description(str(b.path)).modelVariables}
            for b in ident}


def test_fmi2_and_fmi3_of_one_structure_compile_the_model_code_once(tmp_path, monkeypatch):
    from fmu_cases import source

    # a compile cache of its own: another test may have compiled the FMI 3 layer already
    monkeypatch.setenv("TOOLKIT_BUILD_DIR", str(tmp_path / "build"))
    build_fmu(source("servo"), 2, tmp_path, model_identifier="servo_once")
    calls = _compiled_files(monkeypatch, allowed=("fmu_core.c", "fmi3_functions.c"))
    build_fmu(source("servo"), 3, tmp_path, model_identifier="servo_once")
    assert sorted(map(tuple, calls)) == [("fmi3_functions.c",), ("fmu_core.c",)]


def test_derivatives_are_compiled_at_their_own_level(tmp_path, monkeypatch):
    from fmu_cases import source

    seen = []
    real_run = subprocess.run

    def watching(argv, *args, **kwargs):
        if "-c" in argv:
            seen.append((argv[argv.index("-c") + 1].rsplit("/", 1)[-1],
                         [a for a in argv if a.startswith("-O")]))
        return real_run(argv, *args, **kwargs)

    monkeypatch.setattr(toolkit.codegen.subprocess, "run", watching)
    # a model identifier seen nowhere else: the model code is new to the cache
    system = source("pendulum")
    from dataclasses import replace
    build_fmu(replace(system, code_name="pendulum_levels"), 2, tmp_path)
    levels = dict(seen)
    assert levels["pendulum_levels_derivatives.c"] == list(DERIVATIVE_OPT_FLAGS)
    assert levels["pendulum_levels_functions.c"] == list(toolkit.codegen.DEFAULT_OPT_FLAGS)


def test_one_fmu_reproduces_another_diagrams_run(tmp_path):
    """The servo FMU (FMI 3.0, kp = 4) given kp = 9 as a start value gives the angle of the
    kp = 9 diagram's toolkit run, sample for sample, and not its own."""
    fmu = build_fmu(servo_diagram(), 3, tmp_path).path
    runs = {kp: servo_diagram(kp=kp).flatten() for kp in (4.0, 9.0)}
    dt = runs[9.0].sample_time
    got = simulate_fmu(str(fmu), stop_time=(STEPS - 1) * dt, output_interval=dt,
                       output=["angle"], start_values={"kp.k": 9.0})
    angle = {kp: simulate(flat, STEPS, progress=False, record={"angle": "angle"})["angle"]
             for kp, flat in runs.items()}
    assert got["angle"].shape == (STEPS,) and angle[9.0].shape[0] == STEPS
    assert np.max(np.abs(got["angle"] - angle[9.0].ravel())) <= 1e-12
    assert np.max(np.abs(angle[4.0] - angle[9.0])) > 1e-3   # and it is not kp = 4's run


@pytest.mark.parametrize("version", [2, 3])
def test_tunable_parameter_changed_between_steps(version, tmp_path):
    """FMI 2.0 and 3.0 let an importer set a tunable parameter between Co-Simulation steps
    (StepComplete / Step Mode): fmpy changes the gain after 5 samples and the FMU follows the
    toolkit's step with the new gain from then on."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    b = build_fmu(servo_diagram(), version, tmp_path)
    md = read_model_description(str(b.path))
    ref = {v.name: v for v in md.modelVariables}
    assert (ref["kp.k"].causality, ref["kp.k"].variability) == ("parameter", "tunable")
    flat = servo_diagram().flatten()
    kwargs = dict(unzipDirectory=extract(str(b.path), str(tmp_path / "x")),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="tuned")
    if version == 2:
        fmu = FMU2Slave(guid=md.guid, **kwargs)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        set_real, get_real = fmu.setReal, fmu.getReal
    else:
        fmu = FMU3Slave(guid=md.guid, **kwargs)
        fmu.instantiate()
        set_real, get_real = fmu.setFloat64, fmu.getFloat64
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    dt, p, x = flat.sample_time, np.array(flat.p0, dtype=float), np.array(flat.x0, dtype=float)
    angle = [ref["angle"].valueReference]
    worst = 0.0
    for k in range(12):
        if k == 5:
            set_real([ref["kp.k"].valueReference], [9.0])   # in StepComplete / Step Mode
            p[flat.params.component_names().index("kp.k")] = 9.0
        x_next, y, _ = flat.evaluate(k * dt, x, p=p)
        worst = max(worst, abs(get_real(angle)[0] - float(y[0])))
        fmu.doStep(k * dt, dt)
        x = x_next
    fmu.terminate()
    fmu.freeInstance()
    assert worst <= 1e-14
    assert abs(p[0] - flat.p0[0]) > 1   # the run did change the gain


def _with_xml(fmu, target, edit):
    """A copy of the FMU archive ``fmu`` at ``target`` with ``edit(xml)`` as its description."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                edited = edit(data.decode()).encode()
                assert edited != data, "the edit must change the description"
                data = edited
            dst.writestr(info, data)
    return target


def test_validation_parses_a_list_of_names_once(tmp_path, monkeypatch):
    """fmpy's grammar check of the names runs once per list of names; everything else (and
    a name fmpy has not seen) is checked on every call."""
    import fmpy.validation

    from fmu_cases import source

    fmu = build_fmu(source("servo"), 2, tmp_path, model_identifier="servo_names").path
    assert validate_fmu(fmu) == []
    real = fmpy.validation._validate_variable_names
    parsed = []
    monkeypatch.setattr(fmpy.validation, "_validate_variable_names",
                        lambda md: parsed.append(len(md.modelVariables)) or real(md))
    other_values = _with_xml(fmu, tmp_path / "values.fmu",
                             lambda xml: xml.replace('start="4.0"', 'start="5.0"', 1))
    assert validate_fmu(other_values) == [] and parsed == []   # names known: not parsed
    broken_structure = _with_xml(fmu, tmp_path / "structure.fmu",
                                 lambda xml: xml.replace("<ModelStructure>", "<ModelStructur>"))
    assert validate_fmu(broken_structure) != []                # the schema is still checked
    bad_name = _with_xml(fmu, tmp_path / "name.fmu",
                         lambda xml: xml.replace('name="kp.k"', 'name="kp..k"'))
    problems = validate_fmu(bad_name)
    assert parsed == [len(read_model_description(str(bad_name)).modelVariables)]
    assert len(problems) == 1 and '"kp..k"' in problems[0] and "not a legal variable name" \
        in problems[0]
