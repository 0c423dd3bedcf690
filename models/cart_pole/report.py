"""The cart–pole's report (``toolkit report cart_pole [--out DIR]``).

One markdown file, ``cart_pole.md``, with its figures under ``figures/``, the closed-loop FMU
under ``fmu/`` and one Rerun recording per experiment under ``rerun/``:

1. the equations of motion derived from the stated Lagrangian, and their measured agreement with
   the textbook closed form on random points;
2. the linearization at the upright equilibrium (:func:`toolkit.linearization.linearize`): A, B,
   open-loop poles;
3. the LQR design of :mod:`toolkit.models.cart_pole.control` (gain, closed-loop poles);
4. every experiment of the package simulated with :func:`toolkit.simulation.simulate`: the pole
   band check with the measured peak and the generic metrics of :mod:`toolkit.metrics`;
5. the FMU check: the closed loop exported as an FMI 3 FMU, fmpy's validator, and fmpy's
   Co-Simulation run against ``simulate``.

Every number in the text comes from these runs; nothing random is unseeded and no time or path
of the machine is written, so two runs give byte-identical markdown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from toolkit import LinearSystem, SimResult, linearize, metrics, simulate
from toolkit.experiment import Experiment, InputTable
from toolkit.report import Check, Document, ReportFolder, status_of

from .control import (DESIGN_LIMITS, FORCE_LIMIT, POLE_BAND, RECORDED, balance_diagram,
                      balance_metrics, lqr_gain)
from .plant import PARAMETERS, STATES, cart_pole_plant, equations_of_motion, textbook_accelerations

if TYPE_CHECKING:
    from toolkit.packages import ModelPackage

#: The report's markdown file, inside the --out folder.
MARKDOWN = "cart_pole.md"
#: The diagram every experiment runs.
DIAGRAM = "balance"
#: Random points of the check against the textbook closed form, and the seed that draws them.
CHECK_POINTS, CHECK_SEED = 1000, 20240
#: The experiment whose closed loop is exported and replayed in fmpy.
FMU_EXPERIMENT = "force_disturbance"
#: Signals of a balance run: the plant state, the actuator force.
STATE, FORCE = RECORDED["state"], RECORDED["force"]


def number(value: float) -> str:
    """How the report writes a measured value: four significant digits (``inf`` as ∞)."""
    if math.isinf(value):
        return "∞" if value > 0 else "−∞"
    if math.isnan(value):
        return "n/a"
    return f"{value + 0.0:.4g}"


def _matrix(mat: np.ndarray, rows, cols) -> tuple[list[str], list[list[str]]]:
    return ["", *cols], [[r, *(number(v) for v in row)] for r, row in zip(rows, mat)]


def _pole_list(poles) -> str:
    out = []
    for z in sorted(np.asarray(poles, dtype=complex), key=lambda z: (z.real, z.imag)):
        if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
            out.append(number(z.real))
        else:
            out.append(f"{number(z.real)} {'+' if z.imag >= 0 else '−'} {number(abs(z.imag))}j")
    return ", ".join(out)


# --------------------------------------------------------------------------------- equations
def derived_equations() -> dict[str, str]:
    """M(q), the bias b(q, q̇) and Q as CasADi prints them, on symbols named as in the plant."""
    q = ca.vertcat(ca.SX.sym("x"), ca.SX.sym("theta"))
    qdot = ca.vertcat(ca.SX.sym("v"), ca.SX.sym("omega"))
    par = {name: ca.SX.sym(name) for name, *_ in PARAMETERS}
    eom = equations_of_motion(q, qdot, ca.SX.sym("F_total"), par)
    entries = {}
    for label, expr in (("M", eom.M), ("b", eom.bias), ("Q", eom.forces)):
        for i in range(expr.shape[0]):
            for j in range(expr.shape[1]):
                key = f"{label}[{i + 1},{j + 1}]" if label == "M" else f"{label}[{i + 1}]"
                entries[key] = str(ca.simplify(expr[i, j]))
    return entries


def textbook_difference(points: int = CHECK_POINTS, seed: int = CHECK_SEED) -> float:
    """max over random points of |ẋ_derived − ẋ_textbook| / max(1, |ẋ_textbook|) [-].

    Points: x ∈ [−2, 2] m, θ ∈ [−π, π] rad, ẋ, θ̇ ∈ [−5, 5], forces ∈ [−20, 20] N, masses,
    length and friction over wide ranges, g = 9.81 m/s².
    """
    plant = cart_pole_plant()
    names = [name for name, *_ in PARAMETERS]
    x, u, p = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("p", len(names))
    par = dict(zip(names, ca.vertsplit(p)))
    xdd, thdd = textbook_accelerations(x[1], x[2], x[3], u[0] + u[1], par)
    textbook = ca.Function("textbook", [x, u, p], [ca.vertcat(x[2], x[3], xdd, thdd)])
    rng = np.random.default_rng(seed)
    xv = np.column_stack([rng.uniform(-2, 2, points), rng.uniform(-np.pi, np.pi, points),
                          rng.uniform(-5, 5, (points, 2))])
    uv = rng.uniform(-20, 20, (points, 2))
    pv = np.column_stack([rng.uniform(0.2, 5, points), rng.uniform(0.05, 2, points),
                          rng.uniform(0.1, 2, points), np.full(points, 9.81),
                          rng.uniform(0, 1, points)])
    derived = np.array(plant.ode.map(points)(0, xv.T, uv.T, pv.T), dtype=float)
    closed = np.array(textbook.map(points)(xv.T, uv.T, pv.T), dtype=float)
    worst = float(np.max(np.abs(derived - closed) / np.maximum(1.0, np.abs(closed))))
    return worst


# ------------------------------------------------------------------------------------ design
@dataclass(frozen=True)
class Design:
    """The linearization at the upright equilibrium and the LQR gain designed on it."""

    lin: LinearSystem
    gain: np.ndarray           # 1×4 [N/m, N/rad, N.s/m, N.s/rad]

    @property
    def force_column(self) -> np.ndarray:
        """B's column of the actuator force F (n×1)."""
        return self.lin.B[:, [self.lin.inputs.index("F")]]

    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of A − B_F K [1/s], sorted by real, then imaginary part."""
        ev = np.linalg.eigvals(self.lin.A - self.force_column @ self.gain)
        return np.asarray(sorted(ev, key=lambda z: (z.real, z.imag)), dtype=complex)


def design() -> Design:
    """Linearize the nominal plant at the upright rest (all states and inputs 0) and call the
    package's LQR design."""
    plant = cart_pole_plant()
    lin = linearize(plant, np.zeros(plant.nx), np.zeros(plant.nu))
    return Design(lin, np.atleast_2d(np.asarray(lqr_gain(plant), dtype=float)))


def sampled_closed_loop() -> LinearSystem:
    """The balance diagram as built from library blocks (nominal plant, no experiment),
    linearized at the upright rest as the sampled system it runs as (Ts = its sample time)."""
    return linearize(balance_diagram())


# ------------------------------------------------------------------------------- experiments
def response_start(experiment: Experiment) -> float:
    """Time [s] the response metrics start from: the last change of the disturbance (the end
    of a push), 0 for a run that starts away from the upright."""
    push = experiment.inputs.get("F_dist")
    return float(push.time[-1]) if isinstance(push, InputTable) else 0.0


def window(result: SimResult, start: float) -> SimResult:
    """The part of ``result`` from ``start`` [s] on (same signals and metadata)."""
    keep = result.time >= start - 1e-9 * max(1.0, abs(start))
    return SimResult(result.time[keep], {n: a[keep] for n, a in result.data.items()},
                     dict(result.info), dict(result.metadata))


def run_metrics(result: SimResult, start: float) -> dict[str, float]:
    """Peaks (:func:`balance_metrics`), the effort ∫F² dt [N²·s] of the run, and from
    ``start`` on the IAE of θ and x [rad·s, m·s], the 2 % settling time [s] and the overshoot
    [%] of θ (:mod:`toolkit.metrics`)."""
    part = window(result, start)
    values = dict(balance_metrics(result))
    iae = metrics.iae(part, STATE, None)
    # θ only: x starts at its target, so its error has no step to settle from
    settling = metrics.settling_time(part, STATE, None)
    overshoot = metrics.overshoot(part, STATE, None)
    values.update(iae_theta=iae["theta"], iae_x=iae["x"], settling_theta=settling["theta"],
                  overshoot_theta=overshoot["theta"],
                  effort=metrics.control_effort(result, FORCE))
    return values


def run_experiment(package, name: str) -> tuple[Experiment, SimResult]:
    """Check experiment ``name`` and simulate the balance loop it sets up."""
    exp = package.check_experiment(name)
    flat = package.diagram(DIAGRAM, exp).flatten()
    return exp, simulate(flat, duration=exp.duration, progress=False)


# ---------------------------------------------------------------------------------------- FMU
@dataclass(frozen=True)
class FmuCheck:
    """The closed-loop FMU of one experiment: file, validator problems, fmpy CS difference."""

    path: Path
    problems: tuple[str, ...]
    #: max over the run of |fmpy − simulate| of each FMU output [m, rad, m/s, rad/s, N]
    max_difference: dict[str, float]


#: The FMU's outputs: the balance diagram's recorded signals (name -> block output).
FMU_OUTPUTS = RECORDED


def fmu_check(package, out_dir: Path, name: str = FMU_EXPERIMENT) -> FmuCheck:
    """Export the balance loop of experiment ``name`` (its recorded state and force are the
    FMU's outputs) as an FMI 3 FMU into ``out_dir``, validate it with fmpy and replay it in
    fmpy's Co-Simulation against ``simulate`` of the same diagram."""
    from toolkit.fmi.cosim import simulate_with_fmpy
    from toolkit.fmi.export import build_fmu, validate_fmu

    exp = package.check_experiment(name)
    diagram = package.diagram(DIAGRAM, exp)
    ours = simulate(diagram.flatten(), duration=exp.duration, progress=False)
    fmu = build_fmu(diagram, 3, out_dir, fixed_step=exp.sample_time,
                    stop_time=exp.duration).path
    problems = tuple(str(p) for p in validate_fmu(fmu))
    columns = {signal: [f"{signal}.{c}" if c else signal for c in ours.info[source].components]
               for signal, source in FMU_OUTPUTS.items()}
    res = simulate_with_fmpy(fmu, step_size=exp.sample_time, duration=exp.duration,
                             outputs=[c for cols in columns.values() for c in cols])
    n = len(ours)
    difference = {}
    for signal, cols in columns.items():
        got = np.column_stack([np.ravel(res[c])[:n] for c in cols])
        difference[signal] = float(np.max(np.abs(got - ours[FMU_OUTPUTS[signal]])))
    return FmuCheck(Path(fmu), problems, difference)


# ------------------------------------------------------------------------------------ layout
def rerun_layout():
    """A Rerun layout of a balance run: pole angle, cart position, force (one tab)."""
    from toolkit.viz.rerun import Panel, RerunLayout, Series

    group = "Cart–pole"
    return RerunLayout(panels=(
        Panel("pole/theta", "pole angle θ [rad]", (Series("θ", STATE, "theta"),), group),
        Panel("cart/x", "cart position x [m]", (Series("x", STATE, "x"),), group),
        Panel("force", "actuator force F [N]", (Series("F", FORCE),), group),
        Panel("disturbance", "disturbance F_dist [N]", (Series("F_dist", "push.y"),), group)))


# ------------------------------------------------------------------------------------ report
def write_report(package: ModelPackage, out_dir: Path | str, *,
                 rerun: bool = True) -> list[Path]:
    """Write the report of the cart–pole ``package`` (its experiments and balance diagram) into
    the folder ``out_dir`` (replaced as a whole, only when complete, see
    :class:`toolkit.report.ReportFolder`); returns the markdown path and the files it links
    (figures, FMU, recordings)."""
    destination = Path(out_dir)
    with ReportFolder(destination) as folder:
        written = _write(folder.path, package, rerun)
    return [destination / p.relative_to(folder.path) for p in written]


def _write(out: Path, pkg: ModelPackage, rerun: bool) -> list[Path]:
    from toolkit.viz import plots

    figures = out / "figures"
    doc = Document(out / MARKDOWN, "Cart–pole: derivation, LQR balance, experiments, FMU")
    doc.paragraph(f"Generated by `toolkit report cart_pole` from the model package "
                  f"`cart_pole`: {pkg.description}. Every number below is measured by the run "
                  "that wrote this file.")

    doc.heading("Equations of motion")
    doc.paragraph("Coordinates q = (x, θ): cart position [m] and pole angle from the upright "
                  "[rad]. The package states the Lagrangian and the generalised forces")
    doc.raw("```\nL = ½ (m_cart + m_pole) ẋ² + m_pole l ẋ θ̇ cos θ + ½ m_pole l² θ̇² "
            "− m_pole g l cos θ\nQ = (F + F_dist − b_cart ẋ, 0)\n```")
    doc.paragraph("`toolkit.mechanics.lagrange_equations` derives M(q) q̈ + b(q, q̇) = Q "
                  "(F_total = F + F_dist):")
    doc.table(["term", "derived expression (CasADi)"],
              [(k, f"`{v}`") for k, v in derived_equations().items()])
    worst = textbook_difference()
    doc.paragraph(f"Check against the textbook closed form (`textbook_accelerations`) on "
                  f"{CHECK_POINTS} random points (seed {CHECK_SEED}): max |ẋ_derived − "
                  f"ẋ_textbook| / max(1, |ẋ_textbook|) = {number(worst)} "
                  f"({'within' if worst <= 1e-12 else 'OUTSIDE'} 1e-12).")

    doc.heading("Linearization at the upright equilibrium")
    des = design()
    lin = des.lin
    doc.paragraph("`toolkit.linearization.linearize` at x = θ = ẋ = θ̇ = 0, F = F_dist = 0, "
                  "nominal parameters: dx/dt = A x + B u.")
    doc.table(*_matrix(lin.A, lin.states, lin.states), align=["l"] + ["r"] * len(lin.states))
    doc.table(*_matrix(lin.B, lin.states, lin.inputs), align=["l"] + ["r"] * len(lin.inputs))
    doc.paragraph(f"Open-loop poles [1/s]: {_pole_list(lin.poles())} — "
                  f"{'stable' if lin.is_stable() else 'unstable: the upright pole falls'}.")

    doc.heading("LQR design")
    limits = ", ".join(f"{k} {number(v)}" for k, v in DESIGN_LIMITS.items())
    doc.paragraph(f"`toolkit.models.cart_pole.control.lqr_gain` minimises ∫ xᵀQx + RF² dt "
                  f"with Bryson's weights (one over the square of the allowed excursion: "
                  f"{limits}); F = −K x, limited to ±{number(FORCE_LIMIT)} N.")
    doc.table(["", *lin.states], [["K", *(number(v) for v in des.gain.ravel())]],
              align=["l"] + ["r"] * len(lin.states))
    closed = des.closed_loop_poles()
    doc.paragraph(f"Closed-loop poles of A − B_F K [1/s]: {_pole_list(closed)} — "
                  f"{'all in the left half plane' if np.all(closed.real < 0) else 'NOT stable'}"
                  ".")
    sampled = sampled_closed_loop()
    z = sampled.poles()
    radius = float(np.max(np.abs(z)))
    doc.paragraph(f"The loop as built from library blocks (diagram `{DIAGRAM}`), linearized by "
                  f"`toolkit.linearize` as the sampled system it runs as (Ts = "
                  f"{sampled.sample_time:g} s): z-plane poles {_pole_list(z)}, spectral radius "
                  f"{number(radius)} ({'< 1: stable' if radius < 1 else '≥ 1: NOT stable'}); "
                  f"as s-plane poles ln(z)/Ts: {_pole_list(np.log(z) / sampled.sample_time)} "
                  "[1/s]; they differ from the continuous design above because the loop holds "
                  "the force over each step.")

    doc.heading("Experiments")
    doc.paragraph(f"Each experiment runs the diagram `{DIAGRAM}` through "
                  "`toolkit.simulation.simulate`. The band check: the pole stays within "
                  f"|θ| ≤ {number(POLE_BAND)} rad. Response metrics (`toolkit.metrics`, error = "
                  "the signal itself, the target is the upright at the origin) are taken from "
                  "the start of the run, or from the end of the push for a disturbance; "
                  "settling uses a 2 % band of the error there.")
    results, checks, rows = {}, [], []
    for name in pkg.experiment_files():
        exp, res = run_experiment(pkg, name)
        results[name] = res
        m = run_metrics(res, response_start(exp))
        checks.append(Check(name, "pole stays within its band",
                            status_of(m["max_abs_theta"] <= POLE_BAND),
                            f"max |θ| = {number(m['max_abs_theta'])} rad ≤ "
                            f"{number(POLE_BAND)} rad"))
        rows.append([name, number(response_start(exp)), number(m["max_abs_theta"]),
                     number(m["max_abs_x"]), number(m["max_abs_force"]),
                     number(m["iae_theta"]), number(m["iae_x"]), number(m["settling_theta"]),
                     number(m["overshoot_theta"]),
                     number(m["effort"]), number(m["final_abs_theta"])])
        doc.paragraph(f"**{name}** ({exp.duration:g} s at {exp.sample_time:g} s): "
                      f"{exp.description}.")
    doc.checks(checks)
    doc.table(["experiment", "from [s]", "max |θ| [rad]", "max |x| [m]", "max |F| [N]",
               "IAE θ [rad·s]", "IAE x [m·s]", "settling θ [s]", "overshoot θ [%]",
               "∫F² dt [N²·s]", "final |θ| [rad]"], rows, align=["l"] + ["r"] * 10)
    written = []
    band = f" (its band: ±{number(POLE_BAND)} rad)"
    for signal, comp, what, stem, note in ((STATE, "theta", "pole angle θ", "theta", band),
                                           (STATE, "x", "cart position x", "x", ""),
                                           (FORCE, 0, "actuator force F", "force", "")):
        saved = plots.compare_time_series(results, signal, comp, path=figures / stem,
                                          title=f"cart–pole: {what}")
        doc.figure(saved.png, f"{what} of every experiment{note}")
        written.append(saved.png)

    doc.heading("FMU")
    check = fmu_check(pkg, out / "fmu")
    doc.paragraph(f"The balance loop of `{FMU_EXPERIMENT}` exported as an FMI 3 FMU "
                  f"({doc.link(check.path, check.path.name)}). fmpy's `validate_fmu`: "
                  + ("no problems" if not check.problems else
                     f"{len(check.problems)} problems: " + "; ".join(check.problems))
                  + ". fmpy Co-Simulation against `simulate` of the same diagram, max |difference| "
                  "over the run: " + ", ".join(f"{signal} {number(value)}" for signal, value
                                              in check.max_difference.items()) + ".")
    written.append(check.path)

    if rerun:
        from toolkit.viz.rerun import log_results

        doc.heading("Rerun recordings")
        layout, links = rerun_layout(), []
        for name, res in results.items():
            rrd = log_results({name: res}, out / "rerun" / f"{name}.rrd", layout=layout,
                              application_id="cart_pole", recording_name=name)
            links.append(doc.link(rrd, f"{name}.rrd"))
            written.append(rrd)
        doc.paragraph("One recording per experiment (open with `toolkit view FILE`): "
                      + ", ".join(links) + ".")
    return [doc.write(), *written]


__all__ = ["MARKDOWN", "number", "derived_equations", "textbook_difference", "Design", "design",
           "sampled_closed_loop",
           "response_start", "window", "run_metrics", "run_experiment", "FmuCheck", "FMU_OUTPUTS",
           "fmu_check",
           "rerun_layout", "write_report"]
