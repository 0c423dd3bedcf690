"""Fig. 1 controller blocks of the wheeled robot, each evaluated alone (spec §2–§6).

Blocks are evaluated through a ``casadi.Function`` of their ``output``/``update`` built with a
Context of SX symbols, exactly as a diagram would call them.
"""

import math

import casadi as ca
import numpy as np
import pytest

from toolkit.blocks.base import Context
from toolkit.errors import DiagramError, ScenarioError
from toolkit.models.wheeled_robot.control.blocks import (
    ElmanCompensator, ElmanSettings, ForceReference, FuzzyGainScheduler,
    HybridForcePositionLaw, ReferenceGenerator, SelectionSwitch, TaskErrors, VirtualForceField,
    force_rate_scale)
from toolkit.models.wheeled_robot.control.elman import layout_for
from toolkit.models.wheeled_robot.model.kinematics import point_jacobian, pseudo_inverse

DT = 1e-3
#: Controller inertia of the paper's eq. (11) with Table I values (spec §1.5 table).
D_HAT = np.array([[1.299197, -1.093347], [-1.093347, 1.299197]])
R, L, D = 0.3, 0.5, 0.2
H = np.array([9.2, 8.7, 2.0])


class Evaluated:
    """A block as a numeric function: ``outputs, next_states = ev(inputs, t, states, params)``."""

    def __init__(self, block, dt=DT):
        self.block = block
        t = ca.SX.sym("t")
        self.u = {n: ca.SX.sym(n, p.width) for n, p in block.inputs.items()}
        self.xd = {n: ca.SX.sym(n, s.width) for n, s in block.discrete_states.items()}
        self.p = {n: ca.SX.sym(n, q.width) for n, q in block.params.items()}
        ctx = Context(t, dt, self.u, self.xd, {}, self.p)
        self.out = block.output(ctx)
        self.upd = block.update(ctx)
        assert set(self.out) == set(block.outputs) and set(self.upd) <= set(block.discrete_states)
        for name, expr in self.out.items():
            assert expr.shape == (block.outputs[name].width, 1), name
        self.f = ca.Function(block.name, [t, *self.u.values(), *self.xd.values(), *self.p.values()],
                             [*self.out.values(), *self.upd.values()])

    def __call__(self, inputs=None, t=0.0, states=None, params=None):
        inputs, states, params = inputs or {}, states or {}, params or {}
        b = self.block
        args = ([t] + [np.asarray(inputs[n], dtype=float) for n in self.u]
                + [states.get(n, b.discrete_states[n].initial) for n in self.xd]
                + [params.get(n, b.params[n].value) for n in self.p])
        res = self.f(*args)
        res = res if isinstance(res, (list, tuple)) else [res]
        values = [np.array(r, dtype=float).ravel() for r in res]
        n_out = len(self.out)
        return dict(zip(self.out, values[:n_out])), dict(zip(self.upd, values[n_out:]))


def wrap(angle):
    return math.atan2(math.sin(angle), math.cos(angle))


# ------------------------------------------------------------------------------ kinematics
def test_pseudo_inverse_is_a_left_inverse_and_matches_the_closed_form():
    b = L / 2
    for phi in np.linspace(-3, 3, 13):
        J = np.array(ca.evalf(point_jacobian(phi, R, L, D)))
        Jp = np.array(ca.evalf(pseudo_inverse(point_jacobian(phi, R, L, D))))
        np.testing.assert_allclose(Jp @ J, np.eye(2), atol=1e-14)
        cs, sn, k = math.cos(phi), math.sin(phi), 1 + D**2
        closed = np.array([[k * cs - b * D * sn, k * sn + b * D * cs, b],
                           [k * cs + b * D * sn, k * sn - b * D * cs, -b]]) / (R * k)
        np.testing.assert_allclose(Jp, closed, atol=1e-14)


# --------------------------------------------------------------------------- virtual force
def test_virtual_force_sign_and_magnitude_at_known_points():
    ev = Evaluated(VirtualForceField("field", [(1.0, 1.0, 0.2)]))
    # Clearance 0.25 m to the left of the obstacle: δ = 0.05, |F| = 100·0.05 = 5 N toward +x.
    out, _ = ev({"Z": [1.0 - 0.45, 1.0, 0.3]})
    np.testing.assert_allclose(out["F"], [5.0, 0.0, 0.3], atol=1e-12)
    assert out["clearance"] == pytest.approx([0.25]) and out["delta"] == pytest.approx([0.05])
    assert out["in_zone"].tolist() == [1.0]
    # South-west on the diagonal at clearance 0.1: |F| = 20 N pointing north-east.
    offset = (0.2 + 0.1) / math.sqrt(2)
    out, _ = ev({"Z": [1.0 - offset, 1.0 - offset, -1.0]})
    np.testing.assert_allclose(out["F"], [20 / math.sqrt(2), 20 / math.sqrt(2), -1.0], atol=1e-12)
    # Outside the zone: no force, δ = 0, not in the zone.
    out, _ = ev({"Z": [0.0, 0.0, 0.5]})
    np.testing.assert_allclose(out["F"], [0.0, 0.0, 0.5], atol=0)
    assert out["delta"].tolist() == [0.0] and out["in_zone"].tolist() == [0.0]
    assert out["clearance"] == pytest.approx([math.sqrt(2) - 0.2])
    # Stiffness and width are tunable parameters: k_e = 50 halves the force.
    out, _ = ev({"Z": [0.55, 1.0, 0.0]}, params={"k_e": 50.0})
    assert out["F"][0] == pytest.approx(2.5)


def test_virtual_force_adds_up_over_obstacles_and_handles_none():
    ev = Evaluated(VirtualForceField("field", [(0.0, 0.45, 0.2), (0.0, -0.35, 0.2)]))
    out, _ = ev({"Z": [0.0, 0.0, 0.0]})
    # Obstacle 0: clearance 0.25 → 5 N toward +y; obstacle 1: clearance 0.15 → 15 N toward −y.
    np.testing.assert_allclose(out["F"], [0.0, -10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(out["clearance"], [0.25, 0.15], atol=1e-15)
    assert out["delta"] == pytest.approx([0.15])
    empty = Evaluated(VirtualForceField("free"))
    out, _ = empty({"Z": [1.0, 2.0, 0.1]})
    assert "clearance" not in out and "obstacles" not in empty.block.params
    assert out["F"].tolist() == [0.0, 0.0, 0.1]
    assert out["delta"].tolist() == [0.0] and out["in_zone"].tolist() == [0.0]


def test_force_reference_field_and_constant():
    ev = Evaluated(ForceReference("fref", "field", obstacles=[(1.0, 1.0, 0.2)]))
    out, _ = ev({"Z_d": [0.55, 1.0, 0.7], "Zdot_d": [0.1, -0.2, 0.3],
                 "Zddot_d": [1.0, 2.0, -3.0]})
    np.testing.assert_allclose(out["F_d"], [5.0, 0.0, 0.7], atol=1e-12)
    np.testing.assert_allclose(out["Fdot_d"], [10.0, -20.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(out["Fddot_d"], [100.0, 200.0, -3.0], atol=1e-12)
    const = Evaluated(ForceReference("fset", "constant"))
    assert not const.block.inputs
    out, _ = const()
    np.testing.assert_allclose(out["F_d"], [2.0, 2.0, math.pi / 4])
    assert out["Fdot_d"].tolist() == [0.0] * 3 and out["Fddot_d"].tolist() == [0.0] * 3


# ---------------------------------------------------------------------------------- switch
def test_switch_flips_exactly_at_the_zone_boundary():
    field = Evaluated(VirtualForceField("field", [(1.0, 0.0, 0.2)]))
    switch = Evaluated(SelectionSwitch("S"))
    for clearance, expected in ((0.30 + 1e-9, 1.0), (0.30, 1.0), (0.30 - 1e-9, 0.0),
                                (0.1, 0.0), (2.0, 1.0)):
        out, _ = field({"Z": [1.0 - 0.2 - clearance, 0.0, 0.0]})
        s_out, _ = switch({"delta": out["delta"]})
        assert s_out["S"].tolist() == [expected], clearance
        np.testing.assert_array_equal(s_out["Sel"], (expected * np.eye(3)).ravel())
        assert s_out["learn_force"].tolist() == [1 - expected]
        assert s_out["learn_position"].tolist() == [1.0]


def test_switch_modes_and_raibert_craig_selection():
    out, _ = Evaluated(SelectionSwitch("S", "position"))()
    assert (out["S"][0], out["learn_position"][0], out["learn_force"][0]) == (1.0, 1.0, 0.0)
    np.testing.assert_array_equal(out["Sel"], np.eye(3).ravel())
    out, _ = Evaluated(SelectionSwitch("S", "force"))()
    assert (out["S"][0], out["learn_position"][0], out["learn_force"][0]) == (0.0, 0.0, 1.0)
    np.testing.assert_array_equal(out["Sel"], np.zeros(9))
    rc = Evaluated(SelectionSwitch("S", "hybrid", "rc"))
    out, _ = rc({"delta": [0.02], "F": [3.0, 4.0, 0.5]})
    n = np.array([0.6, 0.8])
    expected = np.eye(3)
    expected[:2, :2] -= np.outer(n, n)
    np.testing.assert_allclose(out["Sel"].reshape(3, 3, order="F"), expected, atol=1e-15)
    assert out["S"].tolist() == [0.0]
    out, _ = rc({"delta": [0.0], "F": [0.0, 0.0, 0.5]})
    np.testing.assert_array_equal(out["Sel"], np.eye(3).ravel())
    assert out["S"].tolist() == [1.0]


# ------------------------------------------------------------------------------ the law
def law_by_hand(v, D_hat=D_HAT, k_e=100.0, h=H, c_n=0.0, h_ff=True):
    """Eq. (18) as corrected, in numpy, from the spec's closed forms (J, ∂J/∂φ, J⁺)."""
    phi, rates, b, c = v["Z"][2], np.asarray(v["wheel_rates"]), L / 2, R / L
    cs, sn = math.cos(phi), math.sin(phi)
    J = np.array([[R / 2 * cs - c * D * sn, R / 2 * cs + c * D * sn],
                  [R / 2 * sn + c * D * cs, R / 2 * sn - c * D * cs], [c, -c]])
    zdot = J @ rates
    dJ = c * np.array([[-(b * sn + D * cs), D * cs - b * sn],
                       [b * cs - D * sn, b * cs + D * sn], [0, 0]])
    Jdot_v = dJ @ rates * zdot[2]
    k = 1 + D**2
    Jp = np.array([[k * cs - b * D * sn, k * sn + b * D * cs, b],
                   [k * cs + b * D * sn, k * sn - b * D * cs, -b]]) / (R * k)
    Ke = np.array([k_e, k_e, 1.0])
    e_P = np.subtract(v["Z_d"], v["Z"])
    e_P[2] = wrap(e_P[2])
    e_F = np.subtract(v["F_d"], v["F"])
    e_F[2] = wrap(e_F[2])
    a_P = v["Zddot_d"] + v["Kd_P"] * (v["Zdot_d"] - zdot) + v["Kp_P"] * (e_P + v["Phi_P"])
    a_F = v["Fddot_d"] + v["Kd_F"] * (v["Fdot_d"] - Ke * zdot) + v["Kp_F"] * (e_F + v["Phi_F"])
    C = c_n * np.array([rates[0] * rates[1] - rates[1] ** 2, rates[0] * rates[1] - rates[0] ** 2])
    S = v["S"][0]
    sel = np.reshape(v["Sel"], (3, 3), order="F")
    acc = sel @ a_P + (np.eye(3) - sel) @ (a_F / Ke)
    return D_hat @ Jp @ (acc - Jdot_v) + C + ((1 - S) * J.T @ h if h_ff else 0.0)


def law_inputs(rng, S):
    v = {n: rng.normal(0, 1, 3) for n in ("Z", "Z_d", "Zdot_d", "Zddot_d", "Fdot_d", "Fddot_d",
                                           "Phi_P", "Phi_F")}
    v["Z"][2], v["Z_d"][2] = 3.0, -3.0                       # heading error wraps to 2π − 6
    v["F"], v["F_d"] = rng.normal(0, 3, 3), rng.normal(0, 3, 3)
    v["wheel_rates"] = rng.normal(0, 2, 2)
    v["Kp_P"], v["Kd_P"] = np.array([3000.0, 2000, 1000]), np.array([80.0, 60, 15])
    v["Kp_F"], v["Kd_F"] = np.array([2500.0, 2100, 900]), np.array([70.0, 65, 14])
    v["S"], v["Sel"] = np.array([S]), (S * np.eye(3)).ravel()
    return v


@pytest.mark.parametrize("S", [1.0, 0.0])
def test_law_torque_matches_a_hand_evaluation_of_eq_18(S):
    rng = np.random.default_rng(11)
    ev = Evaluated(HybridForcePositionLaw("law", D_HAT))
    for _ in range(5):
        v = law_inputs(rng, S)
        out, _ = ev(v)
        np.testing.assert_allclose(out["tau"], law_by_hand(v), rtol=1e-12, atol=1e-9)


def test_law_scalar_branches_by_hand_and_options():
    rng = np.random.default_rng(12)
    v = law_inputs(rng, 0.0)
    # Two-branch form of eq. (18) with S = 0: the force branch alone, with Jᵀĥ.
    phi = v["Z"][2]
    J = np.array(ca.evalf(point_jacobian(phi, R, L, D)))
    tau_force = law_by_hand(v, h=np.zeros(3)) + J.T @ H
    out, _ = Evaluated(HybridForcePositionLaw("law", D_HAT))(v)
    np.testing.assert_allclose(out["tau"], tau_force, rtol=1e-12, atol=1e-9)
    # Ĉ = "model" adds c_n·[θ̇Rθ̇L − θ̇L², θ̇Rθ̇L − θ̇R²].
    model = Evaluated(HybridForcePositionLaw("law", D_HAT, C_hat="model",
                                             C_hat_coefficient=0.013608))
    out, _ = model(v)
    np.testing.assert_allclose(out["tau"], law_by_hand(v, c_n=0.013608), rtol=1e-12, atol=1e-9)
    # Without the feed-forward, S no longer enters (Sel carries the selection).
    no_ff = Evaluated(HybridForcePositionLaw("law", D_HAT, h_ff=False))
    out, _ = no_ff(v)
    np.testing.assert_allclose(out["tau"], law_by_hand(v, h_ff=False), rtol=1e-12, atol=1e-9)
    assert "h_hat" not in no_ff.block.params
    # Raibert–Craig: a mixed selection matrix.
    n = np.array([0.6, 0.8])
    sel = np.eye(3)
    sel[:2, :2] -= np.outer(n, n)
    v["Sel"] = sel.ravel(order="F")
    out, _ = Evaluated(HybridForcePositionLaw("law", D_HAT))(v)
    np.testing.assert_allclose(out["tau"], law_by_hand(v), rtol=1e-12, atol=1e-9)


def test_law_feedforward_cancels_the_load_at_rest():
    """At rest with zero errors in force control, τ = Jᵀĥ: the spec's example [3.056, 0.741]."""
    v = {n: np.zeros(3) for n in ("Z_d", "Zdot_d", "Zddot_d", "F", "F_d", "Fdot_d", "Fddot_d",
                                  "Phi_P", "Phi_F", "Kp_P", "Kd_P", "Kp_F", "Kd_F")}
    v["Z"] = np.array([0.0, 0.0, math.pi / 4])
    v["Z_d"] = v["Z"].copy()
    v["F"][2] = v["F_d"][2] = math.pi / 4
    v["wheel_rates"], v["S"], v["Sel"] = np.zeros(2), np.array([0.0]), np.zeros(9)
    out, _ = Evaluated(HybridForcePositionLaw("law", D_HAT))(v)
    np.testing.assert_allclose(out["tau"], [3.056, 0.741], atol=5e-4)


# ------------------------------------------------------------------------------ errors
def test_task_errors_wrap_headings_and_use_the_task_jacobian():
    ev = Evaluated(TaskErrors("errors"))
    rates = np.array([1.0, 0.5])
    v = {"Z": [0.1, 0.2, math.pi - 0.1], "Z_d": [0.3, 0.1, -math.pi + 0.1],
         "wheel_rates": rates, "Zdot_d": [0.2, 0.1, 0.0], "F": [1.0, 2.0, 3.0],
         "F_d": [2.0, 2.0, -3.0], "Fdot_d": [1.0, 1.0, 0.0]}
    out, _ = ev(v)
    np.testing.assert_allclose(out["e_P"], [0.2, -0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(out["e_F"], [1.0, 0.0, wrap(-6.0)], atol=1e-12)
    zdot = np.array(ca.evalf(point_jacobian(math.pi - 0.1, R, L, D))).dot(rates)
    np.testing.assert_allclose(out["Zdot"], zdot, atol=1e-14)
    np.testing.assert_allclose(out["edot_P"], np.array([0.2, 0.1, 0.0]) - zdot, atol=1e-14)
    np.testing.assert_allclose(out["edot_F"], np.array([1.0, 1.0, 0.0])
                               - np.array([100, 100, 1]) * zdot, atol=1e-12)


# ------------------------------------------------------------------------------- fuzzy PD
def test_fuzzy_scheduler_block_by_hand_and_switched_off():
    ev = Evaluated(FuzzyGainScheduler("fuzzy"))
    # e_x = 0.1 → E = 0.15 (ZO 0.85, PS 0.15), EC = 0 (ZO): ΔKp = −0.15/3, ΔKd = −0.85/3.
    out, _ = ev({"e": [0.1, 0.0, 0.0], "edot": [0.0, 0.0, 0.0]})
    assert out["Kp"][0] == pytest.approx(3000 * (1 - 0.3 * 0.05), rel=1e-14)
    assert out["Kd"][0] == pytest.approx(80 * (1 - 0.3 * 0.85 / 3), rel=1e-14)
    np.testing.assert_allclose(out["Kp"][1:], [2000, 1000], rtol=1e-15)     # ΔKp(0, 0) = 0
    np.testing.assert_allclose(out["Kd"][1:], [60 * 0.9, 15 * 0.9], rtol=1e-14)  # ΔKd = −1/3
    off, _ = ev({"e": [0.7, -0.4, 0.2], "edot": [1.0, -3.0, 0.5]}, params={"fuzzy_gain": 0.0})
    np.testing.assert_array_equal(off["Kp"], [3000, 2000, 1000])
    np.testing.assert_array_equal(off["Kd"], [80, 60, 15])
    # The force branch's rate scale (2k_e, 2k_e, π).
    assert force_rate_scale(100.0) == (200.0, 200.0, math.pi)


# ------------------------------------------------------------------------------------ ENN
def test_elman_block_starts_at_zero_and_learns_the_output_layer_first():
    block = ElmanCompensator("enn", ElmanSettings(seed=0))
    ev = Evaluated(block)
    layout = block.layout
    w0 = block.discrete_states["w"].initial
    np.testing.assert_array_equal(w0, layout.initial_weights(0))
    e, edot = np.array([0.4, -0.2, 0.1]), np.array([0.5, 0.0, -1.0])
    e_s, edot_s = np.array([2, 2, math.pi / 4]), np.array([2, 2, math.pi])
    out, nxt = ev({"e": e, "edot": edot, "learn": [1.0]})
    np.testing.assert_array_equal(out["Phi"], np.zeros(3))
    W1, _, b1, _, _ = layout.unpack(w0)
    h = np.tanh(W1 @ np.concatenate([e / e_s, edot / edot_s]) + b1)
    np.testing.assert_allclose(nxt["c"], h, rtol=1e-14)
    s = layout.slices
    np.testing.assert_allclose(nxt["w"][s["b2"]], 0.002 * e / e_s, rtol=1e-13)
    np.testing.assert_allclose(nxt["w"][s["W2"]], (0.002 * np.outer(e / e_s, h)).ravel("F"),
                               rtol=1e-12)
    np.testing.assert_array_equal(nxt["w"][:s["W2"].start], w0[:s["W2"].start])
    np.testing.assert_array_equal(nxt["phi_filt"], np.zeros(3))
    # No learning while learn = 0 (the context still follows the hidden layer).
    _, frozen = ev({"e": e, "edot": edot, "learn": [0.0]})
    np.testing.assert_array_equal(frozen["w"], w0)
    np.testing.assert_allclose(frozen["c"], h, rtol=1e-14)
    # Seeds: the same seed gives the same start, another seed another.
    for seed, same in ((0, True), (1, False)):
        start = ElmanCompensator(f"s{seed}", ElmanSettings(seed=seed)).discrete_states["w"]
        assert np.array_equal(start.initial, w0) == same


@pytest.mark.parametrize("enn_out", ["per_axis", "broadcast"])
def test_elman_block_output_filter_and_physical_scaling(enn_out):
    block = ElmanCompensator("enn", ElmanSettings(
        enn_out=enn_out, error_units=("N", "N", "rad"), rate_units=("N/s", "N/s", "rad/s"),
        rate_scale=force_rate_scale()))
    layout = layout_for(enn_out)
    assert block.discrete_states["w"].width == layout.n_weights
    rng = np.random.default_rng(21)
    states = {"w": rng.uniform(-0.5, 0.5, layout.n_weights), "c": rng.uniform(-0.5, 0.5, 8),
              "phi_filt": rng.uniform(-0.1, 0.1, layout.n_out)}
    e, edot = np.array([0.3, -1.2, 0.2]), np.array([40.0, -10.0, 0.3])
    e_s, edot_s = np.array([2, 2, math.pi / 4]), np.array([200, 200, math.pi])
    out, nxt = Evaluated(block)({"e": e, "edot": edot, "learn": [1.0]}, states=states)
    raw, _ = layout.forward(states["w"], np.concatenate([e / e_s, edot / edot_s]), states["c"],
                            0.3)
    alpha = DT / (0.1 + DT)
    filtered = states["phi_filt"] + alpha * (np.array(raw).ravel() - states["phi_filt"])
    B = np.eye(3) if enn_out == "per_axis" else np.ones((3, 1))
    np.testing.assert_allclose(out["Phi"], e_s * (B @ filtered), rtol=1e-13)
    np.testing.assert_allclose(nxt["phi_filt"], filtered, rtol=1e-14)
    step = np.array(layout.learning_step(states["w"], np.concatenate([e / e_s, edot / edot_s]),
                                         states["c"], 0.3, B.T @ (e / e_s), 0.002)).ravel()
    np.testing.assert_allclose(nxt["w"], states["w"] + step, rtol=1e-13, atol=1e-17)
    # enable = 0: Φ ≡ 0 and the weights do not move, even with learn = 1.
    off, off_next = Evaluated(block)({"e": e, "edot": edot, "learn": [1.0]}, states=states,
                                     params={"enable": 0.0})
    np.testing.assert_array_equal(off["Phi"], np.zeros(3))
    np.testing.assert_array_equal(off_next["w"], states["w"])


# ------------------------------------------------------------------------------ reference
def test_step_and_minjerk_references():
    out, _ = Evaluated(ReferenceGenerator("ref", "step"))()
    np.testing.assert_allclose(out["Z_d"], [2, 2, math.pi / 4])
    assert out["Zdot_d"].tolist() == [0.0] * 3 and out["Zddot_d"].tolist() == [0.0] * 3
    ev = Evaluated(ReferenceGenerator("ref", "minjerk", start=(0, 0, math.pi / 4),
                                      ramp_time=4.0))
    out, _ = ev(t=2.0)
    np.testing.assert_allclose(out["Z_d"], [1, 1, math.pi / 4], atol=1e-15)
    np.testing.assert_allclose(out["Zdot_d"], [2 * 1.875 / 4, 2 * 1.875 / 4, 0], atol=1e-15)
    out, _ = ev(t=9.0)
    np.testing.assert_allclose(out["Z_d"], [2, 2, math.pi / 4], atol=1e-15)
    # from 350° to 10°: the heading turns +20° the short way, not −340°
    ev = Evaluated(ReferenceGenerator("ref", "minjerk", start=(0, 0, math.radians(350)),
                                      goal=(2, 2, math.radians(10)), ramp_time=4.0))
    out, _ = ev(t=2.0)
    assert out["Z_d"][2] == pytest.approx(math.radians(360))
    assert out["Zdot_d"][2] == pytest.approx(math.radians(20) * 1.875 / 4)
    out, _ = ev(t=9.0)
    assert wrap(out["Z_d"][2] - math.radians(10)) == pytest.approx(0, abs=1e-15)


def run_heading(block, dt, t_end):
    """Step the reference block; returns Z_d, Ż_d, Z̈_d per sample (rows)."""
    ev = Evaluated(block, dt)
    phi, poses, rates, accels = block.discrete_states["phi_r"].initial, [], [], []
    for k in range(int(round(t_end / dt)) + 1):
        out, nxt = ev(t=k * dt, states={"phi_r": phi})
        poses.append(out["Z_d"])
        rates.append(out["Zdot_d"])
        accels.append(out["Zddot_d"])
        phi = nxt["phi_r"]
    return np.array(poses), np.array(rates), np.array(accels)


def test_path_reference_feasible_heading_by_rk4():
    obstacles = [(1.0, 1.05, 0.2)]
    block = ReferenceGenerator("ref", "path", obstacles=obstacles, ramp_time=5.0)
    assert math.degrees(block.discrete_states["phi_r"].initial[0]) == pytest.approx(27.41, abs=5e-3)
    assert block.path.length == pytest.approx(2.9646, abs=5e-5)
    runs = [run_heading(block, dt, 5.0) for dt in (0.01, 0.005, 0.0025)]
    # RK4 converges: the heading changes little with the step, and at least second order
    # (the path's curvature jumps at the junctions, which caps the order there).
    change, change_fine = (np.abs(a[0][:, 2] - b[0][::2, 2]).max()
                           for a, b in zip(runs[:-1], runs[1:]))
    assert change < 5e-5 and change_fine < change / 3.5
    Z, Zdot, Zddot = runs[-1]
    dt = 0.0025
    np.testing.assert_allclose(Z[-1, :2], [2, 2], atol=1e-12)
    # The output heading rate integrates to the heading (trapezoid rule, O(dt²) at the kinks).
    trapezoid = np.diff(Z[:, 2]) - dt * (Zdot[1:, 2] + Zdot[:-1, 2]) / 2
    assert np.abs(trapezoid).max() < 1e-5
    # The heading acceleration integrates to the rate away from the curvature jumps.
    trapezoid = np.diff(Zdot[:, 2]) - dt * (Zddot[1:, 2] + Zddot[:-1, 2]) / 2
    assert np.median(np.abs(trapezoid)) < 1e-7 and np.abs(trapezoid).max() < 13 * dt
    # No lateral slip: the axle point p − d·t(φ_r) moves along the heading.
    axle = Z[:, :2] - D * np.column_stack([np.cos(Z[:, 2]), np.sin(Z[:, 2])])
    velocity = (axle[2:] - axle[:-2]) / (2 * dt)
    lateral = -np.sin(Z[1:-1, 2]) * velocity[:, 0] + np.cos(Z[1:-1, 2]) * velocity[:, 1]
    assert np.abs(lateral).max() < 1e-4
    # The heading turned left around the counter-clockwise arc and keeps still at the end.
    assert Z[-1, 2] > Z[0, 2] + 0.3
    out, _ = Evaluated(block)(t=6.0, states={"phi_r": Z[-1, 2:3]})
    assert out["Zdot_d"].tolist() == [0.0, 0.0, 0.0]


# -------------------------------------------------------------------- feedthrough contract
def all_blocks():
    obstacles = [(1.0, 1.05, 0.2)]
    return [
        ReferenceGenerator("ref_step"), ReferenceGenerator("ref_mj", "minjerk"),
        ReferenceGenerator("ref_path", "path", obstacles=obstacles),
        VirtualForceField("field", obstacles), ForceReference("fref", obstacles=obstacles),
        ForceReference("fset", "constant"), SelectionSwitch("sw"),
        SelectionSwitch("sw_rc", "hybrid", "rc"), SelectionSwitch("sw_pos", "position"),
        TaskErrors("errors"), FuzzyGainScheduler("fuzzy"), ElmanCompensator("enn"),
        HybridForcePositionLaw("law", D_HAT, C_hat="model", C_hat_coefficient=0.01),
        HybridForcePositionLaw("law_noff", D_HAT, h_ff=False),
    ]


@pytest.mark.parametrize("block", all_blocks(), ids=lambda b: b.name)
def test_declared_feedthrough_matches_the_expressions(block):
    ev = Evaluated(block)
    for name, expr in ev.out.items():
        used = {i for i, sym in ev.u.items() if ca.depends_on(expr, sym)}
        assert used == set(block.feedthrough(name)), (block.name, name)
    # No free symbols beyond t, inputs, states and parameters (the Function built fine) and
    # every value is finite at the defaults with zero inputs.
    out, nxt = ev({n: np.zeros(p.width) for n, p in block.inputs.items()}, t=0.5)
    assert all(np.all(np.isfinite(v)) for v in (*out.values(), *nxt.values()))


# ---------------------------------------------------------------------------------- errors
def test_block_option_errors_name_the_block_and_the_option():
    with pytest.raises(DiagramError, match="block 'ref': kind = 'spline' is not one of 'step'"):
        ReferenceGenerator("ref", "spline")
    with pytest.raises(DiagramError, match="block 'ref': ramp_time must be > 0 s, got 0"):
        ReferenceGenerator("ref", "minjerk", ramp_time=0)
    with pytest.raises(DiagramError, match="block 'ref': the task-point offset d must be >= 0 m"):
        ReferenceGenerator("ref", "path", obstacles=[(1.0, 1.05, 0.2)], task_offset=-0.1)
    with pytest.raises(DiagramError, match="block 'ref': goal must be 3 finite numbers"):
        ReferenceGenerator("ref", goal=(2, 2))
    with pytest.raises(ScenarioError, match="the start .* obstacle #0"):
        ReferenceGenerator("ref", "path", obstacles=[(0.1, 0.1, 0.2)])
    with pytest.raises(DiagramError, match="block 'S': mode = 'auto' is not one of"):
        SelectionSwitch("S", "auto")
    with pytest.raises(DiagramError, match="block 'S': selection 'rc' applies to mode 'hybrid'"):
        SelectionSwitch("S", "force", "rc")
    with pytest.raises(DiagramError,
                       match=r"block 'law': D_hat must be a finite 2×2 matrix .* \(3,\)"):
        HybridForcePositionLaw("law", [1.0, 2.0, 3.0])
    with pytest.raises(DiagramError,
                       match="block 'law': C_hat = 'full' is not one of 'zero', 'model'"):
        HybridForcePositionLaw("law", D_HAT, C_hat="full")
    with pytest.raises(DiagramError,
                       match=r"block 'law': unknown geometry entries \['wheelbase'\]"):
        HybridForcePositionLaw("law", D_HAT, geometry={"wheelbase": 0.5})
    with pytest.raises(DiagramError, match="block 'enn': enn_out = 'all' is not one of"):
        ElmanCompensator("enn", ElmanSettings(enn_out="all"))
    with pytest.raises(DiagramError, match="block 'enn': need phi_max > 0"):
        ElmanCompensator("enn", ElmanSettings(phi_max=0.0))
    with pytest.raises(DiagramError, match="block 'fuzzy': error_scale must be 3 positive finite"):
        FuzzyGainScheduler("fuzzy", error_scale=(2, 0, 1))
    with pytest.raises(DiagramError, match="block 'fset': kind = 'ramp' is not one of"):
        ForceReference("fset", "ramp")
    with pytest.raises(ScenarioError, match=r"obstacle #1: centre must be finite and radius > 0"):
        VirtualForceField("field", [(1, 1, 0.2), (2, 2, 0)])
