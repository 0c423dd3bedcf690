"""The robot's body: wheel contact points, footprint circle, their clearances, keep_body_clear."""

import math

import numpy as np
import pytest

from toolkit.errors import ScenarioError
from toolkit.models.wheeled_robot.model import body
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.model.scenario import SCENARIO_DIR, load_scenario
from toolkit.result import SignalInfo, SimResult


def test_wheel_contact_points_sit_half_a_track_beside_the_axle():
    q = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, math.pi / 2]])
    right, left = body.wheel_contact_points(q, 0.5)
    np.testing.assert_allclose(right, [[1.0, 1.75], [0.25, 0.0]], atol=1e-15)
    np.testing.assert_allclose(left, [[1.0, 2.25], [-0.25, 0.0]], atol=1e-15)


def test_clearances_to_each_obstacle_surface_and_a_grown_one():
    points = np.array([[0.0, 0.0], [3.0, 4.0]])
    obstacles = [(3.0, 0.0, 1.0), (0.0, 0.0, 0.5)]
    np.testing.assert_allclose(body.clearances(points, obstacles), [[2.0, -0.5], [3.0, 4.5]])
    np.testing.assert_allclose(body.clearances(points, obstacles, grow=0.25),
                               [[1.75, -0.75], [2.75, 4.25]])


def _run(q, z, obstacles, radius=0.25, track=0.5):
    """A SimResult shaped like a Fig. 1 run: q (N×5), Z (N×3), metadata for the body."""
    q, z = np.asarray(q, float), np.asarray(z, float)
    info = {"q": SignalInfo("q", ("x", "y", "phi", "theta_R", "theta_L"), ("m",) * 5),
            "Z": SignalInfo("Z", ("x", "y", "phi"), ("m", "m", "rad"))}
    meta = {"scenario": {"obstacles": [list(o) for o in obstacles],
                         "options": {"body_radius": radius}},
            "robot": {"r": 0.3, "l": track, "d": 0.2}}
    return SimResult(np.arange(len(q)) * 1e-3, {"q": q, "Z": z}, info, meta)


def test_body_clearance_per_part_and_obstacle_by_hand():
    # Heading +x, axle at (0, 0): wheels at (0, ∓0.25), task point at (0.2, 0); an obstacle of
    # radius 0.1 at (0, 0.6) sees the left wheel 0.25 m closer than the axle.
    run = _run([[0, 0, 0, 0, 0], [0, 0.2, 0, 0, 0]], [[0.2, 0, 0], [0.2, 0.2, 0]],
               [(0.0, 0.6, 0.1)])
    clearance = body.body_clearance(run)
    assert clearance.minima["wheel_L"][0] == pytest.approx(0.6 - 0.2 - 0.25 - 0.1)
    assert clearance.minima["wheel_R"][0] == pytest.approx(0.6 - 0.2 + 0.25 - 0.1)
    assert clearance.minima["footprint"][0] == pytest.approx(0.6 - 0.2 - 0.1 - 0.25)
    assert clearance.minima["task_point"][0] == pytest.approx(math.hypot(0.2, 0.4) - 0.1)
    assert clearance.wheels == pytest.approx(0.05)
    summary = body.summary(run)
    assert summary["rho_min_wheel"] == pytest.approx(0.05) and not summary["body_collision"]
    assert summary["rho_min_body"] == pytest.approx(0.05)
    # a larger footprint touches the obstacle although the wheels do not
    assert body.summary(_run(run["q"], run["Z"], [(0.0, 0.6, 0.1)], radius=0.35))[
        "body_collision"]
    data = clearance.as_json()
    assert data["body_radius"] == 0.25 and data["obstacles"][0]["obstacle"] == [0.0, 0.6, 0.1]


def test_a_run_without_obstacles_has_no_body_clearance():
    summary = body.summary(_run([[0, 0, 0, 0, 0]], [[0.2, 0, 0]], []))
    assert math.isnan(summary["rho_min_wheel"]) and summary["body_collision"] is False


def test_body_signals_for_figures_hold_the_nearer_wheel():
    run = _run([[0, 0, 0, 0, 0]], [[0.2, 0, 0]], [(0.0, 0.6, 0.1), (0.0, -1.0, 0.1)])
    extended = body.with_body_signals(run)
    assert extended.info["clearance_wheels"].components == ("o0", "o1")
    np.testing.assert_allclose(extended["clearance_wheels"][0], [0.25, 0.65])
    assert "clearance_task" not in run      # the run itself is not changed


def test_avoidance_grows_obstacles_only_with_keep_body_clear():
    scenario = load_scenario("E3")
    assert body.avoidance_obstacles(scenario) == [(1.0, 1.05, 0.2)]
    kept = fig1.with_overrides(scenario, {"keep_body_clear": True, "body_radius": 0.3})
    assert body.avoidance_obstacles(kept) == [(1.0, 1.05, pytest.approx(0.5))]


def test_keep_body_clear_plans_around_the_grown_obstacle():
    build = fig1.assemble("E3", "pd", {"keep_body_clear": True})
    path = build.diagram.blocks[fig1.REFERENCE].path
    scenario = build.scenario
    expected = scenario.desired_clearance + scenario.options["body_radius"]
    assert path.clearance((1.0, 1.05, 0.2)) == pytest.approx(expected, abs=1e-9)


def test_bad_body_radius_names_the_file_line_or_the_override(tmp_path):
    text = (SCENARIO_DIR / "E3.toml").read_text() + "\n[options]\nbody_radius = -0.1\n"
    path = tmp_path / "neg.toml"
    path.write_text(text)
    line = text.splitlines().index("body_radius = -0.1") + 1
    with pytest.raises(ScenarioError, match=rf"neg.toml:{line}: option body_radius must be a "
                                            r"number >= 0"):
        load_scenario(path)
    with pytest.raises(ScenarioError, match=r"override body_radius must be a number >= 0"):
        fig1.with_overrides(load_scenario("E3"), {"body_radius": -1.0})
    with pytest.raises(ScenarioError, match=r"override keep_body_clear must be true or false"):
        fig1.with_overrides(load_scenario("E3"), {"keep_body_clear": 1.0})


@pytest.mark.parametrize("scenario", ["E3", "E4"])
def test_paper_avoidance_lets_the_inner_wheel_in_and_the_option_keeps_it_out(scenario):
    # The paper's avoidance protects the task point only: it keeps ρ_d, the inner wheel does not.
    plain = fig1.run(scenario, "pd", progress=False)
    measured = body.body_clearance(plain)
    assert measured.minimum("task_point") > 0.26
    assert measured.wheels < 0.0 and body.summary(plain)["body_collision"]
    kept = body.body_clearance(fig1.run(scenario, "pd", overrides={"keep_body_clear": True},
                                        progress=False))
    rho_d = load_scenario(scenario).desired_clearance
    # footprint ≥ ρ_d − d up to the tracking error (the task point tracks within millimetres)
    assert kept.minimum("footprint") > rho_d - 0.2 and kept.wheels > rho_d - 0.2


def test_simulate_prints_the_body_clearance_beside_the_task_point(tmp_path, capsys):
    """A user's three-obstacle scenario: the task point keeps its clearance ("collision no"),
    while the inner wheel runs almost 3 cm into the third obstacle; the run summary says both,
    with the numbers of :func:`body.summary` (as the report computes them)."""
    from toolkit.cli import main

    text = (SCENARIO_DIR / "E4.toml").read_text().replace('name = "E4"', 'name = "three"')
    scenario = tmp_path / "three.toml"
    scenario.write_text(text + "\n[[obstacle]]\nx = 1.85\ny = 1.62\nradius = 0.05\n")
    code = main(["simulate", str(scenario), "--controller", "pd", "--out", str(tmp_path),
                 "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0
    lines = {line.split()[0]: line.split()[1:] for line in out.splitlines()
             if line.startswith("  ")}
    assert lines["collision"] == ["no", "task", "point"]
    assert lines["body_collision"][0] == "yes"
    expected = body.summary(SimResult.load(tmp_path / "three_pd.npz"))
    assert expected["rho_min_task"] > 0.25 and -0.03 < expected["rho_min_wheel"] < -0.02
    for key, printed in (("rho_min", "rho_min_task"), ("rho_min_wheel", "rho_min_wheel"),
                         ("rho_min_body", "rho_min_body")):
        assert float(lines[key][0]) == pytest.approx(expected[printed], rel=1e-3), key
    assert " ".join(lines["rho_min_wheel"][1:]) == "m nearer wheel contact point"
    assert " ".join(lines["rho_min_body"][1:]) == "m footprint circle, radius 0.25 m"
