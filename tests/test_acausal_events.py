"""Events in acausal components (When, Discrete, relations locked as modes) and the hybrid
library pieces, run with the variable-step solvers against closed forms: the bouncing ball,
a half-wave rectifier with an ideal diode, a mass on an elasto-gap stop, a relay-controlled
heater; and the refusal of a reinit that does not address a state."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from toolkit.acausal import Component, Discrete, System, Variable, When, der, time
from toolkit.acausal.library.blocks import Constant, Hysteresis, Switch
from toolkit.acausal.library.electrical import (Capacitor, Ground, IdealDiode, Resistor,
                                                SineVoltage)
from toolkit.acausal.library.thermal import (FixedTemperature, HeatCapacitor,
                                             PrescribedHeatFlow, TemperatureSensor,
                                             ThermalConductor)
from toolkit.acausal.library.translational import BouncingBall, ElastoGap, Fixed, Mass
from toolkit.errors import ModelError
from toolkit.solvers import SolverSettings, integrate

TIGHT = dict(rtol=1e-10, atol=1e-12)


def mode_changes(sol, mode: str):
    """(time, new value) of each event that changed the discrete ``mode``."""
    k = sol.state_names.index(mode)
    return [(e.t, e.x_after[k]) for e in sol.events if e.x_before[k] != e.x_after[k]]


# ----------------------------------------------------------------------------- bouncing ball
@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_the_bouncing_ball_bounces_when_the_closed_form_says(method):
    g, e, h0 = 9.81, 0.7, 1.0
    s = System("Ball")
    s.add(ball=BouncingBall(s=h0, e=e, g=g))
    model = s.finalize()
    assert [ev.name for ev in model.events] == ["ball.bounce"]
    assert model.events[0].reinit == ("ball.v",)
    sol = integrate(model, np.linspace(0.0, 2.5, 26), settings=SolverSettings(method, **TIGHT))
    t1 = math.sqrt(2 * h0 / g)
    v1 = g * t1
    flights = [2 * e ** (k + 1) * v1 / g for k in range(9)]
    want = np.cumsum([t1] + flights)
    got = np.array([ev.t for ev in sol.events[:10]])
    assert len(got) == 10 and {ev.name for ev in sol.events} == {"ball.bounce"}
    assert np.max(np.abs(got - want) / want) < 1e-10
    first = sol.events[0]
    k = sol.state_names.index("ball.v")
    assert first.x_after[k] == pytest.approx(-e * first.x_before[k], rel=1e-12)


# ----------------------------------------------------------------------------- rectifier
def test_a_half_wave_rectifier_conducts_in_the_analytic_intervals():
    V, f, R, C = 1.0, 50.0, 100.0, 1e-3
    c = System("Rectifier")
    c.add(src=SineVoltage(V=V, f=f), d=IdealDiode(Ron=1e-5, Goff=1e-9), r=Resistor(R=R),
          cap=Capacitor(C=C), gnd=Ground())
    c.connect(c.src.p, c.d.p)
    c.connect(c.d.n, c.r.p, c.cap.p)
    c.connect(c.src.n, c.r.n, c.cap.n, c.gnd.p)
    model = c.finalize()
    # the diode's relation s < 0 (off) is a mode of the model with its two switching events
    assert "d.relation1" in [v.name for v in model.states]
    assert model.structure.summary().endswith("0 solved by Newton)")
    sol = integrate(model, np.linspace(0.0, 0.1, 101), settings=SolverSettings("rodas4", **TIGHT))
    w, T, tau = 2 * math.pi * f, 1 / f, R * C
    # ideal diode: conducting, v_C = V sin(wt) until the current C dv/dt + v/R reaches 0 ...
    t_off = (math.pi - math.atan(w * tau)) / w
    # ... then v_C decays until the source rises to meet it again
    v_off = V * math.sin(w * t_off)
    t_on = brentq(lambda t: V * math.sin(w * t) - v_off * math.exp(-(t - t_off) / tau),
                  T, T + T / 4)
    changes = mode_changes(sol, "d.relation1")
    offs = [t for t, m in changes if m == 1.0]
    ons = [t for t, m in changes if m == 0.0]
    assert len(offs) == 5 and len(ons) == 4
    # to 1 us (5e-5 of the period): the diode's Ron (1e-5 Ohm) and Goff (1e-9 S) shift the
    # instants by ~1e-8 s, the location of a switch on the stiff solver's interpolant of
    # s = (V_src - v_C)/Ron (the state's error times 1/Ron) by up to ~2e-7 s
    np.testing.assert_allclose(offs, t_off + T * np.arange(5), rtol=0, atol=1e-6)
    np.testing.assert_allclose(ons, t_on + T * np.arange(4), rtol=0, atol=1e-6)
    # while blocking the capacitor only discharges into the load
    v = sol["cap.v"]
    blocking = (sol.t > t_off + 1e-4) & (sol.t < t_on - 1e-4)
    np.testing.assert_allclose(v[blocking], v_off * np.exp(-(sol.t[blocking] - t_off) / tau),
                               rtol=1e-6)


# ----------------------------------------------------------------------------- elasto-gap
def elasto_gap_release(m, c, d, v0):
    """The spring-damper contact of ElastoGap in closed form: (contact time, rebound speed).
    Penetration x: while d x' > c x the damping force is limited to c x (m x'' = -2 c x),
    then the linear contact m x'' = -c x - d x' until c x + d x' = 0, then no force until
    x = 0."""
    w2 = math.sqrt(2 * c / m)
    tau1 = math.atan(d * w2 / c) / w2
    x1, v1 = v0 / w2 * math.sin(w2 * tau1), v0 * math.cos(w2 * tau1)
    sigma = d / (2 * m)
    wd = math.sqrt(c / m - sigma ** 2)
    A, B = x1, (v1 + sigma * x1) / wd
    P, Q = c * A + d * (B * wd - sigma * A), c * B - d * (A * wd + sigma * B)
    phase = (math.atan2(Q, P) + math.pi / 2) % math.pi
    phase = phase if phase > 1e-12 else math.pi      # d = 0: not the root at the impact
    tau2 = phase / wd
    decay = math.exp(-sigma * tau2)
    x2 = decay * (A * math.cos(wd * tau2) + B * math.sin(wd * tau2))
    v2 = decay * ((B * wd - sigma * A) * math.cos(wd * tau2)
                  - (A * wd + sigma * B) * math.sin(wd * tau2))
    assert v2 < 0 and x2 > -1e-15 and abs(c * x2 + d * v2) < 1e-9 * c * v0 / wd
    return tau1 + tau2 + max(x2, 0.0) / -v2, -v2


@pytest.mark.parametrize("d", [0.0, 20.0])
def test_a_mass_rebounds_from_an_elasto_gap_as_the_closed_form_says(d):
    m, c, v0 = 1.0, 1e4, 2.0
    s = System("Stop")
    s.add(wall=Fixed(), gap=ElastoGap(c=c, d=d), mass=Mass(m=m, s=1.0, v=-v0))
    s.connect(s.wall.flange, s.gap.flange_a)
    s.connect(s.gap.flange_b, s.mass.flange_a)
    model = s.finalize()
    sol = integrate(model, np.linspace(0.0, 1.0, 101), settings=SolverSettings(**TIGHT))
    changes = mode_changes(sol, "gap.relation1")
    assert [mode for _, mode in changes] == [1.0, 0.0]          # contact, then release
    duration, rebound = elasto_gap_release(m, c, d, v0)
    assert changes[0][0] == pytest.approx(0.5, rel=1e-12)
    assert changes[1][0] - changes[0][0] == pytest.approx(duration, rel=1e-7)
    if d == 0.0:
        assert duration == pytest.approx(math.pi * math.sqrt(m / c), rel=1e-12)
    # the kinks of the limited damping force are no events (MSL's noEvent): the step control
    # meets them, to ~1e-8 here
    k = sol.state_names.index("mass.v")
    release = [ev for ev in sol.events if ev.name == "gap.relation1.false"][0]
    assert release.x_after[k] == pytest.approx(rebound, rel=1e-7)
    assert sol["mass.v"][-1] == pytest.approx(rebound, rel=1e-7)   # free flight after


# ----------------------------------------------------------------------------- heater
def test_a_relay_with_hysteresis_switches_the_heater_at_its_thresholds():
    Cth, G, Ta, P, T0, low, high = 1000.0, 10.0, 280.0, 300.0, 290.0, 293.0, 297.0
    h = System("Heater")
    h.add(cap=HeatCapacitor(C=Cth, T=T0), wall=ThermalConductor(G=G),
          ambient=FixedTemperature(T=Ta), heater=PrescribedHeatFlow(),
          sensor=TemperatureSensor(), relay=Hysteresis(uLow=low, uHigh=high),
          cold=Constant(k=0.0), hot=Constant(k=P), switch=Switch())
    h.connect(h.cap.port, h.wall.port_a, h.heater.port, h.sensor.port)
    h.connect(h.wall.port_b, h.ambient.port)
    h.connect(h.sensor.T, h.relay.u)
    h.connect(h.relay.y, h.switch.u2)
    h.connect(h.cold.y, h.switch.u1)       # relay true (too warm): no heat
    h.connect(h.hot.y, h.switch.u3)
    h.connect(h.switch.y, h.heater.Q_flow)
    model = h.finalize()
    assert "relay.state" in [v.name for v in model.states]
    sol = integrate(model, np.linspace(0.0, 600.0, 61), settings=SolverSettings(**TIGHT))
    tau, T_on = Cth / G, Ta + P / G
    first = tau * math.log((T0 - T_on) / (high - T_on))
    cooling = tau * math.log((high - Ta) / (low - Ta))
    heating = tau * math.log((low - T_on) / (high - T_on))
    want, t = [first], first
    while len(want) < 8:
        t += cooling if len(want) % 2 else heating
        want.append(t)
    relay = [(ev.t, ev.name) for ev in sol.events if ev.name.startswith("relay.")]
    assert [name for _, name in relay[:8]] == ["relay.on", "relay.off"] * 4
    # rtol 1e-10 on T ~ 300 K at a slope of ~0.1 K/s: the instants to ~3e-7 s
    np.testing.assert_allclose([t for t, _ in relay[:8]], want, rtol=1e-8)
    after = sol.t > first
    assert sol["cap.T"][after].max() < high + 1e-6 and sol["cap.T"][after].min() > low - 1e-6
    assert set(sol["relay.state"]) == {0.0, 1.0}


# ----------------------------------------------------------------------------- reinit rules
def rc_circuit():
    c = System("RC")
    c.add(r=Resistor(R=1.0), cap=Capacitor(C=1.0, v=1.0), gnd=Ground())
    c.connect(c.r.p, c.cap.p)
    c.connect(c.r.n, c.cap.n, c.gnd.p)
    return c


def test_a_reinit_of_a_variable_that_is_not_a_state_is_refused_in_one_line():
    c = rc_circuit()
    c.when(time - 0.5, direction="rising", reinit={c.r.i: 0.0}, name="kick")
    with pytest.raises(ModelError) as err:
        c.finalize()
    msg = str(err.value)
    assert msg == ("RC: event 1 (kick) of RC (System) reinitialises r.i, which is not a state "
                   "after index reduction and state selection (the states: cap.v); declare it "
                   "with state_select='always' to make it a state, or reinitialise a state")


class AlwaysStateCapacitor(Capacitor):
    """A Capacitor whose voltage is always a state."""

    v = Variable("V", state_select="always", description="voltage drop p.v - n.v")


def test_state_select_always_makes_a_reinit_of_a_constrained_variable_possible():
    def pair(first):
        c = System("Pair")
        c.add(r=Resistor(R=1.0), c1=first(C=1.0, v=1.0), c2=Capacitor(C=1.0), gnd=Ground())
        c.connect(c.r.p, c.c1.p, c.c2.p)
        c.connect(c.r.n, c.c1.n, c.c2.n, c.gnd.p)
        c.when(time - 0.5, direction="rising", reinit={c.c1.v: 2.0}, name="kick")
        return c
    # two capacitors in parallel have one state between them: here c2.v
    with pytest.raises(ModelError, match=r"reinitialises c1.v, which is not a state .*\(the "
                                         r"states: c2.v\); declare it with state_select="):
        pair(Capacitor).finalize()
    model = pair(AlwaysStateCapacitor).finalize()
    assert [v.name for v in model.states] == ["c1.v"]
    sol = integrate(model, np.linspace(0.0, 1.0, 3), settings=SolverSettings(**TIGHT))
    assert sol.events[0].x_after[0] == 2.0
    assert sol["c1.v"][-1] == pytest.approx(2.0 * math.exp(-0.5 / 2.0), rel=1e-9)


def test_a_reinit_through_an_alias_sets_the_state():
    s = System("Lift")
    s.add(ball=BouncingBall(s=1.0))
    # flange_b.s is an alias of the state ball.s: the reinit sets the state
    s.when(time - 0.2, direction="rising", reinit={s.ball.flange_b.s: 2.0}, name="lift")
    model = s.finalize()
    assert [(e.name, e.reinit) for e in model.events] == [("lift", ("ball.s",)),
                                                          ("ball.bounce", ("ball.v",))]
    sol = integrate(model, np.linspace(0.0, 0.3, 4), settings=SolverSettings(**TIGHT))
    lift = sol.events[0]
    assert lift.name == "lift" and lift.t == pytest.approx(0.2, abs=1e-12)
    assert list(lift.x_after) == [2.0, lift.x_before[1]]
    assert sol["ball.s"][-1] == pytest.approx(2.0 - 9.81 * 0.2 * 0.1 - 9.81 * 0.1 ** 2 / 2,
                                              rel=1e-10)


class Counter(Component):
    """x = t; the Discrete n counts the instants x passes n + 1; the run ends at the third."""

    x = Variable(start=0.0, fixed=True)
    n = Discrete(start=0.0)

    def equations(self):
        return [der(self.x) == 1.0]

    def events(self):
        return [When(self.x - 1.0 - self.n, direction="rising", reinit={self.n: self.n + 1.0},
                     name="tick"),
                When(self.n - 2.5, direction="rising", terminate=True, name="done")]


def test_a_discrete_counts_and_an_event_terminates_the_run():
    s = System("Counting")
    s.add(counter=Counter())
    model = s.finalize()
    assert [e.name for e in model.events] == ["counter.tick", "counter.done"]
    # max_step: the tick's indicator jumps from 0 to -1 at its own event; the driver takes
    # a fired indicator to be at 0 after the event, so a first step long enough to reach the
    # next tick would miss it
    sol = integrate(model, np.linspace(0.0, 10.0, 101),
                    settings=SolverSettings(max_step=0.25, **TIGHT))
    assert [e.name for e in sol.events] == ["counter.tick"] * 3 + ["counter.done"]
    np.testing.assert_allclose([e.t for e in sol.events], [1.0, 2.0, 3.0, 3.0], atol=1e-10)
    assert sol.stopped == "Counting: event counter.done ended the run at t = 3 s"


@pytest.mark.parametrize("when, msg", [
    (lambda c: When(c.cap.v, direction="down", reinit={c.cap.v: 0.0}),
     r"event 1 \(event1\) of RC \(System\): direction 'down' is not one of falling, rising, "
     r"both"),
    (lambda c: When(c.cap.v), r"neither reinitialises a variable nor terminates the run"),
    (lambda c: When(c.cap.v, reinit={c.cap.C: 0.0}),
     r"reinitialises the parameter C, which is not a variable or a Discrete"),
])
def test_bad_whens_name_the_event_and_what_to_do(when, msg):
    c = rc_circuit()
    c._extra_events.append(when(c))
    with pytest.raises(ModelError, match=msg):
        c.finalize()
