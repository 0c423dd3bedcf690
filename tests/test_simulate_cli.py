"""``toolkit simulate``: files written, metrics printed, errors reported with exit code 1, on the
cart-pole's balance diagram (the robot's scenarios are in test_wr_simulate_cli.py)."""

import argparse
import os
import signal

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.commands.simulate import output_stem, parse_setting
from toolkit.result import SimResult

#: the cart-pole's balance diagram in its initial-tilt experiment (1 ms samples)
BALANCE = ("cart_pole:balance", "initial_tilt")


def _simulate(capsys, *args):
    code = main(["simulate", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


def test_writes_npz_and_documented_csv_and_prints_the_signal_summary(tmp_path, capsys):
    code, out, err = _simulate(capsys, *BALANCE, "--duration", "0.05", "--out", tmp_path,
                               "--set", "push.value=1.5")
    assert code == 0, err
    npz, csv = tmp_path / "balance_initial_tilt.npz", tmp_path / "balance_initial_tilt.csv"
    result = SimResult.load(npz)
    assert len(result) == 50
    assert result.metadata["target"] == "cart_pole:balance"
    assert result.metadata["experiment"] == "initial_tilt"
    assert result.metadata["parameters"]["push.value"] == 1.5
    np.testing.assert_array_equal(result["push.y"], np.full((50, 1), 1.5))

    lines = csv.read_text().splitlines()
    docs = [line for line in lines if line.startswith("#")]
    header = lines[len(docs)].split(",")
    assert header[:3] == ["time", "plant.state.x", "plant.state.theta"]
    assert len(header) == 1 + sum(i.width for i in result.info.values())
    assert "# plant.state.theta: cart–pole state [rad]" in docs
    assert "# state_feedback.y: LQR force K e [N]" in docs
    documented = {d[2:].split(":")[0] for d in docs if ":" in d}
    assert set(header) <= documented  # every column is explained
    table = np.loadtxt(csv, delimiter=",", comments="#", skiprows=len(docs) + 1)
    assert table.shape == (50, len(header))
    assert np.array_equal(table[:, header.index("plant.state.theta")],
                          result["plant.state"][:, 1])

    assert "cart_pole:balance, experiment initial_tilt" in out and "0.05 s at 1 ms" in out
    assert "  max_abs_theta " in out and "  pole_band " in out   # the package's metrics
    assert f"wrote {npz}, {csv}" in out
    assert "samples" in err  # the progress line


def test_rerun_option_streams_a_recording(tmp_path, capsys):
    code, out, err = _simulate(capsys, *BALANCE, "--duration", "0.05", "--out", tmp_path,
                               "--rerun", "save", "--no-progress")
    assert code == 0, err
    rrd = tmp_path / "balance_initial_tilt.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 1000
    assert str(rrd) in out


def interrupted_after_first_chunk(run):
    """``run`` whose ``on_chunk`` sends this process a SIGINT (Ctrl-C) after the first chunk."""
    def interrupted(*args, **kwargs):
        kwargs["on_chunk"] = lambda part: os.kill(os.getpid(), signal.SIGINT)
        return run(*args, **kwargs)
    return interrupted


def test_ctrl_c_stops_the_run_and_writes_nothing(tmp_path, capsys, monkeypatch):
    import toolkit.simulation

    monkeypatch.setattr(toolkit.simulation, "simulate",
                        interrupted_after_first_chunk(toolkit.simulation.simulate))
    code, out, err = _simulate(capsys, *BALANCE, "--duration", "30", "--out", tmp_path)
    assert code == 130 and "interrupted" in err
    assert list(tmp_path.iterdir()) == []


def test_duration_not_a_whole_number_of_samples_fails_before_running(tmp_path, capsys):
    code, out, err = _simulate(capsys, *BALANCE, "--duration", "0.0005", "--out", str(tmp_path))
    assert code == 1 and out == ""
    assert "duration 0.0005 s is not a whole number of samples of 0.001 s" in err
    assert not any(tmp_path.iterdir())


def refuses_an_unusable_output_folder(argv, tmp_path, capsys):
    """``toolkit ARGV --out FILE`` fails before running, naming the folder, and keeps the file."""
    not_a_folder = tmp_path / "taken"
    not_a_folder.write_text("a file, not a folder")
    code = main([*argv, "--out", str(not_a_folder)])
    out, err = capsys.readouterr()
    assert code == 1 and out == ""
    assert f"cannot write into the output folder {not_a_folder}: it is a file" in err
    assert "--out" in err
    assert not_a_folder.read_text() == "a file, not a folder"


def test_unusable_output_folder_fails_before_running(tmp_path, capsys):
    refuses_an_unusable_output_folder(["simulate", *BALANCE, "--duration", "0.01",
                                       "--no-progress"], tmp_path, capsys)


def test_settings_are_read_as_toml_values():
    assert parse_setting("enn_learning_rate=0.005") == ("enn_learning_rate", 0.005)
    assert parse_setting("h_ff = false") == ("h_ff", False)
    assert parse_setting("load=[0, 0, 0]") == ("load", [0, 0, 0])
    assert parse_setting("plant_variant=paper") == ("plant_variant", "paper")
    assert parse_setting('plant_params="my set.toml"') == ("plant_params", "my set.toml")
    with pytest.raises(argparse.ArgumentTypeError, match=r"--set 'h_ff': expected KEY=VALUE"):
        parse_setting("h_ff")


def test_output_names_are_file_safe(tmp_path):
    assert output_stem(tmp_path, "E4", "pd") == tmp_path / "E4_pd"
    assert output_stem(tmp_path, "my run/2", "enn_fpd") == tmp_path / "my_run_2_enn_fpd"


@pytest.mark.parametrize("value", ["-3", "0", "nan", "inf", "abc"])
def test_duration_must_be_positive_finite_seconds(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _simulate(capsys, *BALANCE, "--duration", value, "--out", str(tmp_path))
    assert exit_info.value.code == 2
    assert "argument --duration" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_writable_dir_creates_missing_folders_and_names_a_bad_one(tmp_path):
    from toolkit.errors import ScenarioError
    from toolkit.paths import writable_dir

    nested = tmp_path / "a" / "b"
    assert writable_dir(nested, ScenarioError) == nested and nested.is_dir()
    assert list(nested.iterdir()) == []   # the probe file leaves no trace
    with pytest.raises(ScenarioError, match=r"output folder /proc/no_such_dir/x: No such file "
                                            r"or directory; choose a writable folder with --out"):
        writable_dir("/proc/no_such_dir/x", ScenarioError)


def test_an_unforeseen_filesystem_error_is_one_line_naming_the_file(tmp_path, capsys,
                                                                    monkeypatch):
    from toolkit.commands import simulate as simulate_command

    def disk_full(args):
        raise OSError(28, "No space left on device", str(tmp_path / "E3_pd.npz"))

    monkeypatch.setattr(simulate_command, "run", disk_full)
    assert main(["simulate", *BALANCE, "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err == (f"toolkit simulate: error: {tmp_path / 'E3_pd.npz'}: No space left on device; "
                   "check the path, its permissions and the free disk space\n")
