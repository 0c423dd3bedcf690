"""Elman recurrent network: weight packing, forward pass and online-learning step (spec §4).

Network (n_in = 6 inputs, n_h hidden tanh units with context, n_out outputs)::

    a   = W1 u + Wc c + b1,   h = tanh(a),   c_next = h
    y   = W2 h + b2,          Φ_raw = Φ_max tanh(y)

Weights live in one vector w = [vec(W1) (n_h×n_in), vec(Wc) (n_h×n_h), b1, vec(W2) (n_out×n_h),
b2], every matrix column-major, so n_w = 147 per-axis (n_out = 3) and 129 broadcast (n_out = 1).

Learning (sign-based plant Jacobian, context treated as a constant input)::

    g = Bᵀ (e ⊘ e_s),    w ← w + (η / Φ_max) (∂Φ_raw/∂w)ᵀ g

which is a gradient step on the surrogate cost ½‖e⊘e_s − B ΔΦ_raw‖² (the plant modelled by
the sign rule ∂(e⊘e_s)/∂Φ ≈ −B). The Jacobian ∂Φ_raw/∂w is CasADi's ``jacobian`` of the
forward pass.

Two shapes of the same equations: :meth:`ElmanLayout.forward` / :meth:`~ElmanLayout.learning_step`
on SX (every scalar operation is a line of generated C: fastest for a few neurons), and
:meth:`ElmanLayout.dense_step` on MX (``mtimes`` and rank-one updates that become loops in C, so
the C stays the same size for any n). They agree to round-off (the sums run in another order).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from toolkit.errors import ModelError

#: Output modes: one output per task axis (B = I₃) or one output on all axes (B = [1,1,1]ᵀ).
OUTPUT_MODES = ("per_axis", "broadcast")


@dataclass(frozen=True)
class ElmanLayout:
    """Sizes of an Elman network and the slices of its packed weight vector."""

    n_in: int = 6
    n_hidden: int = 8
    n_out: int = 3

    @property
    def n_weights(self) -> int:
        """Length of the packed weight vector w."""
        n_in, n_h, n_o = self.n_in, self.n_hidden, self.n_out
        return n_h * n_in + n_h * n_h + n_h + n_o * n_h + n_o

    @property
    def slices(self) -> dict[str, slice]:
        """Where W1, Wc, b1, W2 and b2 sit in w."""
        n_in, n_h, n_o = self.n_in, self.n_hidden, self.n_out
        sizes = (("W1", n_h * n_in), ("Wc", n_h * n_h), ("b1", n_h), ("W2", n_o * n_h),
                 ("b2", n_o))
        out, start = {}, 0
        for name, size in sizes:
            out[name] = slice(start, start + size)
            start += size
        return out

    def unpack(self, w):
        """(W1, Wc, b1, W2, b2) from the packed vector ``w`` (SX or numpy), column-major."""
        s = self.slices
        n_in, n_h, n_o = self.n_in, self.n_hidden, self.n_out
        if isinstance(w, np.ndarray):
            def mat(v, rows, cols):
                return v.reshape((rows, cols), order="F")
        else:
            def mat(v, rows, cols):
                return ca.reshape(v, rows, cols)
        return (mat(w[s["W1"]], n_h, n_in), mat(w[s["Wc"]], n_h, n_h), w[s["b1"]],
                mat(w[s["W2"]], n_o, n_h), w[s["b2"]])

    def pack(self, W1, Wc, b1, W2, b2) -> np.ndarray:
        """The packed vector w from numpy matrices (the inverse of :meth:`unpack`)."""
        parts = (np.asarray(W1), np.asarray(Wc), np.asarray(b1), np.asarray(W2), np.asarray(b2))
        return np.concatenate([np.ravel(p, order="F") for p in parts]).astype(float)

    def initial_weights(self, seed: int) -> np.ndarray:
        """Seeded start weights: U(−0.1, 0.1) for all, then W2 = b2 = 0 so that Φ ≡ 0 at t = 0."""
        w = np.random.default_rng(seed).uniform(-0.1, 0.1, self.n_weights)
        s = self.slices
        w[s["W2"]] = 0.0
        w[s["b2"]] = 0.0
        return w

    @cached_property
    def _functions(self) -> tuple[ca.Function, ca.Function]:
        w = ca.SX.sym("w", self.n_weights)
        u = ca.SX.sym("u", self.n_in)
        c = ca.SX.sym("c", self.n_hidden)
        phi_max = ca.SX.sym("phi_max")
        W1, Wc, b1, W2, b2 = self.unpack(w)
        hidden = ca.tanh(W1 @ u + Wc @ c + b1)
        phi_raw = phi_max * ca.tanh(W2 @ hidden + b2)
        forward = ca.Function("elman_forward", [w, u, c, phi_max], [phi_raw, hidden],
                              ["w", "u", "c", "phi_max"], ["phi_raw", "hidden"])
        jac = ca.Function("elman_jacobian", [w, u, c, phi_max], [ca.jacobian(phi_raw, w)],
                          ["w", "u", "c", "phi_max"], ["dphi_raw_dw"])
        return forward, jac

    def forward(self, w, u, c, phi_max):
        """(Φ_raw (n_out), h (n_hidden)) for weights w, normalised input u and context c.

        ``phi_max`` bounds the raw output (normalised units). Works on SX and numbers alike.
        """
        return self._functions[0](w, u, c, phi_max)

    def output_jacobian(self, w, u, c, phi_max):
        """∂Φ_raw/∂w (n_out × n_w), with the context c held constant."""
        return self._functions[1](w, u, c, phi_max)

    def learning_step(self, w, u, c, phi_max, feedback, learning_rate):
        """The weight change (η/Φ_max)(∂Φ_raw/∂w)ᵀ g for the feedback g = Bᵀ(e⊘e_s) (n_out)."""
        return learning_rate / phi_max * (self.output_jacobian(w, u, c, phi_max).T @ feedback)

    def dense_step(self, w: ca.MX, u: ca.MX, c: ca.MX, phi_max: ca.MX, gain: ca.MX):
        """(Φ_raw, h, w + (∂Φ_raw/∂w)ᵀ gain) as MX matrix operations (``gain``: n_out).

        The packing makes [W1 Wc b1] one column-major n_h × (n_in + n_h + 1) matrix A and
        [W2 b2] one n_out × (n_h + 1) matrix C, so with z = [u; c; 1] and ĥ = [h; 1]::

            h = tanh(A z),   Φ_raw = Φ_max tanh(C ĥ)
            δ_y = Φ_max (1 − tanh²(C ĥ)) ⊙ gain,   δ_a = (1 − h²) ⊙ (W2ᵀ δ_y)
            A ← A + δ_a zᵀ,   C ← C + δ_y ĥᵀ

        (reverse-mode differentiation of gainᵀ Φ_raw with the context held constant, i.e. the
        same (∂Φ_raw/∂w)ᵀ gain as :meth:`learning_step` with gain = (η/Φ_max) g).
        """
        n_in, n_h, n_o = self.n_in, self.n_hidden, self.n_out
        split = n_h * (n_in + n_h + 1)
        A = ca.reshape(w[:split], n_h, n_in + n_h + 1)
        C = ca.reshape(w[split:], n_o, n_h + 1)
        z = ca.vertcat(u, c, 1)
        hidden = ca.tanh(ca.mtimes(A, z))
        h1 = ca.vertcat(hidden, 1)
        out = ca.tanh(ca.mtimes(C, h1))
        delta_y = phi_max * (1 - out * out) * gain
        # (δ_yᵀ W2)ᵀ: a row times a matrix needs no transposed copy of W2
        delta_a = (1 - hidden * hidden) * ca.mtimes(delta_y.T, C[:, :n_h]).T
        # vec(δ zᵀ) = kron(z, δ): CasADi's rank-one mtimes runs an inner loop of length one
        w_next = ca.vertcat(w[:split] + ca.kron(z, delta_a), w[split:] + ca.kron(h1, delta_y))
        return phi_max * out, hidden, w_next


def layout_for(enn_out: str, n_hidden: int = 8) -> ElmanLayout:
    """The network layout of an output mode: "per_axis" (3 outputs) or "broadcast" (1)."""
    if enn_out not in OUTPUT_MODES:
        raise ModelError(f"enn_out = {enn_out!r} is not one of {', '.join(OUTPUT_MODES)}; "
                         "use 'per_axis' (spec default) or 'broadcast' (paper-literal)")
    if not isinstance(n_hidden, int) or n_hidden < 1:
        raise ModelError(f"enn_hidden = {n_hidden!r} must be a positive integer (spec: 8)")
    return ElmanLayout(n_in=6, n_hidden=n_hidden, n_out=3 if enn_out == "per_axis" else 1)


def distribution_matrix(enn_out: str) -> np.ndarray:
    """B (3 × n_out): how the network outputs enter the three task axes."""
    return np.eye(3) if layout_for(enn_out).n_out == 3 else np.ones((3, 1))

