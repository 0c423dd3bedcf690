"""The variable-step solvers (toolkit.solvers, loop driver ode.c): accuracy against closed forms
and scipy's Radau, dense output, inputs held per interval, and the errors people see."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from toolkit import Model
from toolkit.errors import SimulationError
from toolkit.solvers import CompiledOde, SolverSettings, integrate


def oscillator():
    m = Model("osc")
    w = m.parameter("w", 3.0)
    x, v = m.state("x", start=1.0), m.state("v", start=0.0)
    m.der(x, v)
    m.der(v, -w ** 2 * x)
    return m.finalize()


def van_der_pol(mu):
    m = Model("vdp")
    mu_ = m.parameter("mu", mu)
    x, y = m.state("x", start=2.0), m.state("y", start=0.0)
    m.der(x, y)
    m.der(y, mu_ * (1 - x ** 2) * y - x)
    return m.finalize()


def robertson():
    m = Model("robertson")
    y1, y2, y3 = (m.state(n, start=s) for n, s in (("y1", 1.0), ("y2", 0.0), ("y3", 0.0)))
    m.der(y1, -0.04 * y1 + 1e4 * y2 * y3)
    m.der(y2, 0.04 * y1 - 1e4 * y2 * y3 - 3e7 * y2 ** 2)
    m.der(y3, 3e7 * y2 ** 2)
    return m.finalize()


def radau(model, t, rtol, atol):
    """scipy's Radau with the exact Jacobian: the reference solution at ``t``."""
    f = lambda _t, y: np.asarray(model.ode(_t, y, [], model.p)).ravel()  # noqa: E731
    jac = lambda _t, y: np.asarray(model.ode_jac(_t, y, [], model.p)[0])  # noqa: E731
    return solve_ivp(f, (t[0], t[-1]), model.x0, method="Radau", t_eval=t, rtol=rtol, atol=atol,
                     jac=jac).y.T


def scaled_error(x, ref):
    return float(np.max(np.abs(x - ref) / np.abs(ref).max(axis=0)))


@pytest.fixture(scope="module")
def osc():
    return CompiledOde(oscillator())


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
@pytest.mark.parametrize("rtol", [1e-6, 1e-9, 1e-12])
def test_the_error_follows_the_tolerance_against_the_closed_form(osc, method, rtol):
    t = np.linspace(0.0, 10.0, 2001)
    sol = osc.solve(t, settings=SolverSettings(method, rtol=rtol, atol=rtol))
    err = np.max(np.abs(sol["x"] - np.cos(3.0 * t)))
    assert rtol / 100 < err < 30 * rtol   # follows the tolerance, neither sloppy nor luck
    assert sol.stats["accepted"] + sol.stats["rejected"] == sol.stats["steps"]
    assert sol.stats["t_reached"] == t[-1]


def test_dense_output_fills_a_fine_grid_without_extra_steps(osc):
    coarse = osc.solve([0.0, 10.0], settings=SolverSettings("dopri5", rtol=1e-9, atol=1e-9))
    t = np.linspace(0.0, 10.0, 100_001)
    fine = osc.solve(t, settings=SolverSettings("dopri5", rtol=1e-9, atol=1e-9))
    assert fine.stats["steps"] == coarse.stats["steps"] < 1000   # outputs cost no steps
    assert np.max(np.abs(fine["x"] - np.cos(3.0 * t))) < 1e-7     # 4th-order interpolant
    assert fine.x[-1].tolist() == coarse.x[-1].tolist()            # the end is a step end


def test_parameters_and_start_values_by_name(osc):
    t = np.linspace(0.0, 1.0, 11)
    sol = osc.solve(t, x0={"x": 2.0}, p=[1.0], settings=SolverSettings(rtol=1e-10, atol=1e-12))
    assert np.max(np.abs(sol["x"] - 2.0 * np.cos(t))) < 1e-8


def test_inputs_per_interval_are_held_and_each_interval_is_a_time_event():
    m = Model("integrator")
    u = m.input("u")
    x = m.state("x")
    m.der(x, u)
    model = m.finalize()
    t = np.linspace(0.0, 1.0, 11)
    u_rows = np.arange(11.0).reshape(-1, 1)       # row j holds over [t_j, t_j+1)
    sol = integrate(model, t, u=u_rows, settings=SolverSettings("rodas4", rtol=1e-8))
    exact = np.concatenate([[0.0], np.cumsum(u_rows[:-1, 0] * 0.1)])
    assert np.max(np.abs(sol["x"] - exact)) < 1e-12
    held = integrate(model, t, u=[2.0], settings=SolverSettings("dopri5"))
    assert np.max(np.abs(held["x"] - 2.0 * t)) < 1e-12


def test_robertson_to_1e5_s_against_radau():
    model = robertson()
    t = np.concatenate([[0.0], np.logspace(-5, 5, 41)])
    ref = radau(model, t, 1e-11, 1e-17)
    sol = integrate(model, t, settings=SolverSettings("rodas4", rtol=1e-9, atol=1e-15))
    assert scaled_error(sol.x, ref) < 1e-6
    assert sol.stats["steps"] < 5000
    assert abs(sol.x[-1].sum() - 1.0) < 1e-9        # mass is conserved


@pytest.mark.slow
def test_van_der_pol_mu_1000_over_3000_s_against_radau():
    model = van_der_pol(1000.0)
    t = np.linspace(0.0, 3000.0, 301)
    ref = radau(model, t, 1e-11, 1e-11)
    sol = integrate(model, t, settings=SolverSettings("rodas4", rtol=1e-10, atol=1e-10))
    assert scaled_error(sol.x, ref) < 1e-6


def test_an_explicit_method_on_a_stiff_model_names_the_budget_and_the_stiff_method():
    with pytest.raises(SimulationError, match=r"vdp: the dopri5 run stopped at t = .* after "
                                              r"2,000 steps: .*max_steps.*rodas4"):
        integrate(van_der_pol(1000.0), [0.0, 3000.0],
                  settings=SolverSettings("dopri5", max_steps=2000))


@pytest.mark.parametrize("kw, msg", [
    ({"method": "rk45"}, r"solver method 'rk45' is unknown; the methods: dopri5, rodas4"),
    ({"rtol": 0.0}, r"rtol=0.0 is out of range"),
    ({"rtol": 2.0}, r"rtol=2.0 is out of range"),
    ({"atol": float("nan")}, r"atol=nan is out of range"),
    ({"max_step": 0.0}, r"max_step=0.0 must be > 0"),
    ({"max_steps": 1.5}, r"max_steps=1.5 must be a whole number"),
])
def test_bad_settings_name_the_setting(kw, msg):
    with pytest.raises(SimulationError, match=msg):
        SolverSettings(**kw)


def test_bad_times_and_vectors_are_refused(osc):
    with pytest.raises(SimulationError, match="increasing"):
        osc.solve([0.0, 2.0, 1.0])
    with pytest.raises(SimulationError, match=r"osc: no state 'q'.*"):
        osc.solve([0.0, 1.0], x0={"q": 1.0})
    with pytest.raises(SimulationError, match=r"3 state values for 2 states"):
        osc.solve([0.0, 1.0], x0=[1.0, 2.0, 3.0])
