"""``toolkit simulate`` on the robot's scenarios: its files, metrics, scenario and option errors,
controllers and Ctrl-C through the robot's own run (the engine's path is checked on the
cart-pole in test_simulate_cli.py)."""

import numpy as np
import pytest
from test_simulate_cli import (_simulate, interrupted_after_first_chunk,
                               refuses_an_unusable_output_folder)

from toolkit.commands.simulate import metrics_text
from toolkit.models.wheeled_robot.model.scenario import SCENARIO_DIR
from toolkit.models.wheeled_robot.control import fig1
from toolkit.result import SimResult


def test_writes_npz_and_documented_csv_and_prints_metrics(tmp_path, capsys):
    code, out, err = _simulate(capsys, "E4", "--controller", "enn-fpd", "--duration", "1.5",
                               "--out", tmp_path, "--set", "enn_learning_rate=0.005")
    assert code == 0, err
    npz, csv = tmp_path / "E4_enn_fpd.npz", tmp_path / "E4_enn_fpd.csv"
    result = SimResult.load(npz)
    assert len(result) == 1500
    assert result.info == fig1.build_diagram("E4", "enn_fpd").recorded_info()
    assert result.metadata["controller"] == "enn_fpd"
    assert result.metadata["scenario"]["options"]["enn_learning_rate"] == 0.005
    assert result.metadata["parameters"]["enn_position.eta"] == 0.005

    lines = csv.read_text().splitlines()
    docs = [line for line in lines if line.startswith("#")]
    header = lines[len(docs)].split(",")
    assert header[:4] == ["time", "Z.x", "Z.y", "Z.phi"]
    assert len(header) == 1 + sum(i.width for i in result.info.values())
    assert "# Z.x: task-point pose (point P_d, or P0 with option task_point, and heading) [m]" in docs
    assert "# tau.R: wheel torques [N.m]" in docs
    assert "# clearance.o1: clearance of the task point to each obstacle surface [m]" in docs
    assert "# scenario_name = E4" in docs and "# controller = enn_fpd" in docs
    documented = {d[2:].split(":")[0] for d in docs if ":" in d}
    assert set(header) <= documented  # every column is explained
    table = np.loadtxt(csv, delimiter=",", comments="#", skiprows=len(docs) + 1)
    assert table.shape == (1500, len(header))
    assert np.array_equal(table[:, header.index("tau.L")], result["tau"][:, 1])

    assert "E4, enn_fpd:" in out and "1.5 s at 1 ms" in out
    for key in ("IAE_x", "ess_norm", "tau_max", "rho_min", "switches", "e_final_xy"):
        assert f"  {key} " in out, key
    assert f"wrote {npz}, {csv}" in out
    assert "samples" in err  # the progress line


def test_printed_metrics_are_the_summary(tmp_path, capsys):
    code, out, _ = _simulate(capsys, "E3", "--controller", "pd", "--duration", "1",
                             "--out", tmp_path, "--no-progress")
    assert code == 0
    result = SimResult.load(tmp_path / "E3_pd.npz")
    assert metrics_text(result) in out
    tau_line = next(line for line in out.splitlines() if line.strip().startswith("tau_max"))
    assert float(tau_line.split()[1]) == pytest.approx(np.abs(result["tau"]).max(), rel=1e-3)


def test_rerun_option_streams_a_recording(tmp_path, capsys):
    code, out, err = _simulate(capsys, "E3", "--controller", "fpd", "--duration", "0.5",
                               "--out", tmp_path, "--rerun", "save", "--no-progress")
    assert code == 0, err
    rrd = tmp_path / "E3_fpd.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 1000
    assert str(rrd) in out


def test_bad_scenario_file_exits_1_naming_key_and_line(tmp_path, capsys):
    text = (SCENARIO_DIR / "E3.toml").read_text().replace("ramp_time = 5.0", "rampp_time = 5.0")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    line = text.splitlines().index("rampp_time = 5.0") + 1
    code, out, err = _simulate(capsys, bad, "--out", tmp_path / "runs")
    assert code == 1
    assert f"bad.toml:{line}: field 'reference.rampp_time': unknown key in [reference]" in err
    assert "did you mean 'ramp_time'" in err and "Traceback" not in err
    assert not (tmp_path / "runs").exists()  # nothing written


def test_bad_option_value_in_file_exits_1_with_line(tmp_path, capsys):
    text = (SCENARIO_DIR / "E3.toml").read_text() + '\n[options]\nenn_out = "both"\n'
    bad = tmp_path / "opt.toml"
    bad.write_text(text)
    line = text.splitlines().index('enn_out = "both"') + 1
    code, _, err = _simulate(capsys, bad, "--out", tmp_path)
    assert code == 1
    assert f"opt.toml:{line}: option enn_out = 'both' is not one of per_axis, broadcast" in err


def test_unknown_controller_exits_1_with_suggestion(tmp_path, capsys):
    code, out, err = _simulate(capsys, "E4", "--controller", "enn-fdp", "--out", tmp_path)
    assert code == 1
    assert "unknown controller 'enn-fdp' (did you mean 'enn_fpd'?)" in err
    assert list(tmp_path.iterdir()) == []


def test_unknown_setting_exits_1_with_suggestion(tmp_path, capsys):
    code, _, err = _simulate(capsys, "E4", "--set", "h_f=false", "--out", tmp_path)
    assert code == 1 and "override 'h_f' is not a scenario option (did you mean 'h_ff'?)" in err
    code, _, err = _simulate(capsys, "E4", "--set", "h_ff=false", "--set", "h_ff=true",
                             "--out", tmp_path)
    assert code == 1 and "--set h_ff is given twice" in err


def test_ctrl_c_stops_the_run_and_writes_nothing(tmp_path, capsys, monkeypatch):
    from toolkit.commands import simulate as command

    monkeypatch.setattr(command.fig1, "run", interrupted_after_first_chunk(command.fig1.run))
    code, out, err = _simulate(capsys, "E3", "--controller", "pd", "--duration", "3",
                               "--out", tmp_path)
    assert code == 130 and "interrupted" in err
    assert list(tmp_path.iterdir()) == []


def test_duration_not_a_whole_number_of_samples_fails_before_running(tmp_path, capsys):
    code, out, err = _simulate(capsys, "E3", "--controller", "pd", "--duration", "0.0005",
                               "--out", str(tmp_path))
    assert code == 1 and out == ""
    assert "duration 0.0005 s is not a whole number of samples of 0.001 s" in err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["simulate", "cosim"])
def test_unusable_output_folder_fails_before_running(command, tmp_path, capsys):
    refuses_an_unusable_output_folder([command, "E3", "--controller", "pd", "--duration", "0.01",
                                       "--no-progress"], tmp_path, capsys)
