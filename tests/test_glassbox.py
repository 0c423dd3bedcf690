"""Glass-box FMUs: each exported FMU carries its casadi Functions and a manifest
(toolkit/fmi/glassbox.py), stays an ordinary FMU for other tools, and loads back as the model it
came from, exactly."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from fmu_cases import forced_pendulum, pendulum_model, servo_diagram
from reference_fmus import REFERENCE, needs_reference_fmus
from toolkit.cli import main
from toolkit.diagram import FlatDiagram
from toolkit.errors import FmiError
from toolkit.fmi.description import system_from_diagram
from toolkit.fmi.export import build_fmu
from toolkit.fmi.glassbox import FOLDER, MANIFEST, is_glassbox, load_glassbox
from toolkit.linearization import linearize
from toolkit.model import FinalizedModel
from toolkit.system import System



@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("glassbox")
    model = pendulum_model().with_parameters({"L": 1.7})
    return model, {version: build_fmu(model, version, out) for version in (2, 3)}


def _points(model: FinalizedModel, n: int = 20):
    rng = np.random.default_rng(7)
    for _ in range(n):
        yield (rng.uniform(-3, 3), rng.uniform(-2, 2, model.nx), rng.uniform(-2, 2, model.nu),
               model.p * rng.uniform(0.5, 1.5, model.p.size))


@pytest.mark.parametrize("version", [2, 3])
def test_a_glassbox_fmu_loads_back_as_the_model_it_came_from(exported, version):
    model, builds = exported
    path = builds[version].path
    assert is_glassbox(path)
    with zipfile.ZipFile(path) as zf:
        manifest = json.loads(zf.read(f"{FOLDER[version]}/{MANIFEST}"))
    assert manifest["functions"]["dynamics"]["name"] == model.ode.name()
    assert manifest["casadi_version"] == ca.__version__
    assert [v["name"] for v in manifest["variables"]["state"]] == ["theta", "omega"]
    loaded = load_glassbox(path)
    assert isinstance(loaded, FinalizedModel)
    assert loaded.name == model.name
    for kind in ("states", "inputs", "outputs"):
        assert getattr(loaded, kind) == getattr(model, kind)
    assert [(v.name, v.unit, v.min, v.max) for v in loaded.parameters.values()] == [
        (v.name, v.unit, v.min, v.max) for v in model.parameters.values()]
    assert loaded.p.tolist() == model.p.tolist() == [9.81, 1.7]   # the FMU's values, not 1.0
    worst = 0.0
    for point in _points(model):
        for name in ("ode", "out", "ode_jac", "out_jac"):
            got, want = getattr(loaded, name)(*point), getattr(model, name)(*point)
            got, want = (got if isinstance(got, tuple) else (got,)), \
                (want if isinstance(want, tuple) else (want,))
            for a, b in zip(got, want):
                worst = max(worst, float(np.max(np.abs(np.asarray(a) - np.asarray(b)),
                                                initial=0.0)))
    assert worst == 0.0


@pytest.mark.parametrize("version", [2, 3])
def test_a_glassbox_fmu_is_an_ordinary_fmu_to_fmpy(exported, version):
    assert validate_fmu(str(exported[1][version].path)) == []


def test_the_loaded_model_linearizes_exactly_as_the_original(exported):
    model, builds = exported
    loaded = load_glassbox(builds[3].path)
    point = ({"theta": 0.3, "omega": -0.1}, {"tau": 0.2})
    want, got = linearize(model, *point), linearize(loaded, *point)
    for m in ("A", "B", "C", "D"):
        assert np.array_equal(getattr(got, m), getattr(want, m)), m
    assert got.states == want.states and got.outputs == want.outputs


def test_toolkit_linearize_takes_a_glassbox_fmu(exported, capsys):
    model, builds = exported
    assert main(["linearize", str(builds[2].path), "--at", "theta=0.3,tau=0.2"]) == 0
    printed = capsys.readouterr().out
    lin = linearize(model, {"theta": 0.3}, {"tau": 0.2})
    # A of the pendulum: [[0, 1], [-g/L cos(theta), 0]], printed with its names
    assert "theta" in printed and "omega" in printed
    assert f"{lin.A[1, 0]:.6g}" in printed


def test_the_fmu_of_a_diagram_loads_back_as_its_flat_diagram(tmp_path):
    flat = servo_diagram().flatten()
    loaded = load_glassbox(build_fmu(servo_diagram(), 3, tmp_path).path)
    assert isinstance(loaded, FlatDiagram)
    assert (loaded.name, loaded.sample_time, loaded.integrator, loaded.substeps) == (
        flat.name, flat.sample_time, flat.integrator, flat.substeps)
    for key in ("states", "params", "inputs", "outputs", "signals"):
        assert getattr(loaded, key).slots == getattr(flat, key).slots, key
    for key in ("x0", "p0", "u0"):
        assert getattr(loaded, key).tolist() == getattr(flat, key).tolist(), key
    assert loaded.recorded == flat.recorded
    assert dict(loaded.outport_sources) == dict(flat.outport_sources)
    t, x, u, p = 0.1, np.linspace(-1, 1, flat.nx), np.full(flat.nu, 0.4), flat.p0
    for a, b in zip(loaded.step(t, x, u, p), flat.step(t, x, u, p)):
        assert np.array_equal(a.full(), b.full())
    want, got = linearize(flat, {"plant.x.theta": 0.2}), linearize(loaded, {"plant.x.theta": 0.2})
    for m in ("A", "B", "C", "D"):
        assert np.array_equal(getattr(got, m), getattr(want, m)), m


def test_an_fmu_of_a_sampled_system_loads_back_as_that_system(tmp_path):
    original = system_from_diagram(servo_diagram())   # an FmuSystem, no diagram behind it
    loaded = load_glassbox(build_fmu(original, 2, tmp_path).path)
    assert isinstance(loaded, System) and loaded.sampled
    assert loaded.sample_time == original.sample_time
    assert [v.name for v in loaded.states] == [v.name for v in original.states]
    t, x, u, p = 0.1, np.linspace(-1, 1, original.nx), np.full(original.nu, 0.4), \
        np.asarray(original.parameter_values)
    for a, b in zip(loaded.dynamics(t, x, u, p), original.dynamics(t, x, u, p)):
        assert np.array_equal(a.full(), b.full())


def test_a_time_dependent_system_keeps_its_functions(tmp_path):
    """An FmuSystem given directly (its ode depends on t) comes back with the same Functions."""
    system = forced_pendulum()
    loaded = load_glassbox(build_fmu(system, 3, tmp_path).path)
    point = (0.7, [0.4, -0.2], [0.1], list(system.parameter_values))
    assert np.array_equal(loaded.ode(*point).full(), system.dynamics(*point).full())
    assert np.array_equal(loaded.out(*point).full(), system.output(*point).full())


# ------------------------------------------------------------------------------------ refusals
def _rewrite(source: Path, target: Path, change) -> Path:
    """A copy of the archive ``source`` with ``change(name, data) -> data | None`` applied."""
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(target, "w") as zout:
        for info in zin.infolist():
            data = change(info.filename, zin.read(info))
            if data is not None:
                zout.writestr(info, data)
    return target


def _manifest_edit(edit):
    def change(name, data):
        if name.endswith(MANIFEST):
            manifest = json.loads(data)
            edit(manifest)
            return json.dumps(manifest).encode()
        return data
    return change


@needs_reference_fmus
def test_an_fmu_of_another_tool_is_not_a_glassbox_fmu():
    fmu = REFERENCE / "fmi3" / "Dahlquist.fmu"
    assert not is_glassbox(fmu)
    with pytest.raises(FmiError, match=r"Dahlquist.fmu is not a glass-box FMU: it carries no "
                       r"extra/org.toolkit.glassbox/manifest.json"):
        load_glassbox(fmu)


def test_a_file_that_is_no_fmu_is_refused(tmp_path):
    text = tmp_path / "notes.fmu"
    text.write_text("not a zip")
    assert not is_glassbox(text) and not is_glassbox(tmp_path / "missing.fmu")
    with pytest.raises(FmiError, match="notes.fmu is not an FMU"):
        load_glassbox(text)


def test_functions_of_a_newer_casadi_are_refused(exported, tmp_path):
    path = _rewrite(exported[1][3].path, tmp_path / "newer.fmu",
                    _manifest_edit(lambda m: m.update(casadi_version="99.1.0")))
    assert is_glassbox(path)
    with pytest.raises(FmiError, match=r"newer.fmu: its casadi Functions were serialized by "
                       r"casadi 99.1.0, newer than the installed .*; install casadi>=99.1.0"):
        load_glassbox(path)


def test_a_missing_function_file_is_refused(exported, tmp_path):
    path = _rewrite(exported[1][2].path, tmp_path / "lacking.fmu",
                    lambda name, data: None if name.endswith("output.casadi") else data)
    with pytest.raises(FmiError, match=r"lacking.fmu: resources/org.toolkit.glassbox/"
                       r"manifest.json names resources/org.toolkit.glassbox/output.casadi "
                       r"\(output\), which the archive lacks"):
        load_glassbox(path)


def test_a_manifest_of_another_fmu_is_refused(exported, tmp_path):
    path = _rewrite(exported[1][3].path, tmp_path / "token.fmu",
                    _manifest_edit(lambda m: m.update(instantiation_token="{0-0-0-0-0}")))
    with pytest.raises(FmiError, match=r"token.fmu: .* belongs to the FMU with instantiation "
                       r"token \{0-0-0-0-0\}, but modelDescription.xml says \{"):
        load_glassbox(path)


def test_a_manifest_with_other_value_references_is_refused(exported, tmp_path):
    def swap(manifest):
        manifest["variables"]["state"][0]["value_reference"] = 99
    path = _rewrite(exported[1][3].path, tmp_path / "refs.fmu", _manifest_edit(swap))
    with pytest.raises(FmiError, match=r"refs.fmu: .* gives state 'theta' the value reference "
                       r"99, but modelDescription.xml 1"):
        load_glassbox(path)


def test_a_manifest_whose_tables_do_not_fit_the_functions_is_refused(exported, tmp_path):
    def drop(manifest):
        del manifest["variables"]["output"][0]
    path = _rewrite(exported[1][3].path, tmp_path / "sizes.fmu", _manifest_edit(drop))
    with pytest.raises(FmiError, match=r"sizes.fmu: the manifest does not match its Functions"):
        load_glassbox(path)


def _dc_motor():
    from toolkit.acausal import System
    from toolkit.acausal.library import electrical as E, rotational as R

    s = System("DCMotor", "24 V DC motor, 10:1 gear, load inertia")
    s.add(v=E.SignalVoltage(), r=E.Resistor(R=1.0), l=E.Inductor(L=5e-4), emf=E.EMF(k=0.05),
          ground=E.Ground(), rotor=R.Inertia(J=3e-5), gear=R.IdealGear(ratio=10.0),
          load=R.Inertia(J=3e-3), friction=R.Damper(d=1e-3), housing=R.Fixed())
    s.connect(s.v.p, s.r.p)
    s.connect(s.r.n, s.l.p)
    s.connect(s.l.n, s.emf.p)
    s.connect(s.emf.n, s.v.n, s.ground.p)
    s.connect(s.emf.flange, s.rotor.flange_a)
    s.connect(s.rotor.flange_b, s.gear.flange_a)
    s.connect(s.gear.flange_b, s.load.flange_a)
    s.connect(s.load.flange_b, s.friction.flange_a)
    s.connect(s.friction.flange_b, s.housing.flange)
    return s.finalize()


def test_an_acausal_model_with_hierarchical_names_comes_back(tmp_path):
    motor = _dc_motor()
    loaded = load_glassbox(build_fmu(motor, 2, tmp_path).path)
    assert [v.name for v in loaded.outputs] == [v.name for v in motor.outputs]
    assert "emf.i" in {v.name for v in loaded.outputs}
    assert [v.name for v in loaded.states] == [v.name for v in motor.states]
    point = {"v.v": 24.0}
    want, got = linearize(motor, None, point), linearize(loaded, None, point)
    for m in ("A", "B", "C", "D"):
        assert np.array_equal(getattr(got, m), getattr(want, m)), m


def test_finite_differences_of_the_plain_fmu_miss_what_the_glass_box_gives(exported, tmp_path):
    """What an importer without the Functions has: central differences of the Model Exchange
    derivatives through fmpy. They are off by round-off and truncation (measured 8.8e-11 here),
    where the loaded model's A equals the original's bit for bit."""
    from ctypes import POINTER, c_double

    from fmpy import extract, instantiate_fmu, read_model_description

    model, builds = exported
    path = str(builds[3].path)
    md = read_model_description(path)
    fmu = instantiate_fmu(extract(path, str(tmp_path / "fmu")), md, fmi_type="ModelExchange")
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.enterContinuousTimeMode()
    x0, h = np.array([0.3, -0.1]), 1e-6
    fmu.setFloat64([md.modelVariables[[v.name for v in md.modelVariables].index("tau")]
                    .valueReference], [0.2])
    def derivatives(x):
        x, xdot = np.ascontiguousarray(x, dtype=float), np.zeros(2)
        fmu.setContinuousStates(x.ctypes.data_as(POINTER(c_double)), 2)
        fmu.getContinuousStateDerivatives(xdot.ctypes.data_as(POINTER(c_double)), 2)
        return xdot

    columns = [(derivatives(x0 + np.eye(2)[j] * h) - derivatives(x0 - np.eye(2)[j] * h))
               / (2 * h) for j in range(2)]
    fmu.terminate()
    fmu.freeInstance()
    finite = np.column_stack(columns)
    exact = linearize(model, x0, [0.2]).A
    glass = linearize(load_glassbox(path), x0, [0.2]).A
    assert np.array_equal(glass, exact)
    print(f"max |finite differences - exact| = {np.max(np.abs(finite - exact)):.1e}")
    assert 0 < np.max(np.abs(finite - exact)) < 1e-6


def test_toolkit_linearize_takes_the_fmu_of_a_diagram_and_refuses_a_plain_file(tmp_path,
                                                                                capsys):
    path = build_fmu(servo_diagram(), 2, tmp_path).path
    assert main(["linearize", str(path), "--at", "plant.x.theta=0.2"]) == 0
    assert "hold.x" in capsys.readouterr().out
    text = tmp_path / "notes.fmu"
    text.write_text("not a zip")
    assert main(["linearize", str(text)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "notes.fmu is not an FMU (not a zip archive)" in err[0]
