"""The wheeled mobile robot plant (spec §1): Lagrangian data, reduced dynamics, the Model.

The plant is *derived*, not typed in: M(q), C(q, q̇), P, A(q) and W(q) of spec §1.2–1.4 are
written down as SX, and the reduced dynamics in wheel coordinates

    D v̈ + n(q, v̇) + J(φ)ᵀ h = τ,   D = WᵀMW,   n = Wᵀ(M Ẇ v̇ + C(q, W v̇))

follow from them by CasADi (Ẇ v̇ by ``jtimes``). Two variants (spec §1.5) differ only in the point
the coordinates (x, y) describe:

* ``"derived"`` (default): (x, y) is the axle midpoint P0, W = W_0 — the consistent model;
  its Model is called ``WheeledRobot``;
* ``"paper"``: (x, y) is the point P_d = P0 + d t(φ) + a n(φ), W = W_paper — reproduces the
  paper's eq. (11) exactly; its Model is called ``WheeledRobotPaper``.

The two Model names differ so both variants' generated C functions (``WheeledRobot_ode``,
``WheeledRobotPaper_ode``, ...) can link into one program.

M and C are the paper's (corrected), written for a platform centre of mass at body offset (d, a)
from P0, in both variants. h = (f1, f2, u_h) is the load the robot exerts at the task point P_d
in task coordinates (x, y, φ) (spec §1.6).

Parameter sets (TOML, in ``params/``): ``consistent`` (default, m = m_c + 2·(2 I_w / r²)) and
``paper_tableI`` (Table I verbatim, unphysical m < m_c: loads with a :class:`ToolkitWarning`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import casadi as ca
import numpy as np

from toolkit.errors import ModelError
from toolkit.model import FinalizedModel, Model
from toolkit.names import did_you_mean
from toolkit.parameters import read_toml
from toolkit.models.wheeled_robot.model import kinematics

#: Plant variants (spec §1.5), and the Model name each is built under.
VARIANTS = ("derived", "paper")
MODEL_NAMES = {"derived": "WheeledRobot", "paper": "WheeledRobotPaper"}

#: Registered parameter sets, shipped as package data next to this module.
PARAMS_DIR = Path(__file__).resolve().parents[1] / "params"
PARAMETER_SETS = {
    "consistent": PARAMS_DIR / "consistent.toml",
    "paper_tableI": PARAMS_DIR / "paper_tableI.toml",
}
DEFAULT_PARAMETER_SET = "consistent"

# FMI bounds are inclusive, so "strictly positive" is written as a floor far below any real
# wheel radius or track width; it keeps c = r/l finite and D invertible.
_POSITIVE_FLOOR = 1e-6

UNPHYSICAL_MASS_WARNING = (
    "unphysical: total mass below platform mass, implied wheel mass negative; "
    "loaded verbatim as requested"
)


@dataclass(frozen=True)
class ParameterInfo:
    """Declaration of one plant parameter (its value comes from a parameter set)."""

    name: str
    unit: str
    description: str
    min: float = -math.inf


#: Every plant parameter, in the order of the parameter vector p.
PARAMETERS: tuple[ParameterInfo, ...] = (
    ParameterInfo("r", "m", "wheel radius", _POSITIVE_FLOOR),
    ParameterInfo("l", "m", "distance between the wheels (b = l/2)", _POSITIVE_FLOOR),
    ParameterInfo("d", "m", "forward offset of the platform centre of mass and of the task "
                  "point P_d from the axle midpoint P0"),
    ParameterInfo("a", "m", "lateral offset of the centre of mass and of P_d (undefined in the "
                  "paper; 0)"),
    ParameterInfo("m", "kg", "total mass of the robot (platform and wheels)", 0.0),
    ParameterInfo("m_c", "kg", "mass of the platform without wheels", 0.0),
    ParameterInfo("I", "kg.m2", "yaw inertia of the whole robot about the vertical axis through "
                  "the reference point", 0.0),
    ParameterInfo("I_w", "kg.m2", "spin inertia of one wheel about its axle", 0.0),
    ParameterInfo("f1", "N", "x component of the force the robot exerts at the task point"),
    ParameterInfo("f2", "N", "y component of the force the robot exerts at the task point"),
    ParameterInfo("u_h", "N.m", "torque the robot exerts about the vertical axis"),
)
PARAMETER_NAMES = tuple(p.name for p in PARAMETERS)


def check_variant(variant: str) -> str:
    """Return ``variant`` if it is one of :data:`VARIANTS`, else raise :class:`ModelError`."""
    if variant not in VARIANTS:
        raise ModelError(
            f"unknown plant variant {variant!r}: use one of {', '.join(VARIANTS)}"
            + did_you_mean(str(variant), VARIANTS)
        )
    return variant


def parameter_symbols() -> dict[str, ca.SX]:
    """Fresh SX symbols for every plant parameter, by name, in :data:`PARAMETERS` order."""
    return {p.name: ca.SX.sym(p.name) for p in PARAMETERS}


def parameter_vector(par: Mapping[str, ca.SX]) -> ca.SX:
    """The parameter vector p (column) from a mapping of every plant parameter."""
    return ca.vertcat(*[par[n] for n in PARAMETER_NAMES])


def reference_offset(variant: str, par: Mapping) -> tuple:
    """Body offset (d_W, a_W) from P0 of the point the coordinates (x, y) describe [m]."""
    return (0.0, 0.0) if check_variant(variant) == "derived" else (par["d"], par["a"])


def null_space(variant: str, q: ca.SX, par: Mapping) -> ca.SX:
    """W(q) (5×2) with q̇ = W v̇: W_0 for ``"derived"``, W_paper for ``"paper"`` (spec §1.4)."""
    d_w, a_w = reference_offset(variant, par)
    return kinematics.null_space_matrix(q[2], par["r"], par["l"], d_w, a_w)


def lagrangian(variant: str, q: ca.SX, qdot: ca.SX, par: Mapping) -> dict[str, ca.SX]:
    """Lagrangian data of spec eq. (1) M q̈ + C = P τ − Aᵀλ for q = [x, y, φ, θR, θL].

    ``par`` maps parameter names to SX or numbers [SI units]. Returns ``M`` (5×5) [kg, kg·m,
    kg·m²], ``C`` (5) [N, N·m], ``P`` (5×2), ``A`` (3×5) with A q̇ = 0, and ``W`` (5×2).
    M and C (corrected: M32 = m_c d cosφ, φ̇² in C) hold for a centre of mass at body offset
    (d, a) from P0 in both variants; A and W describe the variant's reference point.
    """
    phi, phidot = q[2], qdot[2]
    r, l, d, a, m, m_c, inertia, i_w = (par[n] for n in ("r", "l", "d", "a", "m", "m_c", "I",
                                                          "I_w"))
    b = l / 2
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    m13 = -m_c * (d * sphi + a * cphi)
    m23 = m_c * (d * cphi - a * sphi)
    M = ca.SX.zeros(5, 5)
    M[0, 0] = M[1, 1] = m
    M[0, 2] = M[2, 0] = m13
    M[1, 2] = M[2, 1] = m23
    M[2, 2] = inertia
    M[3, 3] = M[4, 4] = i_w
    C = ca.vertcat(-m_c * phidot**2 * (d * cphi - a * sphi),
                   -m_c * phidot**2 * (d * sphi + a * cphi), 0, 0, 0)
    P = ca.vertcat(ca.SX.zeros(3, 2), ca.SX.eye(2))
    d_w, a_w = reference_offset(variant, par)
    A = ca.vertcat(
        ca.horzcat(-sphi, cphi, -d_w, 0, 0),
        ca.horzcat(cphi, sphi, b + a_w, -r, 0),
        ca.horzcat(cphi, sphi, a_w - b, 0, -r),
    )
    return {"M": M, "C": C, "P": P, "A": A, "W": null_space(variant, q, par)}


def task_pose(variant: str, q: ca.SX, par: Mapping) -> ca.SX:
    """Task vector Z = [x_P, y_P, φ] of the task point P_d = P0 + d t(φ) + a n(φ) [m, m, rad]."""
    if check_variant(variant) == "paper":
        return q[:3]
    return ca.vertcat(kinematics.offset_point(q[0], q[1], q[2], par["d"], par["a"]), q[2])


def axle_midpoint(variant: str, q: ca.SX, par: Mapping) -> ca.SX:
    """Position of the axle midpoint P0 [m]."""
    if check_variant(variant) == "derived":
        return q[:2]
    return kinematics.offset_point(q[0], q[1], q[2], -par["d"], -par["a"])


def reduced_dynamics(variant: str, q: ca.SX, vdot: ca.SX, par: Mapping) -> dict[str, ca.SX]:
    """Reduced dynamics D v̈ + n = τ − Jᵀh derived from :func:`lagrangian` (spec §1.5).

    ``q`` (5) must be a vector of SX symbols (Ẇ is taken by differentiating W with respect to
    it), ``vdot`` = [θ̇R, θ̇L] [rad/s]. Returns ``D`` (2×2) [kg·m²], ``n`` (2) [N·m], ``W``,
    ``qdot`` = W v̇, ``J`` (3×2) the task-point Jacobian, ``JTh`` = Jᵀh [N·m] and
    ``kinetic_energy`` = ½ q̇ᵀMq̇ [J].
    """
    W = null_space(variant, q, par)
    qdot = W @ vdot
    lag = lagrangian(variant, q, qdot, par)
    M = lag["M"]
    # Ẇ v̇ = Σ_i ∂(W v̇)/∂q_i q̇_i with v̇ held fixed: one directional derivative along q̇.
    wdot_vdot = ca.jtimes(qdot, q, qdot)
    D = W.T @ M @ W
    n = W.T @ (M @ wdot_vdot + lag["C"])
    J = kinematics.point_jacobian(q[2], par["r"], par["l"], par["d"], par["a"])
    h = ca.vertcat(par["f1"], par["f2"], par["u_h"])
    return {"D": D, "n": n, "W": W, "qdot": qdot, "J": J, "JTh": J.T @ h,
            "kinetic_energy": 0.5 * qdot.T @ M @ qdot}


def _default_values() -> dict[str, float]:
    data, _ = read_toml(PARAMETER_SETS[DEFAULT_PARAMETER_SET], ModelError)
    values = data.get("parameters", {})
    missing = [n for n in PARAMETER_NAMES if n not in values]
    if missing:
        raise ModelError(
            f"{PARAMETER_SETS[DEFAULT_PARAMETER_SET]}: the default parameter set must give every "
            f"plant parameter; missing: {', '.join(missing)}"
        )
    return {n: float(values[n]) for n in PARAMETER_NAMES}


def mass_plausibility(values: Mapping[str, float]) -> list[str]:
    """Validator of the plant: a warning when the total mass is below the platform mass."""
    if values["m"] < values["m_c"]:
        return [f"{UNPHYSICAL_MASS_WARNING} (m = {values['m']:g} kg < m_c = "
                f"{values['m_c']:g} kg)"]
    return []


_STATES = (
    # name, unit, description per variant ("derived", "paper")
    ("x", "m", ("x of the axle midpoint P0", "x of the task point P_d")),
    ("y", "m", ("y of the axle midpoint P0", "y of the task point P_d")),
    ("phi", "rad", ("heading", "heading")),
    ("theta_R", "rad", ("right wheel angle",) * 2),
    ("theta_L", "rad", ("left wheel angle",) * 2),
    ("dtheta_R", "rad/s", ("right wheel rate",) * 2),
    ("dtheta_L", "rad/s", ("left wheel rate",) * 2),
)


def build_model(variant: str = "derived") -> Model:
    """The plant as an unfinalized :class:`Model` (to extend it before finalizing).

    Parameters take their default values from the ``consistent`` set; both sets are registered.
    """
    check_variant(variant)
    which = VARIANTS.index(variant)
    model = Model(
        MODEL_NAMES[variant],
        description=f"differential-drive wheeled mobile robot, {variant} variant: D v̈ + n + "
        "J(φ)ᵀh = τ, (x, y) = " + ("axle midpoint P0" if variant == "derived" else "point P_d"),
    )
    defaults = _default_values()
    par = {p.name: model.parameter(p.name, defaults[p.name], unit=p.unit, min=p.min,
                                   description=p.description) for p in PARAMETERS}
    for name, path in PARAMETER_SETS.items():
        model.parameter_set(name, path)
    model.validator(mass_plausibility)
    xs = {name: model.state(name, unit=unit, description=desc[which])
          for name, unit, desc in _STATES}
    tau = ca.vertcat(model.input("tau_R", unit="N.m", description="right wheel torque"),
                     model.input("tau_L", unit="N.m", description="left wheel torque"))
    q = ca.vertcat(*[xs[n] for n in ("x", "y", "phi", "theta_R", "theta_L")])
    vdot = ca.vertcat(xs["dtheta_R"], xs["dtheta_L"])
    dyn = reduced_dynamics(variant, q, vdot, par)
    vddot = ca.solve(dyn["D"], tau - dyn["n"] - dyn["JTh"])
    for i, name in enumerate(("x", "y", "phi", "theta_R", "theta_L")):
        model.der(xs[name], dyn["qdot"][i])
    model.der(xs["dtheta_R"], vddot[0])
    model.der(xs["dtheta_L"], vddot[1])

    z, zdot, p0 = task_pose(variant, q, par), dyn["J"] @ vdot, axle_midpoint(variant, q, par)
    outputs = (
        ("x_task", z[0], "m", "x of the task point P_d"),
        ("y_task", z[1], "m", "y of the task point P_d"),
        ("phi_task", z[2], "rad", "heading (third task coordinate)"),
        ("xdot_task", zdot[0], "m/s", "x velocity of the task point"),
        ("ydot_task", zdot[1], "m/s", "y velocity of the task point"),
        ("phidot_task", zdot[2], "rad/s", "yaw rate"),
        ("x_axle", p0[0], "m", "x of the axle midpoint P0"),
        ("y_axle", p0[1], "m", "y of the axle midpoint P0"),
        ("wheel_angle_R", xs["theta_R"], "rad", "right wheel angle"),
        ("wheel_angle_L", xs["theta_L"], "rad", "left wheel angle"),
        ("wheel_rate_R", xs["dtheta_R"], "rad/s", "right wheel rate"),
        ("wheel_rate_L", xs["dtheta_L"], "rad/s", "left wheel rate"),
        ("kinetic_energy", dyn["kinetic_energy"], "J", "kinetic energy ½ q̇ᵀMq̇ = ½ v̇ᵀDv̇"),
    )
    for name, expr, unit, desc in outputs:
        model.output(name, expr, unit=unit, description=desc)
    return model


def wheeled_robot_plant(variant: str = "derived",
                        params: str | Path | Mapping[str, float] = DEFAULT_PARAMETER_SET,
                        ) -> FinalizedModel:
    """The finalized plant: states x, y, φ, θR, θL, θ̇R, θ̇L; inputs τR, τL [N·m].

    ``variant`` is ``"derived"`` (Model ``WheeledRobot``) or ``"paper"`` (``WheeledRobotPaper``);
    ``params`` a registered set name (``consistent``, ``paper_tableI``), a TOML file, or a
    mapping of overrides of the default set. ``paper_tableI`` warns (:class:`ToolkitWarning`)
    that m < m_c.
    """
    plant = build_model(variant).finalize()
    if isinstance(params, Mapping):
        return plant.with_parameters(DEFAULT_PARAMETER_SET).with_parameters(params)
    return plant.with_parameters(params)


# ------------------------------------------------------------------------- controller's model
@dataclass(frozen=True)
class ControllerModel:
    """The controller's numeric model of the plant: D̂ v̈ + n̂(v̇) = τ (spec §1.5, §1.7).

    ``D_hat`` (2×2) [kg·m²] is constant; the Coriolis term is
    n̂ = k · [θ̇Rθ̇L − θ̇L², θ̇Rθ̇L − θ̇R²] with k = ``coriolis_coefficient`` [kg·m²]
    (2c³bd(m + m_c) for the paper's eq. 11, 2c³bd m_c for the derived model).
    """

    variant: str
    parameter_set: str
    parameters: dict
    D_hat: np.ndarray
    coriolis_coefficient: float

    def coriolis(self, vdot):
        """n̂(v̇) [N·m] for wheel rates v̇ = [θ̇R, θ̇L] [rad/s] (SX or numbers)."""
        vr, vl = vdot[0], vdot[1]
        return self.coriolis_coefficient * ca.vertcat(vr * vl - vl**2, vr * vl - vr**2)


def controller_model(variant: str = "paper",
                     params: str | Path | Mapping[str, float] = "paper_tableI") -> ControllerModel:
    """The controller's model: default the paper's eq. (11) with Table I values (spec §1.7).

    D̂ and the Coriolis coefficient are evaluated from the same derived reduced dynamics as the
    plant, so they cannot drift from it. n is quadratic in v̇ and v̇ᵀn ≡ 0, which leaves
    n = [β θ̇Rθ̇L + γ θ̇L², −β θ̇R² − γ θ̇Rθ̇L]; the derivation gives β = −γ = k (the tests check
    it against the full n, also for a ≠ 0).
    """
    plant = wheeled_robot_plant(variant, params)
    values = plant.parameter_values()
    q, vdot = ca.SX.sym("q", 5), ca.SX.sym("vdot", 2)
    dyn = reduced_dynamics(variant, q, vdot, values)
    fn = ca.Function("controller_model", [q, vdot], [dyn["D"], dyn["n"]])
    # D and n are independent of q (rotation and translation invariance); evaluate at q = 0.
    D_hat, n_unit = fn(np.zeros(5), [0.0, 1.0])
    return ControllerModel(variant, plant.parameter_set_name, values,
                           np.array(D_hat, dtype=float), -float(n_unit[0]))


# -------------------------------------------------------------------- full constrained model
@dataclass(frozen=True)
class ConstrainedModel:
    """The full 5-DOF constrained Lagrangian model, for cross-checking the reduced plant.

    Functions (p is the plant's parameter vector, same order as ``wheeled_robot_plant().p``):

    * ``accel(q, qdot, tau, p) -> (qddot, lam)``: solves the KKT system
      [M Aᵀ; A 0][q̈; λ] = [Pτ − C − J_qᵀh; −Ȧq̇] (λ: constraint forces [N]);
    * ``constraint(q, qdot, p) -> A q̇`` [m/s] (zero on the constraint manifold);
    * ``energy(q, qdot, p) -> ½ q̇ᵀMq̇`` [J];
    * ``null_space(q, p) -> W`` (to map wheel rates to q̇ for initial conditions).
    """

    variant: str
    accel: ca.Function
    constraint: ca.Function
    energy: ca.Function
    null_space: ca.Function


def full_constrained_model(variant: str = "derived") -> ConstrainedModel:
    """The KKT form of spec eq. (1) for ``variant``, including the load h consistently.

    h enters as the generalised force −J_qᵀh with J_q = ∂Z/∂q the Jacobian of the task pose,
    so that Wᵀ J_qᵀ h = Jᵀh: exactly the load term of the reduced plant.
    """
    check_variant(variant)
    name = MODEL_NAMES[variant]
    par = parameter_symbols()
    p = parameter_vector(par)
    q, qdot, tau = ca.SX.sym("q", 5), ca.SX.sym("qdot", 5), ca.SX.sym("tau", 2)
    lag = lagrangian(variant, q, qdot, par)
    M, A = lag["M"], lag["A"]
    h = ca.vertcat(par["f1"], par["f2"], par["u_h"])
    load = ca.jacobian(task_pose(variant, q, par), q).T @ h
    adot_qdot = ca.jtimes(A @ qdot, q, qdot)
    kkt = ca.blockcat([[M, A.T], [A, ca.SX.zeros(3, 3)]])
    rhs = ca.vertcat(lag["P"] @ tau - lag["C"] - load, -adot_qdot)
    sol = ca.solve(kkt, rhs)
    args, names = [q, qdot, tau, p], ["q", "qdot", "tau", "p"]
    return ConstrainedModel(
        variant,
        ca.Function(f"{name}_kkt", args, [sol[:5], sol[5:]], names, ["qddot", "lam"]),
        ca.Function(f"{name}_constraint", args[:2] + [p], [A @ qdot], ["q", "qdot", "p"],
                    ["A_qdot"]),
        ca.Function(f"{name}_energy", args[:2] + [p], [0.5 * qdot.T @ M @ qdot],
                    ["q", "qdot", "p"], ["E"]),
        ca.Function(f"{name}_null_space", [q, p], [lag["W"]], ["q", "p"], ["W"]),
    )


__all__ = [
    "VARIANTS", "MODEL_NAMES", "PARAMETERS", "PARAMETER_NAMES", "PARAMETER_SETS",
    "DEFAULT_PARAMETER_SET", "ParameterInfo", "check_variant", "parameter_symbols",
    "parameter_vector", "lagrangian", "null_space", "task_pose", "axle_midpoint",
    "reduced_dynamics", "build_model", "wheeled_robot_plant", "mass_plausibility",
    "ControllerModel", "controller_model", "ConstrainedModel", "full_constrained_model",
]
