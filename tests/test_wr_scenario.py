"""Scenario files: every shipped one loads; bad files give errors naming the key and line."""

import math

import pytest

from toolkit.errors import ScenarioError
from toolkit.models.wheeled_robot.model.scenario import SCENARIO_DIR, available, load_scenario


def test_shipped_scenarios_cover_the_experiments():
    assert {"E1", "E2", "E3", "E4", "E3rc", "E4rc", "E3lit"} <= set(available())


def test_e4_contents_match_the_spec():
    s = load_scenario("E4")
    assert s.mode == "hybrid" and s.selection == "scalar" and s.reference == "path"
    assert [(o.x, o.y, o.radius) for o in s.obstacles] == [(0.6, 0.65, 0.2), (1.4, 1.35, 0.2)]
    assert s.desired_clearance == pytest.approx(0.30 - 2 * math.sqrt(2) / 100, abs=1e-15)
    assert s.start == (0.0, 0.0, None)  # heading of the first path segment
    assert s.goal == (2.0, 2.0, None)   # a path ends at its own heading (no goal heading)
    assert s.n_steps == 8000
    assert s.options["enn_learning_rate"] == 0.002


def test_e2_force_setpoint_is_table_ii():
    s = load_scenario("E2")
    assert s.force_setpoint == pytest.approx((2.0, 2.0, math.pi / 4))


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_copied_scenario_with_a_third_obstacle_loads(tmp_path):
    text = (SCENARIO_DIR / "E4.toml").read_text() + "\n[[obstacle]]\nx = 1.8\ny = 0.5\nradius = 0.1\n"
    s = load_scenario(_write(tmp_path, text))
    assert len(s.obstacles) == 3 and s.obstacles[2].radius == 0.1


def test_unknown_key_names_file_line_and_suggestion(tmp_path):
    text = (SCENARIO_DIR / "E3.toml").read_text().replace("ramp_time = 5.0", "ramp_tme = 5.0")
    p = _write(tmp_path, text)
    line = text.splitlines().index("ramp_tme = 5.0") + 1
    with pytest.raises(ScenarioError, match=rf"s.toml:{line}: field 'reference.ramp_tme': unknown key "
                                            r"in \[reference\] \(did you mean 'ramp_time'\?\)"):
        load_scenario(p)


def test_unknown_option_and_wrong_type(tmp_path):
    base = (SCENARIO_DIR / "E1.toml").read_text()
    with pytest.raises(ScenarioError, match=r"field 'options.enn_learning_rat': unknown key.*did you "
                       r"mean 'enn_learning_rate'"):
        load_scenario(_write(tmp_path, base + "\n[options]\nenn_learning_rat = 0.1\n"))
    with pytest.raises(ScenarioError, match=r":\d+: field 'options.h_ff' must be true or false"):
        load_scenario(_write(tmp_path, base + "\n[options]\nh_ff = 1.0\n", "t.toml"))


def test_bad_values(tmp_path):
    base = (SCENARIO_DIR / "E1.toml").read_text()
    with pytest.raises(ScenarioError, match=r"s.toml:\d+: field 'duration' must be > 0 \[s\]"):
        load_scenario(_write(tmp_path, base.replace("duration = 10.0", "duration = -1.0")))
    with pytest.raises(ScenarioError, match=r"field 'mode' = 'hybird' is not one of .*did you mean 'hybrid'"):
        load_scenario(_write(tmp_path, base.replace('mode = "position"', 'mode = "hybird"')))
    with pytest.raises(ScenarioError, match=r"field 'reference.goal' must be a list of three numbers"):
        load_scenario(_write(tmp_path, base.replace("goal = [2.0, 2.0, 45.0]", "goal = [2.0, 2.0]")))
    forced = base.replace('mode = "position"', 'mode = "force"') + (
        "\n[force]\nsetpoint = [2.0, 2.0, 45.0]\n")
    with pytest.raises(ScenarioError,
                       match=r"mode = 'force' needs at least one \[\[obstacle\]\] to push"):
        load_scenario(_write(tmp_path, forced))


def test_malformed_toml_and_unknown_name(tmp_path):
    with pytest.raises(ScenarioError, match=r"s.toml: malformed TOML: .*line 2"):
        load_scenario(_write(tmp_path, 'name = "x"\nmode = = "force"\n'))
    with pytest.raises(ScenarioError, match=r"unknown scenario 'E5'.*shipped scenarios: E1"):
        load_scenario("E5")
    with pytest.raises(ScenarioError, match=r"nope.toml: file not found"):
        load_scenario(tmp_path / "nope.toml")


def test_ramp_time_with_a_step_reference_is_refused(tmp_path):
    text = (SCENARIO_DIR / "E1.toml").read_text().replace('kind = "step"',
                                                         'kind = "step"\nramp_time = 2.0')
    line = text.splitlines().index("ramp_time = 2.0") + 1
    with pytest.raises(ScenarioError, match=rf"s.toml:{line}: reference.ramp_time has no effect "
                                            r"with kind = \"step\""):
        load_scenario(_write(tmp_path, text))
