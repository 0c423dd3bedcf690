"""The E4 closed loop with the fuzzy PD and both Elman compensators, written in plain numpy.

This is the alternative a user without the toolkit would write: the same equations as the Fig. 1
diagram (spec §1–§6) in a Python loop over samples, numpy for the small vectors, constants
typed in from the spec. Only the planned path's geometry (lines and arcs, computed once before
the loop) and the fuzzy rule tables (data) are taken from the toolkit, so both runs follow the
very same path.

    run_numpy(n_steps)         -> final state after n_steps samples of 1 ms, from the E4 start
    numpy_hook(flat, n_steps)  -> the same, for ``benchmarks/simulate_speed.py --numpy``

The state is returned in the Fig. 1 diagram's layout (324 numbers): plant (x, y, φ, θR, θL, θ̇R,
θ̇L; (x, y) the axle midpoint), feasible heading φ_r, position ENN (w 147, context 8, filtered
output 3), force ENN (the same).

Run as a script, it cross-checks itself against the toolkit's compiled run and prints the
largest state difference and the time per sample of both::

    python benchmarks/numpy_closed_loop.py [--steps 500]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

# ------------------------------------------------------------------ constants of the spec
TS = 1e-3                                   # sample time [s]
# plant: derived variant, `consistent` parameters (§1.7); (x, y) = axle midpoint P0
R, L, D = 0.3, 0.5, 0.2                     # wheel radius, wheel distance, task offset [m]
B, C = L / 2, R / L
M_TOTAL, M_C, I_YAW, I_W = 9.38888888888889, 0.5, 3.0, 0.2
LOAD = np.array([9.2, 8.7, 2.0])            # h = (f1 [N], f2 [N], u [N.m]) at the task point
D_PLANT = np.array([[C**2 * (M_TOTAL * B**2 + I_YAW) + I_W, C**2 * (M_TOTAL * B**2 - I_YAW)],
                    [C**2 * (M_TOTAL * B**2 - I_YAW), C**2 * (M_TOTAL * B**2 + I_YAW) + I_W]])
CORIOLIS_PLANT = 2 * C**3 * B * D * M_C
# controller model: the paper's eq. (11) with Table I values (§1.5 "paper" variant), Ĉ = 0
_M_TABLE_I = 0.13
_D11 = C**2 * _M_TABLE_I * (B**2 + D**2) + 2 * C**2 * D**2 * M_C + C**2 * I_YAW + I_W
_D12 = C**2 * (_M_TABLE_I * (B**2 - D**2) - 2 * D**2 * M_C - I_YAW)
D_HAT = np.array([[_D11, _D12], [_D12, _D11]])
# gains (Table III), fuzzy range, virtual force, ENN (Appendix A)
KP0, KD0 = np.array([3000.0, 2000.0, 1000.0]), np.array([80.0, 60.0, 15.0])
FUZZY_RANGE = 0.3
K_E, RHO0, F_ND = 100.0, 0.30, 2 * math.sqrt(2)
STIFFNESS = np.array([K_E, K_E, 1.0])
E_SCALE = np.array([2.0, 2.0, math.pi / 4])
EDOT_SCALE_P = np.array([2.0, 2.0, math.pi])
EDOT_SCALE_F = np.array([2 * K_E, 2 * K_E, math.pi])
N_IN, N_H, N_OUT = 6, 8, 3
N_W = N_H * N_IN + N_H * N_H + N_H + N_OUT * N_H + N_OUT
ETA, PHI_MAX, TAU_PHI = 0.002, 0.3, 0.1
SEEDS = (0, 1)                              # position, force
# E4: start, goal, obstacles (x, y, R) [m], path duration T_r [s]
START, GOAL = (0.0, 0.0), (2.0, 2.0)
OBSTACLES = np.array([[0.6, 0.65, 0.2], [1.4, 1.35, 0.2]])
RAMP_TIME = 5.0


def planned_segments():
    """The E4 path as plain tuples: ("line", start, heading, length) / ("arc", centre, radius,
    start angle, direction, length), and the arc length at each segment's start and the end."""
    from toolkit.models.wheeled_robot.model.path import Arc, plan_path

    path = plan_path(START, GOAL, OBSTACLES.tolist(), RHO0 - F_ND / K_E)
    segments = []
    for s in path.segments:
        if isinstance(s, Arc):
            segments.append(("arc", np.array(s.centre), s.radius, s.start_angle, s.direction,
                             s.length))
        else:
            segments.append(("line", np.array(s.start), s.heading, s.length))
    return segments, path.breakpoints


def fuzzy_tables():
    from toolkit.models.wheeled_robot.control.fuzzy import DELTA_KD, DELTA_KP

    return np.array(DELTA_KP), np.array(DELTA_KD)


# ---------------------------------------------------------------------------- the pieces
def path_point(segments, breaks, s):
    """Point, unit tangent and curvature vector of the path at arc length s [m]."""
    s = min(max(s, 0.0), breaks[-1])
    k = next((i for i in range(len(segments) - 1) if s < breaks[i + 1]), len(segments) - 1)
    seg = segments[k]
    sigma = min(max(s - breaks[k], 0.0), seg[-1])
    if seg[0] == "line":
        direction = np.array([math.cos(seg[2]), math.sin(seg[2])])
        return seg[1] + sigma * direction, direction, np.zeros(2)
    _, centre, radius, start_angle, turn, _ = seg
    angle = start_angle + turn * sigma / radius
    radial = np.array([math.cos(angle), math.sin(angle)])
    return centre + radius * radial, turn * np.array([-radial[1], radial[0]]), -radial / radius


def path_reference(segments, breaks, t):
    """Position, velocity, acceleration of the reference on the path at time t (min-jerk)."""
    tau = min(max(t / RAMP_TIME, 0.0), 1.0)
    shape = tau**3 * (10 - 15 * tau + 6 * tau**2)
    shape_dot = 30 * tau**2 * (1 - tau) ** 2 / RAMP_TIME
    shape_ddot = 60 * tau * (1 - 3 * tau + 2 * tau**2) / RAMP_TIME**2
    length = breaks[-1]
    point, tangent, curvature = path_point(segments, breaks, length * shape)
    speed, accel = length * shape_dot, length * shape_ddot
    return point, tangent * speed, curvature * speed**2 + tangent * accel


def heading_rate(phi, velocity):
    return (-math.sin(phi) * velocity[0] + math.cos(phi) * velocity[1]) / D


def virtual_force(pose):
    """F = [Σ k_e δ_i u_i, φ], clearances and the largest penetration at a pose."""
    force = np.zeros(2)
    clearances, deepest = [], 0.0
    for ox, oy, radius in OBSTACLES:
        offset = np.array([ox, oy]) - pose[:2]
        distance = math.sqrt(offset @ offset)
        clearance = distance - radius
        penetration = max(0.0, RHO0 - clearance)
        force += K_E * penetration * offset / max(distance, 1e-12)
        clearances.append(clearance)
        deepest = max(deepest, penetration)
    return np.array([force[0], force[1], pose[2]]), clearances, deepest


def jacobian(phi):
    cp, sp = math.cos(phi), math.sin(phi)
    return np.array([[R / 2 * cp - C * D * sp, R / 2 * cp + C * D * sp],
                     [R / 2 * sp + C * D * cp, R / 2 * sp - C * D * cp],
                     [C, -C]])


def jacobian_dot(phi, phidot):
    cp, sp = math.cos(phi), math.sin(phi)
    return phidot * np.array([[-R / 2 * sp - C * D * cp, -R / 2 * sp + C * D * cp],
                              [R / 2 * cp - C * D * sp, R / 2 * cp + C * D * sp],
                              [0.0, 0.0]])


def wrap(angle):
    return math.atan2(math.sin(angle), math.cos(angle))


def pose_error(reference, actual):
    e = reference - actual
    e[2] = wrap(e[2])
    return e


def memberships(x):
    return np.maximum(0.0, 1.0 - np.abs(min(max(x, -3.0), 3.0) - np.arange(-3.0, 4.0)))


def fuzzy_gains(e, edot, edot_scale, tables):
    kp, kd = np.empty(3), np.empty(3)
    for i in range(3):
        mu_e = memberships(3 * e[i] / E_SCALE[i])
        mu_ec = memberships(3 * edot[i] / edot_scale[i])
        kp[i] = KP0[i] * (1 + FUZZY_RANGE * (mu_e @ tables[0] @ mu_ec) / 3)
        kd[i] = KD0[i] * (1 + FUZZY_RANGE * (mu_e @ tables[1] @ mu_ec) / 3)
    return kp, kd


class Elman:
    """One Elman compensator: weights (column-major packing), context, filtered output."""

    def __init__(self, seed, edot_scale):
        w = np.random.default_rng(seed).uniform(-0.1, 0.1, N_W)
        self.W1 = w[:48].reshape((N_H, N_IN), order="F").copy()
        self.Wc = w[48:112].reshape((N_H, N_H), order="F").copy()
        self.b1 = w[112:120].copy()
        self.W2 = np.zeros((N_OUT, N_H))
        self.b2 = np.zeros(N_OUT)
        self.context = np.zeros(N_H)
        self.filtered = np.zeros(N_OUT)
        self.edot_scale = edot_scale

    def forward(self, e, edot):
        """Compensation in physical units; keeps what the update needs."""
        self.normalised = e / E_SCALE
        self.u = np.concatenate([self.normalised, edot / self.edot_scale])
        self.hidden = np.tanh(self.W1 @ self.u + self.Wc @ self.context + self.b1)
        self.y = self.W2 @ self.hidden + self.b2
        raw = PHI_MAX * np.tanh(self.y)
        alpha = TS / (TAU_PHI + TS)
        self.phi = self.filtered + alpha * (raw - self.filtered)
        return E_SCALE * self.phi

    def update(self, learn):
        """Sign-based gradient step on ½‖e⊘e_s‖² (context held constant), then c ← h."""
        sigma = PHI_MAX * (1 - np.tanh(self.y) ** 2)
        g = learn * ETA / PHI_MAX * self.normalised * sigma
        delta = (1 - self.hidden**2) * (self.W2.T @ g)
        self.W1 += np.outer(delta, self.u)
        self.Wc += np.outer(delta, self.context)
        self.b1 += delta
        self.W2 += np.outer(g, self.hidden)
        self.b2 += g
        self.context = self.hidden
        self.filtered = self.phi

    def state(self):
        return np.concatenate([self.W1.ravel(order="F"), self.Wc.ravel(order="F"), self.b1,
                               self.W2.ravel(order="F"), self.b2, self.context, self.filtered])


def plant_rhs(x, tau):
    """Derived plant: q̇ = W_0 v̇, D v̈ = τ − n(v̇) − J(φ)ᵀh."""
    phi, rates = x[2], x[5:7]
    forward = R / 2 * (rates[0] + rates[1])
    cross = rates[0] * rates[1]
    n = CORIOLIS_PLANT * np.array([cross - rates[1] ** 2, cross - rates[0] ** 2])
    accel = np.linalg.solve(D_PLANT, tau - n - jacobian(phi).T @ LOAD)
    return np.array([forward * math.cos(phi), forward * math.sin(phi),
                     C * (rates[0] - rates[1]), rates[0], rates[1], accel[0], accel[1]])


# ------------------------------------------------------------------------------- the loop
def run_numpy(n_steps: int) -> np.ndarray:
    """Simulate ``n_steps`` samples of E4 with ENN+fuzzy from its start; the final state."""
    segments, breaks = planned_segments()
    tables = fuzzy_tables()
    phi0 = segments[0][2]
    x = np.array([START[0] - D * math.cos(phi0), START[1] - D * math.sin(phi0), phi0,
                  0.0, 0.0, 0.0, 0.0])
    phi_r = phi0
    enn_p, enn_f = Elman(SEEDS[0], EDOT_SCALE_P), Elman(SEEDS[1], EDOT_SCALE_F)
    for k in range(n_steps):
        t = k * TS
        # measurements and references at t_k
        z = np.array([x[0] + D * math.cos(x[2]), x[1] + D * math.sin(x[2]), x[2]])
        rates = x[5:7]
        pos, vel, acc = path_reference(segments, breaks, t)
        phi_r_dot = heading_rate(phi_r, vel)
        phi_r_ddot = (-(math.cos(phi_r) * vel[0] + math.sin(phi_r) * vel[1]) * phi_r_dot
                      + (-math.sin(phi_r) * acc[0] + math.cos(phi_r) * acc[1])) / D
        z_d = np.array([pos[0], pos[1], phi_r])
        zdot_d = np.array([vel[0], vel[1], phi_r_dot])
        zddot_d = np.array([acc[0], acc[1], phi_r_ddot])
        f_d = virtual_force(z_d)[0]
        fdot_d, fddot_d = STIFFNESS * zdot_d, STIFFNESS * zddot_d
        f, _, deepest = virtual_force(z)
        s = 0.0 if deepest > 0 else 1.0
        J = jacobian(z[2])
        zdot = J @ rates
        e_p, edot_p = pose_error(z_d, z), zdot_d - zdot
        e_f, edot_f = pose_error(f_d, f), fdot_d - STIFFNESS * zdot
        kp_p, kd_p = fuzzy_gains(e_p, edot_p, EDOT_SCALE_P, tables)
        kp_f, kd_f = fuzzy_gains(e_f, edot_f, EDOT_SCALE_F, tables)
        phi_p, phi_f = enn_p.forward(e_p, edot_p), enn_f.forward(e_f, edot_f)
        # hybrid law, eq. (18) corrected
        a_p = zddot_d + kd_p * (zdot_d - zdot) + kp_p * (e_p + phi_p)
        a_f = fddot_d + kd_f * (fdot_d - STIFFNESS * zdot) + kp_f * (e_f + phi_f)
        accel = s * a_p + (1 - s) * a_f / STIFFNESS
        pinv = np.linalg.solve(J.T @ J, J.T)
        tau = D_HAT @ (pinv @ (accel - jacobian_dot(z[2], zdot[2]) @ rates))
        tau = tau + (1 - s) * (J.T @ LOAD)
        # updates: learning, feasible heading (RK4), plant (RK4, torque held)
        enn_p.update(1.0)
        enn_f.update(1 - s)
        v0, vm, v1 = (path_reference(segments, breaks, t + f * TS)[1] for f in (0.0, 0.5, 1.0))
        k1 = heading_rate(phi_r, v0)
        k2 = heading_rate(phi_r + TS / 2 * k1, vm)
        k3 = heading_rate(phi_r + TS / 2 * k2, vm)
        k4 = heading_rate(phi_r + TS * k3, v1)
        phi_r = phi_r + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        k1 = plant_rhs(x, tau)
        k2 = plant_rhs(x + TS / 2 * k1, tau)
        k3 = plant_rhs(x + TS / 2 * k2, tau)
        k4 = plant_rhs(x + TS * k3, tau)
        x = x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.concatenate([x, [phi_r], enn_p.state(), enn_f.state()])


def numpy_hook(flat, n_steps: int) -> np.ndarray:
    """``run_numpy`` in the form ``benchmarks/simulate_speed.py --numpy`` calls: it must be
    given the E4 ENN+fuzzy diagram (``fig1:build_diagram --arg E4``) with its defaults."""
    from toolkit.models.wheeled_robot.control import fig1

    build = fig1.assemble("E4", "enn_fpd")
    x0, p = fig1.run_vectors(build, flat)
    if flat.nx != 324 or not (np.array_equal(flat.x0, x0) and np.array_equal(flat.p0, p)):
        raise SystemExit(f"numpy_hook implements the E4 ENN+fuzzy loop only; diagram "
                         f"{flat.name} ({flat.nx} states) differs from it")
    return run_numpy(n_steps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=500, help="samples to compare (default 500)")
    args = ap.parse_args(argv)
    from toolkit.models.wheeled_robot.control import fig1
    from toolkit.simulation import simulate

    build = fig1.assemble("E4", "enn_fpd")
    flat = fig1.flat_diagram("E4")
    x0, p = fig1.run_vectors(build, flat)
    simulate(flat, 1, x0=x0, p=p, progress=False, record=[])  # compile outside the timing
    start = time.perf_counter()
    compiled = simulate(flat, args.steps, x0=x0, p=p, progress=False, record=[])
    t_toolkit = (time.perf_counter() - start) / args.steps
    start = time.perf_counter()
    x_numpy = run_numpy(args.steps)
    t_numpy = (time.perf_counter() - start) / args.steps
    x_toolkit = np.asarray(compiled.metadata["x_final"])
    worst = np.abs(x_numpy - x_toolkit)
    name = flat.states.component_names()[int(np.argmax(worst))]
    print(f"E4 ENN+fuzzy, {args.steps} samples: max |numpy - toolkit| over the {flat.nx} "
          f"states = {worst.max():.3g} (at {name})")
    print(f"per sample: numpy {t_numpy * 1e6:.1f} us, toolkit simulate {t_toolkit * 1e6:.2f} us "
          f"(numpy / toolkit = {t_numpy / t_toolkit:.0f}x)")
    if worst.max() > 1e-9:
        print("numpy and toolkit disagree by more than 1e-9", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
