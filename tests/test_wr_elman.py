"""Elman network math of the wheeled robot's compensators (spec §4)."""

import casadi as ca
import numpy as np
import pytest

from toolkit.errors import ModelError
from toolkit.models.wheeled_robot.control.elman import ElmanLayout, distribution_matrix, layout_for

PHI_MAX = 0.3
ETA = 0.002


def random_network(layout, seed):
    """A network with every layer non-zero (so every gradient block is exercised)."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(-0.5, 0.5, layout.n_weights)
    u = rng.uniform(-1, 1, layout.n_in)
    c = rng.uniform(-0.8, 0.8, layout.n_hidden)
    return w, u, c


def numpy_forward(layout, w, u, c):
    W1, Wc, b1, W2, b2 = layout.unpack(w)
    h = np.tanh(W1 @ u + Wc @ c + b1)
    return PHI_MAX * np.tanh(W2 @ h + b2), h


def test_packing_sizes_and_column_major_order():
    per_axis, broadcast = layout_for("per_axis"), layout_for("broadcast")
    assert per_axis.n_weights == 147 and broadcast.n_weights == 129
    s = per_axis.slices
    assert [(s[k].start, s[k].stop) for k in ("W1", "Wc", "b1", "W2", "b2")] == \
        [(0, 48), (48, 112), (112, 120), (120, 144), (144, 147)]
    w = np.arange(147.0)
    W1, Wc, b1, W2, b2 = per_axis.unpack(w)
    assert W1.shape == (8, 6) and W1[1, 0] == 1.0 and W1[0, 1] == 8.0    # column-major
    assert Wc[0, 0] == 48.0 and b1[0] == 112.0 and W2[1, 0] == 121.0
    assert b2.tolist() == [144, 145, 146]
    np.testing.assert_array_equal(per_axis.pack(W1, Wc, b1, W2, b2), w)
    # The SX unpacking is the same layout.
    wsym = ca.SX.sym("w", 147)
    W2_sym = ca.Function("W2", [wsym], [per_axis.unpack(wsym)[3]])(w)
    np.testing.assert_array_equal(np.array(W2_sym), W2)
    np.testing.assert_array_equal(distribution_matrix("broadcast"), np.ones((3, 1)))
    np.testing.assert_array_equal(distribution_matrix("per_axis"), np.eye(3))


def test_seeded_initial_weights_are_reproducible_and_start_with_zero_output():
    layout = layout_for("per_axis")
    w0 = layout.initial_weights(0)
    expected = np.random.default_rng(0).uniform(-0.1, 0.1, 147)
    expected[120:] = 0.0
    np.testing.assert_array_equal(w0, expected)
    np.testing.assert_array_equal(layout.initial_weights(0), w0)
    assert not np.array_equal(layout.initial_weights(1)[:120], w0[:120])
    assert np.abs(w0).max() <= 0.1
    rng = np.random.default_rng(9)
    for _ in range(5):
        phi, _ = layout.forward(w0, rng.normal(size=6), rng.normal(size=8), PHI_MAX)
        np.testing.assert_array_equal(np.array(phi).ravel(), np.zeros(3))


@pytest.mark.parametrize("enn_out", ["per_axis", "broadcast"])
def test_forward_pass_matches_a_numpy_evaluation(enn_out):
    layout = layout_for(enn_out)
    w, u, c = random_network(layout, 1)
    phi, h = layout.forward(w, u, c, PHI_MAX)
    phi_np, h_np = numpy_forward(layout, w, u, c)
    np.testing.assert_allclose(np.array(phi).ravel(), phi_np, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(np.array(h).ravel(), h_np, rtol=1e-14, atol=1e-16)
    assert np.all(np.abs(phi_np) < PHI_MAX)


@pytest.mark.parametrize("enn_out", ["per_axis", "broadcast"])
def test_jacobian_matches_the_explicit_gradients_of_the_spec(enn_out):
    layout = layout_for(enn_out)
    w, u, c = random_network(layout, 2)
    W1, Wc, b1, W2, b2 = layout.unpack(w)
    h = np.tanh(W1 @ u + Wc @ c + b1)
    y = W2 @ h + b2
    sigma = PHI_MAX * (1 - np.tanh(y) ** 2)
    jac = np.array(layout.output_jacobian(w, u, c, PHI_MAX))
    for j in range(layout.n_out):
        d_a = sigma[j] * W2[j, :] * (1 - h ** 2)
        d_W2 = np.zeros_like(W2)
        d_W2[j, :] = sigma[j] * h
        d_b2 = np.zeros_like(b2)
        d_b2[j] = sigma[j]
        explicit = layout.pack(np.outer(d_a, u), np.outer(d_a, c), d_a, d_W2, d_b2)
        np.testing.assert_allclose(jac[j], explicit, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("enn_out", ["per_axis", "broadcast"])
def test_learning_step_descends_the_surrogate_cost(enn_out):
    """Δw = −(η/Φ_max)·∇Ẽ, Ẽ(w) = ½‖ε − B(Φ_raw(w) − Φ_raw(w0))‖², by central differences."""
    layout = layout_for(enn_out)
    B = distribution_matrix(enn_out)
    w0, u, c = random_network(layout, 4)
    eps = np.array([0.4, -0.25, 0.1])        # e ⊘ e_s
    phi0 = numpy_forward(layout, w0, u, c)[0]

    def cost(w):
        residual = eps - B @ (numpy_forward(layout, w, u, c)[0] - phi0)
        return 0.5 * residual @ residual

    h = 1e-6
    grad = np.array([(cost(w0 + h * e_i) - cost(w0 - h * e_i)) / (2 * h)
                     for e_i in np.eye(layout.n_weights)])
    step = np.array(layout.learning_step(w0, u, c, PHI_MAX, B.T @ eps, ETA)).ravel()
    np.testing.assert_allclose(step, -ETA / PHI_MAX * grad, rtol=1e-6, atol=1e-12)
    assert cost(w0 + step) < cost(w0)


def test_first_learning_step_moves_only_the_output_layer_by_hand():
    """With W2 = b2 = 0: σ = Φ_max, so Δb2 = η g and ΔW2[j,:] = η g_j hᵀ; W1, Wc, b1 stay."""
    layout = layout_for("per_axis")
    w0 = layout.initial_weights(0)
    u = np.array([0.1, -0.2, 0.05, 0.3, 0.0, -0.1])
    c = np.zeros(8)
    g = np.array([0.05, 0.1, -0.2])
    step = np.array(layout.learning_step(w0, u, c, PHI_MAX, g, ETA)).ravel()
    _, h = numpy_forward(layout, w0, u, c)
    s = layout.slices
    np.testing.assert_array_equal(step[:s["W2"].start], 0.0)
    np.testing.assert_allclose(step[s["b2"]], ETA * g, rtol=1e-14)
    np.testing.assert_allclose(step[s["W2"]], (ETA * np.outer(g, h)).ravel(order="F"),
                               rtol=1e-13)


def test_bad_layout_options_are_refused():
    with pytest.raises(ModelError, match="enn_out = 'per-axis' is not one of per_axis, broadcast"):
        layout_for("per-axis")
    with pytest.raises(ModelError, match="enn_hidden = 0 must be a positive integer"):
        layout_for("per_axis", 0)
    assert ElmanLayout(6, 4, 2).n_weights == 24 + 16 + 4 + 8 + 2


@pytest.mark.parametrize("enn_out, n_hidden", [("per_axis", 8), ("broadcast", 5), ("per_axis", 17)])
def test_dense_step_equals_the_sx_forward_pass_and_learning_step(enn_out, n_hidden):
    """The MX matrix shape (loops in C) computes the same Φ_raw, h and w + (∂Φ_raw/∂w)ᵀ·gain as
    the SX shape, to round-off (its sums run in another order)."""
    layout = layout_for(enn_out, n_hidden)
    w, u, c = random_network(layout, 5)
    g = np.array([0.4, -0.25, 0.1])[:layout.n_out]
    syms = [ca.MX.sym(n, k) for n, k in (("w", layout.n_weights), ("u", 6), ("c", n_hidden),
                                         ("g", layout.n_out))]
    dense = ca.Function("dense", syms, list(layout.dense_step(syms[0], syms[1], syms[2],
                                                              PHI_MAX, syms[3])))
    phi, h, w_next = (np.asarray(v).ravel() for v in dense(w, u, c, ETA / PHI_MAX * g))
    phi_sx, h_sx = (np.asarray(v).ravel() for v in layout.forward(w, u, c, PHI_MAX))
    step_sx = np.asarray(layout.learning_step(w, u, c, PHI_MAX, g, ETA)).ravel()
    np.testing.assert_allclose(phi, phi_sx, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(h, h_sx, rtol=1e-14, atol=1e-16)
    # |w| <= 0.5: one rounding of w + Δw is 5.6e-17
    np.testing.assert_allclose(w_next, w + step_sx, rtol=0, atol=2e-16)
    assert np.any(step_sx[:layout.slices["W2"].start] != 0)   # the hidden layer learns too
