"""Gradients through a co-simulation: ISE of our PI controller's tracking error by its gains,
around a Model Exchange plant FMU (FMI 2.0 and 3.0), forward mode through the FMU's directional
derivatives (or a glass-box FMU's CasADi Functions), checked against central differences."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from foreign_fmus import DAMPING, MASS, STIFFNESS, X0, controller_file, loop_file
from reference_fmus import REFERENCE, needs_reference_fmus
from toolkit.cli import main
from toolkit.errors import SensitivityError
from toolkit.fmi.connections import load_connections, open_setup
from toolkit.fmi.export import export_fmu
from toolkit.fmi.glassbox import FOLDER, is_glassbox
from toolkit.fmi.gradients import cosim_sensitivity, metric_of_run
from toolkit.model import Model
from toolkit.packages import build_diagram

METRIC = "ise(ctrl.e.y)"
GAINS = ("ctrl.kp.k", "ctrl.ki_h.k")
#: Central-difference step, relative to the gain: the truncation error is O(h²) (about 1e-9
#: relative here), the round-off about 1e-16 · J / h (1e-11 relative).
RELATIVE_STEP = 1e-4


def _plain(path, version: int):
    """A copy of our FMU without its glass-box folder: an ordinary FMU with directional
    derivatives."""
    out = path.with_name(path.stem + "_plain.fmu")
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if not info.filename.startswith(FOLDER[version]):
                dst.writestr(info, src.read(info.filename))
    assert not is_glassbox(out)
    return out


def msd_plant():
    """The mass-spring-damper of ``foreign_fmus`` with its position and velocity as outputs."""
    m = Model("MsdPlant")
    mass = m.parameter("m", MASS, unit="kg", min=0.0)
    k = m.parameter("k", STIFFNESS, unit="N/m")
    c = m.parameter("c", DAMPING, unit="N.s/m")
    x, v = m.state("x", start=X0, unit="m"), m.state("v", unit="m/s")
    force = m.input("F", unit="N")
    m.der(x, v)
    m.der(v, (force - k * x - c * v) / mass)
    m.output("pos", x, unit="m")
    m.output("vel", v, unit="m/s")
    return m.finalize()


WIRING = "".join(f'[[connection]]\nfrom = "{a}"\nto = "{b}"\n\n' for a, b in (
    ("plant:pos", "ctrl:x"), ("plant:vel", "ctrl:v"), ("ctrl:F", "plant:F")))


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("cosim_gradients")
    controller_file(path)
    plant = msd_plant()
    fmus = {}
    for version in (2, 3):
        fmu = export_fmu(plant, fmi_version=version, out_dir=path)
        fmus[version, "glassbox"] = fmu
        fmus[version, "plain"] = _plain(fmu, version)
    return path, fmus


def _opened(folder, fmu, interface="ME", name=None):
    path, _ = folder
    # a glass-box FMU is stepped as its binary here (glassbox = false): the derivatives then
    # come from the FMU's own CasADi Functions (run as a diagram it would be a diagram's)
    loop = loop_file(path, fmu, extra=f'interface = "{interface}"\n'
                     + ("substeps = 2\n" if interface == "ME" else "")
                     + ("glassbox = false\n" if is_glassbox(fmu) else ""),
                     name=name or f"{fmu.stem}_{interface}.toml", stop_time=1.0,
                     connections=WIRING)
    return open_setup(load_connections(loop), build_diagram), loop


def _central(opened, sens):
    grad = []
    for name, value in zip(sens.parameters, sens.parameter_values):
        h = RELATIVE_STEP * abs(value)
        base = dict(zip(sens.parameters, sens.parameter_values))
        up = metric_of_run(opened, METRIC, {**base, name: value + h})
        down = metric_of_run(opened, METRIC, {**base, name: value - h})
        grad.append((up - down) / (2 * h))
    return np.array(grad)


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("kind", ["plain", "glassbox"])
def test_ise_gradient_through_me_plant_fmu_matches_central_differences(folder, version, kind):
    opened, _ = _opened(folder, folder[1][version, kind])
    sens = cosim_sensitivity(opened, [METRIC], list(GAINS), time_plain_run=True)
    # the value is that of a plain co-simulation (the same master, the same calls)
    base = dict(zip(sens.parameters, sens.parameter_values))
    assert sens.values[0] == pytest.approx(metric_of_run(opened, METRIC, base), rel=1e-13)
    reference = _central(opened, sens)
    assert np.all(np.abs(reference) > 1e-6)
    relative = np.max(np.abs(sens.gradient[0] - reference) / np.abs(reference))
    assert relative <= 1e-6
    cost = sens.cost
    assert cost.directions == 2 and cost.runs is not None
    if kind == "plain":   # every RK4 stage: one J·v per direction, from the FMU
        assert cost.fmi_products >= 2 * cost.derivative_calls and cost.casadi_products == 0
    else:                 # the glass-box FMU's own CasADi Functions, no FMI products
        assert cost.fmi_products == 0 and cost.casadi_products >= 2 * cost.derivative_calls
    print(f"FMI {version} {kind}: gradient {sens.gradient[0]}, central {reference}, "
          f"relative difference {relative:.2g}; "
          + cost.text())


def test_glassbox_and_plain_fmu_give_the_same_gradient(folder):
    _, fmus = folder
    grads = []
    for kind in ("plain", "glassbox"):
        opened, _ = _opened(folder, fmus[3, kind])
        grads.append(cosim_sensitivity(opened, [METRIC], list(GAINS)).gradient)
    np.testing.assert_allclose(grads[0], grads[1], rtol=1e-12)


def test_a_co_simulation_fmu_is_named_and_refused(folder):
    opened, _ = _opened(folder, folder[1][2, "plain"], interface="CS")
    with pytest.raises(SensitivityError, match=r"participant 'plant' .*Co-Simulation FMU") as e:
        cosim_sensitivity(opened, [METRIC], list(GAINS))
    assert "\n" not in str(e.value)


def test_an_me_fmu_without_directional_derivatives_is_refused(folder):
    path, fmus = folder
    src = fmus[2, "plain"]
    out = path / "NoDerivatives.fmu"
    with zipfile.ZipFile(src) as a, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as b:
        for info in a.infolist():
            data = a.read(info.filename)
            if info.filename == "modelDescription.xml":
                data = data.replace(b'providesDirectionalDerivative="true"',
                                    b'providesDirectionalDerivative="false"')
            b.writestr(info, data)
    opened, _ = _opened(folder, out)
    with pytest.raises(SensitivityError, match=r"participant 'plant' \(NoDerivatives.fmu\) has "
                       r"no derivatives: .*providesDirectionalDerivative"):
        cosim_sensitivity(opened, [METRIC], list(GAINS))


def test_an_fmu_parameter_is_refused(folder):
    opened, _ = _opened(folder, folder[1][3, "plain"])
    with pytest.raises(SensitivityError, match=r"participant 'plant' is an FMU"):
        cosim_sensitivity(opened, [METRIC], ["plant.k"])


@pytest.mark.slow
def test_cli_sensitivity_takes_a_connection_file(folder, capsys):
    _, loop = _opened(folder, folder[1][3, "plain"])
    assert main(["sensitivity", str(loop), "--metric", METRIC, "--wrt", ",".join(GAINS),
                 "--mode", "forward", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "d ise(ctrl.e.y) / dp" in out and "ctrl.kp.k" in out and "ctrl.ki_h.k" in out
    assert "central differences need 4 runs" in out


def test_cli_refuses_a_participant_without_derivatives_in_one_line(folder, capsys):
    _, loop = _opened(folder, folder[1][2, "plain"], interface="CS")
    assert main(["sensitivity", str(loop), "--metric", METRIC, "--wrt", "ctrl.kp.k"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Co-Simulation FMU" in err[0]


def test_cli_sensitivity_takes_a_glassbox_fmu_as_the_model_it_came_from(folder, capsys):
    from toolkit.open_loop import open_loop_diagram
    from toolkit.sensitivity import Run, sensitivity

    _, fmus = folder
    assert main(["sensitivity", str(fmus[3, "glassbox"]), "--duration", "0.5", "--metric",
                 "ise(plant.out_pos)", "--wrt", "plant.k,plant.c", "--no-progress"]) == 0
    out = capsys.readouterr().out
    mine = sensitivity(Run.of(open_loop_diagram(msd_plant(), 1e-3), duration=0.5),
                       ["ise(plant.out_pos)"], ["plant.k", "plant.c"])
    assert f"{mine.gradient[0][0]:.6g}" in out and f"{mine.gradient[0][1]:.6g}" in out


def test_cli_refuses_a_plain_fmu_as_diagram(folder, capsys):
    _, fmus = folder
    assert main(["sensitivity", str(fmus[2, "plain"]), "--duration", "0.5", "--metric",
                 "ise(plant.out_pos)", "--wrt", "plant.k"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "glass-box" in err[0]


@pytest.mark.slow
def test_tune_takes_a_connection_file_and_lowers_the_ise(folder, tmp_path, capsys):
    _, loop = _opened(folder, folder[1][3, "plain"], name="tune_loop.toml")
    spec = tmp_path / "pi_tuning.toml"
    spec.write_text(f'description = "PI gains around an FMU plant"\ndiagram = "{loop}"\n\n'
                    '[parameters]\n"ctrl.kp.k" = { min = 5.0, max = 40.0 }\n\n'
                    f'[[objective]]\nmetric = "{METRIC}"\n\n'
                    '[solver]\nmax_iter = 4\nmode = "forward"\n', encoding="utf-8")
    assert main(["tune", str(spec), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith("objective (AD)")]
    before, after = map(float, rows[0][-2:])
    assert after < before
    tuned = (tmp_path / "out" / "pi_tuning_parameters.toml").read_text()
    assert '"ctrl.kp.k" = ' in tuned


def test_tune_takes_a_glassbox_fmu_as_the_plant(folder, tmp_path, capsys):
    _, fmus = folder
    spec = tmp_path / "fmu_tuning.toml"
    # drive the plant's position to its rest by its damping: ise falls as c grows
    spec.write_text(f'diagram = "{fmus[2, "glassbox"]}"\nduration = 0.5\n\n'
                    '[parameters]\n"plant.c" = { min = 0.1, max = 5.0 }\n\n'
                    '[[objective]]\nmetric = "ise(plant.out_vel)"\n\n'
                    '[solver]\nmax_iter = 5\n', encoding="utf-8")
    assert main(["tune", str(spec), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    row = next(line.split() for line in out.splitlines() if line.startswith("plant.c"))
    assert float(row[-1]) > float(row[-2])


@pytest.mark.slow
def test_gradient_through_casadis_own_fmi3_me_fmu(folder, tmp_path):
    """A Model Exchange FMU none of our code wrote (CasADi's DaeBuilder export, FMI 3.0, with
    providesDirectionalDerivatives): its J·v products give the gradient our FMU gives."""
    from foreign_fmus import casadi_plant

    path, fmus = folder
    fmu = casadi_plant(tmp_path)
    (path / fmu.name).write_bytes(fmu.read_bytes())
    loop = loop_file(path, path / fmu.name, extra='interface = "ME"\nsubsteps = 2\n',
                     name="casadi_loop.toml", stop_time=1.0)
    opened = open_setup(load_connections(loop), build_diagram)
    sens = cosim_sensitivity(opened, [METRIC], list(GAINS))
    assert sens.cost.fmi_products > 0 and sens.cost.casadi_products == 0
    ours = cosim_sensitivity(_opened(folder, fmus[3, "plain"])[0], [METRIC], list(GAINS))
    np.testing.assert_allclose(sens.values, ours.values, rtol=1e-12)
    np.testing.assert_allclose(sens.gradient, ours.gradient, rtol=1e-9)
    reference = _central(opened, sens)
    assert np.max(np.abs(sens.gradient[0] - reference) / np.abs(reference)) <= 1e-6


DELAYED_PI = '''
"""The PI of pi.py with its force held one sample (a UnitDelay): no feedthrough."""
from toolkit.blocks import Inport, Outport, UnitDelay
from toolkit.diagram import Diagram
from pi import H, _pi


def delayed_pi():
    d = Diagram("DelayedPi", H)
    d.add(Inport("x", unit="m"), Inport("v", unit="m/s"), Outport("F", unit="N"),
          UnitDelay("hold", 0.0))
    _pi(d, "x.y", "v.y", "hold.u")
    d.connect("hold.y", "F.u")
    return d
'''


def test_a_controller_without_feedthrough_sees_its_inputs_in_its_tangent(folder, monkeypatch):
    """A diagram whose outputs come from its state is read before its inputs are set: its next
    state's tangent must see the new inputs' tangents, as its values see the new inputs."""
    path, fmus = folder
    (path / "delayed_pi.py").write_text(DELAYED_PI, encoding="utf-8")
    monkeypatch.syspath_prepend(str(path))
    loop = path / "delayed.toml"
    text = _opened(folder, fmus[2, "plain"])[1].read_text()
    loop.write_text(text.replace("pi.py:pi_controller", "delayed_pi.py:delayed_pi")
                    .replace("stop_time = 1.0", "stop_time = 0.3"), encoding="utf-8")
    opened = open_setup(load_connections(loop), build_diagram)
    assert not next(p for p in opened.participants if p.name == "ctrl").feedthrough
    sens = cosim_sensitivity(opened, [METRIC], list(GAINS))
    reference = _central(opened, sens)
    assert np.max(np.abs(sens.gradient[0] - reference) / np.abs(reference)) <= 1e-6




@needs_reference_fmus
@pytest.mark.parametrize("version, fmu, output, why", [
    (2, "Dahlquist", "x", r"\(Dahlquist.fmu\) has no derivatives: .*providesDirectionalDerivative="),
    (3, "Dahlquist", "x", r"\(Dahlquist.fmu\) has no derivatives: .*providesDirectionalDerivatives="),
    (2, "BouncingBall", "h", r"\(BouncingBall.fmu\) has 1 event indicator"),
])
def test_reference_fmus_without_derivatives_are_named_and_refused(folder, tmp_path, version, fmu,
                                                                  output, why):
    path, _ = folder
    source = REFERENCE / f"fmi{version}" / f"{fmu}.fmu"
    (tmp_path / "pi.py").write_bytes((path / "pi.py").read_bytes())
    (tmp_path / source.name).write_bytes(source.read_bytes())
    loop = tmp_path / "reference.toml"
    loop.write_text(f'step_size = 0.001\nstop_time = 0.1\n\n[[participant]]\nname = "plant"\n'
                    f'fmu = "{source.name}"\ninterface = "ME"\n\n[[participant]]\nname = "ctrl"\n'
                    'diagram = "pi.py:pi_controller"\n[participant.inputs]\nv = 0.0\n\n'
                    f'[[connection]]\nfrom = "plant:{output}"\nto = "ctrl:x"\n', encoding="utf-8")
    opened = open_setup(load_connections(loop), build_diagram)
    with pytest.raises(SensitivityError, match=r"^participant 'plant' " + why) as e:
        cosim_sensitivity(opened, [METRIC], list(GAINS))
    assert "\n" not in str(e.value)


def test_tune_refuses_values_for_a_connection_file(folder, tmp_path, capsys):
    _, loop = _opened(folder, folder[1][3, "plain"], name="values_loop.toml")
    spec = tmp_path / "values_tuning.toml"
    spec.write_text(f'diagram = "{loop}"\n\n[parameters]\n"ctrl.kp.k" = {{ min = 5.0, '
                    f'max = 40.0 }}\n\n[[objective]]\nmetric = "{METRIC}"\n', encoding="utf-8")
    values = tmp_path / "values.toml"
    values.write_text('[parameters]\n"kp.k" = 10.0\n', encoding="utf-8")
    assert main(["tune", str(spec), "--values", str(values), "--out", str(tmp_path)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--values does not apply to the connection file" in err[-1]
