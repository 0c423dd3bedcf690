"""The wheeled robot's own derivation (models/wheeled_robot/model/plant.py) agrees with what
toolkit.mechanics derives from its kinetic energy and constraints."""

import casadi as ca
import numpy as np
import pytest

from toolkit.mechanics import constrained_accelerations, lagrange_equations, reduce_to_null_space
from toolkit.models.wheeled_robot.model import plant as robot

RNG = np.random.default_rng(7)


def _robot_symbols():
    par = robot.parameter_symbols()
    q, qdot, tau = ca.SX.sym("q", 5), ca.SX.sym("qdot", 5), ca.SX.sym("tau", 2)
    return par, q, qdot, tau


def _random_parameters() -> np.ndarray:
    values = RNG.uniform(0.05, 1.5, len(robot.PARAMETER_NAMES))
    values[robot.PARAMETER_NAMES.index("m")] += values[robot.PARAMETER_NAMES.index("m_c")]
    return values


@pytest.mark.parametrize("variant", robot.VARIANTS)
def test_the_robots_reduced_dynamics_follow_from_its_kinetic_energy(variant):
    # The robot states M and C; the toolkit derives C and the reduced D, n from L = ½ q̇ᵀMq̇.
    par, q, qdot, _ = _robot_symbols()
    lag = robot.lagrangian(variant, q, qdot, par)
    eom = lagrange_equations(0.5 * qdot.T @ lag["M"] @ qdot, q, qdot)
    vdot = ca.SX.sym("vdot", 2)
    reduced = reduce_to_null_space(eom, lag["W"], vdot)
    theirs = robot.reduced_dynamics(variant, q, vdot, par)
    p = robot.parameter_vector(par)
    f = ca.Function("f", [q, qdot, vdot, p],
                    [eom.bias - lag["C"], reduced.D - theirs["D"], reduced.n - theirs["n"],
                     reduced.D, reduced.energy - theirs["kinetic_energy"]])
    for _ in range(50):
        args = (RNG.uniform(-3, 3, 5), RNG.uniform(-3, 3, 5), RNG.uniform(-3, 3, 2),
                _random_parameters())
        d_bias, d_D, d_n, D, d_energy = (np.array(v, dtype=float) for v in f(*args))
        scale = max(1.0, np.max(np.abs(D)))
        assert np.max(np.abs(d_bias)) <= 1e-12 * scale
        assert np.max(np.abs(d_D)) <= 1e-12 * scale and np.max(np.abs(d_n)) <= 1e-12 * scale
        assert np.max(np.abs(d_energy)) <= 1e-12 * scale


def test_the_kkt_form_equals_the_robots_constrained_model():
    variant = "derived"
    par, q, qdot, tau = _robot_symbols()
    lag = robot.lagrangian(variant, q, qdot, par)
    h = ca.vertcat(par["f1"], par["f2"], par["u_h"])
    load = ca.jacobian(robot.task_pose(variant, q, par), q).T @ h
    eom = lagrange_equations(0.5 * qdot.T @ lag["M"] @ qdot, q, qdot, lag["P"] @ tau - load)
    qddot, lam = constrained_accelerations(eom, lag["A"])
    p = robot.parameter_vector(par)
    ours = ca.Function("ours", [q, qdot, tau, p], [qddot, lam])
    theirs = robot.full_constrained_model(variant).accel
    for _ in range(30):
        pv = _random_parameters()
        qv = RNG.uniform(-3, 3, 5)
        W = np.array(robot.full_constrained_model(variant).null_space(qv, pv))
        qdv = W @ RNG.uniform(-3, 3, 2)          # on the constraint manifold
        tv = RNG.uniform(-2, 2, 2)
        for a, b in zip(ours(qv, qdv, tv, pv), theirs(qv, qdv, tv, pv)):
            a, b = np.array(a, dtype=float), np.array(b, dtype=float)
            assert np.max(np.abs(a - b)) <= 1e-10 * max(1.0, np.max(np.abs(b)))
