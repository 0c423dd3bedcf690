"""Path planner and reference time law of the wheeled robot (spec §2.6, §3, acceptance A9)."""

import math

import casadi as ca
import numpy as np
import pytest

from toolkit.errors import ScenarioError
from toolkit.models.wheeled_robot.model.force_field import desired_clearance
from toolkit.models.wheeled_robot.model.path import (CAPACITY_STEP, Arc, Line, PlannedPath,
                                               evaluate_path, min_jerk, path_reference,
                                               plan_path, sample_path, segment_slots,
                                               table_rows)

RHO_D = desired_clearance(100.0, 0.30, 2 * math.sqrt(2))
E3 = [(1.0, 1.05, 0.2)]
E4 = [(0.6, 0.65, 0.2), (1.4, 1.35, 0.2)]


def deg(angle):
    return math.degrees(angle)


def test_desired_clearance_is_the_spec_value():
    assert RHO_D == pytest.approx(0.27172, abs=5e-6)
    with pytest.raises(ScenarioError, match=r"f_nd = 40 N .* choose 0 <= f_nd < k_e\*rho0"):
        desired_clearance(100.0, 0.30, 40.0)


def test_e3_path_reproduces_the_spec_numbers():
    path = plan_path((0, 0), (2, 2), E3, RHO_D)
    assert path.length == pytest.approx(2.9646, abs=5e-5)
    first, arc, last = path.segments
    assert isinstance(first, Line) and isinstance(arc, Arc) and isinstance(last, Line)
    np.testing.assert_allclose(first.end, (1.2172, 0.6312), atol=5e-5)
    assert deg(first.heading) == pytest.approx(27.41, abs=5e-3)
    assert arc.centre == (1.0, 1.05) and arc.direction == 1          # counter-clockwise
    assert arc.radius == pytest.approx(0.47172, abs=5e-6)
    assert deg(arc.start_angle) == pytest.approx(-62.59, abs=5e-3)
    assert deg(arc.sweep) == pytest.approx(36.12, abs=5e-3)
    np.testing.assert_allclose(last.start, (1.4223, 0.8397), atol=5e-5)
    assert last.end == (2.0, 2.0)
    assert deg(last.heading) == pytest.approx(63.53, abs=5e-3)
    assert path.start_heading == pytest.approx(first.heading, abs=1e-15)


def test_e4_path_reproduces_the_spec_numbers():
    path = plan_path((0, 0), (2, 2), E4, RHO_D)
    assert path.length == pytest.approx(3.4467, abs=5e-5)
    kinds = [type(s) for s in path.segments]
    assert kinds == [Line, Arc, Line, Arc, Line]
    l1, a1, l2, a2, l3 = path.segments
    np.testing.assert_allclose(l1.end, (0.7226, 0.1945), atol=5e-5)
    np.testing.assert_allclose(l2.start, (1.0582, 0.7621), atol=5e-5)
    np.testing.assert_allclose(l2.end, (0.9418, 1.2379), atol=5e-5)
    np.testing.assert_allclose(l3.start, (1.2774, 1.8055), atol=5e-5)
    assert [round(deg(s.heading), 2) for s in (l1, l2, l3)] == [15.06, 103.75, 15.06]
    assert (a1.centre, a1.direction, round(deg(a1.start_angle), 2)) == ((0.6, 0.65), 1, -74.94)
    assert (a2.centre, a2.direction, round(deg(a2.start_angle), 2)) == ((1.4, 1.35), -1, -166.25)
    assert round(deg(abs(a1.sweep)), 2) == round(deg(abs(a2.sweep)), 2) == 88.68


@pytest.mark.parametrize("obstacles", [E3, E4], ids=["E3", "E4"])
def test_clearance_is_rho_d_on_the_arcs_and_the_path_is_c1(obstacles):
    path = plan_path((0, 0), (2, 2), obstacles, RHO_D)
    for obstacle in obstacles:
        assert path.clearance(obstacle) == pytest.approx(RHO_D, abs=1e-12)
    s = ca.SX.sym("s")
    point, tangent, _ = evaluate_path(path, s)
    f = ca.Function("p", [s], [point, tangent])
    breaks = path.breakpoints
    for k, segment in enumerate(path.segments):
        if isinstance(segment, Arc):
            ox, oy = segment.centre
            radius = next(o[2] for o in obstacles if (o[0], o[1]) == segment.centre)
            for sk in np.linspace(breaks[k], breaks[k + 1], 7):
                p = np.array(f(sk)[0]).ravel()
                assert math.hypot(p[0] - ox, p[1] - oy) - radius == pytest.approx(RHO_D, abs=1e-12)
    for k in range(len(path.segments) - 1):
        a, b = path.segments[k], path.segments[k + 1]
        np.testing.assert_allclose(a.end, b.start, atol=1e-12)
        assert a.end_heading == pytest.approx(b.start_heading, abs=1e-12)
        # The SX evaluation is continuous in position and tangent across the junction.
        before, after = f(breaks[k + 1] - 1e-9), f(breaks[k + 1] + 1e-9)
        np.testing.assert_allclose(np.array(before[0]), np.array(after[0]), atol=3e-9)
        np.testing.assert_allclose(np.array(before[1]), np.array(after[1]), atol=1e-8)


def test_evaluation_tangent_and_curvature_are_derivatives_of_the_point():
    path = plan_path((0, 0), (2, 2), E4, RHO_D)
    s = ca.SX.sym("s")
    point, tangent, curvature = evaluate_path(path, s)
    f = ca.Function("p", [s], [point, tangent, curvature])
    h = 1e-5
    for sk in np.linspace(0.05, path.length - 0.05, 23):
        p_minus, p0, p_plus = (np.array(f(sk + dh)[0]).ravel() for dh in (-h, 0, h))
        _, t0, k0 = (np.array(v).ravel() for v in f(sk))
        assert np.linalg.norm(t0) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose((p_plus - p_minus) / (2 * h), t0, atol=1e-9)
        np.testing.assert_allclose((p_plus - 2 * p0 + p_minus) / h**2, k0, atol=2e-4)
    # Clamped beyond the ends.
    np.testing.assert_allclose(np.array(f(-1.0)[0]).ravel(), [0, 0], atol=1e-15)
    np.testing.assert_allclose(np.array(f(path.length + 1.0)[0]).ravel(), [2, 2], atol=1e-12)


def test_min_jerk_profile_by_hand():
    t = ca.SX.sym("t")
    f = ca.Function("mj", [t], list(min_jerk(t, 5.0)))
    values = lambda tk: [float(v) for v in f(tk)]   # noqa: E731
    assert values(0.0) == [0.0, 0.0, 0.0]
    assert values(5.0) == [1.0, 0.0, 0.0]
    assert values(7.0) == [1.0, 0.0, 0.0] and values(-1.0) == [0.0, 0.0, 0.0]
    s, sdot, sddot = values(2.5)
    assert s == pytest.approx(0.5, abs=1e-15)
    assert sdot == pytest.approx(30 / 16 / 5.0, abs=1e-15)   # 30 τ²(1−τ)² / T at τ = ½
    assert sddot == pytest.approx(0.0, abs=1e-15)
    h = 1e-5
    for tk in (0.7, 1.9, 3.3, 4.6):
        plus, minus, here = values(tk + h), values(tk - h), values(tk)
        assert (plus[0] - minus[0]) / (2 * h) == pytest.approx(here[1], abs=1e-9)
        assert (plus[1] - minus[1]) / (2 * h) == pytest.approx(here[2], abs=1e-8)


def test_path_reference_runs_from_start_to_goal_along_the_path():
    path = plan_path((0, 0), (2, 2), E3, RHO_D)
    t = ca.SX.sym("t")
    f = ca.Function("ref", [t], list(path_reference(path, t, 5.0)))
    p0, v0, a0 = (np.array(v).ravel() for v in f(0.0))
    np.testing.assert_allclose(p0, [0, 0], atol=1e-15)
    np.testing.assert_allclose(v0, [0, 0], atol=1e-15)
    pg, vg, _ = (np.array(v).ravel() for v in f(5.0))
    np.testing.assert_allclose(pg, [2, 2], atol=1e-12)
    np.testing.assert_allclose(vg, [0, 0], atol=1e-15)
    # Peak speed at T_r/2: L·30/16/T_r (the min-jerk peak), along the path.
    _, vm, _ = (np.array(v).ravel() for v in f(2.5))
    assert np.linalg.norm(vm) == pytest.approx(path.length * 1.875 / 5.0, rel=1e-12)
    h = 1e-6
    for tk in (0.5, 2.0, 2.6, 4.1):
        pm, pp = np.array(f(tk - h)[0]).ravel(), np.array(f(tk + h)[0]).ravel()
        np.testing.assert_allclose((pp - pm) / (2 * h), np.array(f(tk)[1]).ravel(), atol=1e-7)


def test_sample_path_is_dense_and_keeps_the_clearance():
    path = plan_path((0, 0), (2, 2), E4, RHO_D)
    points = sample_path(path, spacing=0.01)
    np.testing.assert_allclose(points[0], [0, 0], atol=1e-15)
    np.testing.assert_allclose(points[-1], [2, 2], atol=1e-12)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= 0.01 and points.shape[0] == math.ceil(path.length / 0.01) + 1
    for ox, oy, radius in E4:
        clearance = np.hypot(points[:, 0] - ox, points[:, 1] - oy) - radius
        assert clearance.min() >= RHO_D - 1e-12
    with pytest.raises(ScenarioError, match="spacing must be > 0 m, got 0"):
        sample_path(path, spacing=0)


def test_side_rule_and_straight_line_without_obstacles():
    straight = plan_path((0, 0), (2, 2))
    assert len(straight.segments) == 1 and straight.length == pytest.approx(2 * math.sqrt(2))
    # Mirror E3's obstacle across the diagonal: its centre is now right of the line → clockwise.
    mirrored = plan_path((0, 0), (2, 2), [(1.05, 1.0, 0.2)], RHO_D)
    assert mirrored.segments[1].direction == -1
    assert mirrored.length == pytest.approx(2.9646, abs=5e-5)
    assert deg(mirrored.start_heading) == pytest.approx(90 - 27.41, abs=5e-3)
    # Obstacles are visited in their order along start→goal, whatever order they are given in.
    assert plan_path((0, 0), (2, 2), E4[::-1], RHO_D).length == pytest.approx(3.4467, abs=5e-5)


def test_planner_errors_name_the_culprit():
    with pytest.raises(ScenarioError,
                       match=r"the start \(0.0, 0.0\) lies within 0.4717.* obstacle #0"):
        plan_path((0, 0), (2, 2), [(0.3, 0.2, 0.2)], RHO_D)
    with pytest.raises(ScenarioError, match=r"the goal .* obstacle #1 at \(1.9, 2\)"):
        plan_path((0, 0), (2, 2), [(1.0, 1.05, 0.2), (1.9, 2.0, 0.1)], RHO_D)
    with pytest.raises(ScenarioError, match="start .* and goal .* coincide"):
        plan_path((1, 1), (1, 1))
    # a small obstacle inside the inflated circle of a big one: no tangent on either side
    with pytest.raises(ScenarioError, match="no tangent path between obstacle #0 and obstacle #1"):
        plan_path((0, 0), (2, 2), [(1.0, 1.0, 0.3), (1.1, 1.1, 0.05)], RHO_D)
    with pytest.raises(ScenarioError, match=r"passes 0.065 m from obstacle #1 at \(0.88, 0.75\)"):
        plan_path((0, 0), (2, 2), [(1.03, 0.58, 0.24), (0.88, 0.75, 0.22)], RHO_D)
    with pytest.raises(ScenarioError, match=r"obstacle #0: centre must be finite and radius > 0"):
        plan_path((0, 0), (2, 2), [(1.0, 1.0, -0.2)], RHO_D)
    with pytest.raises(ScenarioError, match=r"obstacle #0: expected three numbers"):
        plan_path((0, 0), (2, 2), [(1.0, 1.0)], RHO_D)
    with pytest.raises(ScenarioError, match="goal must be \\(x, y\\) in metres"):
        plan_path((0, 0), "far away")
    with pytest.raises(ScenarioError, match="desired clearance -0.1 m must be >= 0"):
        plan_path((0, 0), (2, 2), E3, -0.1)


def test_only_obstacles_in_the_way_are_bypassed():
    # An obstacle far off the route (beyond the goal, to the side) used to be circled anyway:
    # an 8.31 m detour instead of the 2.83 m straight line.
    aside = plan_path((0, 0), (2, 2), [(3.0, -1.0, 0.2)], RHO_D)
    assert len(aside.segments) == 1 and aside.length == pytest.approx(2 * math.sqrt(2))
    # One obstacle in the way and one behind the start: the path is E3's.
    behind = plan_path((0, 0), (2, 2), E3 + [(-1.0, 0.5, 0.2)], RHO_D)
    assert len(behind.segments) == 3
    assert behind.length == pytest.approx(2.9646, abs=5e-5)
    assert behind.clearance((-1.0, 0.5, 0.2)) > RHO_D
    # An obstacle clear of the straight line that the first detour runs into is bypassed too.
    detour = plan_path((0, 0), (2, 2), E3 + [(0.6478, 0.0543, 0.1)], RHO_D)
    assert plan_path((0, 0), (2, 2), [(0.6478, 0.0543, 0.1)], RHO_D).length == pytest.approx(
        2 * math.sqrt(2))
    assert len(detour.segments) == 5 and detour.length == pytest.approx(2.98755, abs=5e-5)
    assert min(detour.clearance(o) for o in E3 + [(0.6478, 0.0543, 0.1)]) == pytest.approx(
        RHO_D, abs=1e-9)


def test_close_obstacles_on_opposite_sides_are_passed_on_one_side():
    # Offset to opposite sides but too close for a slalom between them (inflated circles
    # overlap): the side rule has no internal tangent, so both are passed on the same side.
    close = [(0.9, 0.95, 0.2), (1.1, 1.05, 0.2)]
    path = plan_path((0, 0), (2, 2), close, RHO_D)
    arcs = [s for s in path.segments if hasattr(s, "sweep")]
    assert len(arcs) == 2 and arcs[0].direction == arcs[1].direction
    assert min(path.clearance(o) for o in close) == pytest.approx(RHO_D, abs=1e-9)
    assert path.length == pytest.approx(3.01282, abs=5e-5)
    # The spec's scenarios keep the side rule (E4: a slalom, opposite directions).
    e4 = [s for s in plan_path((0, 0), (2, 2), E4, RHO_D).segments if hasattr(s, "sweep")]
    assert [a.direction for a in e4] == [1, -1]


def _chain_of(bypassed: int) -> PlannedPath:
    """A path's segment list bypassing ``bypassed`` obstacles (line, arc, line, ..., line); the
    table capacity depends only on how many lines and arcs it has."""
    line, arc = Line((0.0, 0.0), (1.0, 0.0)), Arc((1.0, 1.0), 1.0, -math.pi / 2, 0.5)
    return PlannedPath((line,) + (arc, line) * bypassed)


def test_path_table_capacity_depends_on_the_obstacle_count_then_grows_in_steps():
    # Up to 8 obstacles: room for every path around them, whichever it is.
    for n in range(CAPACITY_STEP + 1):
        assert {table_rows(_chain_of(b), n) for b in range(n + 1)} == {segment_slots(n)}
    # Beyond: room for 8, 16, 32, ... bypassed obstacles, never more than there are.
    assert table_rows(_chain_of(0), 1000) == table_rows(_chain_of(8), 1000) == (9, 8)
    assert table_rows(_chain_of(9), 1000) == table_rows(_chain_of(16), 1000) == (17, 16)
    assert table_rows(_chain_of(17), 1000) == (33, 32)
    assert table_rows(_chain_of(9), 12) == table_rows(_chain_of(12), 12) == (13, 12)
    # A dropped zero-length arc leaves two lines in a row: the lines still fit.
    two_lines = PlannedPath((Line((0.0, 0.0), (1.0, 0.0)),) * 11)
    assert table_rows(two_lines, 20) == (17, 16)
