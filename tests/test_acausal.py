"""Acausal modelling: library components against their defining equations, systems against
hand-derived ODEs (index 1, 2 and 3), the Cartesian pendulum without drift, errors for people."""

from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np
import pytest

from toolkit.acausal import (Component, Connector, Flow, Parameter, Potential, System, Variable,
                             der, guess)
from toolkit.acausal.flatten import flatten
from toolkit.acausal.library import electrical as E
from toolkit.acausal.library import reference
from toolkit.acausal.library import rotational as R
from toolkit.acausal.library import thermal as H
from toolkit.acausal.library import translational as T
from toolkit.errors import ModelError, SimulationError
from toolkit.model import Model
from toolkit.open_loop import simulate_model

RNG = np.random.default_rng(7)


# ---------------------------------------------------------------- components, one by one
def _sym(c, path: str):
    obj = c
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


#: component, modifiers, its defining equations as residuals of its symbols (hand-written from
#: the MSL documentation), with every connector and variable reachable by name.
CASES = {
    "Ground": (E.Ground, {}, lambda s: [s("p.v")]),
    "Resistor": (E.Resistor, {"R": 3.0}, lambda s: [
        s("v") - (s("p.v") - s("n.v")), s("p.i") + s("n.i"), s("i") - s("p.i"),
        s("v") - 3.0 * s("i")]),
    "Capacitor": (E.Capacitor, {"C": 2.0}, lambda s: [
        s("v") - (s("p.v") - s("n.v")), s("p.i") + s("n.i"), s("i") - s("p.i"),
        s("i") - 2.0 * der(s("v"))]),
    "Inductor": (E.Inductor, {"L": 0.5}, lambda s: [
        s("v") - (s("p.v") - s("n.v")), s("p.i") + s("n.i"), s("i") - s("p.i"),
        0.5 * der(s("i")) - s("v")]),
    "ConstantVoltage": (E.ConstantVoltage, {"V": 12.0}, lambda s: [
        s("v") - (s("p.v") - s("n.v")), s("p.i") + s("n.i"), s("i") - s("p.i"),
        s("v") - 12.0]),
    "SignalVoltage": (E.SignalVoltage, {}, lambda s: [
        s("v") - (s("p.v") - s("n.v")), s("p.i") + s("n.i"), s("i") - s("p.i")]),
    "SignalCurrent": (E.SignalCurrent, {}, lambda s: [
        s("v") - (s("p.v") - s("n.v")), s("p.i") + s("n.i"), s("i") - s("p.i")]),
    "VoltageSensor": (E.VoltageSensor, {}, lambda s: [
        s("p.i"), s("n.i"), s("v") - (s("p.v") - s("n.v"))]),
    "CurrentSensor": (E.CurrentSensor, {}, lambda s: [
        s("p.v") - s("n.v"), s("p.i") + s("n.i"), s("i") - s("p.i")]),
    "EMF": (E.EMF, {"k": 0.7}, lambda s: [
        s("v") - (s("p.v") - s("n.v")), s("p.i") + s("n.i"), s("i") - s("p.i"),
        s("phi") - s("flange.phi"), s("w") - der(s("phi")), s("v") - 0.7 * s("w"),
        s("flange.tau") + 0.7 * s("i")]),
    "T.Fixed": (T.Fixed, {"s0": 0.3}, lambda s: [s("flange.s") - 0.3]),
    "T.Mass": (T.Mass, {"m": 2.0}, lambda s: [
        s("s") - s("flange_a.s"), s("s") - s("flange_b.s"), s("v") - der(s("s")),
        s("a") - der(s("v")), 2.0 * s("a") - (s("flange_a.f") + s("flange_b.f"))]),
    "T.Spring": (T.Spring, {"c": 5.0, "s_rel0": 0.1}, lambda s: [
        s("s_rel") - (s("flange_b.s") - s("flange_a.s")), s("flange_b.f") - s("f"),
        s("flange_a.f") + s("f"), s("f") - 5.0 * (s("s_rel") - 0.1)]),
    "T.Damper": (T.Damper, {"d": 0.4}, lambda s: [
        s("s_rel") - (s("flange_b.s") - s("flange_a.s")), s("flange_b.f") - s("f"),
        s("flange_a.f") + s("f"), s("v_rel") - der(s("s_rel")), s("f") - 0.4 * s("v_rel")]),
    "T.SpringDamper": (T.SpringDamper, {"c": 5.0, "d": 0.4}, lambda s: [
        s("s_rel") - (s("flange_b.s") - s("flange_a.s")), s("flange_b.f") - s("f"),
        s("flange_a.f") + s("f"), s("v_rel") - der(s("s_rel")),
        s("f") - (5.0 * s("s_rel") + 0.4 * s("v_rel"))]),
    "T.Force": (T.Force, {}, lambda s: [s("flange.f") + s("f")]),
    "T.PositionSensor": (T.PositionSensor, {}, lambda s: [s("flange.f"),
                                                          s("s") - s("flange.s")]),
    "T.SpeedSensor": (T.SpeedSensor, {}, lambda s: [s("flange.f"),
                                                    s("v") - der(s("flange.s"))]),
    "R.Fixed": (R.Fixed, {}, lambda s: [s("flange.phi")]),
    "R.Inertia": (R.Inertia, {"J": 0.2}, lambda s: [
        s("phi") - s("flange_a.phi"), s("phi") - s("flange_b.phi"), s("w") - der(s("phi")),
        s("a") - der(s("w")), 0.2 * s("a") - (s("flange_a.tau") + s("flange_b.tau"))]),
    "R.Spring": (R.Spring, {"c": 9.0}, lambda s: [
        s("phi_rel") - (s("flange_b.phi") - s("flange_a.phi")), s("flange_b.tau") - s("tau"),
        s("flange_a.tau") + s("tau"), s("tau") - 9.0 * s("phi_rel")]),
    "R.Damper": (R.Damper, {"d": 0.1}, lambda s: [
        s("phi_rel") - (s("flange_b.phi") - s("flange_a.phi")), s("flange_b.tau") - s("tau"),
        s("flange_a.tau") + s("tau"), s("w_rel") - der(s("phi_rel")),
        s("tau") - 0.1 * s("w_rel")]),
    "R.SpringDamper": (R.SpringDamper, {"c": 9.0, "d": 0.1, "phi_rel0": 0.2}, lambda s: [
        s("phi_rel") - (s("flange_b.phi") - s("flange_a.phi")), s("flange_b.tau") - s("tau"),
        s("flange_a.tau") + s("tau"), s("w_rel") - der(s("phi_rel")),
        s("tau") - (9.0 * (s("phi_rel") - 0.2) + 0.1 * s("w_rel"))]),
    "R.IdealGear": (R.IdealGear, {"ratio": 4.0}, lambda s: [
        s("phi_a") - s("flange_a.phi"), s("phi_b") - s("flange_b.phi"),
        s("phi_a") - 4.0 * s("phi_b"), 4.0 * s("flange_a.tau") + s("flange_b.tau")]),
    "R.Torque": (R.Torque, {}, lambda s: [s("flange.tau") + s("tau")]),
    "R.AngleSensor": (R.AngleSensor, {}, lambda s: [s("flange.tau"),
                                                    s("phi") - s("flange.phi")]),
    "R.SpeedSensor": (R.SpeedSensor, {}, lambda s: [s("flange.tau"),
                                                    s("w") - der(s("flange.phi"))]),
    "HeatCapacitor": (H.HeatCapacitor, {"C": 40.0}, lambda s: [
        s("T") - s("port.T"), 40.0 * der(s("T")) - s("port.Q_flow")]),
    "ThermalConductor": (H.ThermalConductor, {"G": 3.0}, lambda s: [
        s("dT") - (s("port_a.T") - s("port_b.T")), s("port_a.Q_flow") - s("Q_flow"),
        s("port_b.Q_flow") + s("Q_flow"), s("Q_flow") - 3.0 * s("dT")]),
    "Convection": (H.Convection, {}, lambda s: [
        s("dT") - (s("solid.T") - s("fluid.T")), s("solid.Q_flow") - s("Q_flow"),
        s("fluid.Q_flow") + s("Q_flow"), s("Q_flow") - s("Gc") * s("dT")]),
    "FixedTemperature": (H.FixedTemperature, {"T": 300.0}, lambda s: [s("port.T") - 300.0]),
    "PrescribedHeatFlow": (H.PrescribedHeatFlow, {"alpha": 0.01}, lambda s: [
        s("port.Q_flow") + s("Q_flow") * (1 + 0.01 * (s("port.T") - 293.15))]),
    "TemperatureSensor": (H.TemperatureSensor, {}, lambda s: [s("T") - s("port.T"),
                                                              s("port.Q_flow")]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_each_library_component_has_its_defining_equations(case):
    cls, mods, expected = CASES[case]
    c = cls("c", **mods)
    mine = list(c.equations())
    want = expected(lambda p: _sym(c, p))
    assert len(mine) == len(want)
    # parameters at their given values, everything else random
    flat = flatten(c, "Alone")
    params = {fv.sym.element_hash(): float(fv.info.value) for fv in flat.parameters}
    syms = ca.symvar(ca.vertcat(*[ca.SX(e) if not isinstance(e, ca.SX) or not e.is_op(
        ca.OP_EQ) else e.dep(0) - e.dep(1) for e in mine], *want))
    values = [params.get(s.element_hash(), RNG.uniform(-2, 2)) for s in syms]
    f = ca.Function("f", [ca.vertcat(*syms)], [ca.vertcat(*[
        e.dep(0) - e.dep(1) if isinstance(e, ca.SX) and e.is_op(ca.OP_EQ) else e for e in mine]),
        ca.vertcat(*want)])
    got, ref = (np.array(a).ravel() for a in f(values))
    assert np.allclose(np.abs(got), np.abs(ref), rtol=1e-12, atol=1e-12), (got, ref)
    assert cls.__doc__ and "``" in cls.__doc__    # its equations are stated


def test_the_reference_page_is_generated_from_the_docstrings():
    from pathlib import Path
    page = Path(__file__).resolve().parent.parent / "docs" / "acausal-library.md"
    assert page.read_text() == reference(), "regenerate docs/acausal-library.md with " \
        "toolkit.acausal.library.reference()"
    for case in CASES:
        assert f"### `{CASES[case][0].__name__}`" in page.read_text()


# ---------------------------------------------------------------- systems against hand ODEs
def _check_ode(fm, hand, n=5, inputs=0):
    for _ in range(n):
        x = RNG.uniform(-1, 1, fm.nx)
        u = RNG.uniform(-1, 1, fm.nu)
        named = {v.name: x[k] for k, v in enumerate(fm.states)}
        named.update({v.name: u[k] for k, v in enumerate(fm.inputs)})
        want = hand(named)
        got = fm.evaluate_ode(x, u)
        for k, v in enumerate(fm.states):
            assert abs(got[k] - want[v.name]) <= 1e-10 * (1 + abs(want[v.name])), v.name


def test_rlc_circuit_against_its_ode():
    s = System("RLC")
    s.add(src=E.SignalVoltage(), r=E.Resistor(R=2.0), l=E.Inductor(L=0.5), c=E.Capacitor(C=0.1),
          g=E.Ground())
    s.connect(s.src.p, s.r.p); s.connect(s.r.n, s.l.p); s.connect(s.l.n, s.c.p)
    s.connect(s.c.n, s.src.n, s.g.p)
    fm = s.finalize()
    assert sorted(v.name for v in fm.states) == ["c.v", "l.i"]
    assert [v.name for v in fm.inputs] == ["src.v"]

    def hand(q):
        return {"l.i": (q["src.v"] - 2.0 * q["l.i"] - q["c.v"]) / 0.5, "c.v": q["l.i"] / 0.1}

    _check_ode(fm, hand)
    out = dict(zip([v.name for v in fm.outputs], fm.evaluate_out([0.3, 0.2], [1.0])))
    names = [v.name for v in fm.states]
    x = dict(zip(names, [0.3, 0.2]))
    assert out["r.v"] == pytest.approx(2.0 * x["l.i"], abs=1e-14)   # every variable is there
    assert out["src.i"] == pytest.approx(-x["l.i"], abs=1e-14)   # the loop current
    assert out["g.p.i"] == 0.0                                   # returns through src.n
    assert fm.outputs[[v.name for v in fm.outputs].index("r.v")].unit == "V"


def test_capacitors_in_parallel_index_two():
    s = System("Parallel")
    s.add(src=E.SignalVoltage(), r=E.Resistor(R=10.0), c1=E.Capacitor(C=0.1, v=1.0),
          c2=E.Capacitor(C=0.3), g=E.Ground())
    s.connect(s.src.p, s.r.p); s.connect(s.r.n, s.c1.p, s.c2.p)
    s.connect(s.c1.n, s.c2.n, s.src.n, s.g.p)
    fm = s.finalize()
    assert fm.nx == 1 and fm.structure.n_differentiated > 0
    state = fm.states[0].name
    _check_ode(fm, lambda q: {state: (q["src.v"] - q[state]) / (10.0 * 0.4)})
    assert fm.x0.tolist() == [1.0]        # the fixed start of c1 reached the chosen state
    res = simulate_model(fm, duration=1.0, sample_time=1e-3, inputs={"src.v": 2.0})
    t = res.time
    exact = 2.0 - 1.0 * np.exp(-t / 4.0)
    assert np.max(np.abs(res["c1.v"].ravel() - exact)) < 1e-10
    assert np.array_equal(res["c1.v"], res["c2.v"])


def test_inertias_joined_by_an_ideal_gear_index_three():
    s = System("Geared")
    s.add(j1=R.Inertia(J=2.0), gear=R.IdealGear(ratio=3.0), j2=R.Inertia(J=5.0), tq=R.Torque())
    s.connect(s.tq.flange, s.j1.flange_a); s.connect(s.j1.flange_b, s.gear.flange_a)
    s.connect(s.gear.flange_b, s.j2.flange_a)
    fm = s.finalize()
    assert fm.nx == 2 and fm.structure.n_differentiated >= 2
    a1 = lambda tau: tau / (2.0 + 5.0 / 9.0)   # noqa: E731  reflected inertia J1 + J2/r^2
    x = np.array([0.4, -0.7])
    names = [v.name for v in fm.states]
    xd = dict(zip(names, fm.evaluate_ode(x, [1.5])))
    out = dict(zip([v.name for v in fm.outputs], fm.evaluate_out(x, [1.5])))
    st = dict(zip(names, x))
    w1 = st.get("j1.w", out.get("j1.w"))
    assert out.get("j1.a", None) == pytest.approx(a1(1.5), abs=1e-12)
    assert out["j2.a"] == pytest.approx(a1(1.5) / 3.0, abs=1e-12)
    assert w1 == pytest.approx(3.0 * st.get("j2.w", out.get("j2.w")), abs=1e-12)
    for name, value in xd.items():
        if name.endswith(".phi"):
            assert value == pytest.approx(st.get(name.replace("phi", "w"),
                                                 out.get(name.replace("phi", "w"))), abs=1e-12)


def test_translational_and_thermal_systems_against_their_odes():
    s = System("Oscillator")
    s.add(wall=T.Fixed(), k=T.Spring(c=40.0), d=T.Damper(d=0.6), m=T.Mass(m=2.0, s=0.1),
          f=T.Force())
    s.connect(s.wall.flange, s.k.flange_a, s.d.flange_a)
    s.connect(s.k.flange_b, s.d.flange_b, s.m.flange_a); s.connect(s.m.flange_b, s.f.flange)
    fm = s.finalize()
    assert fm.nx == 2

    def osc(q):
        pos = q.get("m.s", q.get("k.s_rel", q.get("d.s_rel")))
        vel = q.get("m.v", q.get("d.v_rel"))
        acc = (q["f.f"] - 40.0 * pos - 0.6 * vel) / 2.0
        return {n: (vel if n in ("m.s", "k.s_rel", "d.s_rel") else acc) for n in q
                if n != "f.f"}

    _check_ode(fm, osc)
    h = System("Heating")
    h.add(body=H.HeatCapacitor(C=500.0, T=300.0), wall=H.ThermalConductor(G=2.5),
          air=H.FixedTemperature(T=290.0), heater=H.PrescribedHeatFlow())
    h.connect(h.body.port, h.wall.port_a, h.heater.port); h.connect(h.wall.port_b, h.air.port)
    hm = h.finalize()
    assert hm.x0.tolist() == [300.0]
    _check_ode(hm, lambda q: {"body.T": (q["heater.Q_flow"] - 2.5 * (q["body.T"] - 290.0))
                              / 500.0})


# ---------------------------------------------------------------- the Cartesian pendulum
class CartesianPendulum(Component):
    """A point mass on a massless rod of length L, in Cartesian coordinates (index 3)."""

    L = Parameter(1.0, "m", min=0.0)
    m = Parameter(1.0, "kg", min=0.0)
    g = Parameter(9.81, "m/s2")
    x = Variable("m", state_select="prefer")
    y = Variable("m")
    vx = Variable("m/s", state_select="prefer")
    vy = Variable("m/s")
    F = Variable("N", description="rod force")

    def equations(self):
        return [der(self.x) == self.vx, der(self.y) == self.vy,
                self.m * der(self.vx) == -self.F * self.x / self.L,
                self.m * der(self.vy) == -self.F * self.y / self.L - self.m * self.g,
                self.x ** 2 + self.y ** 2 == self.L ** 2]


def _period(t, x) -> float:
    t, x = np.ravel(t), np.ravel(x)
    k = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    crossings = t[k] - x[k] * (t[k + 1] - t[k]) / (x[k + 1] - x[k])
    return float((crossings[-1] - crossings[0]) / (len(crossings) - 1))


def test_cartesian_pendulum_at_80_degrees_keeps_its_constraint_and_its_period():
    th0 = math.radians(80.0)
    fm = CartesianPendulum("pend", x=math.sin(th0), y=guess(-math.cos(th0)), vx=0.0).finalize()
    assert [v.name for v in fm.states] == ["x", "vx"]
    res = simulate_model(fm, duration=100.0, sample_time=1e-3)
    drift = np.max(np.abs(res["x"] ** 2 + res["y"] ** 2 - 1.0))
    assert drift <= 1e-8
    m = Model("AnglePendulum")
    g = m.parameter("g", 9.81)
    th, om = m.state("theta", start=th0), m.state("omega")
    m.der(th, om); m.der(om, -g * ca.sin(th))
    ang = simulate_model(m.finalize(), duration=100.0, sample_time=1e-3)
    p_cart, p_ang = _period(res.time, res["x"]), _period(ang.time, np.sin(ang["theta"]))
    assert abs(p_cart - p_ang) <= 1e-6 * p_ang
    # and both against the exact period 4 sqrt(L/g) K(sin(th0/2)) (AGM)
    a, b = 1.0, math.cos(th0 / 2)
    for _ in range(30):
        a, b = (a + b) / 2, math.sqrt(a * b)
    exact = 4 * math.sqrt(1 / 9.81) * math.pi / (2 * a)
    assert abs(p_cart - exact) <= 1e-6 * exact


def test_a_state_choice_that_stops_being_valid_is_refused_with_time_and_variables():
    class Free(CartesianPendulum):
        x = Variable("m")
        vx = Variable("m/s")

    th0 = math.radians(80.0)
    fm = Free("pend", x=math.sin(th0), y=guess(-math.cos(th0)), vx=0.0).finalize()
    assert [v.name for v in fm.states] == ["y", "vy"]   # pivoting at the start picks y
    with pytest.raises(SimulationError, match=r"pend: at t = 0\.5\d* s .* for x \(equation 5 of "
                                              r"pend \(Free\)\).*state_select='prefer'"):
        simulate_model(fm, duration=3.0, sample_time=1e-3)


# ---------------------------------------------------------------- errors for people
def test_an_under_determined_system_names_the_free_variables_per_component():
    s = System("Floating")
    s.add(src=E.ConstantVoltage(V=1.0), r=E.Resistor())
    s.connect(s.src.p, s.r.p); s.connect(s.src.n, s.r.n)
    with pytest.raises(ModelError, match=r"Floating is structurally singular .*under-determined: "
                                         r"no equation determines 1 of the variables .*(src|r)"):
        s.finalize()


def test_an_over_determined_system_names_the_redundant_equations():
    s = System("TwoSources")
    s.add(a=E.ConstantVoltage(V=1.0), b=E.ConstantVoltage(V=2.0), g=E.Ground())
    s.connect(s.a.p, s.b.p); s.connect(s.a.n, s.b.n, s.g.p)
    with pytest.raises(ModelError, match=r"TwoSources is structurally singular .*over-determined:"
                                         r" .*equation \d of (a|b) \(ConstantVoltage\)"):
        s.finalize()


def test_connecting_different_connector_types_or_units_names_both_ends():
    s = System("Mixed")
    s.add(r=E.Resistor(), j=R.Inertia())
    with pytest.raises(ModelError, match=r"connect\(r\.p, j\.flange_a\): connector types "
                                         r"differ: r\.p is a Pin, j\.flange_a a Flange"):
        s.connect(s.r.p, s.j.flange_a)

    class MilliPin(Connector):
        v = Potential("mV")
        i = Flow("A")

    class Odd(Component):
        p = MilliPin()

    s.add(o=Odd())
    with pytest.raises(ModelError, match=r"connect\(r\.n, o\.p\): connector types differ|"
                                         r"v is in 'V' at r\.n but in 'mV' at o\.p"):
        s.connect(s.r.n, s.o.p)


def test_conflicting_fixed_starts_are_named():
    s = System("Conflict")
    s.add(src=E.SignalVoltage(), r=E.Resistor(), c1=E.Capacitor(v=1.0), c2=E.Capacitor(v=2.0),
          g=E.Ground())
    s.connect(s.src.p, s.r.p); s.connect(s.r.n, s.c1.p, s.c2.p)
    s.connect(s.c1.n, s.c2.n, s.src.n, s.g.p)
    with pytest.raises(ModelError, match=r"Conflict: the fixed start values .*c[12]\.v = [12] "
                                         r".*conflict"):
        s.finalize()


def test_modifiers_and_declarations_are_checked():
    with pytest.raises(ModelError, match=r"Resistor has no parameter or variable 'Rr'.*'R'"):
        E.Resistor(Rr=2.0)
    with pytest.raises(ModelError, match=r"parameter R = -1 is not a finite number within"):
        E.Resistor(R=-1.0)
    s = System("Stray")
    other = E.Resistor()
    s.add(r=E.Resistor())
    with pytest.raises(ModelError, match=r"neither a connector of this component nor of one of "
                                         r"its direct sub-components"):
        s.connect(s.r.p, other.p)
    with pytest.raises(ModelError, match=r"cannot contain 'loop', which is itself or one of its "
                                         r"parents"):
        s.add(loop=s)
    with pytest.raises(ModelError, match=r"already belongs to"):
        System("Other").add(r=s.r)


def test_an_acausal_plant_sits_in_a_diagram_under_a_causal_controller():
    from toolkit.blocks import Constant, Gain, PlantBlock, Sum
    from toolkit.diagram import Diagram
    from toolkit.simulation import simulate
    s = System("Heater")
    s.add(body=H.HeatCapacitor(C=100.0, T=290.0), wall=H.ThermalConductor(G=1.0),
          air=H.FixedTemperature(T=290.0), heater=H.PrescribedHeatFlow())
    s.connect(s.body.port, s.wall.port_a, s.heater.port); s.connect(s.wall.port_b, s.air.port)
    plant = s.finalize()
    d = Diagram("temperature_loop", sample_time=0.1)
    d.add(PlantBlock("plant", plant, outputs={"T": ["body.T"]}), Constant("ref", 300.0),
          Sum("e", "+-"), Gain("kp", 50.0))
    d.connect("ref.y", "e.u1"); d.connect("plant.T", "e.u2"); d.connect("e.y", "kp.u")
    d.connect("kp.y", "plant.u")
    res = simulate(d.flatten(), duration=200.0)
    final = res.component("plant.T", 0)[-1]
    assert final == pytest.approx(290.0 + 50.0 * 10.0 / 51.0, abs=1e-3)   # P-control offset
    assert re.fullmatch(r"plant\.body\.C", [n for n in d.flatten().params.names()
                                             if n.endswith("body.C")][0])


def test_a_newton_solve_without_a_solution_stops_the_run_naming_its_variables():
    from toolkit.acausal import RealInput

    class SquareRoot(Component):
        """z solves z**2 = u (no real solution for u < 0); x integrates z."""

        u = RealInput("1")
        z = Variable("1", start=1.0)
        x = Variable("1")

        def equations(self):
            return [self.z ** 2 == self.u, der(self.x) == self.z]

    fm = SquareRoot("root").finalize()
    assert [b["kind"] for b in fm.structure.blocks if "z" in b["variables"]] == ["newton"]
    ok = simulate_model(fm, duration=1.0, sample_time=1e-2, inputs={"u": 4.0})
    assert ok["x"].ravel()[-1] == pytest.approx(2.0 * ok.time[-1], abs=1e-9)
    with pytest.raises(SimulationError, match=r"root: at t = 0 s the equations have no finite "
                                              r"solution for z \(equation 1 of root"):
        simulate_model(fm, duration=1.0, sample_time=1e-2, inputs={"u": -1.0})


def test_the_same_system_compiles_to_the_same_functions_every_time():
    def build():
        s = System("Parallel")
        s.add(src=E.SignalVoltage(), r=E.Resistor(R=10.0), c1=E.Capacitor(C=0.1, v=1.0),
              c2=E.Capacitor(C=0.3), g=E.Ground())
        s.connect(s.src.p, s.r.p); s.connect(s.r.n, s.c1.p, s.c2.p)
        s.connect(s.c1.n, s.c2.n, s.src.n, s.g.p)
        return s

    first = build()
    a, b, c = first.finalize(), first.finalize(), build().finalize()
    for other in (b, c):
        assert [v.name for v in other.states] == [v.name for v in a.states]
        assert other.ode.serialize() == a.ode.serialize()
        assert other.out.serialize() == a.out.serialize()
