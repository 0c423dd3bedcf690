"""Small models and diagrams of the toolkit's own for engine tests (the robot's tests use the
robot; engine features are proved here on systems small enough to check by hand)."""

from __future__ import annotations

import numpy as np

from toolkit.result import SignalInfo, SimResult


def tracking_run(controller: str, duration: float = 2.0, dt: float = 1e-3,
                 wobble: float = 0.0) -> SimResult:
    """A synthetic run of a point tracking a circle: ``plant.pos`` (x, y) [m] follows
    ``reference.pos`` with a lag, driven by ``controller.force`` [N]; ``wobble`` [m] adds a
    40 rad/s ripple to the position. Its signals have the ``block.port`` names of a diagram's."""
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    ref = np.column_stack([np.cos(t), np.sin(t)])
    pos = np.column_stack([np.cos(t - 0.1), np.sin(t - 0.1)]) + wobble * np.sin(40 * t)[:, None]
    data = {"reference.pos": ref, "plant.pos": pos, "controller.force": 50.0 * (ref - pos)}
    info = {"reference.pos": SignalInfo("reference.pos", ("x", "y"), ("m", "m"), "set point"),
            "plant.pos": SignalInfo("plant.pos", ("x", "y"), ("m", "m"), "position"),
            "controller.force": SignalInfo("controller.force", ("x", "y"), ("N", "N"),
                                           "actuator force")}
    return SimResult(t, data, info, {"controller": controller, "sample_time": dt,
                                     "diagram": "tracking"})


def cart_pole_with_sets():
    """The cart–pole plant with two registered parameter sets (``heavy_pole``: m_pole = 0.5 kg,
    ``long_pole``: l = 1 m) and a plausibility check that warns when the pole outweighs the cart."""
    from toolkit.models.cart_pole.plant import build_model

    m = build_model()
    m.parameter_set("heavy_pole", {"m_pole": 0.5})
    m.parameter_set("long_pole", {"l": 1.0})
    m.validator(lambda v: [f"pole heavier than the cart (m_pole = {v['m_pole']:g} kg > m_cart = "
                           f"{v['m_cart']:g} kg)"] if v["m_pole"] > v["m_cart"] else [])
    return m.finalize()


def ramp_diagram(slope: float = 2.0, start: float = 0.0, sample_time: float = 1e-2):
    """``x' = slope · 1`` from ``x(0) = start``: a Constant through a Gain into an Integrator,
    so ``x(t) = start + slope · t`` exactly. Diagrams with other numbers share its structure."""
    from toolkit.blocks import Constant, Gain, Integrator
    from toolkit.diagram import Diagram

    d = Diagram("ramp", sample_time=sample_time)
    d.add(Constant("one", 1.0, unit="1"), Gain("slope", slope, unit="m/s"),
          Integrator("x", start, unit="m"))
    d.connect("one.y", "slope.u")
    d.connect("slope.y", "x.u")
    d.record("x", "x.y")
    return d
