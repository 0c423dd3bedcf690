"""The wheeled-robot plant against the spec (§1, acceptance criteria A1–A4)."""

import math
import warnings

import casadi as ca
import numpy as np
import pytest

from toolkit.errors import ModelError, ToolkitWarning
from toolkit.models.wheeled_robot.model import plant as wr

SETS = ("consistent", "paper_tableI")
CASES = [(v, s) for v in wr.VARIANTS for s in SETS]

#: Spec §1.5 table: eigenvalues of D (translational D11 + D12, rotational D11 − D12).
EIGENVALUES = {
    ("paper", "paper_tableI"): (0.20585, 2.392544),
    ("derived", "paper_tableI"): (0.20585, 2.36),
    ("paper", "consistent"): (0.6225, 2.6592),
    ("derived", "consistent"): (0.6225, 2.36),
}


def make_plant(variant, params, overrides=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ToolkitWarning)
        plant = wr.wheeled_robot_plant(variant, params)
        return plant.with_parameters(overrides) if overrides else plant


def closed_form(variant, v, vdot):
    """Spec §1.5 closed forms of D and n (a = 0)."""
    r, l, d, m, m_c, inertia, i_w = (v[k] for k in ("r", "l", "d", "m", "m_c", "I", "I_w"))
    b, c = l / 2, r / l
    if variant == "paper":
        d11 = c**2 * m * (b**2 + d**2) + 2 * c**2 * d**2 * m_c + c**2 * inertia + i_w
        d12 = c**2 * (m * (b**2 - d**2) - 2 * d**2 * m_c - inertia)
        k = 2 * c**3 * b * d * (m + m_c)
    else:
        d11 = c**2 * (m * b**2 + inertia) + i_w
        d12 = c**2 * (m * b**2 - inertia)
        k = 2 * c**3 * b * d * m_c
    vr, vl = vdot
    return np.array([[d11, d12], [d12, d11]]), k * np.array([vr * vl - vl**2, vr * vl - vr**2])


def dynamics_function(variant):
    """(q, vdot, p) -> (D, n, JTh) from the toolkit's derivation, p in plant order."""
    par = wr.parameter_symbols()
    q, vdot = ca.SX.sym("q", 5), ca.SX.sym("vdot", 2)
    dyn = wr.reduced_dynamics(variant, q, vdot, par)
    return ca.Function("dyn", [q, vdot, wr.parameter_vector(par)],
                       [dyn["D"], dyn["n"], dyn["JTh"]])


@pytest.mark.parametrize("variant,params", CASES)
def test_A1_derived_D_and_n_equal_closed_forms_and_drive_the_plant(variant, params):
    plant = make_plant(variant, params)
    values = plant.parameter_values()
    fn = dynamics_function(variant)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform(-4, 4, 7)
        tau = rng.uniform(-1, 1, 2)
        D, n, jth = (np.array(a) for a in fn(x[:5], x[5:], plant.p))
        D_ref, n_ref = closed_form(variant, values, x[5:])
        assert np.max(np.abs(D - D_ref)) <= 1e-12
        assert np.max(np.abs(n.ravel() - n_ref)) <= 1e-12
        # The Model's own der() equations solve D v̈ + n + Jᵀh = τ with these D and n.
        vddot = plant.evaluate_ode(x, tau)[5:]
        assert np.max(np.abs(D_ref @ vddot + n_ref + jth.ravel() - tau)) <= 1e-12


def test_derived_lateral_offset_breaks_symmetry_as_the_spec_says():
    plant = make_plant("derived", {"a": 0.05})
    v = plant.parameter_values()
    fn = dynamics_function("derived")
    vdot = np.array([0.7, -0.4])
    D, n, _ = fn([0.1, 0.2, 0.9, 0, 0], vdot, plant.p)
    D_ref, n_ref = closed_form("derived", v, vdot)
    shift = 2 * (v["r"] / v["l"]) ** 2 * (v["l"] / 2) * v["m_c"] * v["a"]
    np.testing.assert_allclose(np.array(D), D_ref + np.diag([-shift, shift]), atol=1e-14)
    np.testing.assert_allclose(np.array(n).ravel(), n_ref, atol=1e-14)


@pytest.mark.parametrize("variant,params", CASES)
def test_A2_D_symmetric_positive_definite_with_table_eigenvalues(variant, params):
    plant = make_plant(variant, params)
    fn = dynamics_function(variant)
    rng = np.random.default_rng(3)
    Ds = [np.array(fn(rng.uniform(-4, 4, 5), rng.uniform(-2, 2, 2), plant.p)[0])
          for _ in range(5)]
    for D in Ds:
        assert np.max(np.abs(D - D.T)) <= 1e-15  # D12 and D21 are summed in other orders
        np.testing.assert_allclose(D, Ds[0], atol=1e-14)  # constant: independent of q, v̇
    eig = np.linalg.eigvalsh(Ds[0])
    assert np.all(eig > 0)
    np.testing.assert_allclose(eig, EIGENVALUES[(variant, params)], atol=1e-6)


@pytest.mark.parametrize("variant", wr.VARIANTS)
def test_constraints_annihilate_their_own_null_space_and_P(variant):
    par = wr.parameter_symbols()
    q, qdot = ca.SX.sym("q", 5), ca.SX.sym("qdot", 5)
    lag = wr.lagrangian(variant, q, qdot, par)
    fn = ca.Function("f", [q, wr.parameter_vector(par)],
                     [lag["A"] @ lag["W"], lag["W"].T @ lag["P"], lag["M"] - lag["M"].T])
    plant = make_plant(variant, {"a": 0.03})
    for phi in np.linspace(-3, 3, 7):
        AW, WtP, asym = fn([0.3, -0.2, phi, 1, 2], plant.p)
        assert np.max(np.abs(np.array(AW))) <= 1e-15
        np.testing.assert_array_equal(np.array(WtP), np.eye(2))
        assert not np.any(np.array(asym))


def test_mixed_pair_is_not_orthogonal():
    # Spec §1.3: A_P0 · W_paper = [[d r/(2b), −d r/(2b)], [0, 0], [0, 0]].
    plant = make_plant("derived", "consistent")
    v = plant.parameter_values()
    q = ca.SX.sym("q", 5)
    A0 = wr.lagrangian("derived", q, ca.SX.zeros(5), v)["A"]
    W_paper = wr.null_space("paper", q, v)
    AW = np.array(ca.Function("f", [q], [A0 @ W_paper])([0, 0, 0.7, 0, 0]))
    k = v["d"] * v["r"] / v["l"]
    np.testing.assert_allclose(AW, [[k, -k], [0, 0], [0, 0]], atol=1e-15)


def test_JTh_example_of_spec_1_6():
    # φ = π/4, Table I: Jᵀh = [3.056, 0.741] N·m; read back from the plant's own ode with
    # v̇ = 0, τ = 0, where D v̈ = −Jᵀh.
    plant = make_plant("derived", "paper_tableI")
    x = np.array([0, 0, math.pi / 4, 0, 0, 0, 0])
    vddot = plant.evaluate_ode(x, [0, 0])[5:]
    D = np.array(dynamics_function("derived")(x[:5], [0, 0], plant.p)[0])
    np.testing.assert_allclose(-D @ vddot, [3.056, 0.741], atol=5e-4)
    jth = np.array(dynamics_function("derived")(x[:5], [0, 0], plant.p)[2]).ravel()
    np.testing.assert_allclose(jth, [3.05615, 0.74101], atol=1e-5)


@pytest.mark.parametrize("variant", wr.VARIANTS)
def test_outputs_task_point_axle_and_energy(variant):
    plant = make_plant(variant, {"a": 0.04})
    v = plant.parameter_values()
    d, a = v["d"], v["a"]
    rng = np.random.default_rng(4)
    fn = dynamics_function(variant)
    for _ in range(5):
        x = rng.uniform(-2, 2, 7)
        y = dict(zip((o.name for o in plant.outputs), plant.evaluate_out(x)))
        phi = x[2]
        t, n = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
        if variant == "derived":
            p0, pd = x[:2], x[:2] + d * t + a * n
        else:
            pd, p0 = x[:2], x[:2] - d * t - a * n
        np.testing.assert_allclose([y["x_task"], y["y_task"]], pd, atol=1e-14)
        np.testing.assert_allclose([y["x_axle"], y["y_axle"]], p0, atol=1e-14)
        assert y["phi_task"] == phi
        assert [y["wheel_angle_R"], y["wheel_angle_L"], y["wheel_rate_R"], y["wheel_rate_L"]] \
            == list(x[3:])
        D = np.array(fn(x[:5], x[5:], plant.p)[0])
        assert abs(y["kinetic_energy"] - 0.5 * x[5:] @ D @ x[5:]) <= 2e-15 * max(
            1, y["kinetic_energy"])
        # The task velocity is the time derivative of the task pose along the plant's motion.
        dy_dx = np.array(plant.out_jac(0, x, [0, 0], plant.p)[0])
        xdot = plant.evaluate_ode(x, [0, 0])
        rate = dy_dx @ xdot
        idx = [plant.index(k) for k in ("x_task", "y_task", "phi_task")]
        np.testing.assert_allclose(rate[idx], [y["xdot_task"], y["ydot_task"],
                                               y["phidot_task"]], atol=1e-13)


def rk4_trajectory(f, x0, steps, h):
    """States after each of ``steps`` RK4 steps of ẋ = f(x), run as one casadi mapaccum."""
    x = ca.SX.sym("x", len(x0))
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    step = ca.Function("rk4", [x], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return np.array(step.mapaccum("rk4_run", steps)(x0))


H, STEPS = 1e-3, 5000  # RK4 with 1 ms over 5 s (spec §1.8)


@pytest.mark.parametrize("variant,params", CASES)
def test_A3_full_KKT_model_agrees_with_reduced_model(variant, params):
    # The load h is included in both (as −J_qᵀh in the full model, Jᵀh in the reduced one).
    plant = make_plant(variant, params)
    full = wr.full_constrained_model(variant)
    tau = np.array([0.5, 0.2])
    q0, v0 = np.array([0.1, -0.2, 0.3, 0.0, 0.0]), np.array([0.3, -0.1])
    reduced = rk4_trajectory(lambda x: plant.ode(0, x, tau, plant.p),
                             np.concatenate([q0, v0]), STEPS, H)
    qdot0 = np.array(full.null_space(q0, plant.p)) @ v0
    acc = lambda z: ca.vertcat(z[5:], full.accel(z[:5], z[5:], tau, plant.p)[0])  # noqa: E731
    full_traj = rk4_trajectory(acc, np.concatenate([q0, qdot0]), STEPS, H)
    assert np.max(np.abs(full_traj[:5] - reduced[:5])) <= 1e-9
    assert np.max(np.abs(full_traj[8:10] - reduced[5:7])) <= 1e-9
    drift = np.array(full.constraint.map(STEPS)(full_traj[:5], full_traj[5:], plant.p))
    assert np.max(np.abs(drift)) <= 1e-10
    # The motion is not trivial: the robot has moved and turned.
    assert np.hypot(*(reduced[:2, -1] - q0[:2])) > 0.1 and abs(reduced[2, -1] - q0[2]) > 0.1


@pytest.mark.parametrize("variant,params", CASES)
def test_A4_energy_is_conserved_without_torque(variant, params):
    # h = 0: a constant load would do work. Reduced and full model both conserve ½q̇ᵀMq̇.
    plant = make_plant(variant, params, {"f1": 0, "f2": 0, "u_h": 0})
    full = wr.full_constrained_model(variant)
    q0, v0 = np.zeros(5), np.array([2.0, -1.5])
    zero = np.zeros(2)
    reduced = rk4_trajectory(lambda x: plant.ode(0, x, zero, plant.p),
                             np.concatenate([q0, v0]), STEPS, H)
    energy = np.array(plant.out.map(STEPS)(0, reduced, zero, plant.p))[
        plant.index("kinetic_energy")]
    e0 = plant.evaluate_out(np.concatenate([q0, v0]))[plant.index("kinetic_energy")]
    assert e0 > 1.0
    assert np.max(np.abs(energy - e0)) <= 1e-9
    qdot0 = np.array(full.null_space(q0, plant.p)) @ v0
    acc = lambda z: ca.vertcat(z[5:], full.accel(z[:5], z[5:], zero, plant.p)[0])  # noqa: E731
    full_traj = rk4_trajectory(acc, np.concatenate([q0, qdot0]), STEPS, H)
    full_energy = np.array(full.energy.map(STEPS)(full_traj[:5], full_traj[5:], plant.p))
    assert abs(float(full.energy(q0, qdot0, plant.p)) - e0) <= 2e-15 * e0
    assert np.max(np.abs(full_energy - e0)) <= 1e-9


def test_controller_model_default_is_paper_eq11_with_table_I():
    with pytest.warns(ToolkitWarning, match="total mass below platform mass"):
        cm = wr.controller_model()
    assert (cm.variant, cm.parameter_set) == ("paper", "paper_tableI")
    np.testing.assert_allclose(cm.D_hat, [[1.299197, -1.093347], [-1.093347, 1.299197]],
                               atol=1e-12)
    assert cm.coriolis_coefficient == pytest.approx(0.013608, abs=1e-12)


@pytest.mark.parametrize("variant", wr.VARIANTS)
def test_controller_coriolis_equals_derived_n_also_with_lateral_offset(variant):
    cm = wr.controller_model(variant, {"a": 0.06})
    plant = make_plant(variant, {"a": 0.06})
    fn = dynamics_function(variant)
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, vdot = rng.uniform(-2, 2, 5), rng.uniform(-2, 2, 2)
        D, n, _ = fn(q, vdot, plant.p)
        np.testing.assert_allclose(np.array(cm.coriolis(vdot)).ravel(), np.array(n).ravel(),
                                   atol=1e-14)
        np.testing.assert_allclose(cm.D_hat, np.array(D), atol=1e-14)


def test_model_names_and_function_names_per_variant():
    derived, paper = make_plant("derived", "consistent"), make_plant("paper", "consistent")
    assert (derived.name, paper.name) == ("WheeledRobot", "WheeledRobotPaper")
    assert derived.ode.name() == "WheeledRobot_ode"
    assert paper.ode_adj.name() == "WheeledRobotPaper_ode_adj"
    assert [s.name for s in derived.states] == ["x", "y", "phi", "theta_R", "theta_L",
                                                "dtheta_R", "dtheta_L"]
    assert [(u.name, u.unit) for u in derived.inputs] == [("tau_R", "N.m"), ("tau_L", "N.m")]
    assert derived.parameters["I"].unit == "kg.m2" and derived.parameters["r"].min > 0


def test_unknown_variant_names_the_choices():
    with pytest.raises(ModelError, match=r"unknown plant variant 'paperr'.*derived, paper.*"
                                         r"did you mean 'paper'"):
        wr.wheeled_robot_plant("paperr")
