"""The generic commands (simulate, export-fmu, report, view) on a user's package (nothing under
toolkit/ knows the robot; its own spellings of them are tested in test_wr_generic_commands.py).

The user's package is one Python file in a temporary folder: the servo model and PI loop of
``test_user_package``, an experiment folder, a metrics hook and a report hook. It is reached as FILE.py:FACTORY
and as an installed package (an entry point), from an unrelated working folder.
"""

import textwrap
from importlib.metadata import EntryPoint

import numpy as np
import pytest
from fmpy.validation import validate_fmu

import toolkit.packages
from toolkit import ToolkitWarning
from toolkit.cli import main
from toolkit.packages import ENTRY_POINT_GROUP, load_file
from toolkit.open_loop import simulate_model
from toolkit.result import SimResult

from test_user_package import PACKAGE

# The servo and its PI loop of the pip-installed package test, plus hooks of this package's own.
RIG = textwrap.dedent(PACKAGE["rig_models/package.py"]) + '''

def speed_metrics(result):
    """Final speed [rad/s] of a PI run."""
    return {"final_speed": float(result["plant.w"][-1, 0])}


def write_report(out_dir):
    page = Path(out_dir) / "rig.md"
    page.write_text("# rig\\n")
    return page


def full_package():
    return ModelPackage("rig", "servo models of the test rig", models={"servo": servo},
                        diagrams={"servo_pi": servo_pi},
                        experiments=Path(__file__).parent / "experiments",
                        metrics=speed_metrics, report=write_report)


def bare():
    return ModelPackage("bare", "a package without a report", models={"servo": servo})


def clashing():
    from toolkit.packages import Option, SimulateHook

    options = (Option("--own", "an option of its own"),
               Option("--duration", "the command's own option: a clash"))
    return ModelPackage("clash", models={"servo": servo}, commands={"simulate": SimulateHook(
        run=lambda args: 0, handles=lambda args: False, options=options)})
'''

SPIN_UP = """description = "1 A from rest, a lighter rotor"
model = "servo"
duration = 0.2
sample_time = 0.001
[parameters]
J = 0.005
[inputs]
i = 1.0
"""


@pytest.fixture()
def rig(tmp_path, monkeypatch):
    """(the user's file, its experiment file, an unrelated working folder we run from)."""
    src = tmp_path / "src"
    (src / "experiments").mkdir(parents=True)
    (src / "rig.py").write_text(RIG)
    (src / "experiments" / "spin_up.toml").write_text(SPIN_UP)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.setenv("TOOLKIT_BUILD_DIR", str(tmp_path / "build"))
    return src / "rig.py", src / "experiments" / "spin_up.toml", elsewhere


@pytest.fixture()
def installed_rig(rig, monkeypatch):
    """The same file registered as the installed package ``rig``, beside the shipped ones."""
    monkeypatch.syspath_prepend(str(rig[0].parent))
    shipped = toolkit.packages.entry_points()
    ep = EntryPoint("rig", "rig:full_package", ENTRY_POINT_GROUP)
    monkeypatch.setattr("toolkit.packages.entry_points", lambda: sorted(
        shipped + [ep], key=lambda e: e.name))
    return rig


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------------------ simulate
def test_simulate_a_diagram_from_a_file_writes_npz_csv_and_prints_its_signals(rig, capsys):
    file, _, here = rig
    code, out, err = _run(capsys, "simulate", f"{file}:servo_pi", "--duration", "0.5",
                          "--no-progress")
    assert code == 0, err
    runs = here.parent / "build" / "runs"   # TOOLKIT_BUILD_DIR, not the working folder
    result = SimResult.load(runs / "servo_pi_default.npz")
    assert len(result) == 500 and "plant.w" in result.names
    header = (runs / "servo_pi_default.csv").read_text().splitlines()
    assert any(line.startswith("time,") and "plant.w" in line for line in header)
    assert "rig:servo_pi: diagram rig_servo_pi; 0.5 s at 1 ms" in out
    w_line = next(line for line in out.splitlines() if line.split()[:1] == ["plant.w"])
    assert float(w_line.split()[1]) == pytest.approx(result["plant.w"][-1, 0], rel=1e-5)
    assert result["plant.w"][-1, 0] == pytest.approx(10.0, abs=0.5)   # the PI loop settled
    assert f"wrote {runs / 'servo_pi_default.npz'}, {runs / 'servo_pi_default.csv'}" in out
    assert list(here.iterdir()) == []


def test_simulate_a_model_alone_with_an_experiment_file_and_settings(rig, tmp_path, capsys):
    file, experiment, _ = rig
    code, out, err = _run(capsys, "simulate", f"{file}:servo", experiment, "--out",
                          tmp_path / "o", "--set", "b=0.2", "--set", "w=1.5", "--no-progress")
    assert code == 0, err
    assert "rig:servo, experiment spin_up: model RigServo alone; 0.2 s at 1 ms" in out
    got = SimResult.load(tmp_path / "o" / "servo_spin_up.npz")
    from toolkit.experiment import load_experiment

    model = load_file(f"{file}:servo").model("servo")
    want = simulate_model(model, load_experiment(experiment), parameters={"b": 0.2},
                          start={"w": 1.5}, progress=False)
    assert got.names == want.names and np.array_equal(got["w"], want["w"])
    assert np.all(got["i"] == 1.0)   # the experiment's input drove the model


def test_simulate_an_installed_package_by_name_prints_its_metrics(installed_rig, tmp_path,
                                                                  capsys):
    code, out, err = _run(capsys, "simulate", "rig:servo_pi", "spin_up", "--duration", "0.3",
                          "--out", tmp_path / "o", "--no-progress")
    assert code == 0, err
    result = SimResult.load(tmp_path / "o" / "servo_pi_spin_up.npz")
    assert f"  final_speed  {result['plant.w'][-1, 0]:.6g}" in out
    code, out, err = _run(capsys, "simulate", "servo", "spin_up", "--out", tmp_path / "m",
                          "--no-progress")
    assert code == 0, err
    assert (tmp_path / "m" / "servo_spin_up.csv").is_file()
    # An experiment alone runs what it names (spin_up: the model servo).
    code, out, err = _run(capsys, "simulate", "spin_up", "--out", tmp_path / "e",
                          "--no-progress")
    assert code == 0, err
    assert out.startswith("rig:servo, experiment spin_up: model RigServo alone; 0.2 s")
    assert np.array_equal(SimResult.load(tmp_path / "e" / "servo_spin_up.npz")["w"],
                          SimResult.load(tmp_path / "m" / "servo_spin_up.npz")["w"])


def test_a_package_option_that_clashes_is_left_out_with_a_warning(rig, tmp_path, capsys,
                                                                 monkeypatch):
    monkeypatch.syspath_prepend(str(rig[0].parent))
    ep = EntryPoint("clash", "rig:clashing", ENTRY_POINT_GROUP)
    monkeypatch.setattr("toolkit.packages.entry_points", lambda: [ep])
    with pytest.warns(ToolkitWarning, match=r"model package 'clash' \(entry point clash = "
                      r"rig:clashing\): its simulate options are left out: argument "
                      r"--duration: conflicting option string: --duration"):
        code, _, err = _run(capsys, "simulate", "clash:servo", "--duration", "0.01", "--own",
                            "x", "--out", tmp_path, "--no-progress")
    # --own was added before the clash; it is the package's, so a run it does not handle
    # refuses it.
    assert code == 1 and "--own does not apply to clash:servo: it is an option of model " \
        "package 'clash'; remove it" in err


@pytest.mark.parametrize("argv, message", [
    (["{file}:servo_pi", "--duration", "0.1", "--controller", "pd"],
     "--controller does not apply to {file}:servo_pi: it selects the controller of a "
     "wheeled-robot scenario; remove it"),
    (["{file}:servo_pi", "--duration", "0.1", "--set", "kp.kk=3"],
     "--set kp.kk: diagram rig_servo_pi has no parameter or state 'kp.kk' (did you mean "
     "'kp.k'?)"),
    (["{file}:servo", "--duration", "0.1", "--set", "JJ=3"],
     "--set JJ: model RigServo has no parameter, state or input 'JJ' (did you mean 'J'?)"),
    (["{file}:servo"], "model 'servo' alone needs --duration (seconds) or an EXPERIMENT"),
    (["{file}:servo", "nowhere.toml"], "experiment file nowhere.toml does not exist"),
    (["{file}:servo", "spin_upp"], "has no experiment 'spin_upp'"),
])
def test_simulate_refuses_bad_input_in_one_line_writing_nothing(argv, message, rig, tmp_path,
                                                                capsys):
    file = rig[0]
    argv = [a.format(file=file) for a in argv] + ["--out", str(tmp_path / "o")]
    code, out, err = _run(capsys, "simulate", *argv)
    assert code == 1 and out == ""
    assert message.format(file=file) in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- export-fmu
def test_export_fmu_resolves_packaged_models_and_diagrams(installed_rig, tmp_path, capsys):
    with pytest.warns(ToolkitWarning, match="rig_servo_pi has no Outports"):
        code, out, err = _run(capsys, "export-fmu", "servo_pi", "--fmi", "2", "--out", tmp_path)
    assert code == 0, err
    assert "FMI 2.0, CoSimulation, " in out and "fmpy validation: no problems" in out
    assert validate_fmu(str(tmp_path / "rig_servo_pi_fmi2.fmu")) == []
    with pytest.warns(ToolkitWarning, match="unit 'rpm' of output 'speed_rpm'"):
        code, out, err = _run(capsys, "export-fmu", "rig:servo", "--fmi", "3", "--fixed-step",
                              "0.002", "--out", tmp_path)
    assert code == 0, err
    assert "FMI 3.0, ModelExchange + CoSimulation, 2 states, 1 inputs" in out
    assert validate_fmu(str(tmp_path / "RigServo_fmi3.fmu")) == []
    # The robot's options belong to the robot's names, not to a user's model.
    code, _, err = _run(capsys, "export-fmu", "rig:servo", "--controller", "pd", "--out",
                        tmp_path / "x")
    assert code == 1 and "--controller does not apply to rig:servo (a finalized model): it " \
        "selects the controller of the closed loop (fig1, fig1_controller)" in err
    # and an experiment sets up a package's diagram, not a model
    code, _, err = _run(capsys, "export-fmu", "rig:servo", "--experiment", "spin_up", "--out",
                        tmp_path / "x")
    assert code == 1 and "--experiment does not apply to rig:servo (a finalized model): it " \
        "sets up a package's diagram" in err


def test_an_unknown_model_lists_the_nearest_package_then_the_others(installed_rig, capsys):
    code, _, err = _run(capsys, "export-fmu", "servo_p")
    assert code == 1
    assert "MODEL 'servo_p' is neither a known model (servo, servo_pi) nor FILE.py:FACTORY " \
        "(did you mean 'servo_pi'?); package cart_pole offers cart_pole, balance; package " \
        "drivetrain offers drivetrain, speed_loop; package wheeled_robot offers wheeled_robot, " \
        "fig1, fig1_controller (see toolkit list)" in err


# -------------------------------------------------------------------------------- report
def test_report_runs_the_package_hook_or_says_there_is_none(rig, tmp_path, capsys):
    file = rig[0]
    code, out, err = _run(capsys, "report", f"{file}:full_package", "--out", tmp_path / "r")
    assert code == 0, err
    assert (tmp_path / "r" / "rig.md").read_text() == "# rig\n"
    assert out == f"report of package rig: {tmp_path / 'r' / 'rig.md'}\n"
    code, out, err = _run(capsys, "report", f"{file}:full_package", "--quick")
    assert code == 1 and "--quick does not apply to the report of package 'rig': it shortens " \
        "the wheeled robot's reproduction runs; remove it" in err
    code, out, err = _run(capsys, "report", f"{file}:bare", "--out", tmp_path / "b")
    assert code == 1 and out == ""
    assert "model package 'bare' " in err and "has no report; its author adds one as " \
        "ModelPackage(report=write)" in err
    assert not (tmp_path / "b").exists()


def test_report_without_a_package_is_the_default_packages():
    from toolkit.commands.report import default_package

    assert default_package().name == "wheeled_robot"


# ---------------------------------------------------------------------------------- view
def test_a_user_diagram_recording_is_viewable(rig, tmp_path, capsys):
    file = rig[0]
    code, out, err = _run(capsys, "simulate", f"{file}:servo_pi", "--duration", "0.2",
                          "--out", tmp_path, "--rerun", "save", "--no-progress")
    assert code == 0, err
    rrd = tmp_path / "servo_pi_default.rrd"
    assert rrd.is_file() and str(rrd) in out
    code, out, err = _run(capsys, "view", rrd, "--verify")
    assert code == 0, err
    assert "rerun rrd verify accepts the file" in out
