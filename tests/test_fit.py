"""toolkit fit: measured data in, exact-Jacobian least squares, uncertainty, identifiability,
validation, a parameter file other commands read, and one clear line for each bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.fit import fit, load_spec
from toolkit.fit.data import FitError, read_data
from toolkit.fit.problem import build_problem, model_target
from toolkit.model import Model
from toolkit.models.drivetrain.calibration import bench

HERE = Path(bench.__file__).resolve().parent
SPEC = HERE / "motor_and_load.toml"


@pytest.fixture(scope="module")
def result():
    return fit(SPEC)


def test_the_worked_example_recovers_the_bench_parameters_within_their_intervals(result):
    ci = result.intervals()
    for i, name in enumerate(result.names):
        assert ci[i, 0] <= bench.TRUE[name] <= ci[i, 1], (name, ci[i], bench.TRUE[name])
        # fitted from the datasheet defaults, 10-33 % away
        assert abs(result.solution.start[i] - bench.TRUE[name]) > 0.08 * bench.TRUE[name]
    assert result.identifiability.rank == 3
    assert 0.8 < result.residual_variance < 1.2        # sigma are the true noise levels
    assert {s.data for s in result.validation} == {"validation"}
    assert all(0.8 < s.normalized_rms < 1.2 for s in result.validation)
    assert result.solution.tangent_runs <= 10


def test_the_jacobian_is_that_of_the_residuals():
    problem = build_problem(load_spec(SPEC))
    theta = problem.start
    r, jac = problem.residual_jacobian(theta)
    for j in range(theta.size):
        h = 1e-6 * theta[j]
        step = np.zeros_like(theta)
        step[j] = h
        fd = (problem.residual(theta + step) - problem.residual(theta - step)) / (2 * h)
        assert np.max(np.abs(fd - jac[:, j])) < 1e-6 * np.max(np.abs(jac[:, j]))


def test_the_bench_csv_files_are_reproduced_by_their_script(tmp_path):
    for path in bench.write(tmp_path):
        assert path.read_bytes() == (HERE / path.name).read_bytes(), path.name


def test_the_command_writes_the_set_that_simulate_reads(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["fit", str(SPEC), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "identifiability: rank 3 of 3" in text and "validation on held-out data" in text
    names = sorted(p.name for p in out.iterdir())
    assert names == ["motor_and_load_parameters.toml", "motor_and_load_plant_parameters.toml",
                     "motor_and_load_report.txt", "motor_and_load_step_response.png",
                     "motor_and_load_validation.png"]
    from toolkit.models.drivetrain.plant import drivetrain_plant
    from toolkit.parameters import load_parameter_file

    values = load_parameter_file(out / "motor_and_load_parameters.toml", drivetrain_plant())
    assert values.keys() == bench.TRUE.keys()
    assert all(abs(values[k] - v) < 0.02 * v for k, v in bench.TRUE.items())
    assert main(["simulate", "drivetrain", "--params", str(out / "motor_and_load_parameters.toml"),
                 "--duration", "0.01", "--out", str(tmp_path / "sim"), "--no-progress"]) == 0
    # the same values for the speed loop around the plant
    from toolkit.commands.linearize import diagram_parameters
    from toolkit.packages import find_runnable

    loop = find_runnable("drivetrain:speed_loop").runnable(None).flatten()
    plant = diagram_parameters(out / "motor_and_load_plant_parameters.toml", loop)
    assert plant == {f"plant.{k}": v for k, v in values.items()}


def _decay_model():
    m = Model("Decay")
    a = m.parameter("a", 1.0, unit="1/s", min=0.0)
    b = m.parameter("b", 2.0, unit="1", min=0.0)
    x = m.state("x", start=0.0, unit="V")
    u = m.input("u", unit="V")
    m.der(x, -a * b * x + u)
    return m.finalize()


def test_two_parameters_that_enter_only_as_a_product_are_named(tmp_path):
    t = np.arange(0, 2.001, 0.01)
    x = 1.0 / 3.0 * (1 - np.exp(-3.0 * np.clip(t - 0.1, 0, None)))   # a·b = 3, u steps to 1
    x += np.random.default_rng(0).normal(0, 0.002, t.size)
    u = np.where(t >= 0.1 - 1e-12, 1.0, 0.0)
    lines = ["time,u [V],x [V]"] + [f"{a:.2f},{b:g},{c:.6g}" for a, b, c in zip(t, u, x)]
    (tmp_path / "decay.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "decay.toml").write_text(
        'model = "decay"\n[parameters]\n"a" = { min = 0.1, max = 10.0 }\n'
        '"b" = { min = 0.1, max = 10.0 }\n[[output]]\nsignal = "x"\nsigma = 0.002\n'
        '[[data]]\nfile = "decay.csv"\ninputs = { u = "hold" }\n')
    res = fit(tmp_path / "decay.toml", target=model_target(_decay_model(), 0.01))
    ident = res.identifiability
    assert ident.rank == 1 and set(ident.unidentifiable) == {"a", "b"}
    assert ident.null_directions == (
        ident.null_directions[0],) and "only a·b is determined" in ident.null_directions[0]
    assert "not identifiable" in res.table()
    assert np.isnan(res.correlation).all()
    assert abs(res.theta[0] * res.theta[1] - 3.0) < 0.05


def test_irregular_times_missing_values_plain_header_and_parquet_read_alike(tmp_path):
    csv = tmp_path / "plain.csv"
    csv.write_text("time [s],motor.v [V],load.w [rad/s],motor.l.i\n0.0,0,0.1,\n0.0013,12,,0.5\n"
                   "0.0031,12,0.7,0.9\n")
    data = read_data(csv)
    assert data.signals["load.w"].time.tolist() == [0.0, 0.0031]
    assert data.signals["motor.l.i"].time.tolist() == [0.0013, 0.0031]
    assert data.signals["load.w"].unit == "rad/s" and data.signals["motor.l.i"].unit is None
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({"time": [0.0, 0.0013, 0.0031], "motor.v": [0.0, 12.0, 12.0],
                      "load.w": [0.1, None, 0.7], "motor.l.i": [None, 0.5, 0.9]})
    table = table.cast(pa.schema([pa.field(n, pa.float64(), metadata=(
        {"unit": u} if u else None)) for n, u in
        (("time", "s"), ("motor.v", "V"), ("load.w", "rad/s"), ("motor.l.i", None))]))
    pq.write_table(table, tmp_path / "same.parquet")
    other = read_data(tmp_path / "same.parquet")
    for name, sig in data.signals.items():
        assert np.array_equal(sig.time, other.signals[name].time)
        assert np.array_equal(sig.values, other.signals[name].values)
        assert sig.unit == other.signals[name].unit


def test_a_fit_on_irregular_samples_with_gaps_recovers_the_parameters(tmp_path):
    text = (HERE / "step_response.csv").read_text().splitlines()
    rows = [i for i, line in enumerate(text) if line[:1].isdigit()]
    for n, i in enumerate(rows):     # every third current sample and every fifth speed missing
        cells = text[i].split(",")
        if n % 3 == 1:
            cells[3] = ""
        if n % 5 == 2:
            cells[4] = ""
        text[i] = ",".join(cells)
    (tmp_path / "step_response.csv").write_text("\n".join(text) + "\n")
    shutil.copy(HERE / "validation.csv", tmp_path)
    shutil.copy(SPEC, tmp_path)
    res = fit(tmp_path / SPEC.name)
    counts = {s.signal: s.count for s in res.stats}
    assert counts == {"motor.l.i": 301 - 100, "load.w": 301 - 60}
    ci = res.intervals()
    assert all(ci[i, 0] <= bench.TRUE[n] <= ci[i, 1] for i, n in enumerate(res.names))


def test_multiple_shooting_and_a_start_value_reach_the_single_shooting_optimum(tmp_path,
                                                                               result):
    for f in ("step_response.csv", "validation.csv"):
        shutil.copy(HERE / f, tmp_path)
    spec = tmp_path / SPEC.name
    spec.write_text(SPEC.read_text().replace("starts = 1", "starts = 1\nsegments = 3"))
    shot = fit(spec)
    assert shot.solution.shooting is not None
    assert np.allclose(shot.theta, result.theta, rtol=1e-5)
    assert np.allclose(shot.standard_errors, result.standard_errors, rtol=1e-3)
    spec.write_text(SPEC.read_text().replace(
        "[[output]]", '[start_values]\n"load.w" = { min = -5.0, max = 5.0 }\n\n[[output]]', 1))
    started = fit(spec)
    assert started.names == ("motor.R", "motor.k", "load.J", "start.load.w")
    lo, hi = started.intervals()[3]
    assert lo <= 0.0 <= hi                  # the bench starts at rest
    (tmp_path / "fitted.toml").write_text(started.toml())   # the start value as a comment only
    from toolkit.models.drivetrain.plant import drivetrain_plant
    from toolkit.parameters import load_parameter_file

    assert list(load_parameter_file(tmp_path / "fitted.toml", drivetrain_plant())) == [
        "motor.R", "motor.k", "load.J"]
    assert "# estimated start.load.w = " in started.toml()


def test_several_starts_are_seeded_and_keep_the_best(tmp_path):
    spec = tmp_path / SPEC.name
    for f in ("step_response.csv", "validation.csv"):
        shutil.copy(HERE / f, tmp_path)
    spec.write_text(SPEC.read_text().replace("starts = 1", "starts = 3"))
    one, two = fit(spec), fit(spec)
    assert len(one.solution.starts) == 3
    assert [c for _, c, _ in one.solution.starts] == [c for _, c, _ in two.solution.starts]
    assert one.solution.cost == min(c for _, c, _ in one.solution.starts)


# ------------------------------------------------------------------------------ bad input
def _edit_csv(text: str, row: int, column: int, value: str) -> str:
    lines = text.splitlines()
    data = [i for i, line in enumerate(lines) if line[:1].isdigit()]
    cells = lines[data[row]].split(",")
    cells[column] = value
    lines[data[row]] = ",".join(cells)
    return "\n".join(lines) + "\n"


CSV = (HERE / "step_response.csv").read_text()
BAD = {
    "unknown column": (lambda s: s, lambda c: c.replace("time,motor.v,load_torque.tau,motor.l.i,"
                                                        "load.w", "time,motor.v,load_torque.tau,"
                                                        "motor.l.i,load.ww"),
                       r"step_response.csv: column 'load.ww' is no signal of Drivetrain "
                       r"\(did you mean 'load.w'\?\)"),
    "unknown output": (lambda s: s.replace('signal = "load.w"', 'signal = "load.v"'), None,
                       r"motor_and_load.toml:15: 'load.v' is no state or output of model "
                       r"Drivetrain"),
    "wrong unit": (lambda s: s, lambda c: c.replace("(measured) [A]", "(measured) [mA]"),
                   r"step_response.csv, column 'motor.l.i': the data are in \[mA\], the model's "
                   r"output motor.l.i in \[A\]; convert the column to \[A\]"),
    "non-monotone time": (lambda s: s, lambda c: _edit_csv(c, 40, 0, "0.0380"),
                          r"step_response.csv:48: time 0.038 s does not increase"),
    "NaN": (lambda s: s, lambda c: _edit_csv(c, 7, 4, "nan"),
            r"step_response.csv:15: column 'load.w' is NaN; leave the cell empty"),
    "shorter than the experiment": (
        lambda s: s.replace('name = "step_response"', 'name = "step_response"\nduration = 0.5'),
        None, r"data set 'step_response' lasts 0.3 s .*shorter than its experiment's duration "
              r"0.5 s"),
    "bounds exclude the start": (
        lambda s: s.replace('"motor.R" = { min = 0.1, max = 10.0 }',
                            '"motor.R" = { min = 1.5, max = 10.0 }'),
        None, r"motor_and_load.toml:6: 'motor.R' starts at 1 \(the model's value\), outside its "
              r"bounds \[1.5, 10\]"),
    "given start outside the bounds": (
        lambda s: s.replace('"motor.k" = { min = 0.005, max = 0.5 }',
                            '"motor.k" = { min = 0.005, max = 0.5, start = 0.9 }'),
        None, r"motor_and_load.toml:7: 'motor.k': the start 0.9 is outside its bounds"),
    "start values of a diagram": (
        lambda s: s.replace('model = "drivetrain"', 'model = "drivetrain:speed_loop"').replace(
            "[[output]]", '[start_values]\n"load.w" = { min = 0.0, max = 1.0 }\n\n[[output]]', 1),
        None, r"motor_and_load.toml: drivetrain:speed_loop is a diagram; start values to "
              r"estimate and multiple shooting \(segments > 1\) need a model"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_clear_line_and_nothing_is_written(case, tmp_path, capsys):
    edit_spec, edit_csv, message = BAD[case]
    (tmp_path / SPEC.name).write_text(edit_spec(SPEC.read_text()))
    (tmp_path / "step_response.csv").write_text(edit_csv(CSV) if edit_csv else CSV)
    shutil.copy(HERE / "validation.csv", tmp_path)
    out = tmp_path / "out"
    code = main(["fit", str(tmp_path / SPEC.name), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert len(err.splitlines()) == 1 and err.startswith("toolkit fit: error: "), err
    import re

    assert re.search(message, err), err
    assert not out.exists() or not any(out.iterdir())


def test_a_missing_parquet_reader_names_the_extra(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def refuse(name, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", refuse)
    with pytest.raises(FitError, match=r"pip install 'toolkit\[parquet\]'"):
        read_data(tmp_path / "x.parquet")


def test_a_diagram_is_fitted_from_what_simulate_wrote(tmp_path):
    from toolkit.packages import find_runnable
    from toolkit import simulate

    flat = find_runnable("drivetrain:speed_loop").runnable(None).flatten()
    res = simulate(flat, duration=0.4, p={"plant.load.J": 5e-3}, record=["plant.speed"],
                   progress=False)
    res.to_csv(tmp_path / "loop.csv")          # the toolkit's own CSV: commented header, units
    (tmp_path / "loop.toml").write_text(
        'model = "drivetrain:speed_loop"\n[parameters]\n"plant.load.J" = { min = 1e-4, max = 1.0 }'
        '\n[[output]]\nsignal = "plant.speed.load.w"\nsigma = 0.1\n[[data]]\nfile = "loop.csv"\n')
    fitted = fit(tmp_path / "loop.toml")
    assert fitted.problem.target.model is None
    assert abs(fitted.theta[0] - 5e-3) < 1e-6 * 5e-3
    assert fitted.solution.start[0] == 3e-3
    toml = fitted.toml()
    assert '"plant.load.J" = ' in toml and "model =" not in toml
    from toolkit.commands.linearize import diagram_parameters

    (tmp_path / "fitted.toml").write_text(toml)
    assert abs(diagram_parameters(tmp_path / "fitted.toml", flat)["plant.load.J"] - 5e-3) < 1e-8


@pytest.mark.parametrize("text, message", [
    ("time,a\n0,1\n0.1\n", r"bad.csv:3: 1 cells, the header has 2"),
    ("time,a\n0,1\n0.1,x\n", r"bad.csv:3: column 'a' holds 'x', not a number"),
    ("time,a,a\n0,1,2\n", r"bad.csv: column 'a' appears twice"),
    ("when,a\n0,1\n", r"bad.csv: no time column"),
    ("time [ms],a\n0,1\n", r"bad.csv: the time column is in \[ms\]; give it in seconds"),
    ("# only a comment\n", r"bad.csv: no header row"),
    ("time,a\n,1\n", r"bad.csv:2: the time is missing"),
])
def test_a_malformed_csv_is_refused_with_its_line(tmp_path, text, message):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(FitError, match=message):
        read_data(tmp_path / "bad.csv")


def test_a_nan_in_parquet_is_refused_and_a_null_is_missing(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"time": [0.0, 0.1], "a": [1.0, None]}), tmp_path / "ok.parquet")
    assert read_data(tmp_path / "ok.parquet").signals["a"].time.tolist() == [0.0]
    pq.write_table(pa.table({"time": [0.0, 0.1], "a": [1.0, float("nan")]}),
                   tmp_path / "bad.parquet")
    with pytest.raises(FitError, match=r"bad.parquet: row 1: column 'a' is NaN; write a null"):
        read_data(tmp_path / "bad.parquet")


def test_the_t_quantile_of_the_intervals():
    from toolkit.fit.report import t_quantile_975

    # Student's t, 97.5 % (tables): exact up to 4 degrees of freedom, then the expansion
    for dof, value, tol in ((1, 12.7062, 1e-4), (4, 2.7764, 1e-4), (5, 2.5706, 3e-3),
                            (10, 2.2281, 2e-4), (30, 2.0423, 1e-4), (599, 1.96393, 1e-5)):
        assert abs(t_quantile_975(dof) - value) < tol, dof


def test_a_record_on_a_logger_clock_fits_like_one_from_zero(tmp_path, result):
    lines = []
    for line in (HERE / "step_response.csv").read_text().splitlines():
        if line[:1].isdigit():
            t, rest = line.split(",", 1)
            line = f"{float(t) + 1000.0:.4f},{rest}"
        lines.append(line)
    (tmp_path / "step_response.csv").write_text("\n".join(lines) + "\n")
    shutil.copy(HERE / "validation.csv", tmp_path)    # each record on its own clock
    shutil.copy(SPEC, tmp_path)
    shifted = fit(tmp_path / SPEC.name)
    assert np.allclose(shifted.theta, result.theta, rtol=1e-6)
    assert shifted.stats[0].time[0] == 1000.0


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("[solver]", "[solverr]"),
     r"motor_and_load.toml:\d+: field 'solverr': unknown key in a fit spec \(did you mean "
     r"'solver'\?\)"),
    (lambda s: s.replace("sigma = 0.05 ", "sigma = -0.05 "),
     r"motor_and_load.toml:12: field 'output\[0\].sigma' must be > 0"),
    (lambda s: s.replace("sigma = 0.05 ", "sigma = 0.05\nweight = 2.0 "),
     r"motor_and_load.toml:11: give sigma \(noise level\) or weight, not both"),
    (lambda s: s.replace('"motor.v" = "hold", "load_torque.tau" = "hold" }\n\n[[data]]',
                         '"motor.v" = "held", "load_torque.tau" = "hold" }\n\n[[data]]'),
     r"field 'data\[0\].inputs.\"motor.v\"' must be hold or linear"),
    (lambda s: s.replace('"motor.R" = { min = 0.1, max = 10.0 }',
                         '"motor.R" = { min = 10.0, max = 0.1 }'),
     r"motor_and_load.toml:6: 'motor.R': min = 10 is not below max = 0.1"),
    (lambda s: s.replace("max_iter = 50", "max_iter = 0"),
     r"field 'solver.max_iter' must be >= 1"),
    (lambda s: s.replace('use = "validation"', 'use = "fit"').replace(
        'name = "step_response"', 'name = "validation"'),
     r"two data sets are named 'validation'"),
])
def test_a_bad_spec_is_refused_with_its_line(tmp_path, edit, message):
    (tmp_path / SPEC.name).write_text(edit(SPEC.read_text()))
    with pytest.raises(FitError, match=message):
        load_spec(tmp_path / SPEC.name)


def test_the_docs_list_every_field_of_the_spec():
    from toolkit.fit.spec import FIT_FILE
    from toolkit.schema import describe

    text = (Path(__file__).resolve().parents[1] / "docs" / "fit.md").read_text(encoding="utf-8")
    section = text.split("## Every field of the spec\n")[1].split("\n## ")[0]
    table = [line for line in section.splitlines() if line.startswith("| `")]
    assert table == describe(FIT_FILE)
