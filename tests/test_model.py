"""The generic Model API: declarations, completeness checks, Functions and their derivatives."""

import math
import re

import casadi as ca
import numpy as np
import pytest

from toolkit import FinalizedModel, Model
from toolkit.errors import ModelError, ParameterError, ToolkitWarning


def pendulum(**finalize):
    """A damped pendulum driven by a torque: 2 states, 1 input, 2 parameters, 2 outputs."""
    m = Model("Pendulum")
    g = m.parameter("g", 9.81, unit="m/s2", min=0.0, description="gravity")
    c = m.parameter("c", 0.1, unit="1/s", min=0.0, description="damping")
    th = m.state("theta", start=0.1, unit="rad")
    om = m.state("omega", start=-0.2, unit="rad/s")
    tq = m.input("torque", start=0.5, unit="N.m")
    m.der(th, om)
    m.der("omega", -g * ca.sin(th) - c * om + tq)
    m.output("theta_deg", th * 180 / math.pi, unit="deg")
    m.output("energy", 0.5 * om**2 + g * (1 - ca.cos(th)), unit="J/kg")
    m.validator(lambda v: ["weak gravity"] if v["g"] < 5 else [])
    m.parameter_set("moon", {"g": 1.62})
    return m


@pytest.fixture(scope="module")
def pend():
    return pendulum().finalize()


def test_functions_are_named_and_take_t_x_u_p(pend):
    for kind, fn in pend.functions().items():
        assert fn.name() == f"Pendulum_{kind}"
        assert [fn.name_in(i) for i in range(4)] == ["t", "x", "u", "p"]
    assert pend.ode_fwd.name_in(4) == "dx" and pend.ode_adj.name_out(1) == "u_bar"
    assert (pend.nx, pend.nu, pend.ny) == (2, 1, 2)
    np.testing.assert_array_equal(pend.x0, [0.1, -0.2])
    np.testing.assert_array_equal(pend.u0, [0.5])
    np.testing.assert_array_equal(pend.p, [9.81, 0.1])


def test_ode_and_out_values(pend):
    x = np.array([0.3, 0.4])
    xdot = pend.evaluate_ode(x, [0.2])
    np.testing.assert_allclose(xdot, [0.4, -9.81 * math.sin(0.3) - 0.1 * 0.4 + 0.2], rtol=1e-15)
    y = pend.evaluate_out(x)
    np.testing.assert_allclose(y, [0.3 * 180 / math.pi, 0.08 + 9.81 * (1 - math.cos(0.3))],
                               rtol=1e-15)


def test_derivative_functions_agree_with_each_other_and_finite_differences(pend):
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=2), rng.normal(size=1)
    args = (0.0, x, u, pend.p)
    dfdx, dfdu = (np.array(a) for a in pend.ode_jac(*args))
    dydx, dydu = (np.array(a) for a in pend.out_jac(*args))
    eps = 1e-6
    for i in range(2):
        e = np.eye(2)[i] * eps
        fd = (pend.evaluate_ode(x + e, u) - pend.evaluate_ode(x - e, u)) / (2 * eps)
        np.testing.assert_allclose(dfdx[:, i], fd, atol=1e-8)
    dx, du = rng.normal(size=2), rng.normal(size=1)
    np.testing.assert_allclose(np.array(pend.ode_fwd(*args, dx, du)).ravel(),
                               dfdx @ dx + dfdu @ du, atol=1e-14)
    np.testing.assert_allclose(np.array(pend.out_fwd(*args, dx, du)).ravel(),
                               dydx @ dx + dydu @ du, atol=1e-13)
    bar = rng.normal(size=2)
    xb, ub = pend.ode_adj(*args, bar)
    np.testing.assert_allclose(np.array(xb).ravel(), dfdx.T @ bar, atol=1e-14)
    np.testing.assert_allclose(np.array(ub).ravel(), dfdu.T @ bar, atol=1e-14)
    xb, ub = pend.out_adj(*args, bar)
    np.testing.assert_allclose(np.array(xb).ravel(), dydx.T @ bar, atol=1e-13)


def test_state_without_derivative_is_named():
    m = Model("Half")
    m.state("a")
    m.state("b")
    m.der("a", 1.0)
    with pytest.raises(ModelError, match=r"model Half: derivative missing for state\(s\): b; "
                                         r"give each one der\(state, expression\)"):
        m.finalize()


def test_free_symbol_is_named():
    m = Model("Leaky")
    x = m.state("x")
    k = ca.SX.sym("k")
    m.der(x, -k * x)
    with pytest.raises(ModelError, match=r"model Leaky: der\(x\) uses the symbol 'k', which is "
                                         r"not declared in this model; declare it"):
        m.finalize()


def test_foreign_symbol_with_a_declared_name_is_caught():
    m = Model("Twin")
    x = m.state("x")
    m.parameter("k", 1.0)
    m.der(x, 1.0)
    m.output("y", ca.SX.sym("k") * x)
    with pytest.raises(ModelError, match=r"output 'y' uses a symbol named 'k' that is not this "
                                         r"model's parameter 'k' but a different symbol with the "
                                         r"same name"):
        m.finalize()


def test_outputs_are_usable_in_later_outputs_and_in_der():
    """As in Modelica: an output is a named expression, substituted where it is used."""
    m = Model("Chain")
    k = m.parameter("k", 2.0)
    x = m.state("x", start=1.0)
    u = m.input("u", start=0.5)
    y1 = m.output("y1", k * x)
    y2 = m.output("y2", y1 + u)
    m.output("y3", y2 * y1)
    m.der(x, -y2)
    chain = m.finalize()
    assert chain.evaluate_out([3.0]).tolist() == [6.0, 6.5, 39.0]
    assert chain.evaluate_ode([3.0]).tolist() == [-6.5]
    jac_x, jac_u = chain.ode_jac(0, 3.0, 0.5, chain.p)
    assert (float(jac_x), float(jac_u)) == (-2.0, -1.0)
    assert not chain.ode.has_free() and chain.ode.n_in() == 4


def test_a_symbol_named_like_an_output_is_not_that_output():
    m = Model("Alias")
    x = m.state("x")
    m.output("y1", x)
    m.der(x, -ca.SX.sym("y1"))
    with pytest.raises(ModelError, match=r"der\(x\) uses a symbol named 'y1' that is not this "
                                         r"model's output 'y1'"):
        m.finalize()


def test_an_undeclared_symbol_gets_a_suggestion():
    m = Model("Typo")
    x = m.state("x")
    m.parameter("gain", 1.0)
    m.der(x, -ca.SX.sym("gian") * x)
    with pytest.raises(ModelError, match=r"uses the symbol 'gian', which is not declared in this "
                                         r"model \(did you mean 'gain'\?\)"):
        m.finalize()


@pytest.mark.parametrize("where", ["der", "output", "state"])
def test_mx_expressions_are_refused_clearly(where):
    m = Model("Mixed")
    x = m.state("x")
    z = ca.MX.sym("z")
    with pytest.raises(ModelError, match=r"model Mixed: .*casadi MX expression"):
        if where == "der":
            m.der(x, 2 * z)
        elif where == "output":
            m.output("y", z)
        else:
            m.der(z, 1.0)


def test_a_non_expression_is_refused_clearly():
    m = Model("Wordy")
    x = m.state("x")
    with pytest.raises(ModelError, match=r"der\(x\) must be a number or a casadi SX expression"
                                         r" of the model's symbols, got str 'fast'"):
        m.der(x, "fast")


@pytest.mark.parametrize("bad", ["2x", "a b", "x..y", ".x", "x.", "a.2b", "th[0]", "class",
                                 "a.class", "", "ü"])
def test_illegal_names_are_rejected(bad):
    with pytest.raises(ModelError, match=r"state name .* is not a legal identifier: use a letter"):
        Model("M").state(bad)


def test_hierarchical_variable_names_are_legal():
    m = Model("M")
    x = m.state("motor.inertia.phi", start=0.5)
    m.der(x, -x)
    m.output("motor.inertia.phi_twice", 2 * x)
    fm = m.finalize()
    assert [v.name for v in fm.states] == ["motor.inertia.phi"]
    assert fm.evaluate_out([0.5]).tolist() == [1.0]


def test_illegal_model_name():
    with pytest.raises(ModelError, match=r"model name 'wheeled robot' is not a legal identifier"):
        Model("wheeled robot")


@pytest.mark.parametrize("bad, suggestion", [("robot_", "robot"), ("wheeled__robot",
                                                                   "wheeled_robot")])
def test_model_name_that_casadi_refuses_in_function_names(bad, suggestion):
    with pytest.raises(ModelError, match=rf"model name '{bad}' has a double or trailing "
                                         rf"underscore, .* e\.g\. '{suggestion}'"):
        Model(bad)
    m = Model("M")
    x = m.state("x_")   # variable names do not enter function names
    m.der(x, -x)
    assert m.finalize().ode.name() == "M_ode"


def test_duplicate_and_misdirected_declarations():
    m = Model("Dup")
    x = m.state("x")
    with pytest.raises(ModelError, match=r"model Dup: input 'x' is already declared as a state"):
        m.input("x")
    with pytest.raises(ModelError, match=r"der\(\) needs a declared state, got 'xx' "
                                         r"\(did you mean 'x'\?\)"):
        m.der("xx", 0.0)
    m.der(x, 0.0)
    with pytest.raises(ModelError, match=r"state 'x' already has a derivative"):
        m.der(x, 1.0)
    with pytest.raises(ModelError, match=r"output 'v' must be scalar, got \(2, 1\)"):
        m.output("v", ca.vertcat(x, x))
    with pytest.raises(ModelError, match=r"is not a declared variable of this model"):
        m.der(ca.SX.sym("z"), 0.0)


def test_bounds_are_checked():
    with pytest.raises(ModelError, match=r"parameter 'k' has min 2 > max 1"):
        Model("B").parameter("k", 1.5, min=2.0, max=1.0)
    m = Model("B")
    x = m.state("x", start=2.0, max=1.0)
    m.der(x, 0.0)
    with pytest.raises(ModelError, match=r"state 'x' start 2 is outside its bounds \[-inf, 1\]"):
        m.finalize()


@pytest.mark.parametrize("value, upper, bounds", [(5.0, 1.0, r"\[0, 1\]"),
                                                  (math.nan, 1.0, r"\[0, 1\]"),
                                                  (math.inf, math.inf, r"\[0, inf\]")])
def test_parameter_value_outside_its_bounds_is_refused_at_finalize(value, upper, bounds):
    m = Model("B")
    a = m.parameter("a", value, min=0.0, max=upper)
    x = m.state("x")
    m.der(x, -a * x)
    with pytest.raises(ModelError, match=rf"model B: parameter 'a' value {value:g} is not a "
                                         rf"finite number within its bounds {bounds}"):
        m.finalize()


def test_model_without_states_and_finalized_model_is_frozen():
    with pytest.raises(ModelError, match=r"model Empty has no states"):
        Model("Empty").finalize()
    m = pendulum()
    m.finalize()
    with pytest.raises(ModelError, match=r"model Pendulum is finalized: cannot add state 'z'"):
        m.state("z")
    with pytest.raises(TypeError, match=r"Model\(\.\.\.\)\.finalize\(\)"):
        FinalizedModel()


def test_with_parameters_copies_and_validates(pend):
    with pytest.warns(ToolkitWarning, match=re.escape("Pendulum parameters (moon): weak gravity")):
        moon = pend.with_parameters("moon")
    assert moon.parameter_values() == {"g": 1.62, "c": 0.1}
    assert pend.parameter_values() == {"g": 9.81, "c": 0.1}
    assert moon.ode is pend.ode  # Functions are shared, not rebuilt
    assert moon.evaluate_ode([math.pi / 2, 0], [0])[1] == pytest.approx(-1.62)
    with pytest.raises(ParameterError, match=r"overrides: 'gg' is not a parameter of model "
                                             r"Pendulum \(did you mean 'g'\?\)"):
        pend.with_parameters({"gg": 1.0})


def test_lookups_suggest_names(pend):
    assert pend.index("omega") == 1 and pend.index("energy") == 1 and pend.index("c") == 1
    with pytest.raises(ModelError, match=r"has no variable 'omgea' \(did you mean 'omega'\?\)"):
        pend.index("omgea")
    with pytest.raises(ModelError, match=r"has no variable 'thet' \(did you mean 'theta'\?\)"):
        pendulum().symbol("thet")


def test_summary_lists_every_variable_with_units(pend):
    text = pend.summary()
    assert text.splitlines()[0] == ("model Pendulum: 2 states, 1 inputs, 2 outputs, 2 parameters "
                                    "(set: default)")
    for needle in ("theta", "[rad/s]", "torque", "[N.m]", "theta_deg", "[deg]", "= 9.81"):
        assert needle in text
