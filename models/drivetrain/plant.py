"""The drivetrain plant, built from acausal library components (:mod:`toolkit.acausal`).

A DC motor drives a load inertia through an ideal gear and an elastic shaft::

    motor.v ─► ┌ DCMotor ───────────────────────────┐
               │ src ─ r ─ l ─ emf ═ rotor ═ flange │ ═ gear ═ shaft ═ load ═ load_torque
               │  └──── g (ground) ─┘               │   (N:1)  (c, d)  (J)       ▲
               └────────────────────────────────────┘                    load_torque.tau

:class:`DCMotor` is a component of its own (armature circuit: SignalVoltage, Resistor, Inductor,
EMF, Ground; rotor: Inertia) with the terminal voltage ``v`` as input and the rotor's ``flange``
as its connector; :func:`build_system` joins it to an IdealGear, a SpringDamper (the shaft), the
load Inertia and a Torque source. Compiled, the states are the armature current
``motor.l.i``, the rotor speed ``motor.rotor.w``, the shaft torsion ``shaft.phi_rel``, the load
angle ``load.phi`` and speed ``load.w``; the inputs ``motor.v`` [V] and ``load_torque.tau``
[N.m] (MSL sign: positive accelerates the load, so a braking load is negative); every other
variable is an output by its hierarchical name (``motor.emf.w``, ``shaft.tau``).

The ODE the pipeline derives, by hand (N = gear ratio, τ_s = c·φ_rel + d·(ω_l − ω_m/N) the
shaft torque, positive when it drives the load backwards)::

    L di/dt      = v − R i − k ω_m
    J_m dω_m/dt  = k i + τ_s / N
    dφ_rel/dt    = ω_l − ω_m / N
    dφ_l/dt      = ω_l
    J_l dω_l/dt  = −τ_s + τ_load

:func:`hand_derived_ode` writes it out; the tests check the compiled plant against their own copy.
"""

from __future__ import annotations

from functools import lru_cache

from toolkit.acausal import Component, Parameter, RealInput, System
from toolkit.acausal.library import electrical, rotational
from toolkit.model import FinalizedModel

#: The motor: a small permanent-magnet brushed DC motor for 24 V, of the 100 W class with a
#: 35–40 mm frame. Manufacturers' datasheets of such motors give a terminal resistance of
#: 0.3–2 Ω, a terminal inductance of 0.1–1 mH, a torque constant of 30–60 mN·m/A and a rotor
#: inertia of 10–100 g·cm². With these values: no-load speed 24 V / k = 480 rad/s (4,580 rpm),
#: stall current 24 A, stall torque 1.2 N·m, electrical time constant L/R = 0.5 ms.
#: name, value, unit, description
MOTOR = (
    ("R", 1.0, "Ohm", "armature (terminal) resistance"),
    ("L", 5e-4, "H", "armature (terminal) inductance"),
    ("k", 0.05, "N.m/A", "torque constant = back-EMF constant [V.s/rad]"),
    ("J", 3e-5, "kg.m2", "rotor inertia (30 g.cm2)"),
)
#: The driven side. A 10:1 planetary gearhead; a steel shaft 6 mm thick and 100 mm long
#: (G·π d⁴/32 / l = 80 GPa · 1.27e-10 m⁴ / 0.1 m ≈ 100 N·m/rad) with a little material and
#: coupling damping; a steel disc of 0.6 kg and 10 cm radius (½ m r² = 3e-3 kg·m², as much as
#: the rotor reflected through the gear: J·N² = 3e-3 kg·m²). The shaft's torsional mode is near
#: √(c (1/J_l + 1/(J N²))) ≈ 258 rad/s (41 Hz); the shaft's own damping ratio
#: d / (2 √(c J_eq)) with J_eq = 1.5e-3 kg·m² is 0.065.
#: component.parameter, value, unit, description
DRIVEN = (
    ("gear.ratio", 10.0, "1", "gear ratio: motor angle / gear output angle"),
    ("shaft.c", 100.0, "N.m/rad", "torsional stiffness of the shaft"),
    ("shaft.d", 0.05, "N.m.s/rad", "torsional damping of the shaft"),
    ("load.J", 3e-3, "kg.m2", "load inertia"),
)
#: The compiled plant's states in its order: name, unit, description.
STATES = (
    ("motor.l.i", "A", "armature current"),
    ("motor.rotor.w", "rad/s", "rotor (motor) speed"),
    ("shaft.phi_rel", "rad", "shaft torsion: load angle minus gear output angle"),
    ("load.phi", "rad", "load angle"),
    ("load.w", "rad/s", "load speed"),
)
#: Its inputs: name, unit, description.
INPUTS = (
    ("motor.v", "V", "terminal voltage of the motor"),
    ("load_torque.tau", "N.m", "torque on the load (positive accelerates it; braking < 0)"),
)

_MOTOR = {name: (value, unit, desc) for name, value, unit, desc in MOTOR}


class DCMotor(Component):
    """Permanent-magnet DC motor: armature circuit, EMF and rotor inertia.

    Parameters R [Ohm], L [H], k [N.m/A], J [kg.m2] (defaults: :data:`MOTOR`) are bound to its
    sub-components ``r.R``, ``l.L``, ``emf.k``, ``rotor.J``. Input ``v`` [V] is the terminal
    voltage (it drives ``src``, a SignalVoltage); ``flange`` is the rotor's free end.
    Sub-components: ``src``, ``r``, ``l``, ``emf``, ``g`` (Ground), ``rotor``.
    """

    R = Parameter(_MOTOR["R"][0], _MOTOR["R"][1], min=0.0, description=_MOTOR["R"][2])
    L = Parameter(_MOTOR["L"][0], _MOTOR["L"][1], min=0.0, description=_MOTOR["L"][2])
    k = Parameter(_MOTOR["k"][0], _MOTOR["k"][1], min=0.0, description=_MOTOR["k"][2])
    J = Parameter(_MOTOR["J"][0], _MOTOR["J"][1], min=0.0, description=_MOTOR["J"][2])
    v = RealInput("V", description="terminal voltage")
    flange = rotational.Flange(description="the rotor's shaft end")

    def __init__(self, name: str | None = None, **modifiers):
        super().__init__(name, **modifiers)
        self.src = electrical.SignalVoltage()
        self.r = electrical.Resistor(R=self.R)
        self.l = electrical.Inductor(L=self.L)
        self.emf = electrical.EMF(k=self.k)
        self.g = electrical.Ground()
        self.rotor = rotational.Inertia(J=self.J)
        self.connect(self.v, self.src.v)
        self.connect(self.src.p, self.r.p)
        self.connect(self.r.n, self.l.p)
        self.connect(self.l.n, self.emf.p)
        self.connect(self.emf.n, self.src.n, self.g.p)
        self.connect(self.emf.flange, self.rotor.flange_a)
        self.connect(self.rotor.flange_b, self.flange)


def build_system() -> System:
    """The drivetrain as an acausal :class:`System` (not yet compiled; a user may extend it)."""
    driven = {name: value for name, value, _, _ in DRIVEN}
    s = System("Drivetrain", "24 V DC motor driving a load through a 10:1 gear and an "
                             "elastic shaft")
    s.add(motor=DCMotor(),
          gear=rotational.IdealGear(ratio=driven["gear.ratio"]),
          shaft=rotational.SpringDamper(c=driven["shaft.c"], d=driven["shaft.d"]),
          load=rotational.Inertia(J=driven["load.J"]),
          load_torque=rotational.Torque())
    s.connect(s.motor.flange, s.gear.flange_a)
    s.connect(s.gear.flange_b, s.shaft.flange_a)
    s.connect(s.shaft.flange_b, s.load.flange_a)
    s.connect(s.load.flange_b, s.load_torque.flange)
    return s


@lru_cache(maxsize=1)
def drivetrain_plant() -> FinalizedModel:
    """The drivetrain compiled from acausal components: DC motor, gear, elastic shaft, load.

    A :class:`FinalizedModel` (immutable, built once per process) with the default
    parameters; other values through ``with_parameters``."""
    return build_system().finalize()


def hand_derived_ode(x, u, par):
    """ẋ of the drivetrain by hand (the module doc's equations), numbers or SX.

    ``x`` = (i, ω_m, φ_rel, φ_l, ω_l) as in :data:`STATES`, ``u`` = (v, τ_load) as in
    :data:`INPUTS`, ``par`` maps the compiled plant's parameter names (``motor.R``, ...) to
    values. Returns the five derivatives as a tuple.
    """
    i, w_m, phi_rel, _, w_l = x
    v, tau_load = u
    ratio = par["gear.ratio"]
    w_rel = w_l - w_m / ratio
    tau_s = par["shaft.c"] * (phi_rel - par["shaft.phi_rel0"]) + par["shaft.d"] * w_rel
    return ((v - par["motor.R"] * i - par["motor.k"] * w_m) / par["motor.L"],
            (par["motor.k"] * i + tau_s / ratio) / par["motor.J"],
            w_rel,
            w_l,
            (tau_load - tau_s) / par["load.J"])


__all__ = ["MOTOR", "DRIVEN", "STATES", "INPUTS", "DCMotor", "build_system", "drivetrain_plant",
           "hand_derived_ode"]
