"""Numbers are data (issue 11): experiments that differ only in numbers share one compiled step.

Moving an obstacle, changing the start pose or the gains changes the parameter vector p and the
initial state x0 of a run, never the generated C: the second experiment is a compile-cache hit
(the compiler is not called) and still reproduces its own reference to round-off.
"""

import math
import subprocess
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

import toolkit.codegen
from toolkit.errors import ScenarioError
from toolkit.models.wheeled_robot import fig1
from toolkit.models.wheeled_robot.force_field import desired_clearance, virtual_force
from toolkit.models.wheeled_robot.path import (Arc, Line, evaluate_path, evaluate_tables,
                                               path_tables, plan_path, segment_slots)
from toolkit.models.wheeled_robot.scenario import Obstacle, load_scenario
from toolkit.simulate import compile_step, simulate, simulate_python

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

    def no_compiler(argv, *args, **kwargs):
        if "--version" not in argv:
            raise AssertionError(f"the compiler was called: {argv}")
        return real_run(argv, *args, **kwargs)

    real_run = subprocess.run
    monkeypatch.setattr(toolkit.codegen.subprocess, "run", no_compiler)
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
    np.testing.assert_allclose(ca.evalf(evaluate_path(path, path.length)[0]).full().ravel(), (2.0, 2.0),
                               atol=1e-15)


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
    for n in (10, 100):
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
    assert sizes[100] - sizes[10] <= 90 * 6
