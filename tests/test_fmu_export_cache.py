"""The FMU export compiles the model code once per structure (issue 11, item 3).

FMI 2.0 and 3.0 of one structure share the compiled model code, and an FMU of another placement
of the obstacles compiles none of it: only ``fmu_core.c`` (this FMU's values and tables) is
compiled and linked with cached objects. One FMU, given another experiment's numbers as
parameter and start values, reproduces that experiment's toolkit run.
"""

import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

import toolkit.codegen
from test_wr_runtime_parameters import _moved_e4
from toolkit.fmi.export import DERIVATIVE_OPT_FLAGS, build_fmu, validate_fmu
from toolkit.models.wheeled_robot.control import fig1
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


def test_another_placement_compiles_no_model_code(tmp_path, monkeypatch):
    fig1._FLAT_CACHE.clear()
    e4 = build_fmu(fig1.build_diagram("E4"), 2, tmp_path / "e4")
    fig1._FLAT_CACHE.clear()   # as a fresh process: flattened again, C generated again
    moved_diagram = fig1.build_diagram(_moved_e4())
    calls = _compiled_files(monkeypatch)
    moved = build_fmu(moved_diagram, 2, tmp_path / "moved")
    assert calls == [["fmu_core.c"]]   # the link: no model code, no FMI layer
    assert moved.description.model_identifier == "fig1_E4_moved"
    assert validate_fmu(moved.path) == []
    ident = {b: b.description.model_identifier for b in (e4, moved)}
    for unit in ("functions", "derivatives"):
        # the same model code in both archives, under each FMU's own file names
        code = {b: zipfile.ZipFile(b.path).read(f"sources/{ident[b]}_{unit}.c") for b in ident}
        assert code[e4] == code[moved]
    # the values differ: the moved obstacle is a parameter start value of the new FMU
    start = {b: {v.name: v.start for v in read_model_description(str(b.path)).modelVariables}
             for b in ident}
    assert start[e4]["force_field.obstacles[0]"] != start[moved]["force_field.obstacles[0]"]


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


def test_one_fmu_reproduces_another_experiments_run(tmp_path):
    """The E4 FMU (FMI 3.0) given E4_moved's start values gives E4_moved's recorded signals,
    as the toolkit's compiled run records them."""
    fig1._FLAT_CACHE.clear()
    e4, moved = fig1.experiment("E4"), fig1.experiment(_moved_e4())
    assert e4.structure == moved.structure
    fmu = build_fmu(e4.build.diagram, 3, tmp_path).path
    md = read_model_description(str(fmu))
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    dt = moved.flat.sample_time
    got = simulate_fmu(str(fmu), stop_time=(STEPS - 1) * dt, output_interval=dt,
                       output=outputs, start_values=moved.start_values())
    run = simulate(moved.flat, STEPS, x0=moved.x0, p=moved.p, record=moved.flat.recorded,
                   progress=False)
    expected = np.column_stack([run[name].reshape(STEPS, -1) for name in moved.flat.recorded])
    fmu_values = np.column_stack([got[name] for name in outputs])
    assert fmu_values.shape == expected.shape == (STEPS, len(outputs))
    scale = np.maximum(1.0, np.abs(expected))
    assert np.max(np.abs(fmu_values - expected) / scale) <= 1e-12
    # and it is not E4's run
    own = simulate(e4.flat, STEPS, x0=e4.x0, p=e4.p, record=e4.flat.recorded, progress=False)
    assert np.max(np.abs(own["Z"] - run["Z"])) > 1e-3


@pytest.mark.parametrize("version", [2, 3])
def test_tunable_parameter_changed_between_steps(version, tmp_path):
    """FMI 2.0 and 3.0 let an importer set a tunable parameter between Co-Simulation steps
    (StepComplete / Step Mode): fmpy changes the gain after 5 samples and the FMU follows the
    toolkit's step with the new gain from then on."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    from fmu_cases import servo_diagram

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
