"""toolkit.mechanics: Lagrange's equations, constraints and null-space reduction, checked against
closed forms (the robot's own derivation is checked in test_wr_mechanics.py)."""

import casadi as ca
import numpy as np
import pytest

from toolkit.errors import ModelError
from toolkit.mechanics import constrained_accelerations, lagrange_equations, reduce_to_null_space

RNG = np.random.default_rng(7)


def test_a_pendulum_gets_its_textbook_equation_and_energy():
    th, om, g, l, m = ca.SX.sym("th"), ca.SX.sym("om"), 9.81, 0.7, 1.3
    L = 0.5 * m * l**2 * om**2 + m * g * l * ca.cos(th)     # hanging: V = −m g l cos θ
    eom = lagrange_equations(L, th, om, forces=-0.2 * om)
    f = ca.Function("f", [th, om], [eom.accelerations(), eom.energy, eom.M])
    for theta, omega in RNG.uniform(-3, 3, (20, 2)):
        acc, energy, mass = (float(v) for v in f(theta, omega))
        expected = -g / l * np.sin(theta) - 0.2 * omega / (m * l**2)
        assert abs(acc - expected) <= 1e-12 * max(1, abs(expected))
        assert abs(energy - (0.5 * m * l**2 * omega**2 - m * g * l * np.cos(theta))) <= 1e-12
        assert abs(mass - m * l**2) <= 1e-12


def test_bad_input_is_named():
    q, qd = ca.SX.sym("q", 2), ca.SX.sym("qd", 2)
    L = 0.5 * qd[0] ** 2 + 0.5 * qd[1] ** 2
    with pytest.raises(ModelError, match="q must be a column of distinct SX symbols"):
        lagrange_equations(L, 2 * q, qd)
    with pytest.raises(ModelError, match="q has 2 coordinates but qdot has 1 velocities"):
        lagrange_equations(L, q, qd[0])
    with pytest.raises(ModelError, match="forces has 3 components for 2 coordinates"):
        lagrange_equations(L, q, qd, ca.SX.zeros(3, 1))
    with pytest.raises(ModelError, match=r"structurally singular \(rank 1 < 2\)"):
        lagrange_equations(0.5 * qd[0] ** 2 - q[1] ** 2, q, qd)
    with pytest.raises(ModelError, match="the Lagrangian must be a scalar"):
        lagrange_equations(qd, q, qd)
    eom = lagrange_equations(L, q, qd)
    with pytest.raises(ModelError, match=r"W must be 2×1"):
        reduce_to_null_space(eom, ca.SX.ones(3, 1), ca.SX.sym("v", 1))
    with pytest.raises(ModelError, match="W may depend on the coordinates q, not on the "
                       "velocities"):
        reduce_to_null_space(eom, ca.vertcat(qd[0], 1), ca.SX.sym("v", 1))
    with pytest.raises(ModelError, match="constraint matrix A has 3 columns for 2 coordinates"):
        constrained_accelerations(eom, ca.SX.ones(1, 3))


def _unicycle():
    """A unicycle whose centre of mass lies d ahead of its axle: q = (x, y, θ) of the axle, no
    sideways slip (ẋ sin θ − ẏ cos θ = 0), a force F along the heading and a torque τ."""
    q, qdot = ca.SX.sym("q", 3), ca.SX.sym("qdot", 3)
    p = ca.SX.sym("p", 3)                       # m [kg], J [kg m²] about the centre, d [m]
    m, J, d = p[0], p[1], p[2]
    theta, omega = q[2], qdot[2]
    vc = ca.vertcat(qdot[0] - d * ca.sin(theta) * omega, qdot[1] + d * ca.cos(theta) * omega)
    lag = 0.5 * m * ca.dot(vc, vc) + 0.5 * J * omega**2
    u = ca.SX.sym("u", 2)                       # F [N], τ [N m]
    forces = ca.vertcat(u[0] * ca.cos(theta), u[0] * ca.sin(theta), u[1])
    W = ca.vertcat(ca.horzcat(ca.cos(theta), 0), ca.horzcat(ca.sin(theta), 0), ca.horzcat(0, 1))
    A = ca.horzcat(ca.sin(theta), -ca.cos(theta), 0)
    return q, qdot, p, u, lagrange_equations(lag, q, qdot, forces), W, A


def _unicycle_closed_form(s, omega, u, p):
    """Its reduced dynamics by hand: m ṡ − m d ω² = F, (J + m d²) ω̇ + m d s ω = τ."""
    m, J, d = p
    D = np.diag([m, J + m * d**2])
    n = np.array([-m * d * omega**2, m * d * s * omega])
    energy = 0.5 * m * (s**2 + d**2 * omega**2) + 0.5 * J * omega**2
    return D, n, np.linalg.solve(D, np.asarray(u) - n), energy


def test_the_null_space_reduction_of_a_unicycle_is_its_textbook_form():
    q, qdot, p, u, eom, W, _ = _unicycle()
    v = ca.SX.sym("v", 2)
    reduced = reduce_to_null_space(eom, W, v)
    f = ca.Function("f", [q, v, u, p], [reduced.D, reduced.n, reduced.forces, reduced.energy])
    for _ in range(30):
        qv, vv, uv = RNG.uniform(-3, 3, 3), RNG.uniform(-3, 3, 2), RNG.uniform(-2, 2, 2)
        pv = RNG.uniform(0.1, 2.0, 3)
        D, n, forces, energy = (np.array(x, dtype=float) for x in f(qv, vv, uv, pv))
        D_ref, n_ref, _, energy_ref = _unicycle_closed_form(*vv, uv, pv)
        np.testing.assert_allclose(D, D_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(n.ravel(), n_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(forces.ravel(), uv, rtol=0, atol=1e-12)
        assert abs(energy.item() - energy_ref) <= 1e-12


def test_the_kkt_accelerations_of_a_unicycle_keep_it_rolling_as_the_textbook_says():
    q, qdot, p, u, eom, W, A = _unicycle()
    qddot, lam = constrained_accelerations(eom, A)
    f = ca.Function("f", [q, qdot, u, p], [qddot, lam])
    for _ in range(30):
        qv, vv, uv = RNG.uniform(-3, 3, 3), RNG.uniform(-3, 3, 2), RNG.uniform(-2, 2, 2)
        pv = RNG.uniform(0.1, 2.0, 3)
        qdv = np.array(ca.Function("w", [q], [W])(qv), dtype=float) @ vv   # no sideways slip
        acc = np.array(f(qv, qdv, uv, pv)[0], dtype=float).ravel()
        theta, (s, omega) = qv[2], vv
        s_dot = acc[0] * np.cos(theta) + acc[1] * np.sin(theta)
        # the sideways acceleration the constraint enforces: d/dt(ẋ sin θ − ẏ cos θ) = 0
        side = acc[0] * np.sin(theta) - acc[1] * np.cos(theta) + s * omega
        _, _, vdot, _ = _unicycle_closed_form(s, omega, uv, pv)
        np.testing.assert_allclose([s_dot, acc[2]], vdot, rtol=0, atol=1e-10)
        assert abs(side) <= 1e-10
