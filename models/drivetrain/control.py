"""Speed control of the drivetrain: a sampled PI loop of library blocks around the acausal plant.

The diagram ``speed_loop`` (controller sampled at 1 kHz, the plant integrated by RK4 in
:data:`SUBSTEPS` steps per sample)::

    reference ─► error (+−) ─┬─► kp ─────────────┐
                  ▲          └─► ki ─► integral ─┴► pi (++) ─► voltage_limit ─► plant.voltage
                  │                                                  load ─► plant.load_torque
                  └──────────── plant.speed (load.w) ◄───────────────┘

``reference`` steps from 0 to :data:`SPEED_REFERENCE` at :data:`STEP_TIME`; ``load`` is the
experiment's load torque (``load_torque.tau``: a constant or a table). The gains come from the
rigid-body approximation of the plant: with the total inertia at the motor
J_t = J + J_l/N², the voltage-to-load-speed transfer is K/(τ s + 1) with K = 1/(k N) and
τ = R J_t/k² (L neglected); the integral time cancels τ and kp sets the crossover
ω_c = kp K/τ to :data:`CROSSOVER`, well below the shaft's torsional mode.
"""

from __future__ import annotations

import numpy as np

from toolkit import metrics
from toolkit.blocks import Gain, Integrator, PlantBlock, PortSpec, Saturation, Step, Sum
from toolkit.diagram import Diagram
from toolkit.errors import ExperimentError
from toolkit.experiment import Experiment
from toolkit.open_loop import input_source
from toolkit.result import SimResult

from .plant import drivetrain_plant

#: The load speed the reference steps to [rad/s] (motor: 200 rad/s, 1,910 rpm) and when [s].
SPEED_REFERENCE = 20.0
STEP_TIME = 0.1
#: The supply limits the terminal voltage to ±24 V.
VOLTAGE_LIMIT = 24.0
#: Crossover of the design [rad/s] (the shaft's torsional mode is near 258 rad/s).
CROSSOVER = 40.0
SAMPLE_TIME = 1e-3
#: RK4 steps of the plant per controller sample: 0.1 ms, a fifth of the electrical time
#: constant L/R.
SUBSTEPS = 10
#: The 2 % band of the settling time and of the recovery after a load step, of the reference.
BAND = 0.02
#: The loop's recorded signals (the outputs of its FMU): name -> block output.
RECORDED = {"speed": "plant.speed", "current": "plant.current", "torsion": "plant.torsion",
            "voltage": "voltage_limit.y", "load_torque": "load.y"}


def pi_gains(model=None) -> tuple[float, float]:
    """(kp [V.s/rad], ki [V/rad]) of the design in the module doc for ``model`` (default: the
    nominal plant)."""
    par = (model or drivetrain_plant()).parameter_values()
    ratio, k = par["gear.ratio"], par["motor.k"]
    inertia = par["motor.J"] + par["load.J"] / ratio**2
    tau = par["motor.R"] * inertia / k**2
    gain = 1.0 / (k * ratio)
    kp = CROSSOVER * tau / gain
    return kp, kp / tau


def speed_loop(experiment: Experiment | None = None) -> Diagram:
    """PI control of the load speed (sampled at 1 kHz) around the acausal drivetrain plant.

    Set up by an experiment (checked against the plant): its parameters, start values and
    load torque ``load_torque.tau``. The gains are designed on the nominal
    plant, so a heavier load tests the controller, not a redesign. ``motor.v`` is the
    controller's: an experiment that drives it is refused."""
    nominal = drivetrain_plant()
    plant, start, load, dt = nominal, {}, 0.0, SAMPLE_TIME
    if experiment is not None:
        experiment.check(nominal)
        if "motor.v" in experiment.inputs:
            raise ExperimentError(f"{experiment.where('motor.v', 'inputs')}: experiment "
                                  f"{experiment.name!r}: input 'motor.v' is driven by the speed "
                                  "controller; give a load as load_torque.tau")
        if experiment.parameters:
            plant = nominal.with_parameters(dict(experiment.parameters))
        start, load = dict(experiment.start), experiment.inputs.get("load_torque.tau", 0.0)
        dt = experiment.sample_time
    kp, ki = pi_gains(nominal)
    d = Diagram("Drivetrain_speed_loop", dt, substeps=SUBSTEPS,
                description="drivetrain load speed under sampled PI control")
    d.add(PlantBlock("plant", plant,
                     inputs={"voltage": ["motor.v"], "load_torque": ["load_torque.tau"]},
                     outputs={"speed": PortSpec(["load.w"], description="load speed"),
                              "motor_speed": ["motor.rotor.w"],
                              "current": PortSpec(["motor.l.i"], description="armature current"),
                              "torsion": PortSpec(["shaft.phi_rel"], description="shaft torsion"),
                              "shaft_torque": ["shaft.tau"]}, x0=start),
          Step("reference", STEP_TIME, 0.0, SPEED_REFERENCE, unit="rad/s", labels=["load.w"],
               description="load speed reference"),
          Sum("error", "+-", unit="rad/s", description="reference − load speed"),
          Gain("kp", kp, unit="V", description="proportional part"),
          Gain("ki", ki, unit="V/s", description="integral gain"),
          Integrator("integral", unit="V", description="integral part"),
          Sum("pi", "++", unit="V", description="PI output"),
          Saturation("voltage_limit", -VOLTAGE_LIMIT, VOLTAGE_LIMIT, unit="V",
                     description="terminal voltage"),
          input_source("load", load, unit="N.m", what="load_torque.tau"))
    d.connect("reference.y", "error.u1")
    d.connect("plant.speed", "error.u2")
    d.connect("error.y", "kp.u", "ki.u")
    d.connect("ki.y", "integral.u")
    d.connect("kp.y", "pi.u1")
    d.connect("integral.y", "pi.u2")
    d.connect("pi.y", "voltage_limit.u")
    d.connect("voltage_limit.y", "plant.voltage")
    d.connect("load.y", "plant.load_torque")
    for name, source in RECORDED.items():   # a run's named signals and the FMU's outputs
        d.record(name, source)
    return d


def _after(result, start: float, end: float = np.inf):
    """The part of ``result`` with start ≤ t < end [s] (same signals and metadata)."""
    eps = 1e-9 * max(1.0, abs(start))
    keep = (result.time >= start - eps) & (result.time < end - eps)
    return SimResult(result.time[keep], {n: a[keep] for n, a in result.data.items()},
                     dict(result.info), dict(result.metadata))


def _scalar(by_component: dict[str, float]) -> float:
    """The value of a scalar signal's metric (its one component)."""
    (value,) = by_component.values()
    return value


def load_step_time(result) -> float | None:
    """When the load torque of a run first changes [s], or None for a constant load."""
    torque = result["load.y"][:, 0]
    changed = np.flatnonzero(torque != torque[0])
    return float(result.time[changed[0]]) if changed.size else None


def speed_metrics(result) -> dict[str, float]:
    """Metrics of a speed-loop run (:mod:`toolkit.metrics` on the error ``error.y``).

    Of the speed step (from :data:`STEP_TIME` to the load step, if any): overshoot [%], 2 %
    settling time after the step [s], ISE [rad²/s]. Of a load step: the largest speed drop
    [rad/s] and the time until the speed is back within 2 % of the reference [s]. Of the whole
    run: peak |current| [A], peak |torsion| [rad], final speed [rad/s].
    """
    load_time = load_step_time(result)
    step = _after(result, STEP_TIME, np.inf if load_time is None else load_time)
    values = {"overshoot": _scalar(metrics.overshoot(step, "error.y")),
              "settling_time": _scalar(metrics.settling_time(step, "error.y", band=BAND)),
              "ise": _scalar(metrics.ise(step, "error.y"))}
    if load_time is not None:
        after = _after(result, load_time)
        error = after["error.y"][:, 0]
        outside = np.flatnonzero(np.abs(error) > BAND * SPEED_REFERENCE)
        values["load_drop"] = float(np.max(np.abs(error)))
        values["recovery_time"] = (float(after.time[outside[-1]] + after.dt - load_time)
                                   if outside.size else 0.0)
    values.update(peak_current=float(np.max(np.abs(result["plant.current"]))),
                  peak_torsion=float(np.max(np.abs(result["plant.torsion"]))),
                  final_speed=float(result["plant.speed"][-1, 0]))
    return values


__all__ = ["SPEED_REFERENCE", "STEP_TIME", "VOLTAGE_LIMIT", "CROSSOVER", "SAMPLE_TIME",
           "SUBSTEPS", "BAND", "RECORDED", "pi_gains", "speed_loop", "load_step_time",
           "speed_metrics"]
