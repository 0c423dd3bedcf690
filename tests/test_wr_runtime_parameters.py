"""Numbers are data (issue 11): experiments that differ only in numbers share one compiled step.

Moving an obstacle, changing the start pose or the gains changes the parameter vector p and the
initial state x0 of a run, never the generated C: the second experiment is a compile-cache hit
(the compiler is not called) and still reproduces its own reference to round-off.
"""

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from test_runtime_parameters import forbid_the_compiler

from toolkit.errors import ScenarioError
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.model.force_field import (INLINE_OBSTACLES, desired_clearance,
                                                      virtual_force)
from toolkit.models.wheeled_robot.model.path import (Arc, Line, evaluate_path, evaluate_tables,
                                               path_tables, plan_path, segment_slots)
from toolkit.models.wheeled_robot.model.scenario import Obstacle, load_scenario
from toolkit.simulation import compile_step, simulate, simulate_python

RHO_D = desired_clearance(100.0, 0.30, 2 * math.sqrt(2))
STEPS = 400


def _moved_e4():
    """E4 under another name with the first obstacle 2 cm further, another start pose, other
    gains and another learning rate: the same structure, other numbers."""
    e4 = load_scenario("E4")
    first, second = e4.obstacles
    return replace(e4, name="E4_moved", obstacles=(Obstacle(first.x + 0.02, first.y, first.radius),
                                                   second),
                   start=(0.03, -0.02, math.radians(10.0)),
                   options=dict(e4.options, Kp0=[2500.0, 2200.0, 900.0], enn_learning_rate=0.004))


def _geometric_point(path, s):
    """The planned path's point at arc length s [m] from its Line/Arc numbers (plain math)."""
    breaks = path.breakpoints
    k = min(int(np.searchsorted(breaks, s, side="right")) - 1, len(path.segments) - 1)
    segment, sigma = path.segments[k], min(max(s - breaks[k], 0.0), path.segments[k].length)
    if isinstance(segment, Line):
        return np.add(segment.start, sigma * np.array([math.cos(segment.heading),
                                                       math.sin(segment.heading)]))
    angle = segment.start_angle + segment.direction * sigma / segment.radius
    return np.add(segment.centre, segment.radius * np.array([math.cos(angle), math.sin(angle)]))


def test_experiments_differing_in_numbers_share_one_compiled_library(monkeypatch):
    fig1._FLAT_CACHE.clear()
    a = fig1.experiment("E4", "enn_fpd")
    compiled_a = compile_step(a.flat)
    # A fresh process would rebuild everything but the compiled library: so does this test.
    fig1._FLAT_CACHE.clear()
    b = fig1.experiment(_moved_e4(), "enn_fpd")
    assert b.flat is not a.flat and b.structure == a.structure
    assert b.flat.name == "fig1_E4_moved" and b.flat.c_name == a.flat.c_name
    changed = {s.name for s in b.flat.params
               if not np.array_equal(a.p[s.start:s.stop], b.p[s.start:s.stop])}
    assert {"force_field.obstacles", "force_reference.obstacles", "reference.path_lines",
            "reference.path_arcs", "reference.path_span", "fuzzy_position.K_P0",
            "enn_position.eta"} <= changed
    assert not np.array_equal(a.x0, b.x0)   # start pose and feasible heading

    forbid_the_compiler(monkeypatch)
    compiled_b = compile_step(b.flat)
    assert compiled_b.code.digest == compiled_a.code.digest
    assert compiled_b.library.cache_hit and compiled_b.library.path == compiled_a.library.path

    runs = {}
    for name, exp in (("a", a), ("b", b)):
        compiled = simulate(exp.flat, STEPS, x0=exp.x0, p=exp.p, progress=False)
        symbolic = simulate_python(exp.flat, STEPS, x0=exp.x0, p=exp.p)
        worst = max(np.abs(compiled[n] - symbolic[n]).max() for n in compiled.names)
        assert worst <= 1e-12, name
        runs[name] = compiled
    # Each run follows its own planned path (the numbers the old code baked into the C).
    for name, exp in (("a", a), ("b", b)):
        scenario = exp.build.scenario
        path = plan_path(scenario.start, scenario.goal, [(o.x, o.y, o.radius)
                                                         for o in scenario.obstacles], RHO_D)
        t = runs[name].time
        tau = np.clip(t / scenario.ramp_time, 0, 1)
        s = path.length * tau**3 * (10 - 15 * tau + 6 * tau**2)
        expected = np.array([_geometric_point(path, v) for v in s])
        z_d = runs[name]["reference.Z_d"][:, :2]
        assert np.abs(z_d - expected).max() < 1e-12, name
    assert np.abs(runs["a"]["reference.Z_d"] - runs["b"]["reference.Z_d"]).max() > 1e-3


def test_run_reports_the_first_flattening_of_a_structure(capsys):
    fig1._FLAT_CACHE.clear()
    fig1.experiment("E3", "pd", progress=True)
    fig1.experiment(_moved_e4(), "pd", progress=True)
    fig1.experiment("E4", "pd", progress=True)   # the structure of E4_moved: nothing to do
    err = capsys.readouterr().err
    assert "fig1_E3: flattening the diagram (1 obstacles)" in err
    assert "fig1_E4_moved: flattening the diagram (2 obstacles)" in err
    assert "fig1_E4:" not in err


@pytest.mark.parametrize("obstacles", [[], [(1.0, 1.05, 0.2)],
                                       [(0.6, 0.65, 0.2), (1.4, 1.35, 0.2)],
                                       [(0.6, 0.65, 0.2), (1.4, -1.0, 0.2), (3.0, 3.0, 0.1)]])
def test_path_tables_reproduce_the_planned_geometry(obstacles):
    path = plan_path((0.0, 0.0), (2.0, 2.0), obstacles, RHO_D)
    n_lines, n_arcs = segment_slots(len(obstacles))
    tables = path_tables(path, n_lines, n_arcs)
    assert tables.lines.shape == (n_lines, 8) and tables.arcs.shape == (n_arcs, 9)
    assert tables.span[0] == path.length and tables.span[1] == path.breakpoints[-1]
    s = ca.SX.sym("s")
    point = ca.Function("p", [s], [evaluate_tables(ca.DM(tables.lines.ravel()),
                                                   ca.DM(tables.arcs.ravel()), tables.span[1],
                                                   s, n_lines, n_arcs)[0]])
    # also beyond both ends: clamped to the start and the goal
    for value in np.linspace(-0.5, path.length + 0.5, 97):
        expected = _geometric_point(path, min(max(value, 0.0), path.length))
        np.testing.assert_allclose(point(value).full().ravel(), expected, rtol=0, atol=1e-15)
    goal = ca.evalf(evaluate_path(path, path.length)[0]).full().ravel()
    np.testing.assert_allclose(goal, (2.0, 2.0), atol=1e-15)


def test_path_tables_refuse_a_path_larger_than_the_structure():
    path = plan_path((0.0, 0.0), (2.0, 2.0), [(1.0, 1.05, 0.2)], RHO_D)
    assert [type(s) for s in path.segments] == [Line, Arc, Line]
    with pytest.raises(ScenarioError, match="2 lines and 1 arcs, more than the 1 and 0 rows"):
        path_tables(path, *segment_slots(0))


def test_obstacle_field_is_one_loop_not_unrolled_code():
    """The per-obstacle work is a mapped Function: the step's instruction count does not grow
    with the number of obstacles beyond copying their table."""
    pose = ca.SX.sym("Z", 3)
    sizes = {}
    assert INLINE_OBSTACLES < 20
    for n in (20, 200):
        table = ca.SX.sym("obstacles", 3 * n)
        field = virtual_force(pose, table, ca.SX.sym("k_e"), ca.SX.sym("rho0"))
        f = ca.Function("field", [pose, table], [field.force, field.max_penetration],
                        {"allow_free": True})
        sizes[n] = f.n_instructions()
        rows = np.random.default_rng(n).uniform(0.1, 2.0, (n, 3)) * [1, 1, 0.1]
        numeric = virtual_force([0.5, 0.4, 0.1], [tuple(r) for r in rows], 100.0, 0.3)
        offsets = rows[:, :2] - [0.5, 0.4]
        distance = np.linalg.norm(offsets, axis=1)
        penetration = np.maximum(0, 0.3 - (distance - rows[:, 2]))
        expected = (100.0 * penetration[:, None] * offsets / distance[:, None]).sum(axis=0)
        np.testing.assert_allclose(ca.evalf(numeric.force).full().ravel()[:2], expected, rtol=1e-13)
    # 3 numbers copied per obstacle, plus the max of the penetrations: linear, and small
    assert sizes[200] - sizes[20] <= 180 * 6


def test_path_capacity_makes_one_structure_for_any_placement():
    e4 = load_scenario("E4")
    aside = replace(e4, name="E4_aside", obstacles=(e4.obstacles[0],
                                                    Obstacle(3.0, -1.0, 0.2)))  # off the route
    tight = [fig1.assemble(s, "pd") for s in (e4, aside)]
    assert tight[0].structure == tight[1].structure   # 5 segments or 3: room for both
    padded = [fig1.experiment(s, "pd", path_capacity=True) for s in (e4, aside)]
    assert padded[0].structure == padded[1].structure
    assert padded[0].flat.params["reference.path_lines"].width == 3 * 8
    # The padding rows are inert: the padded step gives the tight step's numbers bit for bit.
    tight_e4 = fig1.experiment(e4, "pd")
    runs = [simulate(exp.flat, 300, x0=exp.x0, p=exp.p, progress=False)
            for exp in (tight_e4, padded[0])]
    assert all(np.array_equal(runs[0][n], runs[1][n]) for n in runs[0].names)


def test_one_fig1_fmu_serves_another_placement(tmp_path):
    """The E4 FMU, given E4_moved's parameters (obstacles, path segments, gains) and start
    state, steps the moved experiment: the placement is FMU parameters, not compiled code."""
    from fmpy import read_model_description, simulate_fmu

    from toolkit.fmi.export import build_fmu

    fig1._FLAT_CACHE.clear()
    e4, moved = fig1.experiment("E4", "enn_fpd"), fig1.experiment(_moved_e4(), "enn_fpd")
    fmu = build_fmu(e4.build.diagram, 2, tmp_path).path
    variables = {v.name: v for v in read_model_description(str(fmu)).modelVariables}
    start, defaults = moved.start_values(), e4.start_values()
    changed = [n for n in moved.flat.params.component_names() if start[n] != defaults[n]]
    assert all(variables[n].causality == "parameter" and variables[n].variability == "tunable"
               for n in changed)
    assert any(n.startswith("reference.path_lines[") for n in changed)
    assert all(float(variables[n].start) == defaults[n] for n in start)
    states = moved.flat.states.component_names()
    steps, dt = 200, moved.flat.sample_time
    watched = ["plant.x.x", "plant.x.y", "plant.x.phi", "reference.phi_r", "enn_force.w[5]"]
    res = simulate_fmu(str(fmu), stop_time=steps * dt, output_interval=dt, output=watched,
                       start_values=start)
    columns = [states.index(n) for n in watched]
    x, expected = moved.x0, []
    for k in range(steps + 1):
        expected.append(x[columns])
        x = moved.flat.evaluate(k * dt, x, p=moved.p)[0]
    got = np.column_stack([res[n] for n in watched])
    assert np.max(np.abs(got - np.array(expected))) <= 1e-12
    # and it is not E4's run: the robot started elsewhere
    assert abs(got[0, 0] - e4.x0[states.index("plant.x.x")]) > 1e-3


def test_unrolled_and_looped_field_agree_bit_for_bit(monkeypatch):
    from toolkit.models.wheeled_robot.model import force_field

    rows = np.random.default_rng(7).uniform(0.0, 1.0, (20, 3)) * [1, 1, 0.2] + [0, 0, 0.05]
    pose, table = ca.SX.sym("Z", 3), ca.SX.sym("obstacles", 60)
    values = []
    for inline_up_to in (100, 0):
        monkeypatch.setattr(force_field, "INLINE_OBSTACLES", inline_up_to)
        field = virtual_force(pose, table, 100.0, 0.3)
        f = ca.Function("field", [pose, table], [field.force, field.clearance,
                                                 field.max_penetration, field.in_zone])
        values.append([np.asarray(v) for v in f([0.5, 0.45, 0.2], rows.ravel())])
    assert values[0][2] > 0   # inside some influence zone: the force is not trivially zero
    assert all(np.array_equal(a, b) for a, b in zip(*values))


def test_unrolled_and_looped_path_tables_agree_bit_for_bit(monkeypatch):
    from toolkit.models.wheeled_robot.model import path as path_module

    e4 = load_scenario("E4")
    planned = plan_path(e4.start, e4.goal, [(o.x, o.y, o.radius) for o in e4.obstacles], RHO_D)
    tables = path_tables(planned, *segment_slots(len(e4.obstacles)))
    assert len(planned.segments) >= 3   # lines and arcs both take part
    s = ca.SX.sym("s")
    grid = np.linspace(-0.1, tables.span[1] + 0.1, 301)
    values = []
    for inline_up_to in (100, 0):
        monkeypatch.setattr(path_module, "INLINE_ROWS", inline_up_to)
        point, tangent, curvature = evaluate_tables(
            ca.DM(tables.lines.ravel()), ca.DM(tables.arcs.ravel()), tables.span[1], s,
            len(tables.lines), len(tables.arcs))
        f = ca.Function("p", [s], [ca.vertcat(point, tangent, curvature)])
        values.append(np.hstack([np.asarray(f(v)) for v in grid]))
    assert np.array_equal(values[0], values[1])
