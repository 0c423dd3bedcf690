"""toolkit tune: the optimal gain of a first-order loop in closed form, constraints checked by
plain simulation, the written parameter set, and one-line errors for bad specs."""

import math
import textwrap
import tomllib

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.errors import SensitivityError
from toolkit.tune import load_spec, tune

A, B, Q, R, DT = 1.0, 1.0, 1.0, 0.1, 0.01

LOOP = textwrap.dedent('''
    from toolkit import Model
    from toolkit.blocks import Constant, Gain, PlantBlock, Saturation, Sum
    from toolkit.diagram import Diagram


    def plant():
        m = Model("FirstOrder")
        a, b = m.parameter("a", {a}), m.parameter("b", {b})
        x, u = m.state("x", start=1.0), m.input("u")
        m.der(x, -a * x + b * u)
        m.output("y", x)
        return m.finalize()


    def loop():
        d = Diagram("first_order_loop", {dt}, integrator="euler")
        d.add(PlantBlock("plant", plant()), Constant("r", 0.0), Sum("e", "+-"), Gain("k", 1.0))
        d.connect("r.y", "e.u1")
        d.connect("plant.y", "e.u2")
        d.connect("e.y", "k.u")
        d.connect("k.y", "plant.u")
        return d


    def limited_loop():
        d = Diagram("first_order_limited", {dt}, integrator="euler")
        d.add(PlantBlock("plant", plant()), Constant("r", 0.0), Sum("e", "+-"), Gain("k", 1.0),
              Saturation("limit", -1.5, 1.5))
        d.connect("r.y", "e.u1")
        d.connect("plant.y", "e.u2")
        d.connect("e.y", "k.u")
        d.connect("k.y", "limit.u")
        d.connect("limit.y", "plant.u")
        return d
''').format(a=A, b=B, dt=DT)

SPEC = '''
description = "LQR gain of a first-order loop"
diagram = "loop.py:loop"
duration = 20.0

[parameters]
"k.k" = {{ min = 0.1, max = 20.0 }}

[[objective]]
metric = "ise(plant.y)"
weight = {q}

[[objective]]
metric = "ise(k.y)"
weight = {r}
{extra}
[solver]
tol = 1e-12
{solver}
'''


def write(tmp_path, extra="", solver="", spec=None, loop=LOOP):
    (tmp_path / "loop.py").write_text(loop)
    path = tmp_path / "tune.toml"
    path.write_text(spec if spec is not None else
                    SPEC.format(q=Q, r=R, extra=extra, solver=solver))
    return path


def discrete_lqr_gain() -> float:
    """k minimising Σ dt (q x² + r u²) of x+ = (1 − dt a) x + dt b u, u = −k x (scalar DARE)."""
    a, b, q, r = 1 - DT * A, DT * B, DT * Q, DT * R
    c = r - a * a * r - q * b * b
    p = (-c + math.sqrt(c * c + 4 * b * b * q * r)) / (2 * b * b)
    return a * p * b / (r + b * b * p)


def test_tune_finds_the_closed_form_optimal_gain(tmp_path):
    lines = []
    result = tune(load_spec(write(tmp_path)), report=lines.append)
    k_star = discrete_lqr_gain()
    assert abs(result.theta[0] - k_star) <= 1e-6
    assert result.objective_after < result.objective_before
    assert any("iteration   0  objective" in line and "constraint violation" in line
               for line in lines)
    # the plain simulation agrees with the AD objective at the optimum
    check = result.checks[0]
    plain = Q * check.after["ise(plant.y)"] + R * check.after["ise(k.y)"]
    assert plain == pytest.approx(result.objective_after, rel=1e-12)


def test_constraints_hold_in_a_plain_simulation_and_smoothing_is_reported(tmp_path):
    extra = '''
[[constraint]]
metric = "softpeak(k.y, beta=40)"
max = 1.5
'''
    result = tune(load_spec(write(tmp_path, extra, "starts = 2\nseed = 3")), report=lambda s: None)
    assert result.feasible and len(result.starts) == 2
    ((run, metric, value, ok, exact, exact_ok),) = result.constraint_checks
    assert metric == "softpeak(k.y, beta=40)" and ok and exact_ok
    assert exact <= value <= 1.5 + 1e-6           # softpeak ≥ peak: conservative
    assert result.theta[0] < discrete_lqr_gain()  # the limit is active: |u(0)| = k x0 ≤ 1.5
    assert any("smoothed stand-in for peak(k.y)" in note for note in result.notes)


def test_a_constraint_holds_on_every_experiment_it_applies_to(tmp_path):
    for name, duration in (("short", 2.0), ("long", 20.0)):
        (tmp_path / f"{name}.toml").write_text(f"duration = {duration}\nsample_time = {DT}\n")
    extra = """
[[constraint]]
metric = "final(plant.y)"
max = 1e-4
"""
    spec = SPEC.format(q=Q, r=R, extra=extra, solver="").replace(
        "duration = 20.0", 'experiments = ["short.toml", "long.toml"]')
    result = tune(load_spec(write(tmp_path, spec=spec)), report=lambda s: None)
    checks = {run: (value, ok) for run, _, value, ok, _, _ in result.constraint_checks}
    assert set(checks) == {"short", "long"} and all(ok for _, ok in checks.values())
    # x(2 s) = (1 − dt (a + b k))^200 ≤ 1e-4 needs k ≥ 3.5, above the unconstrained optimum
    assert checks["short"][0] == pytest.approx(1e-4, rel=1e-3)
    assert result.theta[0] > discrete_lqr_gain()


def test_nonsmooth_blocks_are_named_in_the_notes(tmp_path):
    spec = SPEC.format(q=Q, r=R, extra="", solver="max_iter = 5").replace(
        "loop.py:loop", "loop.py:limited_loop")
    result = tune(load_spec(write(tmp_path, spec=spec)), report=lambda s: None)
    assert result.nonsmooth == {"limit": {"min/max": 2}}
    assert any(note.startswith("non-smooth blocks") and "limit" in note for note in result.notes)


def test_cli_writes_a_loadable_parameter_set_and_the_comparison(tmp_path, capsys):
    path = write(tmp_path)
    out = tmp_path / "out"
    assert main(["tune", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "objective (AD)" in printed and "k.k" in printed
    tuned = tomllib.loads((out / "tune_parameters.toml").read_text())
    assert abs(tuned["parameters"]["k.k"] - discrete_lqr_gain()) <= 1e-6
    assert (out / "tune_comparison.png").stat().st_size > 0
    # the written set loads as the start of the next tuning run and of a sensitivity
    assert main(["sensitivity", f"{tmp_path / 'loop.py'}:loop", "--duration", "20",
                 "--metric", "ise(plant.y)", "--wrt", "k.k", "--values",
                 str(out / "tune_parameters.toml")]) == 0
    assert f"{discrete_lqr_gain():.6g}" in capsys.readouterr().out


@pytest.mark.parametrize("extra, parameters, message", [
    ("", '"k.kk" = { min = 0.0, max = 1.0 }', r"tune.toml:\d+: .*no parameter 'k.kk'"),
    ("", '"e.signs" = { min = 0.0, max = 1.0 }', r"tune.toml:\d+: .*structural"),
    ("", '"k.k" = { min = 2.0, max = 1.0 }', r"tune.toml:\d+: parameter 'k.k': infeasible "
                                             r"bounds, min 2 > max 1"),
    ("", '"k.k" = { min = 2.0, max = 3.0 }', r"tune.toml:\d+: parameter 'k.k': start 1 lies "
                                             r"outside its bounds"),
    ('[[constraint]]\nmetric = "peak(nothing.y)"\nmax = 1.0\n', '"k.k" = { min = 0.1 }',
     r"tune.toml:\d+: run 'first_order_loop': metric peak\(nothing.y\): .*no signal"),
    ('[[constraint]]\nmetric = "peek(k.y)"\nmax = 1.0\n', '"k.k" = { min = 0.1 }',
     r"tune.toml:\d+: metric 'peek\(k.y\)': unknown kind 'peek' \(did you mean 'peak'\?\)"),
    ('[[constraint]]\nmetric = "peak(k.y)"\nmin = 2.0\nmax = 1.0\n', '"k.k" = { min = 0.1 }',
     r"min 2 > max 1, no value can satisfy it"),
    ("", '"plant.a" = { min = -5000.0, max = 1.0, start = -1000.0 }',
     r"tune.toml:\d+: the objective is not finite at the start: .*became non-finite"),
])
def test_bad_specs_are_one_line_errors(tmp_path, extra, parameters, message):
    spec = SPEC.format(q=Q, r=R, extra=extra, solver="").replace(
        '"k.k" = { min = 0.1, max = 20.0 }', parameters)
    with pytest.raises(SensitivityError, match=message) as info:
        tune(load_spec(write(tmp_path, spec=spec)), report=lambda s: None)
    assert "\n" not in str(info.value)


def test_cli_error_is_one_line_and_writes_nothing(tmp_path, capsys):
    spec = SPEC.format(q=Q, r=R, extra="", solver="").replace('"k.k"', '"k.gain"')
    out = tmp_path / "out"
    assert main(["tune", str(write(tmp_path, spec=spec)), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("toolkit tune: error: ") and "\n" not in err
    assert not out.exists() or not any(out.iterdir())
