"""Rough edges of issue 9 section 3: each test failed before its fix.

Units the FMU exporter declares, option checks of ``toolkit export-fmu``, scenario geometry,
the memory estimate of a run, status lines of slow builds, and the FMU outputs of a closed
diagram.
"""

from __future__ import annotations

import importlib
import warnings
import zipfile
from pathlib import Path

import pytest

from toolkit import ToolkitWarning
from toolkit.fmi.description import unit_definition


# ----------------------------------------------------------------------------------- units
@pytest.mark.parametrize("unit, base", [
    ("H", (("kg", 1), ("m", 2), ("s", -2), ("A", -2))),
    ("Wb", (("kg", 1), ("m", 2), ("s", -2), ("A", -1))),
    ("T", (("kg", 1), ("s", -2), ("A", -1))),
    ("F", (("kg", -1), ("m", -2), ("s", 4), ("A", 2))),
    ("S", (("kg", -1), ("m", -2), ("s", 3), ("A", 2))),
    ("degC", (("K", 1),)),
    ("mH", (("kg", 1), ("m", 2), ("s", -2), ("A", -2))),
    ("uF", (("kg", -1), ("m", -2), ("s", 4), ("A", 2))),
])
def test_si_units_are_understood(unit, base):
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)
        assert unit_definition(unit).base == base


def test_unit_factors_and_offsets():
    assert unit_definition("mH").factor == pytest.approx(1e-3)
    assert unit_definition("uF").factor == pytest.approx(1e-6)
    # an absolute temperature: K = degC + 273.15; a rate in degC/s has no offset
    assert (unit_definition("degC").factor, unit_definition("degC").offset) == (1.0, 273.15)
    assert unit_definition("degC/s").offset == 0.0


def test_a_real_non_unit_still_warns():
    with pytest.warns(ToolkitWarning, match="unit 'Tesla' of output 'b' is not a Modelica/SI"):
        assert unit_definition("Tesla", "output 'b'").base == ()


def test_fmu_with_electrical_and_temperature_units_validates(tmp_path):
    """An RL circuit heating a resistor: every unit declared with its base units, no warning."""
    from toolkit import Model
    from toolkit.fmi.export import build_fmu, validate_fmu

    m = Model("HeatedCoil")
    inductance = m.parameter("L", 0.1, unit="H", min=0.0)
    conductance = m.parameter("G", 2.0, unit="S", min=0.0)
    capacity = m.parameter("C_th", 5.0, unit="J/K", min=0.0)
    current = m.state("i", unit="A")
    temperature = m.state("T_coil", start=20.0, unit="degC")
    voltage = m.input("v", start=1.0, unit="V")
    m.der(current, (voltage - current / conductance) / inductance)
    m.der(temperature, current ** 2 / conductance / capacity)
    m.output("flux", inductance * current, unit="Wb")
    m.output("B", 0.01 * current, unit="T")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)
        build = build_fmu(m.finalize(), 3, tmp_path)
    assert validate_fmu(build.path) == []
    assert '<Unit name="degC">' in build.xml and 'offset="273.15"' in build.xml


# ------------------------------------------------------------------ export-fmu options
PENDULUM_FILE = '''
import casadi as ca
from toolkit import Model
from toolkit.blocks import Constant, Outport, Gain
from toolkit.diagram import Diagram


def pendulum():
    m = Model("FilePendulum")
    g = m.parameter("g", 9.81, unit="m/s2", min=0.0)
    th, om = m.state("theta", start=0.1, unit="rad"), m.state("omega", unit="rad/s")
    m.der(th, om)
    m.der(om, -g * ca.sin(th))
    m.output("theta_out", th, unit="rad")
    return m.finalize()


def loop():
    d = Diagram("file_loop", sample_time=0.01)
    d.add(Constant("c", 1.0), Gain("k", 2.0), Outport("y"))
    d.connect("c.y", "k.u")
    d.connect("k.y", "y.u")
    return d
'''


@pytest.fixture()
def model_file(tmp_path):
    path = tmp_path / "my_models.py"
    path.write_text(PENDULUM_FILE)
    (tmp_path / "moon.toml").write_text("[parameters]\ng = 1.62\n")
    return path


def _export_error(argv, capsys) -> str:
    from toolkit.cli import main

    assert main(["export-fmu", *argv]) == 1
    return capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["{file}:pendulum", "--scenario", "E4"], "--scenario does not apply to {file}:pendulum "
     "(a finalized model): it selects the scenario of the closed loop"),
    (["{file}:pendulum", "--controller", "pd"], "--controller does not apply to {file}:pendulum"),
    (["{file}:pendulum", "--variant", "paper"], "--variant does not apply to {file}:pendulum"),
    # a diagram takes --params as a file of "block.param" = value lines, as simulate does
    (["{file}:loop", "--params", "{dir}/moon.toml"], "{dir}/moon.toml:2: no parameter 'g'"),
    (["{file}:loop", "--fixed-step", "0.01"], "--fixed-step does not apply to {file}:loop "
     "(a Diagram): it is the RK4 step of a continuous-time model's Co-Simulation"),
    (["wheeled_robot", "--scenario", "E3"], "--scenario does not apply to wheeled_robot"),
    (["wheeled_robot", "--controller", "pd"], "--controller does not apply to wheeled_robot"),
    (["fig1", "--fixed-step", "0.01"], "--fixed-step does not apply to fig1"),
    (["fig1_controller", "--params", "paper_tableI"], "--params does not apply to "
     "fig1_controller"),
    (["wheeled_robot", "--fixed-step", "100"], "--fixed-step 100 s is longer than --stop-time "
     "10 s"),
    (["wheeled_robot", "--fixed-step", "0"], "--fixed-step must be a finite number of seconds > 0"),
    (["wheeled_robot", "--fixed-step", "nan"], "--fixed-step must be a finite number of seconds"),
    (["wheeled_robot", "--stop-time", "-1"], "--stop-time must be a finite number of seconds > 0"),
])
def test_export_options_that_do_not_apply_are_refused(argv, message, model_file, tmp_path,
                                                      capsys):
    fill = {"file": str(model_file), "dir": str(tmp_path)}
    argv = [a.format(**fill) for a in argv] + ["--out", str(tmp_path / "fmu")]
    assert message.format(**fill) in _export_error(argv, capsys)
    assert not (tmp_path / "fmu").exists() or not list((tmp_path / "fmu").iterdir())


def test_params_apply_to_a_model_from_a_file(model_file, tmp_path, capsys):
    from toolkit.cli import main

    out = tmp_path / "fmu"
    assert main(["export-fmu", f"{model_file}:pendulum", "--params", str(tmp_path / "moon.toml"),
                 "--fixed-step", "0.002", "--fmi", "3", "--out", str(out)]) == 0
    with zipfile.ZipFile(out / "FilePendulum_fmi3.fmu") as zf:
        xml = zf.read("modelDescription.xml").decode()
    assert 'name="g" valueReference' in xml and 'start="1.62"' in xml
    assert 'name="fixed_step"' in xml and 'start="0.002"' in xml


def test_params_and_variant_apply_to_the_closed_loop():
    from toolkit.cli import build_parser
    from toolkit.commands.export_fmu import resolve_model

    def plant_mass(*options):
        args = build_parser().parse_args(["export-fmu", "fig1", *options])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ToolkitWarning)
            diagram = resolve_model(args)
        return diagram.blocks["plant"].params["m"].value, type(diagram.blocks["plant"]).__name__

    default, _ = plant_mass()
    table_i, _ = plant_mass("--params", "paper_tableI")
    assert default == pytest.approx(169 / 18) and table_i == pytest.approx(0.13)
    with pytest.warns(ToolkitWarning, match="unphysical"):
        args = build_parser().parse_args(["export-fmu", "fig1", "--variant", "paper",
                                          "--params", "paper_tableI"])
        assert resolve_model(args).blocks["plant"].model.name == "WheeledRobotPaper"


def test_describe_refuses_a_step_longer_than_the_stop_time():
    from fmu_cases import pendulum_model, servo_diagram
    from toolkit.errors import FmiError
    from toolkit.fmi.description import describe

    with pytest.raises(FmiError, match="fixed_step 100 s is longer than stop_time 10 s"):
        describe(pendulum_model(), fixed_step=100.0, stop_time=10.0)
    with pytest.raises(FmiError, match="the sample time 0.01 s is longer than stop_time 0.005 s"):
        describe(servo_diagram(), stop_time=0.005)


# --------------------------------------------------------------------- scenario geometry
SCENARIO = """name = "far"
mode = "hybrid"
duration = 1.0

[start]
x = {start_x}
phi_deg = 0.0

[reference]
kind = "minjerk"
goal = [{goal_x}, 2.0, 45.0]

[[obstacle]]
x = 0.6
y = 0.65
radius = 0.2

[[obstacle]]
x = 1.2
y = {y2}
radius = {r2}
"""


@pytest.mark.parametrize("fields, where, message", [
    ({"y2": "1e308"}, 20, r"field 'obstacle\[1\]\.y' = 1e\+308 m is out of range"),
    ({"y2": "-2e6"}, 20, r"field 'obstacle\[1\]\.y' = -2e\+06 m is out of range"),
    ({"r2": "1e300"}, 21, r"field 'obstacle\[1\]\.radius' = 1e\+300 m is out of range"),
    ({"y2": "inf"}, 20, r"field 'obstacle\[1\]\.y' must be a finite number \[m\], got inf"),
    ({"r2": "nan"}, 21, r"field 'obstacle\[1\]\.radius' must be a finite number"),
    ({"start_x": "1e308"}, 6, r"field 'start\.x' = 1e\+308 m is out of range"),
    ({"goal_x": "1e308"}, 11, r"field 'reference\.goal' x = 1e\+308 m is out of range"),
    ({"goal_x": "inf"}, 11, r"field 'reference\.goal' must be finite numbers"),
])
def test_scenario_geometry_must_be_finite_and_sensible(fields, where, message, tmp_path):
    from toolkit.errors import ScenarioError
    from toolkit.models.wheeled_robot.scenario import load_scenario

    values = {"start_x": "0.0", "goal_x": "2.0", "y2": "0.65", "r2": "0.2", **fields}
    path = tmp_path / "far.toml"
    path.write_text(SCENARIO.format(**values))
    with pytest.raises(ScenarioError, match=f"^{path}:{where}: {message}"):
        load_scenario(path)
    values.update(start_x="0.0", goal_x="2.0", y2="0.65", r2="0.2")
    path.write_text(SCENARIO.format(**values))
    assert len(load_scenario(path).obstacles) == 2


def test_unphysical_plant_warning_is_given_once(tmp_path):
    from toolkit.cli import main

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ToolkitWarning)
        assert main(["simulate", "E1", "--controller", "pd", "--duration", "0.005",
                     "--no-progress", "--set", "plant_params=paper_tableI",
                     "--out", str(tmp_path)]) == 0
    assert [str(w.message).count("unphysical") for w in caught] == [1]


# ------------------------------------------------------------------------ memory of a run
def _small_loop():
    from test_batch import first_order

    return first_order("memory_loop")


def test_a_run_too_large_for_memory_is_refused_before_it_starts(monkeypatch):
    sim = importlib.import_module("toolkit.simulate")
    from toolkit.errors import SimulationError

    flat = _small_loop()
    compiled = []
    monkeypatch.setattr(sim, "compile_step", lambda *a, **k: compiled.append(1))
    monkeypatch.setattr(sim, "available_memory", lambda: 10 * 2 ** 20)   # 10 MiB
    with pytest.raises(SimulationError, match=r"diagram memory_loop: a run of 1000000 samples "
                       r"recording 4 signal columns \(results 38.1 MiB, inputs and buffers "
                       r"30.5 MiB\) needs 68.7 MiB of memory, but 10.0 MiB are available; "
                       r"shorten the run \(a shorter duration, fewer samples\) or record fewer"):
        sim.simulate(flat, duration=1000.0, progress=False)
    assert compiled == []   # refused before anything was compiled


def test_memory_estimate_is_what_a_run_allocates():
    from toolkit.simulate import run_memory, simulate

    flat = _small_loop()
    res = simulate(flat, 2000, progress=False)
    recorded = sum(a.nbytes for a in res.data.values()) + res.time.nbytes
    assert run_memory(flat, 2000, 4)["results"] == recorded


def test_a_huge_duration_is_too_long_not_fractional(capsys):
    from toolkit.cli import main

    assert main(["simulate", "E1", "--controller", "pd", "--duration", "1e308"]) == 1
    err = capsys.readouterr().err
    assert "not a whole number" not in err
    assert ("duration 1e+308 s is too long: it would be more than 1e308 samples of 0.001 s, and "
            "a run counts at most 9.01e+15; give a shorter duration") in err


def test_a_long_duration_says_how_much_memory_and_what_to_change(capsys, monkeypatch):
    sim = importlib.import_module("toolkit.simulate")
    from toolkit.cli import main

    monkeypatch.setattr(sim, "available_memory", lambda: 2 ** 30)
    assert main(["simulate", "E1", "--controller", "pd", "--duration", "1e5"]) == 1
    err = capsys.readouterr().err
    assert "a run of 100000000 samples recording" in err and "Traceback" not in err
    assert "GiB of memory, but 1.0 GiB are available; shorten the run" in err


def test_a_huge_network_is_refused_before_its_weights_are_allocated(capsys, tmp_path):
    from toolkit.cli import main

    assert main(["simulate", "E1", "--controller", "pd", "--set", "enn_hidden=100000"]) == 1
    err = capsys.readouterr().err
    assert "error: override enn_hidden = 100000: building the two Elman compensators " \
           "(10,001,000,003 weights each) at least needs 3.8 TiB of memory" in err
    assert "use fewer hidden neurons (default 8)" in err
    scenario = tmp_path / "big.toml"
    scenario.write_text('name = "big"\nmode = "position"\nduration = 1.0\n[start]\n'
                        'phi_deg = 0.0\n[reference]\nkind = "minjerk"\ngoal = [1.0, 1.0, 0.0]\n'
                        '[options]\nenn_hidden = 100000\n')
    assert main(["simulate", str(scenario), "--controller", "pd"]) == 1
    assert f"error: {scenario}:10: option enn_hidden = 100000: building" in capsys.readouterr().err


# ---------------------------------------------------------- FMU outputs of a closed diagram
def _closed_loop(record: bool = True):
    """A closed sampled loop (no Inport, no Outport): a P controller driving a pendulum."""
    from fmu_cases import pendulum_model
    from toolkit.blocks import Constant, Gain, PlantBlock, Sum, UnitDelay
    from toolkit.diagram import Diagram

    d = Diagram("closed_servo", sample_time=1e-2, description="P control of a pendulum")
    # in the plant output's unit (deg): Diagram.check warns about a wire between two units
    d.add(Constant("setpoint", 0.3, unit="deg"), Sum("err", "+-", unit="deg"), Gain("kp", 4.0),
          UnitDelay("hold", 0.0), PlantBlock("plant", pendulum_model()))
    d.connect("setpoint.y", "err.u1")
    d.connect("plant.y", "err.u2")
    d.connect("err.y", "kp.u")
    d.connect("kp.y", "hold.u")
    d.connect("hold.y", "plant.u")
    if record:
        d.record("angle", "plant.y").record("error", "err.y").record("torque", "hold.y")
    return d


def test_a_closed_diagram_exports_its_recorded_signals_as_fmu_outputs(tmp_path):
    import fmpy
    import numpy as np
    from fmpy import simulate_fmu

    from toolkit.fmi.export import build_fmu, validate_fmu
    from toolkit.simulate import simulate

    diagram = _closed_loop()
    build = build_fmu(diagram, 2, tmp_path)
    assert validate_fmu(build.path) == []
    md = fmpy.read_model_description(str(build.path))
    outputs = {v.name: v for v in md.modelVariables if v.causality == "output"}
    # a labelled port gives name.label, a scalar the bare name; units from the ports
    assert list(outputs) == ["angle.theta_deg", "error", "torque"]
    assert (outputs["angle.theta_deg"].unit, outputs["error"].unit) == ("deg", "deg")
    assert diagram.blocks["plant"].outputs["y"].description == ""  # so the source is named
    assert outputs["angle.theta_deg"].description == "recorded plant.y"
    n = 60
    res = simulate_fmu(str(build.path), stop_time=n * 1e-2, output_interval=1e-2,
                       output=list(outputs))
    ran = simulate(diagram.flatten(), n, progress=False, record=diagram.recorded)
    for name, recorded in zip(outputs, ("angle", "error", "torque")):
        assert np.max(np.abs(res[name][:n] - ran.data[recorded][:, 0])) <= 1e-12, name
    assert np.ptp(res["angle.theta_deg"]) > 1.0


def test_a_diagram_without_outputs_gets_a_warning():
    from toolkit.fmi.description import system_from_diagram

    with pytest.warns(ToolkitWarning, match="diagram closed_servo has no Outports and records no "
                                            r"signals, so its FMU has no outputs; add Outport"):
        assert system_from_diagram(_closed_loop(record=False)).ny == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)
        assert system_from_diagram(_closed_loop()).ny == 3


def test_record_errors_name_the_signal():
    from toolkit.blocks import Outport
    from toolkit.errors import DiagramError

    d = _closed_loop()
    with pytest.raises(DiagramError, match=r"record\('angle', 'err.y'\): 'angle' already records "
                                           r"'plant.y'"):
        d.record("angle", "err.y")
    with pytest.raises(DiagramError, match=r"block 'plant' \(Plant\) has no output 'yy' "
                                           r"\(did you mean 'y'\?\)"):
        d.record("speed", "plant.yy")
    with pytest.raises(DiagramError, match="recorded signal name 'a b' is not a legal"):
        d.record("a b", "plant.y")
    d.add(Outport("error", unit="deg"))
    d.connect("err.y", "error.u")
    with pytest.raises(DiagramError, match="'error' is both an Outport and a recorded signal"):
        d.flatten()


def test_export_of_a_diagram_without_outputs_warns_once_for_both_versions(tmp_path):
    from toolkit.cli import main

    models = tmp_path / "closed.py"
    models.write_text("import sys\n"
                      f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
                      "from test_rough_edges import _closed_loop\n"
                      "def closed():\n"
                      "    return _closed_loop(record=False)\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ToolkitWarning)
        assert main(["export-fmu", f"{models}:closed", "--out", str(tmp_path / "fmu")]) == 0
    assert [str(w.message).count("has no Outports") for w in caught] == [1]
    assert len(list((tmp_path / "fmu").glob("*.fmu"))) == 2
