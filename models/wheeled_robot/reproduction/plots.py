"""The robot's figures: obstacles on the map, 3-D paths, clearance, the switch S, the ENN's Φ.

Drawn with the toolkit's generic primitives (:mod:`toolkit.viz.plots`, the only module that
imports matplotlib): obstacles become discs (obstacle, influence zone, desired-clearance circle)
and legend keys, the robot's signal names (``Z``, ``clearance``, ``S``, ``Phi_P``/``Phi_F``) are
the defaults here::

    path_top_view({"PD": pd, "ENN+fuzzy": enn}, [(2.0, 1.0, 0.3)], 0.5,
                  path=build_dir() / "report" / "top", desired_clearance=0.2)
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping, Sequence

from toolkit.errors import ScenarioError
from toolkit.result import SimResult
from toolkit.viz import plots
from toolkit.viz.plots import Disc, HLine, LegendKey, SavedFigure

#: Obstacles are grey, their influence zones (and collisions) red.
OBSTACLE_COLOR = "0.35"
ZONE_COLOR = "tab:red"


def _obstacle_list(obstacles: Iterable[Sequence[float]]) -> list[tuple[float, float, float]]:
    checked = []
    for i, obstacle in enumerate(obstacles):
        values = tuple(float(v) for v in obstacle)
        if len(values) != 3 or not values[2] > 0.0:
            raise ScenarioError(
                f"obstacle {i} is {tuple(obstacle)!r}: give (x [m], y [m], radius [m]) with a "
                "positive radius")
        checked.append(values)
    return checked


def _obstacle_legend(influence_width: float) -> list[LegendKey]:
    return [LegendKey("patch", "obstacle", {"facecolor": OBSTACLE_COLOR, "alpha": 0.6}),
            LegendKey("patch", f"influence zone (ρ0 = {influence_width:g} m)",
                      {"facecolor": ZONE_COLOR, "alpha": 0.15})]


def path_3d(results: Mapping[str, SimResult], obstacles: Iterable[Sequence[float]],
            influence_width: float, *, path: Path | str, planned_path=None, signal: str = "Z",
            title: str | None = None, formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Three-dimensional (x(t), y(t), t) paths with obstacles as vertical cylinders.

    Figs. 10–13 of the paper. ``obstacles`` are (x, y, radius) [m]; each stands as a cylinder from
    t = 0 to the end of the longest run, inside a translucent cylinder of radius R + ρ0 (the
    influence zone, ``influence_width`` ρ0 [m]). ``planned_path`` ((m, 2) points [m]) is drawn
    dashed in the t = 0 plane. ``signal`` must have components ``x`` and ``y``.
    """
    obstacle_list = _obstacle_list(obstacles)
    discs = []
    for ox, oy, radius in obstacle_list:
        discs += [Disc(ox, oy, radius + influence_width, {"color": ZONE_COLOR, "alpha": 0.08}),
                  Disc(ox, oy, radius, {"color": OBSTACLE_COLOR, "alpha": 0.45})]
    return plots.paths_3d(results, path=path, signal=signal, discs=discs,
                          legend_keys=_obstacle_legend(influence_width) if obstacle_list else (),
                          planned_path=planned_path, title=title, formats=formats)


def path_top_view(results: Mapping[str, SimResult], obstacles: Iterable[Sequence[float]],
                  influence_width: float, *, path: Path | str, planned_path=None,
                  desired_clearance: float | None = None, signal: str = "Z",
                  title: str | None = None, formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Top view (x, y) of the paths with obstacle discs, influence zones and ρ_d circles.

    ``obstacles`` (x, y, radius) [m]; ``influence_width`` ρ0 [m]; ``desired_clearance`` ρ_d [m]
    draws the circle of radius R + ρ_d the planned path follows. Each run's start is a dot and its
    end a cross.
    """
    obstacle_list = _obstacle_list(obstacles)
    discs = []
    for ox, oy, radius in obstacle_list:
        discs += [Disc(ox, oy, radius + influence_width,
                       {"facecolor": ZONE_COLOR, "alpha": 0.12, "edgecolor": "none"}),
                  Disc(ox, oy, radius + influence_width,
                       {"fill": False, "edgecolor": ZONE_COLOR, "linestyle": "--",
                        "linewidth": 0.8}),
                  Disc(ox, oy, radius, {"facecolor": OBSTACLE_COLOR, "alpha": 0.6})]
        if desired_clearance is not None:
            discs.append(Disc(ox, oy, radius + desired_clearance,
                              {"fill": False, "edgecolor": "black", "linestyle": ":",
                               "linewidth": 0.9}))
    keys = []
    if obstacle_list:
        keys += _obstacle_legend(influence_width)
        if desired_clearance is not None:
            keys.append(LegendKey("line", f"desired clearance ρ_d = {desired_clearance:.3g} m",
                                  {"color": "black", "linestyle": ":", "linewidth": 0.9}))
    return plots.map_view(results, path=path, signal=signal, discs=discs, legend_keys=keys,
                          planned_path=planned_path, title=title, formats=formats)


def clearance_over_time(results: Mapping[str, SimResult], desired_clearance: float, *,
                        path: Path | str, influence_width: float | None = None,
                        signal: str = "clearance", title: str | None = None,
                        formats: Sequence[str] = ("png",),
                        panels: Sequence[tuple[str, str]] = ()) -> SavedFigure:
    """Clearance ρ_i(t) to each obstacle for several runs, with the ρ_d and 0 (collision) lines.

    ``desired_clearance`` ρ_d [m] is dashed; ``influence_width`` ρ0 [m], if given, dotted. Runs
    differ by colour, obstacles by line style. ``panels`` = ``[(signal, heading), ...]`` draws
    one panel per clearance signal (stacked, one time axis; e.g. several points of a body), ρ_d
    and ρ0 in the first, the collision line in each; by default one panel of ``signal``.
    """
    references = []
    if desired_clearance is not None:
        references.append(HLine(desired_clearance, f"desired ρ_d = {desired_clearance:.3g} m",
                                {"color": "black", "linestyle": "--", "linewidth": 1.0}))
    if influence_width is not None:
        references.append(HLine(influence_width, f"zone edge ρ0 = {influence_width:g} m",
                                {"color": "0.4", "linestyle": ":", "linewidth": 1.0}))
    collision = HLine(0.0, "collision (ρ = 0)", {"color": ZONE_COLOR, "linewidth": 1.2})
    return plots.components_with_limits(
        results, path=path, signal=signal, ylabel="clearance ρ [m]", references=references,
        limits=[collision], component_label="{label}, obstacle {component}", title=title,
        formats=formats, panels=panels)


def switch_signal(results: Mapping[str, SimResult], *, path: Path | str, signal: str = "S",
                  title: str | None = None, formats: Sequence[str] = ("png",)) -> SavedFigure:
    """The selection switch S(t) of each run as a step plot, one panel per run (1 position, 0 force)."""
    return plots.state_steps(results, path=path, signal=signal,
                             states={0.0: "0 force", 1.0: "1 position"}, title=title,
                             formats=formats)


def learned_compensation(results: Mapping[str, SimResult], *, path: Path | str,
                         signals: Sequence[str] = ("Phi_P", "Phi_F"),
                         title: str | None = "Learned ENN compensation Φ",
                         formats: Sequence[str] = ("png",)) -> SavedFigure:
    """The ENN compensations Φ_P (position) and Φ_F (force) per task axis, for several runs."""
    return plots.signal_grid(results, signals, path=path, title=title, formats=formats)
