"""A new user's own models through every command, round 2 (issue 17, items 5-10, 14-17): one
meaning of --params, figures of a diagram without inputs, connection files to Rerun, build given
a diagram, the CSV of a model alone, warnings as one line, names with dots, clear refusals, and
a run's files published as a set (Ctrl-C and a full disk leave the old set whole)."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from toolkit import ToolkitWarning
from toolkit.cli import main
from toolkit.result import SimResult

USER_FILE = '''
from toolkit import Diagram, Model
from toolkit.blocks import Constant, Gain, Inport, Outport, PlantBlock, Step, Sum


def msd():
    m = Model("MassSpringDamper")
    mass = m.parameter("m", 1.0, unit="kg", min=1e-9)
    k = m.parameter("k", 4.0, unit="N/m", min=0.0)
    c = m.parameter("c", 0.4, unit="N.s/m", min=0.0)
    x = m.state("x", unit="m", start=0.1)
    v = m.state("v", unit="m/s")
    f = m.input("F", unit="N")
    m.der(x, v)
    m.der(v, (f - k * x - c * v) / mass)
    m.output("pos", x, unit="m")
    m.parameter_set("stiff", {"k": 9.0})
    return m.finalize()


def loop(experiment=None):
    d = Diagram("msd_loop", 1e-3)
    d.add(PlantBlock("plant", msd(), outputs={"xo": ["x"]}), Outport("pos", unit="m"))
    d.add(Step("ref", 0.1, 0.0, 1.0), Sum("e", "+-"), Gain("kp", 5.0))
    d.connect("ref.y", "e.u1"); d.connect("plant.xo", "e.u2", "pos.u")
    d.connect("e.y", "kp.u"); d.connect("kp.y", "plant.u")
    return d


def free(experiment=None):
    """The model under a zero gain: no Inport, no Outport."""
    d = Diagram("msd_free", 1e-3)
    d.add(PlantBlock("plant", msd(), outputs={"xo": ["x"]}), Gain("kp", 0.0))
    d.connect("plant.xo", "kp.u"); d.connect("kp.y", "plant.u")
    return d


def motor_wire(experiment=None):
    """A speed wired into a voltage, and an Inport that drives nothing."""
    d = Diagram("motor_wire", 1e-3)
    d.add(Inport("spare", unit="V"), Constant("speed", 3.0, unit="rad/s"),
          Outport("volts", unit="V"))
    d.connect("speed.y", "volts.u")
    return d
'''


@pytest.fixture()
def user(tmp_path, monkeypatch):
    """The user's folder (cwd): msd.py, a parameter file of the model and one of the loop."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TOOLKIT_BUILD_DIR", str(tmp_path / "build"))
    (tmp_path / "msd.py").write_text(USER_FILE)
    (tmp_path / "stiff.toml").write_text("[parameters]\nk = 9.0\n")
    (tmp_path / "gains.toml").write_text('[parameters]\n"kp.k" = 9.0\n')
    return tmp_path


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------------- 5: one --params
def test_simulate_takes_params_for_a_model_and_for_a_diagram(user, capsys):
    assert run(capsys, "simulate", "msd.py:msd", "--duration", "0.5", "--out", "a",
               "--no-progress")[0] == 0
    assert run(capsys, "simulate", "msd.py:msd", "--duration", "0.5", "--out", "b",
               "--params", "stiff.toml", "--no-progress")[0] == 0
    soft, stiff = (SimResult.load(user / d / "msd_default.npz") for d in "ab")
    assert stiff.metadata["parameter_set"] == "stiff"
    # x'' = -k x - c x' from x = 0.1: a stiffer spring swings back sooner
    assert stiff["x"][-1, 0] < soft["x"][-1, 0]
    code, _, _ = run(capsys, "simulate", "msd.py:loop", "--duration", "0.2", "--out", "c",
                     "--params", "gains.toml", "--no-progress")
    assert code == 0
    code, _, _ = run(capsys, "simulate", "msd.py:loop", "--duration", "0.2", "--out", "d",
                     "--set", "kp.k=9", "--no-progress")
    assert np.array_equal(SimResult.load(user / "c" / "loop_default.npz")["kp.y"],
                          SimResult.load(user / "d" / "loop_default.npz")["kp.y"])
    code, _, err = run(capsys, "simulate", "msd.py:loop", "--duration", "0.2", "--params",
                       "rig2")
    assert code == 1 and "--params rig2: diagram msd_loop has no named parameter sets" in err


def test_export_fmu_params_of_a_diagram_are_its_fmu_defaults(user, capsys):
    from fmpy import read_model_description

    code, _, err = run(capsys, "export-fmu", "msd.py:loop", "--params", "gains.toml", "--fmi",
                       "2", "--out", "fmu")
    assert code == 0, err
    md = read_model_description(str(user / "fmu" / "msd_loop_fmi2.fmu"))
    assert {v.name: v.start for v in md.modelVariables}["kp.k"] == "9.0"
    code, _, err = run(capsys, "export-fmu", "msd.py:loop", "--params", "rig2", "--out", "fmu")
    assert code == 1 and "--params rig2: diagram msd_loop has no named parameter sets" in err


def test_linearize_params_takes_a_name_or_a_file_like_simulate(user, capsys):
    for given in ("stiff.toml", "stiff"):   # the file, the set the model registers
        code, out, err = run(capsys, "linearize", "msd.py:msd", "--params", given)
        assert code == 0, err
        assert "-0.2 + 2.99333j" in out   # poles of s^2 + 0.4 s + 9
    code, _, err = run(capsys, "linearize", "msd.py:msd", "--params", "nosuch")
    assert code == 1 and "unknown parameter set 'nosuch'" in err


# ------------------------------------------------------------ 6: figures without an input
def test_linearize_out_of_a_diagram_without_inputs_writes_matrices_and_poles(user, capsys):
    code, out, _ = run(capsys, "linearize", "msd.py:free", "--out", "lin")
    assert code == 0
    assert (user / "lin" / "msd_free_linearization.txt").read_text().count("poles") == 1
    assert (user / "lin" / "msd_free_poles_zeros.png").stat().st_size > 0
    assert not list((user / "lin").glob("*_step*")) and not list((user / "lin").glob("*_bode*"))
    assert ("step response and Bode plot skipped: diagram msd_free has no inputs" in out)


# ------------------------------------------------------------------ 7: cosim --rerun save
def test_a_connection_file_run_is_recorded_to_rerun(user, capsys):
    from toolkit.viz.rerun.viewer import check_complete

    (user / "loop.toml").write_text('step_size = 0.001\nstop_time = 0.05\n\n[[participant]]\n'
                                    'name = "loop"\ndiagram = "msd.py:loop"\n')
    code, out, err = run(capsys, "cosim", "loop.toml", "--rerun", "save", "--no-container",
                         "--no-progress", "--out", "runs")
    assert code == 0, err
    check_complete(user / "runs" / "loop_cosim.rrd")
    assert f"{Path('runs') / 'loop_cosim.rrd'}" in out


# ------------------------------------------------------------------ 8: build of a diagram
def test_build_given_a_diagram_says_it_is_one_and_what_to_run(user, capsys):
    code, _, err = run(capsys, "build", "msd.py:loop")
    assert code == 1
    assert "'msd.py:loop' is a diagram, not a model" in err
    assert "toolkit export-fmu msd.py:loop" in err and "(none)" not in err


# --------------------------------------------------------------- 9: the CSV of a model alone
def test_the_csv_of_a_model_alone_names_its_variables_and_model(user, capsys):
    assert run(capsys, "simulate", "msd.py:msd", "--duration", "0.01", "--out", "runs",
               "--no-progress")[0] == 0
    lines = (user / "runs" / "msd_default.csv").read_text().splitlines()
    assert lines[0] == "# model = MassSpringDamper"
    assert "# x: [m]" in lines and "# pos: [m]" in lines
    assert "time,x,v,pos,F" in lines
    assert not any("open_loop" in line or "x.x" in line for line in lines)


# ------------------------------------------------------------ 10: warnings as one line each
def test_export_fmu_warnings_are_one_line_without_source(user):
    proc = subprocess.run([sys.executable, "-m", "toolkit.cli", "export-fmu", "msd.py:free",
                           "--fmi", "2", "--out", "fmu"], capture_output=True, text=True,
                          cwd=user, env={**os.environ, "TOOLKIT_BUILD_DIR": str(user / "build")},
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines == ["toolkit: warning: diagram msd_free has no Outports and records no "
                     "signals, so its FMU has no outputs; add Outport blocks or name signals "
                     "with diagram.record(name, 'block.port')"]


# ---------------------------------------------------------------- 14: silently accepted
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "[1, nan]"])
def test_a_non_finite_diagram_setting_is_refused(user, capsys, value):
    code, _, err = run(capsys, "simulate", "msd.py:loop", "--duration", "0.1", "--set",
                       f"kp.k={value}", "--out", "runs")
    assert code == 1 and f"--set kp.k=" in err and "give a finite number" in err
    assert not (user / "runs").exists() or not list((user / "runs").iterdir())


def test_linearize_refuses_a_non_finite_time(user, capsys):
    code, _, err = run(capsys, "linearize", "msd.py:msd", "--time", "nan")
    assert code == 1 and "--time nan: give a finite time in seconds" in err


def test_an_experiment_for_another_model_is_refused(user, capsys):
    (user / "push.toml").write_text('model = "cart_pole"\nduration = 0.1\nsample_time = 0.001\n'
                                    "[inputs]\nF = 1.0\n")
    code, _, err = run(capsys, "simulate", "msd.py:msd", "push.toml", "--out", "runs")
    assert code == 1
    assert "experiment push declares model = 'cart_pole', not 'msd'" in err
    assert not (user / "runs").exists()


def test_a_wire_between_units_warns_in_one_line_at_check(user):
    from toolkit.packages import run_factory

    diagram = run_factory("msd.py:motor_wire")[3]
    with pytest.warns(ToolkitWarning) as caught:
        diagram.check()
    (message,) = [str(w.message) for w in caught if "units differ" in str(w.message)]
    assert "speed.y -> volts.u (rad/s -> V)" in message and "\n" not in message
    loop = run_factory("msd.py:loop")[3]
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)
        loop.check()   # N -> N, m -> m and unit-less blocks: no warning


def test_an_inport_that_drives_nothing_is_announced(user):
    from toolkit.fmi.export import warn_idle_inports
    from toolkit.packages import run_factory

    with pytest.warns(ToolkitWarning, match=r"^diagram motor_wire: Inport spare drives nothing "
                                            r"but becomes an input of the FMU"):
        warn_idle_inports(run_factory("msd.py:motor_wire")[3])
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)
        warn_idle_inports(run_factory("msd.py:loop")[3])


# -------------------------------------------------------------- 15: names cut at a dot
def test_an_experiment_name_with_a_dot_keeps_its_whole_name(user, capsys):
    (user / "ex.v2.toml").write_text('model = "msd"\nduration = 0.01\nsample_time = 0.001\n')
    code, out, _ = run(capsys, "simulate", "msd.py:msd", "ex.v2.toml", "--out", "runs",
                       "--no-progress")
    assert code == 0
    assert sorted(p.name for p in (user / "runs").iterdir()) == ["msd_ex.v2.csv",
                                                                 "msd_ex.v2.npz"]


def test_stems_keep_dots_and_stay_in_their_folder(tmp_path):
    from toolkit.commands.simulate import output_stem
    from toolkit.paths import FileSet

    first, second = (FileSet(output_stem(tmp_path, "E4.v2", c)) for c in ("pd", "enn_fpd"))
    assert first.path(".npz").name == "E4.v2_pd.npz"
    assert second.path(".npz").name == "E4.v2_enn_fpd.npz"
    escape = FileSet(output_stem(tmp_path, "../../escape", "pd")).path(".npz")
    assert escape.parent == tmp_path and escape.name == "escape_pd.npz"


# ------------------------------------------------------------- 16: misleading messages
def test_a_folder_or_a_file_without_toml_is_named_as_such(user, capsys):
    (user / "scenarios").mkdir()
    code, _, err = run(capsys, "simulate", "scenarios")
    assert code == 1 and "scenarios is a folder, not a model, diagram or scenario" in err
    (user / "E9.txt").write_text("[[obstacle]]\n")
    code, _, err = run(capsys, "simulate", "E9.txt")
    assert code == 1 and "E9.txt is not a .toml file" in err
    assert "no installed package offers" not in err


def test_a_connection_file_without_participants_says_so(user, capsys):
    (user / "loop.toml").write_text('description = "x"\nstep_size = 0.001\nstop_time = 1.0\n')
    code, _, err = run(capsys, "cosim", "loop.toml")
    assert code == 1 and "loop.toml: no [[participant]] tables" in err


def test_a_block_parameter_on_a_robot_scenario_says_what_it_takes(tmp_path, capsys):
    code, _, err = run(capsys, "simulate", "fig1", "E4", "--set", "plant.m=3", "--out",
                       tmp_path)
    assert code == 1
    assert "--set plant.m: a wheeled-robot scenario run (also fig1 SCENARIO) takes scenario " \
           "options, not block parameters" in err
    assert "--params FILE.toml|NAME" in err


# ---------------------------------------------------------------- 17: files as one set
def _set_of(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_ctrl_c_between_writes_keeps_the_old_set_whole(user, capsys, monkeypatch):
    argv = ["simulate", "msd.py:msd", "--out", "runs", "--no-progress", "--rerun", "save"]
    assert run(capsys, *argv, "--duration", "0.2")[0] == 0
    before = _set_of(user / "runs")
    assert sorted(before) == ["msd_default.csv", "msd_default.npz", "msd_default.rrd"]

    def interrupted(self, path):
        raise KeyboardInterrupt

    monkeypatch.setattr(SimResult, "to_csv", interrupted)   # after the .rrd and the .npz
    code, _, err = run(capsys, *argv, "--duration", "0.3")
    assert code == 130 and "interrupted; nothing half written was kept" in err
    assert _set_of(user / "runs") == before   # no new file, no temporary one left


def test_a_publish_interrupted_by_ctrl_c_completes_the_set(tmp_path, monkeypatch):
    """Ctrl-C during the renames is held until the whole set is in place."""
    import signal

    from toolkit.paths import FileSet

    files = FileSet(tmp_path / "run")
    for suffix in (".npz", ".csv"):
        files.aside(suffix).write_text(suffix)
    real = os.replace

    def replace_then_ctrl_c(src, dst):
        real(src, dst)
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(os, "replace", replace_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt, match="the run's files were all written"):
        files.publish()
    assert _set_of(tmp_path) == {"run.csv": b".csv", "run.npz": b".npz"}


def test_a_file_size_limit_keeps_the_old_recording_whole(user):
    """A full disk (here a file-size limit) must not put a cut recording under the final name."""
    argv = [sys.executable, "-m", "toolkit.cli", "simulate", "msd.py:msd", "--out", "runs",
            "--no-progress", "--rerun", "save"]
    env = {**os.environ, "TOOLKIT_BUILD_DIR": str(user / "build")}
    good = subprocess.run(argv + ["--duration", "4"], cwd=user, env=env, capture_output=True,
                          text=True, timeout=300)
    assert good.returncode == 0, good.stderr
    before = _set_of(user / "runs")
    assert len(before["msd_default.rrd"]) > 300_000

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))

    cut = subprocess.run(argv + ["--duration", "5"], cwd=user, env=env, capture_output=True,
                         text=True, preexec_fn=limited, timeout=120)
    assert cut.returncode == 1
    assert "the recording could not be written whole" in cut.stderr
    assert "the file has it" not in cut.stderr
    assert _set_of(user / "runs") == before
