"""Balancing the cart–pole: an LQR state feedback built from library blocks.

The gain comes from the plant itself: the model is linearized at the upright equilibrium by
:func:`toolkit.linearization.linearize` (CasADi's exact Jacobians), and K minimises ∫ xᵀQx + RF² dt
with Q and R from Bryson's rule — each state and the force weighted by one over the square of
the excursion the design allows (:data:`DESIGN_LIMITS`). SciPy's
``scipy.linalg.solve_continuous_are`` solves the Riccati equation (SciPy comes with the
toolkit's ``control`` extra; it loads in a fraction of python-control's import time); the tests
check the gain against python-control's ``control.lqr`` to 1e-9.

The diagram ``CartPoleBalance``::

    reference ─► error (+−) ─► state_feedback (K) ─► force_limit ─► plant.F
                  ▲                                        push ─► plant.F_dist
                  └──────────── plant.state ◄──────────────┘

``push`` is the experiment's disturbance (``F_dist``: a constant or a table).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from toolkit import Diagram, FinalizedModel, linearize
from toolkit.blocks import Constant, Gain, PlantBlock, PortSpec, Saturation, Sum
from toolkit.errors import ExperimentError, ModelError
from toolkit.open_loop import input_source

from .plant import STATES, cart_pole_plant

if TYPE_CHECKING:
    from toolkit.experiment import Experiment

#: Bryson's rule: the excursion of each state [m, rad, m/s, rad/s] and of the force [N] the
#: design accepts; the weights are their inverse squares.
DESIGN_LIMITS = {"x": 0.5, "theta": 0.1, "v": 1.0, "omega": 1.0, "F": 20.0}
#: The actuator's force limit [N].
FORCE_LIMIT = 20.0
#: The band the pole must stay in while balancing [rad]: twice the design's θ excursion.
POLE_BAND = 2 * DESIGN_LIMITS["theta"]
SAMPLE_TIME = 1e-3


def linearization(model: FinalizedModel) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ẋ = A x + B F at the upright equilibrium (x = 0, inputs 0) of ``model``."""
    lin = linearize(model, np.zeros(model.nx), np.zeros(model.nu))
    return lin.A, lin.B[:, [lin.inputs.index("F")]]


def lqr_gain(model: FinalizedModel | None = None) -> np.ndarray:
    """The 1×4 LQR gain K [N/m, N/rad, N.s/m, N.s/rad] of F = −K x for ``model`` (default:
    the nominal plant), weights from :data:`DESIGN_LIMITS`: K = R⁻¹BᵀP with P the stabilising
    solution of AᵀP + PA − PBR⁻¹BᵀP + Q = 0. Raises :class:`ModelError` when there is none
    ((A, B) not stabilisable)."""
    try:
        from scipy.linalg import solve_continuous_are
    except ImportError:
        raise ModelError("the cart–pole's LQR design needs SciPy: pip install "
                         "'toolkit[control]'") from None
    model = model or cart_pole_plant()
    a, b = linearization(model)
    q = np.diag([1.0 / DESIGN_LIMITS[name] ** 2 for name, _, _ in STATES])
    r = np.array([[1.0 / DESIGN_LIMITS["F"] ** 2]])
    try:
        p = solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ModelError(f"model {model.name!r}: the LQR Riccati equation has no stabilising "
                         f"solution ({exc}); check that F can move every state") from None
    return np.linalg.solve(r, b.T @ p)


#: The balance loop's recorded signals (the outputs of its FMU): name -> block output.
RECORDED = {"state": "plant.state", "force": "force_limit.y"}


def balance_diagram(experiment: Experiment | None = None) -> Diagram:
    """The cart–pole balanced by LQR state feedback, set up by an experiment.

    The experiment (checked against the plant) sets the plant's parameters, its start state and
    the disturbance ``F_dist``; the gain is designed on the nominal plant, so a heavier pole
    tests the controller's robustness, not a redesign. ``F`` is the controller's: an
    experiment that drives it is refused.
    """
    nominal = cart_pole_plant()
    plant, start, push = nominal, {}, 0.0
    dt = SAMPLE_TIME
    if experiment is not None:
        experiment.check(nominal)
        if "F" in experiment.inputs:
            raise ExperimentError(f"{experiment.where('F', 'inputs')}: experiment "
                                  f"{experiment.name!r}: input 'F' is driven by the balance "
                                  "controller; give a disturbance as F_dist")
        if experiment.parameters:
            plant = nominal.with_parameters(dict(experiment.parameters))
        start, push = dict(experiment.start), experiment.inputs.get("F_dist", 0.0)
        dt = experiment.sample_time
    names = [name for name, _, _ in STATES]
    d = Diagram("CartPoleBalance", dt, description="cart–pole balanced by LQR state feedback")
    d.add(PlantBlock("plant", plant, inputs={"F": ["F"], "F_dist": ["F_dist"]},
                     outputs={"state": PortSpec(names, description="cart–pole state"),
                              "tip": ["tip_x", "tip_y"], "energy": ["energy"]}, x0=start),
          Constant("reference", np.zeros(len(names)), unit=("m", "rad", "m/s", "rad/s"),
                   labels=names, description="upright at the track's origin, at rest"),
          Sum("error", "+-", width=len(names), description="reference − state"),
          Gain("state_feedback", lqr_gain(nominal), unit="N", description="LQR force K e"),
          Saturation("force_limit", -FORCE_LIMIT, FORCE_LIMIT, unit="N",
                     description="actuator force"),
          input_source("push", push, unit="N", what="F_dist"))
    d.connect("reference.y", "error.u1")
    d.connect("plant.state", "error.u2")
    d.connect("error.y", "state_feedback.u")
    d.connect("state_feedback.y", "force_limit.u")
    d.connect("force_limit.y", "plant.F")
    d.connect("push.y", "plant.F_dist")
    for name, source in RECORDED.items():   # a run's named signals and the FMU's outputs
        d.record(name, source)
    return d


def balance_metrics(result) -> dict[str, float]:
    """Peak |θ| [rad], peak |x| [m], peak |F| [N] and final |θ| [rad] of a balance run."""
    state = result["plant.state"]
    return {"max_abs_theta": float(np.max(np.abs(state[:, 1]))),
            "max_abs_x": float(np.max(np.abs(state[:, 0]))),
            "max_abs_force": float(np.max(np.abs(result["force_limit.y"]))),
            "final_abs_theta": float(abs(state[-1, 1])),
            "pole_band": POLE_BAND}


__all__ = ["DESIGN_LIMITS", "FORCE_LIMIT", "POLE_BAND", "linearization", "lqr_gain",
           "balance_diagram", "balance_metrics"]
