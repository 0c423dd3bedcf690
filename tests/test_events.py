"""Events in models (Model.when, discrete variables, relations) located by the variable-step
solvers: a bouncing ball against its closed form, its Zeno end, a relay with hysteresis, a
switch in time, termination, chattering, and the errors people see."""

import casadi as ca
import numpy as np
import pytest

from toolkit import Model
from toolkit.blocks import PlantBlock
from toolkit.errors import DiagramError, ModelError
from toolkit.solvers import SolverSettings, integrate

G, E = 9.81, 0.7


def bouncing_ball(terminate_after: float | None = None):
    m = Model("ball", "a ball dropped from 1 m onto a floor, restitution 0.7")
    g, e = m.parameter("g", G, unit="m/s2"), m.parameter("e", E)
    h, v = m.state("h", start=1.0, unit="m"), m.state("v", unit="m/s")
    m.der(h, v)
    m.der(v, -g)
    m.when(h, direction="falling", reinit={v: -e * v}, name="bounce")
    if terminate_after is not None:
        m.when(m.time - terminate_after, direction="rising", terminate=True, name="stop")
    return m.finalize()


def bounce_times(n):
    """The closed form: t1 = sqrt(2 h0 / g), then flights of 2 e^k v1 / g."""
    t1 = np.sqrt(2.0 / G)
    k = np.arange(n)
    return t1 * (1.0 + 2.0 * E * (1.0 - E ** k) / (1.0 - E))


@pytest.fixture(scope="module")
def ball():
    return bouncing_ball()


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_the_first_ten_bounces_match_the_closed_form(ball, method):
    sol = integrate(ball, np.linspace(0.0, 2.5, 251),
                    settings=SolverSettings(method, rtol=1e-10, atol=1e-12))
    times = np.array([e.t for e in sol.events[:10]])
    assert np.max(np.abs(times - bounce_times(10)) / bounce_times(10)) < 1e-10
    assert {e.name for e in sol.events} == {"bounce"}
    first = sol.events[0]
    assert abs(first.x_before[1] + np.sqrt(2 * G)) < 1e-9           # v just before
    assert abs(first.x_after[1] - E * np.sqrt(2 * G)) < 1e-9        # reinit from pre(v)
    assert sol.stopped is None and sol.t[-1] == 2.5
    # between bounces the grid follows the parabola: h never goes below the floor
    assert sol["h"].min() > -1e-9


def test_the_zeno_end_is_reached_and_reported_without_hanging(ball):
    sol = integrate(ball, np.linspace(0.0, 5.0, 501), settings=SolverSettings(rtol=1e-10,
                                                                             atol=1e-12))
    zeno = bounce_times(2)[0] * (1 + E) / (1 - E)                  # where the bounces end
    assert "events accumulate at t = 2.5586339" in sol.stopped
    assert abs(sol.stats["t_reached"] - zeno) < 1e-8
    assert sol.t[-1] <= sol.stats["t_reached"] < sol.t[-1] + 0.01   # results up to there
    assert 30 < sol.stats["events"] < 200


def test_the_trajectory_holds_both_sides_of_each_event(ball):
    sol = integrate(ball, np.linspace(0.0, 1.0, 11))
    t, x = sol.trajectory()
    at = np.flatnonzero(t == sol.events[0].t)
    assert len(at) == 2 and x[at[0], 1] < 0 < x[at[1], 1]
    assert np.all(np.diff(t) >= 0)


def test_terminate_ends_the_run_at_the_instant_with_one_line():
    sol = integrate(bouncing_ball(terminate_after=0.75), np.linspace(0.0, 2.0, 21))
    assert sol.stopped == "ball: event stop ended the run at t = 0.75 s"
    assert sol.t[-1] == pytest.approx(0.7) and len(sol.t) == 8
    assert [e.name for e in sol.events] == ["bounce", "stop"]


def relay():
    """A first-order plant x' = u - x driven by a relay with hysteresis: u = 1 until x rises
    above 0.6, then u = 0 until x falls below 0.4."""
    m = Model("relay")
    x = m.state("x", start=0.0)
    u = m.discrete("u", start=1.0)
    m.der(x, u - x)
    m.when(x - 0.6, direction="rising", reinit={u: 0.0}, name="off")
    m.when(x - 0.4, direction="falling", reinit={u: 1.0}, name="on")
    return m.finalize()


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_a_relay_with_hysteresis_switches_where_the_closed_form_says(method):
    sol = integrate(relay(), np.linspace(0.0, 5.0, 51),
                    settings=SolverSettings(method, rtol=1e-10, atol=1e-12))
    times = [e.t for e in sol.events]
    names = [e.name for e in sol.events]
    t_off = np.log(1 / 0.4)                      # 1 - exp(-t) = 0.6
    t_on = t_off + np.log(0.6 / 0.4)             # 0.6 exp(-s) = 0.4
    period = np.log(0.6 / 0.4) + np.log(0.6 / 0.4)  # off for ln 1.5, on for ln(0.6/0.4)
    assert names[:4] == ["off", "on", "off", "on"]
    np.testing.assert_allclose(times[:4], [t_off, t_on, t_off + period, t_on + period],
                               rtol=1e-10)
    assert set(sol["u"]) <= {0.0, 1.0}
    assert np.all((sol["x"] > 0.4 - 1e-9) | (sol.t < t_off))


def test_a_relation_in_the_equations_stops_the_solver_at_its_switch():
    m = Model("ramp")
    x = m.state("x")
    m.der(x, ca.if_else(m.time > 0.5, 1.0, 0.0))
    sol = integrate(m.finalize(), np.linspace(0.0, 1.0, 11),
                    settings=SolverSettings("dopri5", rtol=1e-8))
    assert [e.name for e in sol.events] == ["relation1"]
    assert abs(sol.events[0].t - 0.5) < 1e-12
    np.testing.assert_allclose(sol["x"], np.maximum(0.0, sol.t - 0.5), atol=1e-12)


def test_a_sliding_switch_is_reported_as_zeno_not_a_hang():
    m = Model("sliding")
    x = m.state("x")
    m.der(x, ca.if_else(x < 1.0, 1.0, -1.0))
    sol = integrate(m.finalize(), np.linspace(0.0, 3.0, 31))
    assert "events accumulate at t = 1" in sol.stopped
    assert abs(sol.stats["t_reached"] - 1.0) < 1e-6


def test_events_are_refused_in_a_fixed_step_diagram(ball):
    from toolkit.diagram import Diagram
    from toolkit.simulation import simulate

    flat = Diagram("ball_loop", sample_time=0.01).add(PlantBlock("plant", ball)).flatten()
    with pytest.raises(DiagramError, match=r"block 'plant': model ball has events \(bounce\); "
                                           r".*variable-step solver"):
        simulate(flat, 10, progress=False)     # rk4: the diagram's fixed step


@pytest.mark.parametrize("call, msg", [
    (lambda m, h: m.when(h, direction="down", reinit={h: 0}),
     r"event 'event1': direction 'down' is not one of falling, rising, both"),
    (lambda m, h: m.when(h, reinit={"g": 0}),
     r"event 'event1' reinitialises 'g', which is not a state or discrete variable"),
    (lambda m, h: m.when(h),
     r"event 'event1' neither reinitialises a state nor terminates the run"),
    (lambda m, h: m.when(ca.vertcat(h, h), reinit={h: 0}),
     r"event 'event1': the indicator must be scalar"),
])
def test_bad_events_name_the_event_and_what_to_do(call, msg):
    m = Model("bad")
    m.parameter("g", 9.81)
    h = m.state("h")
    m.der(h, 0)
    with pytest.raises(ModelError, match=msg):
        call(m, h)


def test_an_event_may_use_outputs_and_parameters():
    m = Model("thermostat")
    T = m.state("T", start=15.0)
    heater = m.discrete("heater", start=1.0)
    setpoint = m.parameter("setpoint", 20.0)
    error = m.output("error", setpoint - T)
    m.der(T, 5.0 * heater - 0.1 * (T - 10.0))
    m.when(-error - 0.5, direction="rising", reinit={heater: 0.0}, name="off")
    m.when(-error + 0.5, direction="falling", reinit={heater: 1.0}, name="on")
    sol = integrate(m.finalize(), np.linspace(0.0, 20.0, 201),
                    settings=SolverSettings(rtol=1e-9, atol=1e-9))
    assert [e.name for e in sol.events[:3]] == ["off", "on", "off"]
    assert sol["T"][sol.t > 5].max() < 20.5 + 1e-6
    assert sol["T"][sol.t > 5].min() > 19.5 - 1e-6


def test_a_reset_that_moves_an_indicator_away_from_zero_keeps_its_value():
    """A counter: every time x passes n + 1, n += 1; the indicator x - 1 - n jumps from 0 to
    -1 at each event, and the next crossing is found even in one long step."""
    m = Model("counter")
    x = m.state("x")
    n = m.discrete("n")
    m.der(x, 1.0)
    m.when(x - 1.0 - n, direction="rising", reinit={n: n + 1.0}, name="tick")
    sol = integrate(m.finalize(), [0.0, 10.5], settings=SolverSettings(rtol=1e-10))
    np.testing.assert_allclose([e.t for e in sol.events], np.arange(1.0, 11.0), rtol=1e-12)
    assert sol["n"][-1] == 10.0


def test_derivatives_through_the_bounces_equal_central_differences(ball):
    """Issue 20 item 7: d h(2 s) / d (e, g, h0) with the event-time sensitivity (saltation)
    against central differences of whole runs."""
    from toolkit.solvers import sensitivities

    tight = SolverSettings(rtol=1e-12, atol=1e-12)
    res = sensitivities(ball, [0.0, 1.0, 2.0], ["e", "g", "start(h)"], settings=tight)
    assert len(res.solution.events) == 4
    d = 1e-6

    def h_at_2(p=None, x0=None):
        return integrate(ball, [0.0, 2.0], p=p, x0=x0, settings=tight)["h"][-1]

    central = []
    for index in (ball.parameters["e"].index, ball.parameters["g"].index):
        up, down = ball.p.copy(), ball.p.copy()
        up[index] += d
        down[index] -= d
        central.append((h_at_2(p=up) - h_at_2(p=down)) / (2 * d))
    central.append((h_at_2(x0=[1 + d, 0.0]) - h_at_2(x0=[1 - d, 0.0])) / (2 * d))
    np.testing.assert_allclose(res["h"][-1], central, rtol=1e-6)
    # without the saltation term the derivative by e would miss the bounce-time shifts
    assert abs(res["h"][-1][0]) > 1.0


def test_derivatives_through_a_relation_switch():
    """x' = 1 once t > a: x(1) = 1 - a, so dx(1)/da = -1 (all of it from the switching time)."""
    from toolkit.solvers import sensitivities

    m = Model("late_ramp")
    a = m.parameter("a", 0.3)
    x = m.state("x")
    m.der(x, ca.if_else(m.time > a, 1.0, 0.0))
    res = sensitivities(m.finalize(), [0.0, 1.0], ["a"], settings=SolverSettings(rtol=1e-10))
    assert res.solution["x"][-1] == pytest.approx(0.7, abs=1e-10)
    assert res["x"][-1][0] == pytest.approx(-1.0, abs=1e-8)


def test_sensitivities_name_what_they_cannot_differentiate_by(ball):
    from toolkit.solvers import sensitivities

    with pytest.raises(Exception, match=r"ball: cannot differentiate by 'mass': give a parameter "
                                        r"or start\(STATE\)"):
        sensitivities(ball, [0.0, 1.0], ["mass"])
    with pytest.raises(Exception, match=r"ball: start\(z\): no state 'z'"):
        sensitivities(ball, [0.0, 1.0], ["start(z)"])
