"""Equations of motion from a Lagrangian, derived symbolically by CasADi.

A package states the Lagrangian ``L(q, q̇) = T − V`` of its mechanism and the generalised forces
``Q`` acting on it; :func:`lagrange_equations` derives Euler–Lagrange's

    d/dt ∂L/∂q̇ − ∂L/∂q = Q   ⇔   M(q, q̇) q̈ + b(q, q̇) = Q,

with the mass matrix ``M = ∂²L/∂q̇²`` and the bias ``b = (∂²L/∂q̇∂q) q̇ − ∂L/∂q`` (Coriolis,
centrifugal and potential forces)::

    q, qd = ca.SX.sym("q", 2), ca.SX.sym("qd", 2)
    eom = lagrange_equations(L, q, qd, forces=ca.vertcat(F, 0))
    m.der(theta, omega); m.der(omega, eom.accelerations()[1])     # in a Model

Constraints linear in the velocities, ``A(q) q̇ = 0`` (rolling without slipping), are handled two
ways: :func:`constrained_accelerations` solves the KKT system for q̈ and the constraint forces
λ, and :func:`reduce_to_null_space` writes the dynamics in independent velocities ``v`` with
``q̇ = W(q) v`` and ``A W = 0``:

    D v̇ + n = Wᵀ Q,   D = Wᵀ M W,   n = Wᵀ (M Ẇ v + b(q, W v)).

Every result is an SX expression of the symbols given (and of whatever parameters ``L``, ``Q``,
``A`` or ``W`` contain), ready for :meth:`toolkit.model.Model.der`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from toolkit.errors import ModelError


def _column(value, what: str) -> ca.SX:
    expr = ca.SX(value)
    if expr.size2() != 1:
        raise ModelError(f"{what} must be a column vector, got shape {expr.shape}")
    return expr


def _symbols(value, what: str) -> ca.SX:
    vec = _column(value, what)
    if not vec.is_valid_input():
        raise ModelError(f"{what} must be a column of distinct SX symbols (ca.SX.sym), not "
                         "expressions: the Lagrangian is differentiated with respect to them")
    return vec


@dataclass(frozen=True)
class EquationsOfMotion:
    """``M q̈ + bias = forces`` for the coordinates ``q`` with velocities ``qdot`` (symbols).

    ``M`` (n×n) is in the units of ``L`` per (velocity unit)², ``bias`` and ``forces`` (n) in
    the units of ``L`` per coordinate unit (N for a length, N·m for an angle); ``energy`` is the
    Hamiltonian ``q̇ᵀ ∂L/∂q̇ − L`` (= T + V for a natural system) [J].
    """

    q: ca.SX
    qdot: ca.SX
    lagrangian: ca.SX
    M: ca.SX
    bias: ca.SX
    forces: ca.SX
    energy: ca.SX

    def accelerations(self) -> ca.SX:
        """q̈ = M⁻¹ (forces − bias), solved symbolically (no explicit inverse)."""
        return ca.solve(self.M, self.forces - self.bias)

    def residual(self, qddot) -> ca.SX:
        """``M q̈ + bias − forces`` for a given q̈ (zero along a solution)."""
        return self.M @ _column(qddot, "qddot") + self.bias - self.forces


def lagrange_equations(lagrangian, q, qdot, forces=None) -> EquationsOfMotion:
    """Euler–Lagrange equations of ``lagrangian`` (a scalar SX of ``q``, ``qdot``).

    ``q`` and ``qdot`` are columns of SX symbols of equal length; ``forces`` the generalised
    forces Q (a column of n expressions, default zero) — actuator and disturbance forces mapped
    to the coordinates, dissipation such as ``−c q̇``. Raises :class:`ModelError` for shapes
    that do not fit or a mass matrix that is structurally singular.
    """
    q, qdot = _symbols(q, "q"), _symbols(qdot, "qdot")
    n = q.numel()
    if qdot.numel() != n:
        raise ModelError(f"q has {n} coordinates but qdot has {qdot.numel()} velocities")
    L = ca.SX(lagrangian)
    if L.numel() != 1:
        raise ModelError(f"the Lagrangian must be a scalar expression, got shape {L.shape}")
    Q = ca.SX.zeros(n, 1) if forces is None else _column(forces, "forces")
    if Q.numel() != n:
        raise ModelError(f"forces has {Q.numel()} components for {n} coordinates; give one "
                         "generalised force per coordinate (0 where none acts)")
    p = ca.gradient(L, qdot)               # generalised momenta ∂L/∂q̇
    M = ca.jacobian(p, qdot)
    if ca.sprank(M) < n:
        raise ModelError(f"the mass matrix ∂²L/∂q̇² is structurally singular (rank "
                         f"{ca.sprank(M)} < {n}): every coordinate needs kinetic energy; "
                         "check that L depends on each velocity")
    # d/dt ∂L/∂q̇ = M q̈ + (∂p/∂q) q̇: the second term, less ∂L/∂q, is the bias.
    bias = ca.jtimes(p, q, qdot) - ca.gradient(L, q)
    energy = ca.dot(qdot, p) - L
    return EquationsOfMotion(q, qdot, L, M, bias, Q, energy)


def constrained_accelerations(eom: EquationsOfMotion, A) -> tuple[ca.SX, ca.SX]:
    """``(q̈, λ)`` under velocity constraints ``A(q) q̇ = 0`` (k×n, a function of q only).

    Solves ``[M Aᵀ; A 0] [q̈; λ] = [Q − b; −Ȧ q̇]``: λ (k) are the constraint forces, in the
    units of the forces per unit of ``A``. Holonomic constraints ``g(q) = 0`` enter as
    ``A = ∂g/∂q``.
    """
    A = ca.SX(A)
    n = eom.q.numel()
    if A.size2() != n:
        raise ModelError(f"constraint matrix A has {A.size2()} columns for {n} coordinates")
    k = A.size1()
    adot_qdot = ca.jtimes(A @ eom.qdot, eom.q, eom.qdot)
    kkt = ca.blockcat([[eom.M, A.T], [A, ca.SX.zeros(k, k)]])
    sol = ca.solve(kkt, ca.vertcat(eom.forces - eom.bias, -adot_qdot))
    return sol[:n], sol[n:]


@dataclass(frozen=True)
class ReducedDynamics:
    """``D v̇ + n = forces`` in independent velocities ``v`` with ``q̇ = W v`` (``qdot``)."""

    v: ca.SX
    W: ca.SX
    qdot: ca.SX
    D: ca.SX
    n: ca.SX
    forces: ca.SX
    energy: ca.SX

    def accelerations(self) -> ca.SX:
        """v̇ = D⁻¹ (forces − n)."""
        return ca.solve(self.D, self.forces - self.n)


def reduce_to_null_space(eom: EquationsOfMotion, W, v) -> ReducedDynamics:
    """The dynamics of ``eom`` on the velocities ``q̇ = W(q) v`` allowed by the constraints.

    ``W`` (n×m) spans the null space of the constraint matrix (``A W = 0``) and depends on
    ``eom.q`` (and parameters) only; ``v`` is a column of m SX symbols. The constraint forces
    drop out: ``D = WᵀMW``, ``n = Wᵀ(M Ẇ v + b(q, W v))`` with ``Ẇ v`` taken as the
    directional derivative of ``W v`` along ``q̇``, and ``forces = Wᵀ Q(q, W v)``.
    """
    W = ca.SX(W)
    v = _symbols(v, "v")
    n = eom.q.numel()
    if W.size1() != n or W.size2() != v.numel():
        raise ModelError(f"W must be {n}×{v.numel()} (coordinates × independent velocities), "
                         f"got {W.shape}")
    if ca.depends_on(W, eom.qdot):
        raise ModelError("W may depend on the coordinates q, not on the velocities qdot")
    qdot = W @ v
    on_manifold = lambda expr: ca.substitute(expr, eom.qdot, qdot)  # noqa: E731
    M = on_manifold(eom.M)
    wdot_v = ca.jtimes(qdot, eom.q, qdot)
    return ReducedDynamics(v, W, qdot, W.T @ M @ W, W.T @ (M @ wdot_v + on_manifold(eom.bias)),
                           W.T @ on_manifold(eom.forces), on_manifold(eom.energy))


__all__ = ["EquationsOfMotion", "lagrange_equations", "constrained_accelerations",
           "ReducedDynamics", "reduce_to_null_space"]
