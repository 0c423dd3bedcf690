"""The drivetrain's report (``toolkit report drivetrain [--out DIR]``).

One markdown file, ``drivetrain.md``, with its figures under ``figures/`` and the plant's FMU
under ``fmu/`` (a run's Rerun recording: ``toolkit simulate drivetrain:speed_loop EXPERIMENT
--rerun save``, laid out by :func:`rerun_layout`):

1. the plant as the acausal pipeline compiled it (components, selected states, structure) and
   its measured agreement with the hand-derived ODE on random points;
2. the linearization of the plant (:func:`toolkit.linearization.linearize`): A, poles;
3. the PI design of :mod:`toolkit.models.drivetrain.control` and the sampled loop's poles;
4. every experiment of the package simulated with :func:`toolkit.simulation.simulate`: metrics
   and figures of the load speed, the armature current and the shaft torsion;
5. the FMU check: the plant exported as an FMI 3 FMU, fmpy's validator, and fmpy's
   Co-Simulation run against ``simulate_model`` (the tests also run its Model Exchange).

Every number in the text comes from these runs; nothing random is unseeded and no time or path
of the machine is written, so two runs give the same markdown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from toolkit.experiment import Experiment
from toolkit.linearization import LinearSystem, linearize
from toolkit.open_loop import simulate_model
from toolkit.report import Check, Document, ReportFolder, status_of
from toolkit.result import SimResult
from toolkit.simulation import simulate

from .control import (BAND, CROSSOVER, RECORDED, SAMPLE_TIME, SPEED_REFERENCE, STEP_TIME,
                      SUBSTEPS, VOLTAGE_LIMIT, pi_gains, speed_loop, speed_metrics)
from .plant import DRIVEN, MOTOR, drivetrain_plant, hand_derived_ode

if TYPE_CHECKING:
    from toolkit.packages import ModelPackage

#: The report's markdown file, inside the --out folder.
MARKDOWN = "drivetrain.md"
DIAGRAM = "speed_loop"
#: Random points of the check against the hand-derived ODE, and the seed that draws them.
CHECK_POINTS, CHECK_SEED = 1000, 20241
#: The plant-alone run replayed by the FMU: constant inputs [V, N.m], step [s], samples.
FMU_INPUTS = {"motor.v": 12.0, "load_torque.tau": -0.5}
FMU_STEP, FMU_SAMPLES = 1e-4, 2000
#: Signals compared between the FMU and simulate (states and two outputs).
FMU_SIGNALS = ("motor.l.i", "motor.rotor.w", "shaft.phi_rel", "load.phi", "load.w",
               "shaft.tau", "motor.emf.w")
#: Signals of a speed-loop run.
SPEED, CURRENT, TORSION = RECORDED["speed"], RECORDED["current"], RECORDED["torsion"]


def number(value: float) -> str:
    """A measured value with four significant digits (``inf`` as ∞, NaN as n/a)."""
    if math.isnan(value):
        return "n/a"
    if math.isinf(value):
        return "∞" if value > 0 else "−∞"
    return f"{value + 0.0:.4g}"


def poles_text(poles) -> str:
    """Poles as ``a``, or as ``a ± bj`` once per complex pair, sorted by real part [1/s]."""
    out = []
    for z in sorted(np.asarray(poles, dtype=complex), key=lambda z: (z.real, z.imag)):
        if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
            out.append(number(z.real))
        elif z.imag > 0:
            out.append(f"{number(z.real)} ± {number(z.imag)}j")
    return ", ".join(out)


# --------------------------------------------------------------------------------- the plant
def hand_ode_difference(points: int = CHECK_POINTS, seed: int = CHECK_SEED) -> float:
    """max over random points of |ẋ_compiled − ẋ_hand| / max(1, |ẋ_hand|) [-].

    States, inputs and every parameter drawn over wide ranges (parameters 0.2–5 × nominal,
    the unstretched shaft angle ±0.1 rad)."""
    plant = drivetrain_plant()
    names = list(plant.parameters)
    x, u, p = ca.SX.sym("x", 5), ca.SX.sym("u", 2), ca.SX.sym("p", len(names))
    hand = ca.Function("hand", [x, u, p], [ca.vertcat(*hand_derived_ode(
        ca.vertsplit(x), ca.vertsplit(u), dict(zip(names, ca.vertsplit(p)))))])
    rng = np.random.default_rng(seed)
    xv = rng.uniform(-1, 1, (points, 5)) * [20.0, 500.0, 0.2, 10.0, 50.0]
    uv = rng.uniform(-1, 1, (points, 2)) * [24.0, 2.0]
    pv = plant.p * rng.uniform(0.2, 5.0, (points, len(names)))
    pv[:, names.index("shaft.phi_rel0")] = rng.uniform(-0.1, 0.1, points)
    compiled = np.array(plant.ode.map(points)(0, xv.T, uv.T, pv.T), dtype=float)
    by_hand = np.array(hand.map(points)(xv.T, uv.T, pv.T), dtype=float)
    return float(np.max(np.abs(compiled - by_hand) / np.maximum(1.0, np.abs(by_hand))))


def plant_linearization() -> LinearSystem:
    """The plant linearized at rest (states and inputs 0); it is linear, so this is exact."""
    plant = drivetrain_plant()
    return linearize(plant, np.zeros(plant.nx), np.zeros(plant.nu))


# ------------------------------------------------------------------------------- experiments
def run_experiment(package, name: str) -> tuple[Experiment, SimResult]:
    """Check experiment ``name`` and simulate the speed loop it sets up."""
    exp = package.check_experiment(name)
    return exp, simulate(package.diagram(DIAGRAM, exp).flatten(), duration=exp.duration,
                         progress=False)


# ---------------------------------------------------------------------------------------- FMU
@dataclass(frozen=True)
class FmuCheck:
    """The plant's FMU: file, validator problems, max |fmpy − simulate| per signal."""

    path: Path
    problems: tuple[str, ...]
    max_difference: dict[str, float]    # fmpy's Co-Simulation (RK4) against simulate_model


def fmu_check(out_dir: Path) -> FmuCheck:
    """Export the plant as an FMI 3 FMU (RK4 step :data:`FMU_STEP` for Co-Simulation), validate
    it, and run its Co-Simulation in fmpy from rest with the inputs held at
    :data:`FMU_INPUTS` (their start values) against ``simulate_model`` at the same step."""
    from toolkit.fmi.cosim import simulate_with_fmpy
    from toolkit.fmi.export import build_fmu, validate_fmu

    plant = drivetrain_plant()
    duration = FMU_SAMPLES * FMU_STEP
    fmu = build_fmu(plant, 3, out_dir, fixed_step=FMU_STEP, stop_time=duration).path
    problems = tuple(str(p) for p in validate_fmu(fmu))
    ours = simulate_model(plant, duration=duration, sample_time=FMU_STEP, inputs=FMU_INPUTS)
    res = simulate_with_fmpy(fmu, step_size=FMU_STEP, n_steps=FMU_SAMPLES,
                             outputs=list(FMU_SIGNALS), start_values=FMU_INPUTS)
    return FmuCheck(Path(fmu), problems,
                    {s: float(np.max(np.abs(res[s][:FMU_SAMPLES, 0] - ours[s][:, 0])))
                     for s in FMU_SIGNALS})


# ------------------------------------------------------------------------------------ layout
def rerun_layout():
    """A Rerun layout of a speed-loop run: speeds, current and voltage, shaft (one tab)."""
    from toolkit.viz.rerun import Panel, RerunLayout, Series

    group = "Drivetrain"
    return RerunLayout(panels=(
        Panel("speed", "load speed [rad/s]", (Series("load.w", SPEED),
                                              Series("reference", "reference.y",
                                                     reference=True)), group),
        Panel("current", "armature current [A]", (Series("i", CURRENT),), group),
        Panel("voltage", "terminal voltage [V]", (Series("v", RECORDED["voltage"]),), group),
        Panel("torsion", "shaft torsion [rad]", (Series("phi_rel", TORSION),), group),
        Panel("load_torque", "load torque [N.m]", (Series("tau", RECORDED["load_torque"]),),
              group)))


# ------------------------------------------------------------------------------------ report
def write_report(package: ModelPackage, out_dir: Path | str) -> list[Path]:
    """Write the report of the drivetrain ``package`` (its experiments and diagram) into the
    folder ``out_dir`` (replaced as a whole, only when complete, see
    :class:`toolkit.report.ReportFolder`); returns the markdown path and the files it links
    (figures, FMU)."""
    with ReportFolder(Path(out_dir)) as folder:
        written = _write(folder.path, package)
    return [Path(out_dir) / p.relative_to(folder.path) for p in written]


def _plant_section(doc: Document) -> None:
    plant = drivetrain_plant()
    doc.heading("The plant from acausal components")
    doc.paragraph("`toolkit.models.drivetrain.plant.DCMotor` is a component of its own "
                  "(SignalVoltage `src`, Resistor `r`, Inductor `l`, EMF `emf`, Ground `g`, "
                  "Inertia `rotor`; input `v`, connector `flange`); the system joins it to an "
                  "IdealGear `gear`, a SpringDamper `shaft`, an Inertia `load` and a Torque "
                  "source `load_torque`. Parameters (the motor: a small 24 V brushed DC motor; "
                  "sources of the values in the module):")
    doc.table(["parameter", "value", "unit", "description"],
              [(f"`motor.{n}`", number(v), u, d) for n, v, u, d in MOTOR]
              + [(f"`{n}`", number(v), u, d) for n, v, u, d in DRIVEN],
              align=["l", "r", "l", "l"])
    doc.paragraph(f"The pipeline's result: {plant.structure.summary()}. States it selected: "
                  + ", ".join(f"`{v.name}` [{v.unit}]" for v in plant.states)
                  + "; inputs " + ", ".join(f"`{v.name}` [{v.unit}]" for v in plant.inputs)
                  + f"; {plant.ny} outputs, every other variable by its hierarchical name.")
    doc.paragraph("The ODE derived by hand (N gear ratio, τ_s = c (φ_rel − φ_rel0) + d (ω_l − "
                  "ω_m/N) the shaft torque):")
    doc.raw("```\nL di/dt      = v − R i − k ω_m\nJ_m dω_m/dt  = k i + τ_s / N\n"
            "dφ_rel/dt    = ω_l − ω_m / N\ndφ_l/dt      = ω_l\nJ_l dω_l/dt  = −τ_s + τ_load\n```")
    worst = hand_ode_difference()
    doc.paragraph(f"Check of the compiled `ode` against it on {CHECK_POINTS} random points "
                  f"(seed {CHECK_SEED}; states, inputs and all parameters drawn): max |ẋ − "
                  f"ẋ_hand| / max(1, |ẋ_hand|) = {number(worst)} "
                  f"({'within' if worst <= 1e-10 else 'OUTSIDE'} 1e-10).")
    lin = plant_linearization()
    doc.paragraph("`toolkit.linearization.linearize` at rest (the plant is linear): dx/dt = A x + "
                  "B u.")
    doc.table(["", *lin.states], [[r, *(number(v) for v in row)]
                                  for r, row in zip(lin.states, lin.A)],
              align=["l"] + ["r"] * len(lin.states))
    doc.paragraph(f"Poles [1/s]: {poles_text(lin.poles())} — the armature circuit, the rigid "
                  "body's mechanical mode, the shaft's torsional mode and the free load angle.")


def _design_section(doc: Document) -> None:
    kp, ki = pi_gains()
    doc.heading("PI speed loop")
    doc.paragraph(f"The diagram `{DIAGRAM}` (library blocks: Step, Sum, Gain, Integrator, "
                  f"Saturation around a PlantBlock of the acausal plant) samples at "
                  f"{number(1 / SAMPLE_TIME)} Hz and integrates the plant by RK4 in {SUBSTEPS} "
                  f"steps per sample. The reference steps from 0 to {number(SPEED_REFERENCE)} "
                  f"rad/s at {number(STEP_TIME)} s; the voltage is limited to "
                  f"±{number(VOLTAGE_LIMIT)} V. Gains from the rigid-body approximation (the "
                  f"integral time cancels its mechanical time constant, crossover "
                  f"{number(CROSSOVER)} rad/s): kp = {number(kp)} V·s/rad, ki = {number(ki)} "
                  "V/rad.")
    sampled = linearize(speed_loop())
    z = sampled.poles()
    # the load angle integrates the load speed and feeds nothing back: its pole is z = 1
    free = np.abs(z - 1.0) <= 1e-12
    radius = float(np.max(np.abs(z[~free])))
    doc.paragraph(f"The loop linearized by `toolkit.linearize` as the sampled system it runs "
                  f"as (Ts = {sampled.sample_time:g} s): {int(free.sum())} pole at z = 1 (the "
                  "load angle, an integral of the speed that nothing feeds back); the spectral "
                  f"radius of the others is {number(radius)} "
                  f"({'< 1: stable' if radius < 1 else '≥ 1: NOT stable'}). As s-plane poles "
                  f"ln(z)/Ts [1/s]: {poles_text(np.log(z.astype(complex)) / sampled.sample_time)}.")


def _experiments_section(doc: Document, pkg, figures: Path) -> tuple[dict, list[Path]]:
    doc.heading("Experiments")
    doc.paragraph(f"Each experiment runs the diagram `{DIAGRAM}` through "
                  "`toolkit.simulation.simulate`; metrics of `speed_metrics` (`toolkit.metrics` "
                  f"on the error `error.y`): overshoot, {number(100 * BAND)} % settling time "
                  "and ISE of the speed step (up to the load step, if any), the largest speed "
                  f"drop after a load step and the time until the speed is back within "
                  f"{number(100 * BAND)} % of the reference.")
    results, checks, rows = {}, [], []
    for name in pkg.experiment_files():
        exp, res = run_experiment(pkg, name)
        results[name] = res
        m = speed_metrics(res)
        final = abs(m["final_speed"] - SPEED_REFERENCE)
        checks.append(Check(name, "the load reaches the reference speed",
                            status_of(final <= BAND * SPEED_REFERENCE),
                            f"|final speed − {number(SPEED_REFERENCE)}| = {number(final)} rad/s"))
        rows.append([name, number(m["overshoot"]), number(m["settling_time"]),
                     number(m["ise"]), number(m.get("load_drop", math.nan)),
                     number(m.get("recovery_time", math.nan)), number(m["peak_current"]),
                     number(m["peak_torsion"]), number(m["final_speed"])])
        doc.paragraph(f"**{name}** ({exp.duration:g} s at {exp.sample_time:g} s): "
                      f"{exp.description}.")
    doc.checks(checks)
    doc.table(["experiment", "overshoot [%]", "settling [s]", "ISE [rad²/s]",
               "load drop [rad/s]", "recovery [s]", "peak |i| [A]", "peak |φ_rel| [rad]",
               "final speed [rad/s]"], rows, align=["l"] + ["r"] * 8)
    from toolkit.viz import plots

    written = []
    for signal, what, stem in ((SPEED, "load speed ω_l", "speed"),
                               (CURRENT, "armature current i", "current"),
                               (TORSION, "shaft torsion φ_rel", "torsion")):
        component = results[next(iter(results))].info[signal].components[0]
        saved = plots.compare_time_series(
            results, signal, component, path=figures / stem, title=f"drivetrain: {what}",
            reference="reference.y" if signal == SPEED else None)
        doc.figure(saved.png, f"{what} of every experiment")
        written.append(saved.png)
    return results, written


def _write(out: Path, pkg: ModelPackage) -> list[Path]:
    doc = Document(out / MARKDOWN, "Drivetrain: acausal plant, PI speed loop, experiments, FMU")
    doc.paragraph(f"Generated by `toolkit report drivetrain` from the model package "
                  f"`drivetrain`: {pkg.description}. Every number below is measured by the run "
                  "that wrote this file.")
    _plant_section(doc)
    _design_section(doc)
    results, written = _experiments_section(doc, pkg, out / "figures")

    doc.heading("FMU")
    check = fmu_check(out / "fmu")
    units = {v.name: v.unit for v in drivetrain_plant().inputs}
    inputs = ", ".join(f"{k} = {number(v)} {units[k]}" for k, v in FMU_INPUTS.items())
    doc.paragraph(f"The plant exported as an FMI 3 FMU ({doc.link(check.path, check.path.name)}"
                  "; Model Exchange and Co-Simulation). fmpy's `validate_fmu`: "
                  + ("no problems" if not check.problems else
                     f"{len(check.problems)} problems: " + "; ".join(check.problems))
                  + f". Its Co-Simulation (RK4 at {FMU_STEP:g} s) run by fmpy from rest with "
                  f"{inputs} for {number(FMU_SAMPLES * FMU_STEP)} s, against `simulate_model` "
                  "at the same step, max |difference| per signal:")
    doc.table(["signal", "max |fmpy − simulate|"],
              [(f"`{s}`", number(check.max_difference[s])) for s in FMU_SIGNALS],
              align=["l", "r"])
    written.append(check.path)
    return [doc.write(), *written]


__all__ = ["MARKDOWN", "number", "poles_text", "hand_ode_difference", "plant_linearization",
           "run_experiment", "FmuCheck", "fmu_check", "rerun_layout", "write_report"]
