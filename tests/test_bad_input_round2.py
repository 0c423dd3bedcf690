"""Bad input of the second round (issue 17, items 8, 13, 14, 16): sweep, sensitivity, tune,
view and list given a model, too many runs, misspelt names, empty or missing files, NaN, a
full disk. Each is a one-line refusal before anything runs, or is handled.

The diagram is test_batch's first-order loop x' = k (r - x); the model test_sensitivity's
mass–spring–damper, in a file of the user's own.
"""

from __future__ import annotations

import math
import subprocess
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from toolkit.cli import main
from toolkit.errors import CodegenError, SensitivityError
from toolkit.viz import rerun as tvr
from toolkit.viz.rerun import RerunError

MODEL = textwrap.dedent('''
    from pathlib import Path

    from test_sensitivity import mass_spring_damper as msd   # x, v; m, c, s; input f
    from toolkit import Model


    def with_lost_set():
        m = Model("Decay")
        a = m.parameter("a", 1.0)
        x = m.state("x", start=1.0)
        m.der(x, -a * x)
        m.parameter_set("slow", Path(__file__).parent / "slow.toml")   # never written
        return m.finalize()
''')

METRIC = '''
[metrics.x_peak]
reduce = "max_abs"
signal = "x.y"
'''

SWEEP = '''duration = 0.2
runs = 3
[random."k.k"]
distribution = "uniform"
low = 1.0
high = 3.0
''' + METRIC


@pytest.fixture()
def diagram() -> str:
    return f"{Path(__file__).with_name('test_batch.py')}:first_order"


@pytest.fixture()
def model(tmp_path) -> Path:
    path = tmp_path / "msd.py"
    path.write_text(MODEL)
    return path


def _sweep_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    return path


def _refused(capsys, argv, *parts: str) -> str:
    """Run the CLI, expect exit 1 and one error line holding every one of ``parts``."""
    assert main([str(a) for a in argv]) == 1
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    last = err.splitlines()[-1]
    for part in parts:
        assert part in last, last
    return last


# ------------------------------------------------------------------ 8: a model, not a diagram
def test_sweep_runs_a_model_alone_and_says_how_it_names_it(model, tmp_path, capsys):
    file = _sweep_file(tmp_path, '''duration = 1.0
[grid]
"plant.s" = [1.0, 4.0]
[metrics.x_final]
reduce = "final"
signal = "plant.out_x"
''')
    out = tmp_path / "out"
    assert main(["sweep", f"{model}:msd", str(file), "--workers", "0", "--out", str(out)]) == 0
    assert "'msd' is a model: it runs alone" in capsys.readouterr().err
    rows = pq.read_table(out / "results.parquet").to_pylist()
    from toolkit.open_loop import simulate_model
    from toolkit.packages import load_file

    plant = load_file(f"{model}:msd").model("msd")
    for row in rows:
        alone = simulate_model(plant, duration=1.0, sample_time=1e-3,
                               parameters={"s": row["plant.s"]})
        assert row["x_final"] == alone["x"][-1, 0]   # the same compiled run, bit for bit


def test_sensitivity_of_a_model_alone_matches_its_open_loop_diagram(model, tmp_path, capsys):
    (tmp_path / "loop.py").write_text(f'''from toolkit.open_loop import open_loop_diagram
from toolkit.packages import load_file


def loop():
    return open_loop_diagram(load_file("{model}:msd").model("msd"), 1e-3)
''')
    argv = ["--duration", "1", "--metric", "ise(plant.out_x)", "--wrt", "plant.m,plant.s",
            "--no-progress"]
    assert main(["sensitivity", f"{model}:msd", *argv]) == 0
    out, err = capsys.readouterr()
    assert "'msd' is a model: it runs alone" in err and "plant.m" in out
    assert main(["sensitivity", f"{tmp_path / 'loop.py'}:loop", *argv]) == 0
    assert capsys.readouterr().out == out


def test_tune_builds_its_runs_on_a_model_alone(model, tmp_path):
    from toolkit.tune import build_runs, load_spec

    spec = tmp_path / "tune.toml"
    spec.write_text(f'''diagram = "{model}:msd"
duration = 0.5
[parameters]
"plant.c" = {{ min = 0.1, max = 5.0 }}
[[objective]]
metric = "ise(plant.out_x)"
''')
    notes = []
    runs = build_runs(load_spec(spec), note=notes.append)
    assert len(runs) == 1 and runs[0][1].flat.name == "MassSpringDamper_open_loop"
    assert runs[0][1].n_steps == 500 and len(notes) == 1 and "plant.NAME" in notes[0]


# ------------------------------------------------------------------------ 13: tracebacks
def test_a_sweep_too_big_for_the_memory_is_refused_before_it_allocates(diagram, tmp_path,
                                                                       capsys, monkeypatch):
    import importlib

    # the module (the package exports a function of the same name)
    monkeypatch.setattr(importlib.import_module("toolkit.simulation"), "available_memory",
                        lambda: 2**30)
    file = _sweep_file(tmp_path, SWEEP)
    started = time.perf_counter()
    _refused(capsys, ["sweep", diagram, file, "--workers", "0", "--out", tmp_path / "out",
                      "--runs", "10000000"], "a sweep of 10,000,000 runs", "of memory",
             "1.0 GiB are available", "sweep fewer runs")
    assert time.perf_counter() - started < 60
    assert not (tmp_path / "out").exists()


def test_the_verify_time_limit_grows_with_the_file_and_a_timeout_is_one_line(tmp_path, capsys,
                                                                              monkeypatch):
    assert tvr.viewer.verify_timeout(240 * 2**20) >= 60 + 240   # at 1 MiB/s, the slowest seen
    rrd = tmp_path / "run.rrd"
    from toolkit.result import SignalInfo, SimResult

    t = np.arange(10) * 0.1
    tvr.log_results({"a": SimResult(t, {"x.y": t[:, None]}, {"x.y": SignalInfo("x.y", ("x.y",), ("",))},
                                    {"sample_time": 0.1})}, rrd)
    seen = {}

    def slow(argv, **kw):
        seen["timeout"] = kw["timeout"]
        raise subprocess.TimeoutExpired(argv, kw["timeout"])

    monkeypatch.setattr(tvr.viewer.subprocess, "run", slow)
    _refused(capsys, ["view", rrd, "--verify"], "run.rrd: rerun rrd verify did not finish "
             "within 60 s")
    assert seen["timeout"] == pytest.approx(tvr.viewer.verify_timeout(rrd.stat().st_size))


# ----------------------------------------------------------------- 14: silently accepted
def test_a_misspelt_objective_is_refused_before_the_first_run(diagram, tmp_path, capsys):
    file = _sweep_file(tmp_path, 'objective = "x_peek"\n' + SWEEP)
    _refused(capsys, ["sweep", diagram, file, "--workers", "0", "--out", tmp_path / "out"],
             "sweep.toml:1: objective: 'x_peek' is not a column", "did you mean 'x_peak'")
    assert not (tmp_path / "out").exists()


def test_a_misspelt_package_metric_is_refused_before_the_sweep_runs(tmp_path, capsys):
    file = _sweep_file(tmp_path, '''duration = 0.2
objective = "max_abs_xx"
[grid]
"plant.m_pole" = [0.1, 0.2]
''')
    _refused(capsys, ["sweep", "cart_pole:balance", "initial_tilt", file, "--workers", "0",
                      "--out", tmp_path / "out"], "'max_abs_xx' is not a column",
             "did you mean 'max_abs_x'")
    assert not (tmp_path / "out").exists()


def test_resume_on_a_folder_without_a_sweep_is_refused(diagram, tmp_path, capsys):
    (tmp_path / "out").mkdir()
    _refused(capsys, ["sweep", diagram, _sweep_file(tmp_path, SWEEP), "--workers", "0",
                      "--out", tmp_path / "out", "--resume"],
             "holds no sweep (no sweep.json)", "without --resume")
    assert list((tmp_path / "out").iterdir()) == []


def test_keep_worst_without_an_objective_is_refused_before_running(diagram, tmp_path, capsys):
    _refused(capsys, ["sweep", diagram, _sweep_file(tmp_path, SWEEP), "--workers", "0",
                      "--out", tmp_path / "out", "--keep", "worst:2"],
             "--keep worst:2 ranks the runs by the sweep file's objective",
             'add objective = "METRIC"', "x_peak")
    assert not (tmp_path / "out").exists()


def test_an_empty_recording_fails_verify(tmp_path, capsys):
    (tmp_path / "empty.rrd").write_bytes(b"")
    _refused(capsys, ["view", tmp_path / "empty.rrd", "--verify"], "an empty file (0 bytes)")


def test_list_check_loads_every_parameter_set(model, capsys):
    assert main(["list", "--check", "--file", f"{model}:with_lost_set"]) == 1
    err = capsys.readouterr().err
    assert "model 'with_lost_set': parameter set 'slow'" in err and "slow.toml" in err


def test_an_empty_file_option_is_refused(capsys):
    _refused(capsys, ["list", "--file", ""], "'' is not FILE.py:FACTORY")


# ------------------------------------------------------------------ 16: misleading messages
def test_a_folder_given_to_view_is_called_a_folder(tmp_path, capsys):
    (tmp_path / "run.rrd").write_bytes(b"")
    _refused(capsys, ["view", tmp_path, "--verify"], "is a folder, not a recording",
             "run.rrd")


@pytest.mark.parametrize("option", ["beta=nan", "beta=inf", "beta=-1", "eps=nan", "target=nan"])
def test_a_non_finite_metric_option_is_refused_where_it_is_written(option):
    from toolkit.sensitivity import parse_metric

    with pytest.raises(SensitivityError, match=r"metric 'softpeak\(x.y, " + option
                       + r"\)'|metric 'iae\(x.y, eps=nan\)'"):
        parse_metric(f"{'iae' if 'eps' in option else 'softpeak'}(x.y, {option})")
    assert parse_metric("ise(x.y, stop=inf)").option("stop") == math.inf   # an open window


def test_a_nan_in_a_values_file_is_reported_there(diagram, tmp_path, capsys):
    values = tmp_path / "values.toml"
    values.write_text('[parameters]\n"k.k" = nan\n')
    _refused(capsys, ["sensitivity", diagram, "--duration", "0.5", "--metric", "ise(x.y)",
                      "--wrt", "k.k", "--values", values, "--no-progress"],
             f"{values}:2: parameter 'k.k' = nan is not a number (NaN)")


def test_a_misspelt_objective_at_keep_time_says_it_is_misspelt():
    import pyarrow as pa

    from toolkit.sweep.outputs import choose, keep_spec
    from toolkit.sweep.spec import SweepError

    table = pa.Table.from_pylist([{"run": 0, "status": "ok", "x_peak": 0.3}])
    with pytest.raises(SweepError, match=r"the objective 'x_peek' is not a column of the "
                       r"table \(did you mean 'x_peak'\?\)"):
        choose(table, keep_spec("worst:1"), "x_peek", ["x_peak"])


def test_a_keep_filter_on_no_column_is_refused_before_the_first_run(diagram, tmp_path, capsys):
    _refused(capsys, ["sweep", diagram, _sweep_file(tmp_path, SWEEP), "--workers", "0",
                      "--out", tmp_path / "out", "--keep", "nosuch>1"],
             "--keep nosuch>1: 'nosuch' is not a column")
    assert not (tmp_path / "out").exists()


def test_a_full_disk_while_compiling_is_reported_as_a_full_disk(tmp_path):
    from toolkit.codegen import compile_object

    cc = tmp_path / "cc"
    cc.write_text('#!/bin/sh\ncase "$1" in --version) echo "cc 1"; exit 0;; esac\n'
                  'echo "cc1: fatal error: error writing to /tmp/ccA1.s: No space left on '
                  'device" >&2\nexit 1\n')
    cc.chmod(0o755)
    source = tmp_path / "a.c"
    source.write_text("int f(void) { return 1; }\n")
    with pytest.raises(CodegenError, match=r"^the disk is full \(OSError ENOSPC, No space left "
                       r"on device\) at /tmp/ccA1.s: compiling .*a.c could not write there"):
        compile_object(source, cc=str(cc))


def test_a_full_disk_while_a_sweep_writes_is_reported_with_the_path(diagram, tmp_path, capsys,
                                                                     monkeypatch):
    import errno
    import os

    import pyarrow.parquet

    file = _sweep_file(tmp_path, SWEEP)
    out = tmp_path / "out"
    assert main(["sweep", diagram, str(file), "--workers", "0", "--out", str(out)]) == 0
    for part in sorted((out / "parts").glob("part-*.parquet"))[1:]:
        part.unlink()   # as if the sweep had been killed
    capsys.readouterr()

    def full(table, where, **kw):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pyarrow.parquet, "write_table", full)
    _refused(capsys, ["sweep", diagram, file, "--workers", "0", "--out", out, "--resume"],
             f"cannot write {out / 'parts'}/part-", "the disk is full (OSError ENOSPC",
             "then complete the sweep with --resume")
    assert not [p for p in (out / "parts").iterdir() if p.name.startswith(".")]
