"""The schema layer: key positions of TOML texts and the declarative field tables."""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

from toolkit.errors import ScenarioError
from toolkit.schema import (Array, Field, Positions, SchemaError, Table, describe, field_path,
                            load, read)

ROOT = Path(__file__).resolve().parents[1]

TRICKY = '''\
title = "a [table] = and # not a comment"
"quoted key" = 1
dotted.key.here = 2          # comment [x]
multi = """
[not_a_table]
x = 1
"""
literal = 'C:\\path'
list = [
  1,   # one
  [2, 3],
  { a = 4, "b.c" = { d = 5 } },
]

[plain]
k = 'it''s'

[[aot]]
name = "first"
[aot.sub]
v = 1
[[aot.inner]]
w = 2
[[aot.inner]]
w = 3

[[aot]]
name = "second"
inline = { x = 1, y = [1, 2] }
'''


def test_positions_cover_tables_arrays_of_tables_dotted_and_inline_keys():
    pos = Positions(TRICKY)
    lines = TRICKY.splitlines()

    def at(text: str) -> int:
        return next(i for i, line in enumerate(lines, 1) if line.startswith(text))

    assert pos.exact(("title",)) == 1
    assert pos.exact(("quoted key",)) == 2
    assert pos.exact(("dotted", "key", "here")) == 3 and pos.exact(("dotted",)) == 3
    assert pos.exact(("multi",)) == 4
    assert pos.exact(("literal",)) == at("literal")
    assert pos.exact(("list", 0)) == at("  1,")
    assert pos.exact(("list", 1, 1)) == at("  [2, 3]")
    assert pos.exact(("list", 2, "b.c", "d")) == at("  { a = 4")
    assert pos.exact(("not_a_table",)) is None and pos.exact(("x",)) is None
    assert pos.exact(("plain", "k")) == at("k = ")
    first, second = [i for i, line in enumerate(lines, 1) if line == "[[aot]]"]
    assert pos.exact(("aot", 0)) == first and pos.exact(("aot", 1)) == second
    assert pos.exact(("aot", 1, "name")) == second + 1
    assert pos.exact(("aot", 0, "sub", "v")) == at("v = 1")
    assert pos.exact(("aot", 0, "inner", 1, "w")) == at("w = 3")
    assert pos.exact(("aot", 1, "inline", "y", 1)) == at("inline =")
    # a key without a line of its own falls back to its nearest ancestor
    assert pos.line(("aot", 1, "missing")) == second
    assert pos.line(("nothing",)) is None


def test_positions_of_crlf_text_and_spaced_headers():
    text = ("a = 1\r\n[ t . \"u v\" ]\r\nk = \"x\"  # c\r\n[[ arr ]]\r\nz = [\r\n 1,\r\n 2 ]\r\n"
            "w = \'\'\'\r\nq = 1\r\n\'\'\'\r\n[[arr]]\r\nz = 3\r\n")
    assert tomllib.loads(text)["arr"][0]["w"] == "q = 1\n"
    assert Positions(text).lines == {
        ("a",): 1, ("t",): 2, ("t", "u v"): 2, ("t", "u v", "k"): 3, ("arr",): 4, ("arr", 0): 4,
        ("arr", 0, "z"): 5, ("arr", 0, "z", 0): 6, ("arr", 0, "z", 1): 7, ("arr", 0, "w"): 8,
        ("arr", 1): 11, ("arr", 1, "z"): 12}


def _leaves(data, path=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield path + (k,)
            yield from _leaves(v, path + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield path + (i,)
            yield from _leaves(v, path + (i,))


@pytest.mark.parametrize("path", sorted(
    str(p.relative_to(ROOT)) for folder in ("models", "tests", "toolkit")
    for p in (ROOT / folder).rglob("*.toml")))
def test_every_key_of_every_shipped_toml_has_its_line(path):
    text = (ROOT / path).read_text(encoding="utf-8")
    pos = Positions(text)
    lines = text.splitlines()
    for key in _leaves(tomllib.loads(text)):
        line = pos.exact(key)
        assert line is not None, key
        if isinstance(key[-1], str):  # the key's own name is on its line (or its header's)
            assert re.search(re.escape(key[-1]).replace(r"\ ", " "), lines[line - 1]) or \
                key[-1] in lines[line - 1].replace('"', ""), (key, lines[line - 1])


OBSTACLE = Table("[[obstacle]]", (
    Field("x", float, required=True, unit="m"),
    Field("y", float, required=True, unit="m"),
    Field("radius", float, required=True, min=0.0, exclusive_min=True, unit="m"),
))


@dataclass(frozen=True)
class _Run:
    duration: float
    mode: str
    obstacle: list
    gains: list
    options: dict


SCHEMA = Table("a test file", (
    Field("duration", float, required=True, min=0.0, exclusive_min=True, unit="s"),
    Field("mode", str, default="hybrid", choices=("position", "force", "hybrid")),
    Field("obstacle", Array(OBSTACLE), default=[]),
    Field("gains", list, items=float, length=3, default=[1.0, 2.0, 3.0]),
    Field("options", Table("[options]", values=Field("", (float, str))), default={}),
), make=_Run)

GOOD = """\
duration = 2
mode = "force"

[[obstacle]]
x = 0.5
y = 1
radius = 0.2

[[obstacle]]
x = 1.0
y = 2.0
radius = 0.1

[options]
alpha = 3
beta = "b"
"""


def _file(tmp_path, text: str) -> Path:
    path = tmp_path / "f.toml"
    path.write_text(text)
    return path


def test_load_gives_typed_values_with_defaults(tmp_path):
    run = load(_file(tmp_path, GOOD), SCHEMA)
    assert run == _Run(2.0, "force", [{"x": 0.5, "y": 1.0, "radius": 0.2},
                                      {"x": 1.0, "y": 2.0, "radius": 0.1}],
                       [1.0, 2.0, 3.0], {"alpha": 3.0, "beta": "b"})
    assert isinstance(run.duration, float) and isinstance(run.obstacle[0]["y"], float)
    assert load(_file(tmp_path, "duration = 1.0\n"), SCHEMA).mode == "hybrid"


@pytest.mark.parametrize("old, new, line, message", [
    ("radius = 0.1", "radus = 0.1", 12,
     r"field 'obstacle\[1\]\.radus': unknown key in \[\[obstacle\]\] \(did you mean 'radius'\?\)"
     r"; known keys: x, y, radius"),
    ("radius = 0.1", "radius = -0.1", 12, r"field 'obstacle\[1\]\.radius' must be > 0 \[m\], "
     r"got -0.1"),
    ("y = 2.0", "y = 'up'", 11, r"field 'obstacle\[1\]\.y' must be a number \[m\], got 'up'"),
    ("y = 2.0\n", "", 9, r"field 'obstacle\[1\]\.y' is missing: \[\[obstacle\]\] needs y = a "
     r"number \[m\]"),
    ('mode = "force"', 'mode = "forse"', 2, r"field 'mode' = 'forse' is not one of position, "
     r"force, hybrid \(did you mean 'force'\?\)"),
    ("duration = 2", "duration = inf", 1, r"field 'duration' must be a finite number \[s\]"),
    ("duration = 2", "duration = 2\ngains = [1, 2]", 2,
     r"field 'gains' must be a list of 3 numbers, got \[1, 2\]"),
    ("duration = 2", "duration = 2\ngains = [1, true, 2]", 2,
     r"field 'gains' must be a list of 3 numbers"),
    ("beta = \"b\"", "beta = [1]", 16, r"field 'options\.beta' must be a number or a string"),
    ("duration = 2", "duraton = 2", 1, r"field 'duraton': unknown key in a test file \(did you "
     r"mean 'duration'\?\)"),
])
def test_errors_name_file_line_and_field_path(tmp_path, old, new, line, message):
    path = _file(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ScenarioError, match=rf"^{re.escape(str(path))}:{line}: {message}") as info:
        read(path, SCHEMA, error=ScenarioError)
    assert "\n" not in str(info.value)


def test_missing_required_top_level_field_and_default_error_class(tmp_path):
    path = _file(tmp_path, 'mode = "force"\n')
    with pytest.raises(SchemaError, match=rf"^{re.escape(str(path))}: field 'duration' is "
                       r"missing: a test file needs duration = a number \[s\]"):
        load(path, SCHEMA)
    with pytest.raises(SchemaError, match=r"nope.toml: file not found"):
        load(tmp_path / "nope.toml", SCHEMA)
    with pytest.raises(SchemaError, match=r"f.toml: malformed TOML: .*line 1"):
        load(_file(tmp_path, "x = = 1\n"), SCHEMA)


def test_check_hook_and_document_positions(tmp_path):
    schema = Table("a file", (
        Field("low", float), Field("high", float,
                                   check=lambda v: "must be below 10" if v >= 10 else None)))
    path = _file(tmp_path, "low = 1\n\nhigh = 12\n")
    with pytest.raises(SchemaError, match=rf"{re.escape(str(path))}:3: field 'high' must be "
                       r"below 10$"):
        read(path, schema)
    doc = read(_file(tmp_path, "low = 1\n\nhigh = 2\n"), schema)
    assert doc.values == {"low": 1.0, "high": 2.0}
    assert doc.where("high") == f"{path}:3" and doc.line("low") == 1
    assert str(doc.error(("high",), "too close")) == f"{path}:3: too close"


def test_field_path_and_docs_rows():
    assert field_path(("random", "plant.m", "low")) == 'random."plant.m".low'
    assert field_path(("obstacle", 2, "x")) == "obstacle[2].x"
    rows = describe(SCHEMA)
    assert "| `duration` | a number, > 0 | required | s |  |" in rows
    assert any(r.startswith("| `obstacle[].radius` |") for r in rows)
    assert any(r.startswith("| `options.NAME` | a number or a string |") for r in rows)


# ------------------------------------------------------------------------------ the readers
def _lines_of(text: str, start: str) -> list[int]:
    return [i for i, line in enumerate(text.splitlines(), 1) if line.startswith(start)]


def _refused(reader, error, tmp_path, text: str, old: str, new: str, line: int, message: str):
    """``reader`` of ``text`` with ``old`` replaced by ``new`` raises ``error`` with the one-line
    message ``file:line: message`` (a regular expression)."""
    assert old in text
    path = _file(tmp_path, text.replace(old, new, 1))
    with pytest.raises(error, match=rf"^{re.escape(str(path))}:{line}: {message}") as info:
        reader(path)
    assert "\n" not in str(info.value)


def test_scenario_obstacle_keys_get_their_own_line(tmp_path):
    from toolkit.models.wheeled_robot.scenario import SCENARIO_DIR, load_scenario

    text = (SCENARIO_DIR / "E4.toml").read_text()
    second = _lines_of(text, "[[obstacle]]")[1]
    bad = text.splitlines()
    radius = next(i for i in range(second, len(bad)) if bad[i].startswith("radius"))
    bad[radius] = bad[radius].replace("radius", "radios")
    path = _file(tmp_path, "\n".join(bad) + "\n")
    with pytest.raises(ScenarioError, match=rf"^{re.escape(str(path))}:{radius + 1}: field "
                       r"'obstacle\[1\]\.radios': unknown key in \[\[obstacle\]\] \(did you mean "
                       r"'radius'\?\); known keys: x, y, radius$"):
        load_scenario(path)
    del bad[radius]
    path = _file(tmp_path, "\n".join(bad) + "\n")
    with pytest.raises(ScenarioError, match=rf"^{re.escape(str(path))}:{second}: field "
                       r"'obstacle\[1\]\.radius' is missing: \[\[obstacle\]\] needs radius = a "
                       r"number \[m\]$"):
        load_scenario(path)


def test_scenario_e2_reads_as_before():
    import math

    from toolkit.models.wheeled_robot.scenario import DEFAULT_OPTIONS, load_scenario

    s = load_scenario("E2")
    assert (s.name, s.mode, s.selection, s.duration, s.sample_time, s.reference) == \
        ("E2", "force", "scalar", 10.0, 0.001, "step")
    assert s.start == (0.0, 0.0, 0.0) and s.goal == (2.0, 2.0, math.radians(45.0))
    assert (s.ramp_time, s.stiffness, s.influence_width) == (5.0, 100.0, 0.3)
    assert s.desired_normal_force == 2.8284271247461903
    assert s.force_setpoint == (2.0, 2.0, math.radians(45.0))
    assert [(o.x, o.y, o.radius) for o in s.obstacles] == [(1.2, 1.2, 0.2)]
    assert s.options == DEFAULT_OPTIONS and list(s.options) == list(DEFAULT_OPTIONS)
    assert all(type(s.options[k]) is type(v) for k, v in DEFAULT_OPTIONS.items())


def test_tuning_spec_entry_keys_get_their_own_line(tmp_path):
    from toolkit.errors import SensitivityError
    from toolkit.tune import load_spec

    text = (ROOT / "models/wheeled_robot/tuning/pd.toml").read_text()
    line = text.splitlines().index("weight = 0.01") + 1
    _refused(load_spec, SensitivityError, tmp_path, text, "weight = 0.01", "wieght = 0.01", line,
             r"field 'objective\[1\]\.wieght': unknown key in \[\[objective\]\] "
             r"\(did you mean 'weight'\?\); known keys: metric, weight, "
             r"experiments$")
    line = text.splitlines().index("min = 0.0") + 1
    _refused(load_spec, SensitivityError, tmp_path, text, "min = 0.0\n", "min = 'zero'\n", line,
             r"field 'constraint\[0\]\.min' must be a number, got 'zero'$")


def test_tuning_spec_pd_reads_as_before():
    from toolkit.tune import load_spec

    spec = load_spec(ROOT / "models/wheeled_robot/tuning/pd.toml")
    path = ROOT / "models/wheeled_robot/tuning/pd.toml"
    assert (spec.diagram, spec.experiments, spec.duration) == \
        ("wheeled_robot:fig1", ("E1", "E3", "E4"), None)
    assert spec.parameters["fuzzy_position.K_P0"] == {
        "min": 500.0, "max": 10000.0, "start": None, "where": f"{path}:9"}
    assert spec.parameters["enn_force.enable"]["start"] == 0.0
    assert [(t.metric.text, t.weight, t.experiments, t.where) for t in spec.objective] == [
        ("ise(errors.e_P)", 1.0, None, f"{path}:18"),
        ("ise(errors.e_F)", 0.01, ("E3", "E4"), f"{path}:22")]
    (c,) = spec.constraints
    assert (c.lower, c.upper, c.experiments, c.where) == (0.0, float("inf"), ("E3", "E4"),
                                                         f"{path}:27")
    assert spec.solver == {"starts": 2, "seed": 0, "max_iter": 30, "tol": 1e-8,
                           "mode": "adjoint"}
    assert list(spec.solver) == ["starts", "seed", "max_iter", "tol", "mode"]


CONNECTIONS = """\
description = "a plant under a controller"
step_size = 0.001
stop_time = 2

[[participant]]
fmu = "msd.fmu"
substeps = 3
validate = false
[participant.start]
k = 5

[[participant]]
name = "ctrl"
diagram = "ctrl.py:pi"
[participant.parameters]
"kp.k" = 12.0

[[connection]]
from = "msd.fmu:x"
to = "ctrl:y"
"""


def test_connection_file_reads_as_before_and_entry_keys_get_their_line(tmp_path):
    from toolkit.errors import FmiError
    from toolkit.fmi.connections import ConnectionSpec, ParticipantSpec, load_connections

    (tmp_path / "msd.fmu").write_bytes(b"")
    path = _file(tmp_path, CONNECTIONS)
    setup = load_connections(path)
    assert (setup.description, setup.step_size, setup.stop_time, setup.start_time) == \
        ("a plant under a controller", 0.001, 2.0, 0.0)
    assert setup.participants == (
        ParticipantSpec("msd", 5, (tmp_path / "msd.fmu").resolve(), substeps=3, validate=False,
                        start={"k": 5.0}),
        ParticipantSpec("ctrl", 12, diagram=f"{(tmp_path / 'ctrl.py').resolve()}:pi",
                        parameters={"kp.k": 12.0}))
    assert setup.connections == (ConnectionSpec(("msd", "x"), ("ctrl", "y"), 19, 20),)
    _refused(load_connections, FmiError, tmp_path,
             CONNECTIONS, 'name = "ctrl"', 'name = "ctrl"\nsubstep = 2', 14,
             r"field 'participant\[1\]\.substep': unknown key in "
             r"\[\[participant\]\] \(did you mean 'substeps'\?\)")
    _refused(load_connections, FmiError, tmp_path,
             CONNECTIONS, '"kp.k" = 12.0', '"kp.k" = nan', 16,
             r"field 'participant\[1\]\.parameters\.\"kp\.k\"' must be a finite "
             r"number")
    _refused(load_connections, FmiError, tmp_path, CONNECTIONS, 'to = "ctrl:y"', 'to = "ctrl"', 20,
             r"to = 'ctrl' is not 'PARTICIPANT:VARIABLE'")


def test_sweep_file_reads_as_before():
    from toolkit.sweep.spec import Axis, MetricSpec, load_sweep

    path = ROOT / "models/drivetrain/sweeps/load_variation.toml"
    spec = load_sweep(path)
    assert (spec.runs, spec.seed, spec.sampling, spec.objective, spec.duration) == \
        (64, 5, "latin_hypercube", "ise", None)
    assert (spec.package_metrics, spec.record, spec.batch_size, spec.variants) == \
        (True, (), None, ())
    assert spec.axes == (
        Axis("plant.load.J", "random", (), "uniform", {"low": -0.5, "high": 2.0}, "scale", 9),
        Axis("plant.shaft.c", "random", (), "uniform", {"low": -0.3, "high": 0.3}, "scale", 15),
        Axis("plant.motor.R", "random", (), "uniform", {"low": -0.3, "high": 0.3}, "scale", 21))
    assert spec.metrics == (MetricSpec("peak_speed", "plant.speed", "max", line=27),
                            MetricSpec("peak_current", "plant.current", "max_abs", line=31))
    assert spec.where("high", "random") == f"{path}:12" and spec.where("seed") == f"{path}:5"


def test_sweep_variant_keys_and_bracketed_axes_get_their_own_line(tmp_path):
    from toolkit.sweep.spec import SweepError, load_sweep

    text = (ROOT / "models/wheeled_robot/sweeps/robustness_E4.toml").read_text()
    lines = text.splitlines()
    spec = load_sweep(_file(tmp_path, text))
    assert [v.line for v in spec.variants] == [lines.index('name = "pd"') + 1,
                                               lines.index('name = "enn_fpd"') + 1]
    axis = next(a for a in spec.axes if a.key == "force_field.obstacles[0]")
    assert axis.line == lines.index('[random."force_field.obstacles[0]"]   # obstacle 1, x of '
                                    'the centre [m]: uniform ±5 cm') + 1
    line = lines.index('name = "enn_fpd"') + 2
    _refused(load_sweep, SweepError, tmp_path,
             text, 'name = "enn_fpd"', 'name = "enn_fpd"\ndiagrm = "x"', line,
             r"field 'variant\[1\]\.diagrm': unknown key in \[\[variant\]\] "
             r"\(did you mean 'diagram'\?\); known keys: name, diagram, set$")
    _refused(load_sweep, SweepError, tmp_path,
             text, '"enn_force.enable" = 1.0 }', '"enn_force.enable" = "on" }', line,
             r"field 'variant\[1\]\.set\.\"enn_force\.enable\"' must be a number "
             r"or a list")


# ------------------------------------------------------------------------------ the docs page
DOCS = ROOT / "docs" / "toml-files.md"


def _page() -> str:
    from toolkit.experiment import EXPERIMENT_FILE
    from toolkit.fmi.connections import CONNECTION_FILE
    from toolkit.models.wheeled_robot.scenario import SCENARIO_FILE
    from toolkit.parameters import PARAMETER_FILE
    from toolkit.schema import reference
    from toolkit.sweep.spec import SWEEP_FILE
    from toolkit.tune import TUNE_FILE

    return reference({
        "Parameter files": ("toolkit.parameters.load_parameter_file", PARAMETER_FILE),
        "Experiments": ("toolkit.experiment.load_experiment", EXPERIMENT_FILE),
        "Sweeps": ("toolkit.sweep.spec.load_sweep", SWEEP_FILE),
        "Tuning specs": ("toolkit.tune.load_spec", TUNE_FILE),
        "Connection files (co-simulation)": ("toolkit.fmi.connections.load_connections",
                                             CONNECTION_FILE),
        "Wheeled-robot scenarios": ("toolkit.models.wheeled_robot.scenario.load_scenario",
                                    SCENARIO_FILE),
    })


def test_the_docs_page_is_generated_from_the_field_tables():
    assert DOCS.read_text(encoding="utf-8") == _page(), \
        "regenerate docs/toml-files.md: python tests/test_schema.py"



def test_experiment_reads_as_before_and_input_table_keys_get_their_line(tmp_path):
    from toolkit.errors import ExperimentError
    from toolkit.experiment import Experiment, InputTable, load_experiment

    path = ROOT / "models/cart_pole/experiments/force_disturbance.toml"
    exp = load_experiment(path, package="cart_pole")
    text = path.read_text()
    assert exp == Experiment(
        "force_disturbance", path,
        "balanced pole, a 10 N push on the cart for 0.1 s at t = 1 s", "cart_pole", "balance",
        5.0, 0.001, {}, {}, {"F_dist": InputTable((0.0, 1.0, 1.1), (0.0, 10.0, 0.0), "hold")},
        "cart_pole", text)
    assert exp.where("F_dist", "inputs") == f"{path}:7" and exp.where("model") == f"{path}:2"
    _refused(load_experiment, ExperimentError, tmp_path,
             text, "value = [0.0, 10.0, 0.0]", "value = [0.0, '10', 0.0]", 9,
             r"field 'inputs\.F_dist\.value' must be a list of numbers")
    _refused(load_experiment, ExperimentError, tmp_path,
             text, 'interpolation = "hold"', 'interpolaton = "hold"', 10,
             r"field 'inputs\.F_dist\.interpolaton': unknown key in an input "
             r"table \(did you mean 'interpolation'\?\)")


def test_parameter_file_reads_as_before(tmp_path):
    from toolkit.models.wheeled_robot import plant as wr
    from toolkit.parameters import load_parameter_file

    plant = wr.wheeled_robot_plant()
    path = _file(tmp_path, "description = 'two'\nmodel = 'WheeledRobot'\n[parameters]\n"
                 "r = 1\nm = 0.25\n")
    values = load_parameter_file(path, plant)
    assert values == {"r": 1.0, "m": 0.25} and all(type(v) is float for v in values.values())


def test_key_line_of_quoted_dotted_and_sub_table_keys():
    from toolkit.parameters import key_line

    text = '[parameters]\n"k.k" = 1\nplant.m = 2\n[inputs.F]\ntime = [0]\n'
    assert key_line(text, "k.k", "parameters") == 2
    assert key_line(text, "plant.m", "parameters") == 3
    assert key_line(text, "inputs.F") == 4 and key_line(text, "F", "inputs") == 4
    assert key_line(text, "time", "inputs") is None


if __name__ == "__main__":
    DOCS.write_text(_page(), encoding="utf-8")
