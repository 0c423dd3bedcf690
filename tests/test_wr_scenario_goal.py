"""A path reference ends at its own heading: a goal heading for it is refused, not ignored."""

import math

import pytest

from toolkit.errors import ScenarioError
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.model.scenario import SCENARIO_DIR, load_scenario


def _copy(tmp_path, source, old, new, name="goal.toml"):
    text = (SCENARIO_DIR / source).read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path, text.replace(old, new)


def test_a_goal_heading_for_a_path_is_refused_with_file_line_and_key(tmp_path):
    path, text = _copy(tmp_path, "E4.toml", "goal = [2.0, 2.0]", "goal = [2.0, 2.0, 45.0]")
    line = text.splitlines().index("goal = [2.0, 2.0, 45.0]") + 1
    with pytest.raises(ScenarioError, match=rf"goal.toml:{line}: reference.goal = \[2.0, 2.0, "
                                            r"45.0\] gives a goal heading, but kind = \"path\" "
                                            r"ends at the heading the path leaves.*write goal = "
                                            r"\[2.0, 2.0\]"):
        load_scenario(path)


def test_a_path_goal_is_x_and_y(tmp_path):
    s = load_scenario("E3")
    assert s.goal == (2.0, 2.0, None) and s.metadata()["goal"] == [2.0, 2.0, None]
    path, _ = _copy(tmp_path, "E3.toml", "goal = [2.0, 2.0]", 'goal = [2.0, "north"]')
    with pytest.raises(ScenarioError, match=r"field 'reference.goal' must be a list of two numbers "
                                            r"\[x, y\] for kind = \"path\""):
        load_scenario(path)


def test_straight_references_keep_their_goal_heading():
    assert load_scenario("E3lit").goal[2] == pytest.approx(math.pi / 4)
    assert load_scenario("E1").goal[2] == pytest.approx(math.pi / 4)


def test_a_path_scenario_builds_and_its_heading_reference_is_the_feasible_heading():
    build = fig1.assemble("E3", "pd")
    reference = build.diagram.blocks[fig1.REFERENCE]
    assert reference.path is not None and "phi_r" in reference.discrete_states
