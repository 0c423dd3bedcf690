"""The report's figures: the paper's Figs. 2–13, the extra figures and the sweep figures."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from toolkit.result import SimResult
from toolkit.viz import plots

from ..model.body import with_body_signals
from ..model.scenario import Scenario
from . import plots as robot
from .checks import POSE_IAE, _num
from .runs import (BASELINE, CONTROLLER_LABELS, CONTROLLERS, METHOD, OBSTACLE_SCENARIOS, SCENARIOS,
                   Reproduction, sweep_key)


# ----------------------------------------------------------------------------------- figures
@dataclass(frozen=True)
class FigureFile:
    """A figure of the report: its image, caption and further formats of the same figure."""

    image: Path
    caption: str
    extra: tuple[Path, ...] = ()


def _figure(saved: plots.SavedFigure, caption: str) -> FigureFile:
    return FigureFile(saved.png, caption, tuple(p for p in saved.paths if p.suffix != ".png"))


def _obstacles(scenario: Scenario) -> list[tuple[float, float, float]]:
    return [(o.x, o.y, o.radius) for o in scenario.obstacles]


def _planned_path(result: SimResult):
    path = result.metadata.get("path")
    return path if path is not None and len(path) >= 2 else None


def paper_figures(rep: Reproduction, folder: Path) -> dict[str, list[FigureFile]]:
    """Figs. 2–13 of the paper from this run, keyed by the claims' figure labels."""
    e1, e2 = rep.pair("E1"), rep.pair("E2")
    figures: dict[str, list[FigureFile]] = {}
    for number, (component, symbol) in enumerate((("x", "x"), ("y", "y"), ("phi", "φ")), 2):
        saved = plots.compare_time_series(
            e1, "Z", component, reference="Z_d", path=folder / f"fig{number:02d}_E1_{component}",
            title=f"Fig. {number} — E1 {symbol}(t)")
        figures[f"Fig. {number}"] = [_figure(saved, (
            f"Fig. {number} — E1 task-point {symbol}(t) of PD and ENN+fuzzy; the step set-point "
            "dashed."))]
    force = []
    for number, (component, symbol) in enumerate((("x", "x"), ("y", "y"), ("phi", "φ")), 5):
        saved = plots.compare_errors(e2, component, signal="F", reference="F_d",
                                     path=folder / f"fig{number:02d}_E2_"
                                     f"force_error_{component}",
                                     title=f"Fig. {number} — E2 F_{symbol} error")
        force.append(_figure(saved, f"Fig. {number} — E2 force error e_F = F_d − F, component "
                             f"{symbol}, of PD and ENN+fuzzy."))
    figures["Fig. 5"], figures["Figs. 6–7"] = force[:1], force[1:]
    wheels = []
    for number, (component, symbol) in enumerate((("theta_L", "θL"), ("theta_R", "θR")), 8):
        saved = plots.compare_time_series(e1, "q", component,
                                          path=folder / f"fig{number:02d}_E1_{component}",
                                          title=f"Fig. {number} — E1 wheel angle {symbol}(t)")
        wheels.append(_figure(saved, f"Fig. {number} — E1 wheel angle {symbol}(t) of PD and "
                              "ENN+fuzzy."))
    figures["Figs. 8–9"] = wheels
    paths = []
    number = 10
    for name in OBSTACLE_SCENARIOS:
        scenario = rep.scenarios[name]
        for controller in (BASELINE, METHOD):
            label = CONTROLLER_LABELS[controller]
            result = rep.result(name, controller)
            saved = robot.path_3d({label: result}, _obstacles(scenario), scenario.influence_width,
                                  planned_path=_planned_path(result),
                                  path=folder / f"fig{number}_{name}_{controller}_path3d",
                                  title=f"Fig. {number} — {name} {label}: (x(t), y(t), t)")
            paths.append(_figure(saved, (
                f"Fig. {number} — {name} with {label}: the task point's path over time, "
                "obstacles as grey cylinders inside their influence zones, the planned path "
                "dashed at t = 0.")))
            number += 1
    figures["Figs. 10–13"] = paths
    return figures


def _clearance_summary(rep: Reproduction, name: str) -> str:
    """``ρ_min: PD 0.2715 m, ...; collision: none`` for a caption."""
    rho = ", ".join(f"{CONTROLLER_LABELS[c]} {_num(rep.metric(name, c, 'rho_min'))}"
                    for c in CONTROLLERS)
    collided = [CONTROLLER_LABELS[c] for c in CONTROLLERS if rep.metric(name, c, "collision")]
    return (f"Minimum clearance ρ_min [m]: {rho} (ρ_d = {rep.scenarios[name].desired_clearance:.4g}"
            f"); collision: {', '.join(collided) if collided else 'none'}.")


def extra_figures(rep: Reproduction, folder: Path) -> list[tuple[str, str, list[FigureFile]]]:
    """Figures beyond the paper's: (heading, text, figures) per group."""
    groups = []
    tops = []
    for name in SCENARIOS:
        scenario = rep.scenarios[name]
        if not scenario.obstacles or scenario.mode != "hybrid":
            continue
        runs = {CONTROLLER_LABELS[c]: rep.result(name, c) for c in CONTROLLERS}
        saved = robot.path_top_view(runs, _obstacles(scenario), scenario.influence_width,
                                    planned_path=_planned_path(rep.result(name, METHOD)),
                                    desired_clearance=scenario.desired_clearance,
                                    path=folder / f"top_{name}", formats=("png", "svg"),
                                    title=f"{name} — top view, all four controllers")
        tops.append(_figure(saved, f"{name} — {scenario.description}. Start dot, end cross. "
                            + _clearance_summary(rep, name)))
    groups.append(("Top views of the obstacle scenarios",
                   "All four controllers; the dotted circle is the desired clearance ρ_d the "
                   "planned path keeps, the dashed one the edge of the influence zone.", tops))
    clearance = []
    for name in OBSTACLE_SCENARIOS:
        scenario = rep.scenarios[name]
        runs = {label: with_body_signals(result) for label, result in rep.pair(name).items()}
        if rep.variants:
            runs.update({f"{CONTROLLER_LABELS[c]}, body kept clear":
                         with_body_signals(rep.variant(name, c)) for c in (BASELINE, METHOD)})
        radius = scenario.options["body_radius"]
        saved = robot.clearance_over_time(
            runs, scenario.desired_clearance, influence_width=scenario.influence_width,
            path=folder / f"clearance_{name}", title=f"{name} — clearance to the obstacles",
            panels=[("clearance_task", "task point P_d (the point the avoidance protects)"),
                    ("clearance_wheels", "nearer wheel contact point"),
                    ("clearance_footprint", f"footprint circle, radius {radius:g} m about "
                     "the axle midpoint")])
        clearance.append(_figure(saved, (
            f"{name} — clearance ρ(t) to each real obstacle surface of the task point (top), "
            "the nearer wheel contact point (middle) and the footprint circle (bottom), PD and "
            "ENN+fuzzy" + (", each also with the option keep_body_clear (obstacles grown by "
                           "the footprint radius for the avoidance)" if rep.variants else "")
            + ". Below zero the part is inside the obstacle.")))
    runs = {f"{name} {CONTROLLER_LABELS[c]}": rep.result(name, c)
            for name in OBSTACLE_SCENARIOS for c in (BASELINE, METHOD)}
    saved = robot.switch_signal(runs, path=folder / "switch_E3_E4",
                                title="Selection switch S (1 position, 0 force)")
    clearance.append(_figure(saved, "The switch S of eq. (18): force control inside an "
                             "influence zone, position control elsewhere."))
    groups.append(("Clearance and switching", "", clearance))
    learned = []
    for names in (("E1", "E2"), OBSTACLE_SCENARIOS):
        runs = {f"{n} ENN+fuzzy": rep.result(n, METHOD) for n in names}
        saved = robot.learned_compensation(runs, path=folder / f"learned_{'_'.join(names)}",
                                           title=f"Learned ENN compensation Φ, "
                                           f"{' and '.join(names)}")
        learned.append(_figure(saved, f"{' and '.join(names)} — the compensations Φ_P "
                               "(position ENN) and Φ_F (force ENN) in physical units, per task "
                               "axis."))
    groups.append(("What the Elman networks learn", "", learned))
    return groups


def sweep_table(rep: Reproduction) -> dict[str, dict[str, list[float]]]:
    """ΣIAE and |e_ss| per sweep value, per swept scenario."""
    sweep = rep.sweep
    table = {}
    for name in sweep.scenarios:
        scenario = rep.scenarios[name]
        keys = [sweep_key(sweep, scenario, v) for v in sweep.values]
        table[name] = {
            "IAE_sum": [float(sum(rep.summaries[k][i] for i in POSE_IAE)) for k in keys],
            "ess_norm": [rep.summaries[k]["ess_norm"] for k in keys],
        }
    return table


def sweep_figures(rep: Reproduction, folder: Path) -> list[FigureFile]:
    """ΣIAE and |e_ss| against the swept value, PD dashed, one figure per scenario and metric."""
    sweep, table, figures = rep.sweep, sweep_table(rep), []
    for name, series in table.items():
        for key, what in (("IAE_sum", "ΣIAE = IAE_x + IAE_y + IAE_φ"),
                          ("ess_norm", "|e_ss| = ‖e_ss‖₂")):
            baseline = (float(sum(rep.metric(name, BASELINE, i) for i in POSE_IAE))
                        if key == "IAE_sum" else rep.metric(name, BASELINE, key))
            saved = plots.sweep_plot(sweep.values, {f"{name} {CONTROLLER_LABELS[sweep.controller]}":
                                                    series[key]},
                                     baselines={f"{name} PD": baseline}, xlabel=sweep.label,
                                     ylabel=what, path=folder / f"sweep_{name}_{key}",
                                     title=f"{name} — {what} against η")
            figures.append(_figure(saved, f"{name} — {what} of ENN+fuzzy against the learning "
                                   "rate η; PD dashed."))
    return figures
