"""Report figures with matplotlib: the only module of the toolkit that imports matplotlib.

Generic building blocks for comparing runs (``{label: SimResult}``) by the signal names the caller
picks: time series with a dashed reference, error curves, the three-dimensional (x(t), y(t), t)
paths of a planar position with discs as vertical cylinders, a top view over discs, every
component of a signal against reference lines, a discrete state as steps, signal grids, parameter
sweeps and linear-system plots (a model package composes its own figures from these)::

    saved = compare_time_series({"A": run_a, "B": run_b}, "pos", "x", reference="pos_ref",
                                path=build_dir() / "report" / "fig2_x")
    saved.paths      # (…/fig2_x.png,)           saved.figure  # the matplotlib Figure

Figures are plain :class:`matplotlib.figure.Figure` objects drawn by the Agg renderer: no pyplot,
so there is no global figure registry, nothing leaks and no display is needed. Every function
writes its files atomically and byte-deterministically (PNG without the software tag, SVG with a
fixed hash salt and no date) and returns a :class:`SavedFigure`.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from toolkit.errors import ScenarioError, SimulationError
from toolkit.metrics import tracking_error
from toolkit.paths import atomic_write
from toolkit.result import SimResult

#: Resolution of the PNG files [dots per inch].
DPI = 120
#: Size of a single-panel figure [inch]: readable at report width with 10 pt text.
PANEL_SIZE = (6.4, 3.6)

#: Run colours; grey and red are left for what the runs are drawn against (references, limits).
RUN_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
              "tab:olive", "tab:cyan")
#: Colour of limits drawn against the runs (e.g. a Nyquist frequency).
LIMIT_COLOR = "tab:red"

_STYLE = {
    "font.size": 10, "axes.titlesize": 11, "axes.labelsize": 10, "legend.fontsize": 9,
    "xtick.labelsize": 9, "ytick.labelsize": 9, "lines.linewidth": 1.5,
    "axes.grid": True, "grid.alpha": 0.3, "legend.framealpha": 0.85,
    "svg.hashsalt": "toolkit", "svg.fonttype": "path", "path.simplify": True,
}
_SAVE_OPTIONS = {
    "png": {"dpi": DPI, "metadata": {"Software": None}},
    "svg": {"metadata": {"Date": None, "Creator": None}},
}


@dataclass(frozen=True)
class SavedFigure:
    """A written figure: the matplotlib ``figure`` (for inspection) and the files, in order."""

    figure: Figure
    paths: tuple[Path, ...]

    @property
    def png(self) -> Path:
        """Path of the PNG file."""
        return next(p for p in self.paths if p.suffix == ".png")


# ------------------------------------------------------------------------------------ helpers
def _new_figure(size: tuple[float, float] = PANEL_SIZE) -> Figure:
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path | str, formats: Sequence[str]) -> SavedFigure:
    """Write ``fig`` as ``path`` with each format's suffix, atomically; styled like the figure."""
    unknown = [f for f in formats if f not in _SAVE_OPTIONS]
    if unknown or not formats:
        raise SimulationError(
            f"figure formats {tuple(formats)!r} for {path}: choose from {tuple(_SAVE_OPTIONS)}")
    base = Path(path)
    written = []
    with matplotlib.rc_context(_STYLE):
        for fmt in formats:
            target = base.with_suffix(f".{fmt}")
            buffer = io.BytesIO()
            fig.savefig(buffer, format=fmt, **_SAVE_OPTIONS[fmt])
            atomic_write(target, buffer.getvalue())
            written.append(target)
    return SavedFigure(fig, tuple(written))


def _check_results(results: Mapping[str, SimResult], what: str) -> dict[str, str]:
    """Validate ``{label: SimResult}`` and give each label its colour."""
    if not results:
        raise SimulationError(f"{what}: no runs given; pass {{label: SimResult, ...}}")
    for label, res in results.items():
        if not isinstance(res, SimResult):
            raise SimulationError(
                f"{what}: run {label!r} is a {type(res).__name__}, not a SimResult")
    return {label: RUN_COLORS[i % len(RUN_COLORS)] for i, label in enumerate(results)}


def _first(results: Mapping[str, SimResult]) -> SimResult:
    return next(iter(results.values()))


def _component_index(res: SimResult, signal: str, component: str | int) -> int:
    res[signal]  # an unknown signal raises the error that lists the recorded ones
    components = res.info[signal].components
    if isinstance(component, int):
        return component
    if component not in components:
        raise SimulationError(
            f"signal {signal!r} has no component {component!r}; it has {components}")
    return components.index(component)


def _axis_label(res: SimResult, signal: str, component: str | int) -> str:
    """``Z.x [m]`` from the signal's info."""
    info = res.info[signal]
    index = _component_index(res, signal, component)
    name = info.column(index)
    unit = info.units[index]
    return f"{name} [{unit}]" if unit else name


def _finish_time_axes(ax, title: str | None, ylabel: str) -> None:
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend(loc="best")


# --------------------------------------------------------------------------------- time series
def compare_time_series(results: Mapping[str, SimResult], signal: str, component: str, *,
                        path: Path | str, reference: str | None = None, ylabel: str | None = None,
                        title: str | None = None, formats: Sequence[str] = ("png",)
                        ) -> SavedFigure:
    """One signal component of several runs on the same axes, the reference dashed.

    ``reference`` names a signal with the same components, drawn from the first run. The y label defaults to the
    signal's name and unit.
    """
    with matplotlib.rc_context(_STYLE):
        colors = _check_results(results, "compare_time_series")
        fig = _new_figure()
        ax = fig.add_subplot()
        for label, res in results.items():
            ax.plot(res.time, res.component(signal, component), color=colors[label], label=label)
        if reference is not None:
            first = _first(results)
            ax.plot(first.time, first.component(reference, component), color="black",
                    linestyle="--", linewidth=1.2, label=f"reference {reference}")
        _finish_time_axes(ax, title, ylabel or _axis_label(_first(results), signal, component))
    return _save(fig, path, formats)


def compare_errors(results: Mapping[str, SimResult], component: str, *, path: Path | str,
                   signal: str, reference: str, ylabel: str | None = None,
                   title: str | None = None, formats: Sequence[str] = ("png",)) -> SavedFigure:
    """The error ``reference − signal`` of one component for several runs.

    Angle components are wrapped as in :func:`toolkit.metrics.tracking_error`.
    """
    with matplotlib.rc_context(_STYLE):
        colors = _check_results(results, "compare_errors")
        fig = _new_figure()
        ax = fig.add_subplot()
        ax.axhline(0.0, color="0.4", linewidth=0.8)
        for label, res in results.items():
            error = tracking_error(res, signal, reference)[:, _component_index(res, signal,
                                                                               component)]
            ax.plot(res.time, error, color=colors[label], label=label)
        first = _first(results)
        unit = first.info[signal].units[_component_index(first, signal, component)]
        default = f"{reference}.{component} − {signal}.{component} [{unit}]"
        _finish_time_axes(ax, title, ylabel or default)
    return _save(fig, path, formats)


# ----------------------------------------------------------------------------------- maps
@dataclass(frozen=True)
class Disc:
    """A circle of the plane, centre (x, y) and ``radius`` [m], drawn with matplotlib ``style``.

    ``style`` holds :class:`matplotlib.patches.Circle` keywords (``facecolor``, ``edgecolor``,
    ``alpha``, ``fill``, ``linestyle``, ``linewidth``), e.g. ``{"facecolor": "0.35", "alpha":
    0.6}``; in :func:`paths_3d` a disc stands as a vertical cylinder of ``style["color"]`` and
    ``style["alpha"]``.
    """

    x: float
    y: float
    radius: float
    style: Mapping[str, object]


@dataclass(frozen=True)
class LegendKey:
    """A legend entry for something drawn without a line of its own: a ``patch`` or a ``line``.

    ``style`` holds :class:`~matplotlib.patches.Patch` (``facecolor``, ``alpha``) or
    :class:`~matplotlib.lines.Line2D` (``color``, ``linestyle``, ``linewidth``) keywords.
    """

    kind: str
    label: str
    style: Mapping[str, object]

    def handle(self):
        if self.kind == "patch":
            return Patch(label=self.label, **self.style)
        if self.kind == "line":
            return Line2D([], [], label=self.label, **self.style)
        raise SimulationError(f"legend key {self.label!r} has kind {self.kind!r}: use 'patch' or "
                              "'line'")


@dataclass(frozen=True)
class HLine:
    """A horizontal reference line at ``value`` (signal units), its ``label`` and line ``style``."""

    value: float
    label: str
    style: Mapping[str, object]


def _planar(res: SimResult, signal: str, components: Sequence[str]) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    return res.component(signal, components[0]), res.component(signal, components[1])


def _planned(planned_path) -> np.ndarray | None:
    if planned_path is None:
        return None
    points = np.asarray(planned_path, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise ScenarioError(
            f"planned path has shape {points.shape}: give at least two (x, y) points [m]")
    return points


def _cylinder(ax, x: float, y: float, radius: float, height: float, color: str, alpha: float):
    angle = np.linspace(0.0, 2.0 * np.pi, 49)
    heights = np.array([0.0, height])
    angle_grid, height_grid = np.meshgrid(angle, heights)
    ax.plot_surface(x + radius * np.cos(angle_grid), y + radius * np.sin(angle_grid), height_grid,
                    color=color, alpha=alpha, linewidth=0, shade=False)
    for level in heights:
        ax.plot(x + radius * np.cos(angle), y + radius * np.sin(angle), np.full_like(angle, level),
                color=color, alpha=min(1.0, 2.5 * alpha), linewidth=0.8)


def paths_3d(results: Mapping[str, SimResult], *, path: Path | str, signal: str,
             components: Sequence[str] = ("x", "y"), discs: Sequence[Disc] = (),
             legend_keys: Sequence[LegendKey] = (), planned_path=None,
             planned_label: str = "planned path (t = 0 plane)", title: str | None = None,
             formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Three-dimensional (x(t), y(t), t) paths of a planar position ``signal``, discs as cylinders.

    ``components`` name the plane's two coordinates [m]; each of ``discs`` (drawn in order)
    stands from t = 0 to the end of the longest run; ``planned_path`` ((m, 2) points [m]) is
    drawn dashed in the t = 0 plane; ``legend_keys`` follow the runs in the legend.
    """
    with matplotlib.rc_context(_STYLE):
        colors = _check_results(results, "paths_3d")
        planned = _planned(planned_path)
        fig = _new_figure((6.4, 5.2))
        ax = fig.add_subplot(projection="3d")
        t_end = max(float(res.time[-1]) for res in results.values())
        for disc in discs:
            _cylinder(ax, disc.x, disc.y, disc.radius, t_end, disc.style["color"],
                      disc.style["alpha"])
        handles = []
        if planned is not None:
            handles += ax.plot(planned[:, 0], planned[:, 1], np.zeros(len(planned)), color="black",
                               linestyle="--", linewidth=1.0, label=planned_label)
        for label, res in results.items():
            x, y = _planar(res, signal, components)
            handles += ax.plot(x, y, res.time, color=colors[label], label=label)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("t [s]")
        ax.set_aspect("equalxy")   # round cylinders: the same scale on x and y
        ax.view_init(elev=22, azim=-58)
        if title:
            ax.set_title(title)
        ax.legend(handles=handles + [key.handle() for key in legend_keys], loc="upper left")
    return _save(fig, path, formats)


def map_view(results: Mapping[str, SimResult], *, path: Path | str, signal: str,
             components: Sequence[str] = ("x", "y"), discs: Sequence[Disc] = (),
             legend_keys: Sequence[LegendKey] = (), planned_path=None,
             planned_label: str = "planned path", title: str | None = None,
             formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Top view (x, y) of the paths of a planar position ``signal`` over circles of the plane.

    ``discs`` are drawn in order under the paths; each run's start is a dot and its end a cross;
    ``planned_path`` ((m, 2) points [m]) is dashed; ``legend_keys`` follow the runs in the legend.
    """
    with matplotlib.rc_context(_STYLE):
        colors = _check_results(results, "map_view")
        planned = _planned(planned_path)
        fig = _new_figure((5.6, 5.0))
        ax = fig.add_subplot()
        for disc in discs:
            ax.add_patch(Circle((disc.x, disc.y), disc.radius, **disc.style))
        handles = []
        if planned is not None:
            handles += ax.plot(planned[:, 0], planned[:, 1], color="black", linestyle="--",
                               linewidth=1.0, label=planned_label)
        for label, res in results.items():
            x, y = _planar(res, signal, components)
            handles += ax.plot(x, y, color=colors[label], label=label)
            ax.plot(x[:1], y[:1], marker="o", color=colors[label], linestyle="none")
            ax.plot(x[-1:], y[-1:], marker="x", markersize=8, color=colors[label],
                    linestyle="none")
        handles += [key.handle() for key in legend_keys]
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if title:
            ax.set_title(title)
        ax.legend(handles=handles, loc="best")
    return _save(fig, path, formats)


# ------------------------------------------------------------------ components and limits
def components_with_limits(results: Mapping[str, SimResult], *, path: Path | str, signal: str,
                           ylabel: str, references: Sequence[HLine] = (),
                           limits: Sequence[HLine] = (),
                           component_label: str = "{label}, {component}",
                           title: str | None = None, formats: Sequence[str] = ("png",),
                           panels: Sequence[tuple[str, str]] = ()) -> SavedFigure:
    """Every component of ``signal`` for several runs, with horizontal reference lines.

    Runs differ by colour, components by line style (a one-component signal is labelled by the
    run alone, otherwise by ``component_label``). ``panels`` = ``[(signal, heading), ...]``
    draws one panel per signal (stacked, one time axis), ``references`` in the first and
    ``limits`` in each; by default one panel of ``signal`` with both.
    """
    with matplotlib.rc_context(_STYLE):
        colors = _check_results(results, "components_with_limits")
        if not panels:
            fig = _new_figure()
            ax = fig.add_subplot()
            _component_lines(ax, results, signal, colors, component_label)
            _hlines(ax, [*references, *limits])
            _finish_time_axes(ax, title, ylabel)
            return _save(fig, path, formats)
        fig = _new_figure((PANEL_SIZE[0] * 1.25, 1.8 + 2.6 * len(panels)))
        axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
        for k, (ax, (name, heading)) in enumerate(zip(axes, panels)):
            _component_lines(ax, results, name, colors, component_label)
            _hlines(ax, [*references, *limits] if k == 0 else limits)
            ax.set_title(heading, fontsize="medium")
            ax.set_ylabel(ylabel)
        # below the panels: many runs × components would hide the curves inside one
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center",
                   fontsize="small", ncol=3)
        axes[-1].set_xlabel("time t [s]")
        if title:
            fig.suptitle(title)
    return _save(fig, path, formats)


_COMPONENT_STYLES = ("-", "-.", (0, (5, 1.5, 1, 1.5, 1, 1.5)), (0, (1, 1)))


def _component_lines(ax, results: Mapping[str, SimResult], signal: str,
                     colors: Mapping[str, str], component_label: str) -> None:
    """One line per run and component of ``signal``."""
    for label, res in results.items():
        values = res[signal]   # an unknown signal raises the error that lists the recorded ones
        components = res.info[signal].components
        for k, component in enumerate(components):
            name = label if len(components) == 1 else component_label.format(
                label=label, component=component)
            ax.plot(res.time, values[:, k], color=colors[label],
                    linestyle=_COMPONENT_STYLES[k % len(_COMPONENT_STYLES)], label=name)


def _hlines(ax, lines: Sequence[HLine]) -> None:
    for line in lines:
        ax.axhline(line.value, label=line.label, **line.style)


def state_steps(results: Mapping[str, SimResult], *, path: Path | str, signal: str,
                states: Mapping[float, str], title: str | None = None,
                formats: Sequence[str] = ("png",)) -> SavedFigure:
    """A discrete-state signal of each run as a step plot, one panel per run.

    ``states`` maps each level to its tick label, e.g. ``{0.0: "off", 1.0: "on"}``.
    """
    with matplotlib.rc_context(_STYLE):
        colors = _check_results(results, "state_steps")
        levels = sorted(states)
        margin = 0.15 * (levels[-1] - levels[0] or 1.0)
        fig = _new_figure((6.4, 1.1 + 1.0 * len(results)))
        axes = fig.subplots(len(results), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (label, res) in zip(axes, results.items()):
            ax.step(res.time, res[signal][:, 0], where="post", color=colors[label], label=label)
            ax.set_ylim(levels[0] - margin, levels[-1] + margin)
            ax.set_yticks(levels, [states[v] for v in levels])
            ax.set_ylabel(signal)
            ax.legend(loc="center right")
        axes[-1].set_xlabel("time t [s]")
        if title:
            fig.suptitle(title)
    return _save(fig, path, formats)


# ---------------------------------------------------------------------------- signal grids
def signal_grid(results: Mapping[str, SimResult], signals: Sequence[str], *, path: Path | str,
                title: str | None = None, formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Every component of each named signal in its own panel (rows: signals, columns: components).

    For multi-component internals such as learned compensations or adapted gains.
    """
    with matplotlib.rc_context(_STYLE):
        colors = _check_results(results, "signal_grid")
        if not signals:
            raise SimulationError("signal_grid: no signals given; name at least one")
        first = _first(results)
        widths = [first[s].shape[1] for s in signals]
        columns = max(widths)
        fig = _new_figure((3.0 * columns + 0.6, 2.3 * len(signals) + 0.5))
        axes = fig.subplots(len(signals), columns, sharex=True, squeeze=False)
        for row, (signal, width) in enumerate(zip(signals, widths)):
            for col in range(columns):
                ax = axes[row, col]
                if col >= width:
                    ax.set_visible(False)
                    continue
                for label, res in results.items():
                    ax.plot(res.time, res[signal][:, col], color=colors[label], label=label)
                ax.set_ylabel(_axis_label(first, signal, col))
                if row == len(signals) - 1 or widths[row + 1] <= col:
                    ax.set_xlabel("time t [s]")
        axes[0, 0].legend(loc="best")
        if title:
            fig.suptitle(title)
    return _save(fig, path, formats)


# ----------------------------------------------------------------------------------- sweeps
def sweep_plot(parameter_values: Sequence[float], series: Mapping[str, Sequence[float]], *,
               path: Path | str, xlabel: str = "learning rate η [-]", ylabel: str = "metric",
               baselines: Mapping[str, float] | None = None, log_x: bool = True,
               title: str | None = None, formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Metric(s) against a swept parameter (on a log axis unless ``log_x`` is false).

    ``series`` maps a label to one metric value per parameter value; ``baselines`` (e.g. the PD
    controller's value of the same metric) are drawn as dashed horizontal lines.
    """
    x = np.asarray(parameter_values, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise SimulationError("sweep_plot: give a non-empty 1-D list of parameter values")
    if log_x and np.any(x <= 0.0):
        raise SimulationError(
            f"sweep_plot: parameter values {x.tolist()} must be positive on a log axis; pass "
            "log_x=False for a linear axis")
    if not series:
        raise SimulationError("sweep_plot: no series given; pass {label: [value per parameter]}")
    for label, values in series.items():
        if len(values) != x.size:
            raise SimulationError(
                f"sweep_plot: series {label!r} has {len(values)} values for {x.size} parameter "
                "values; give one value per parameter value")
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure()
        ax = fig.add_subplot()
        for i, (label, values) in enumerate(series.items()):
            ax.plot(x, np.asarray(values, dtype=float), marker="o", markersize=4,
                    color=RUN_COLORS[i % len(RUN_COLORS)], label=label)
        for i, (label, value) in enumerate((baselines or {}).items()):
            ax.axhline(value, color=("black", "0.45")[i % 2], linestyle="--", linewidth=1.0,
                       label=label)
        if log_x:
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        if title:
            ax.set_title(title)
        ax.legend(loc="best")
    return _save(fig, path, formats)


# -------------------------------------------------------------------------- linear systems
def pole_zero_map(poles: Sequence[complex], zeros: Sequence[complex] | None, *,
                  path: Path | str, discrete: bool = False, title: str | None = None,
                  formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Poles (×) and zeros (○) in the complex plane: the s-plane [1/s] with its imaginary axis,
    or for a sampled system the z-plane with the unit circle. ``zeros=None`` means not computed
    (said in the legend), an empty list means none."""
    poles = np.asarray(poles, dtype=complex).ravel()
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure((4.8, 4.4))
        ax = fig.add_subplot()
        if discrete:
            angle = np.linspace(0.0, 2.0 * np.pi, 361)
            ax.plot(np.cos(angle), np.sin(angle), color="0.45", linestyle="--", linewidth=1.0,
                    label="unit circle")
            ax.set_aspect("equal", adjustable="datalim")
        else:
            ax.axvline(0.0, color="0.45", linestyle="--", linewidth=1.0, label="imaginary axis")
        ax.plot(poles.real, poles.imag, linestyle="none", marker="x", markersize=9,
                markeredgewidth=2, color=RUN_COLORS[0], label=f"poles ({poles.size})")
        if zeros is None:
            ax.plot([], [], linestyle="none", marker="o", color=RUN_COLORS[1],
                    label="zeros: not computed (non-square)")
        else:
            zeros = np.asarray(zeros, dtype=complex).ravel()
            ax.plot(zeros.real, zeros.imag, linestyle="none", marker="o", markersize=8,
                    markerfacecolor="none", markeredgewidth=1.5, color=RUN_COLORS[1],
                    label=f"zeros ({zeros.size})")
        ax.set_xlabel("Re z" if discrete else "Re s [1/s]")
        ax.set_ylabel("Im z" if discrete else "Im s [1/s]")
        if title:
            ax.set_title(title)
        ax.legend(loc="best")
    return _save(fig, path, formats)


def _channel_grid(n_rows: int, n_cols: int, what: str):
    if n_rows < 1 or n_cols < 1:
        raise SimulationError(f"{what}: the system needs at least one input and one output")
    fig = _new_figure((min(max(3.2 * n_cols, PANEL_SIZE[0]), 16.0),
                       min(2.2 * n_rows + 0.6, 20.0)))
    return fig, fig.subplots(n_rows, n_cols, squeeze=False, sharex=True)


def step_response_grid(t: np.ndarray, y: np.ndarray, output_labels: Sequence[str],
                       input_labels: Sequence[str], *, path: Path | str,
                       discrete: bool = False, title: str | None = None,
                       formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Unit-step responses, one panel per (output, input) pair: ``y[i, j, k]`` is output ``i``
    at time ``t[k]`` [s] after a unit step of input ``j``; sampled systems as stairs."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if y.shape != (len(output_labels), len(input_labels), t.size):
        raise SimulationError(f"step_response_grid: responses of shape {y.shape}, expected "
                              f"(outputs, inputs, times) = ({len(output_labels)}, "
                              f"{len(input_labels)}, {t.size})")
    with matplotlib.rc_context(_STYLE):
        fig, axes = _channel_grid(len(output_labels), len(input_labels), "step_response_grid")
        for i, out in enumerate(output_labels):
            for j, inp in enumerate(input_labels):
                ax = axes[i, j]
                if discrete:
                    ax.step(t, y[i, j], where="post", color=RUN_COLORS[0])
                else:
                    ax.plot(t, y[i, j], color=RUN_COLORS[0])
                if i == 0:
                    ax.set_title(f"step of {inp}", fontsize=9)
                if j == 0:
                    ax.set_ylabel(out)
                if i == len(output_labels) - 1:
                    ax.set_xlabel("time t [s]")
        if title:
            fig.suptitle(title)
    return _save(fig, path, formats)


def bode_plot(omega: np.ndarray, magnitude: np.ndarray, phase: np.ndarray,
              output_names: Sequence[str], input_names: Sequence[str], *, path: Path | str,
              nyquist: float | None = None, title: str | None = None,
              formats: Sequence[str] = ("png",)) -> SavedFigure:
    """Bode plot: magnitude [dB] and phase [deg] against frequency ω [rad/s] of every
    input → output channel (``magnitude[i, j, k]``: output ``i``, input ``j``, ``omega[k]``;
    ``phase`` in rad). ``nyquist`` [rad/s], for a sampled system, is drawn as a limit."""
    omega = np.asarray(omega, dtype=float)
    magnitude, phase = np.asarray(magnitude, dtype=float), np.asarray(phase, dtype=float)
    shape = (len(output_names), len(input_names), omega.size)
    if magnitude.shape != shape or phase.shape != shape:
        raise SimulationError(f"bode_plot: magnitude {magnitude.shape} and phase {phase.shape}, "
                              f"expected (outputs, inputs, frequencies) = {shape}")
    if omega.size == 0 or np.any(omega <= 0.0):
        raise SimulationError("bode_plot: give positive frequencies ω [rad/s]")
    with np.errstate(divide="ignore"):
        db = 20.0 * np.log10(magnitude)
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure((6.4, 5.2))
        ax_mag, ax_phase = fig.subplots(2, 1, sharex=True)
        k = 0
        for i, out in enumerate(output_names):
            for j, inp in enumerate(input_names):
                color = RUN_COLORS[k % len(RUN_COLORS)]
                ax_mag.semilogx(omega, db[i, j], color=color, label=f"{inp} → {out}")
                ax_phase.semilogx(omega, np.degrees(np.unwrap(phase[i, j])), color=color)
                k += 1
        for ax in (ax_mag, ax_phase):
            if nyquist is not None:
                ax.axvline(nyquist, color=LIMIT_COLOR, linestyle="--", linewidth=1.0)
        if nyquist is not None:
            ax_mag.plot([], [], color=LIMIT_COLOR, linestyle="--", label="Nyquist frequency")
        ax_mag.set_ylabel("magnitude [dB]")
        ax_phase.set_ylabel("phase [deg]")
        ax_phase.set_xlabel("frequency ω [rad/s]")
        if k <= 12:
            ax_mag.legend(loc="best")
        if title:
            ax_mag.set_title(title)
    return _save(fig, path, formats)


# ------------------------------------------------------------------------ sweep summaries
def sweep_distribution(values: Mapping[str, Sequence[float]], *, metric: str, path: Path | str,
                       title: str | None = None, formats: Sequence[str] = ("png",)
                       ) -> SavedFigure:
    """One metric's distribution per variant: a box plot (left) and overlaid histograms."""
    groups = {k: np.asarray(v, dtype=float) for k, v in values.items() if len(v)}
    if not groups:
        raise SimulationError(f"sweep_distribution: no values of {metric!r} to plot")
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure((PANEL_SIZE[0] * 1.6, PANEL_SIZE[1]))
        box, hist = fig.subplots(1, 2)
        box.boxplot(list(groups.values()), tick_labels=list(groups))
        box.set_ylabel(metric)
        for i, (label, v) in enumerate(groups.items()):
            hist.hist(v, bins=min(30, max(5, v.size // 5)), alpha=0.6,
                      color=RUN_COLORS[i % len(RUN_COLORS)], label=f"{label} ({v.size})")
        hist.set_xlabel(metric)
        hist.set_ylabel("runs")
        hist.legend(loc="best")
        fig.suptitle(title or f"{metric} over the sweep")
    return _save(fig, path, formats)


def sweep_success(counts: Mapping[str, tuple[int, int]], *, path: Path | str,
                  title: str | None = "runs that completed", formats: Sequence[str] = ("png",)
                  ) -> SavedFigure:
    """Success rate per variant [%], from ``{variant: (succeeded, total)}``."""
    if not counts:
        raise SimulationError("sweep_success: no variants given")
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure()
        ax = fig.add_subplot()
        labels = list(counts)
        rates = [100.0 * ok / max(n, 1) for ok, n in counts.values()]
        bars = ax.bar(labels, rates, color=[RUN_COLORS[i % len(RUN_COLORS)]
                                            for i in range(len(labels))])
        for bar, (ok, n) in zip(bars, counts.values()):
            ax.annotate(f"{ok}/{n}", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                        ha="center", va="bottom")
        ax.set_ylim(0, 110)
        ax.set_ylabel("succeeded [%]")
        if title:
            ax.set_title(title)
    return _save(fig, path, formats)


def sweep_scatter(points: Mapping[str, Mapping[str, tuple[Sequence[float], Sequence[float]]]],
                  *, ylabel: str, path: Path | str, title: str | None = None,
                  formats: Sequence[str] = ("png",)) -> SavedFigure:
    """A metric against each swept value, one panel per value, one colour per variant:
    ``{swept value: {variant: (x values, metric values)}}``."""
    if not points:
        raise SimulationError("sweep_scatter: no swept values given")
    n = len(points)
    cols = min(n, 3)
    rows = -(-n // cols)
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure((PANEL_SIZE[0] * min(cols, 2), PANEL_SIZE[1] * rows * 0.8))
        axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
        for ax, (xlabel, by_variant) in zip(axes, points.items()):
            for i, (label, (x, y)) in enumerate(by_variant.items()):
                if len(x) != len(y):
                    raise SimulationError(f"sweep_scatter: {xlabel}, variant {label!r}: "
                                          f"{len(x)} x values and {len(y)} metric values")
                ax.scatter(x, y, s=10, alpha=0.7, color=RUN_COLORS[i % len(RUN_COLORS)],
                           label=label)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
        for ax in axes[n:]:
            ax.set_visible(False)
        axes[0].legend(loc="best")
        fig.suptitle(title or f"{ylabel} against the swept values")
    return _save(fig, path, formats)
    return _save(fig, path, formats)


# ------------------------------------------------------------------------------ sensitivities
def sensitivity_bars(parameters: Sequence[str], relative: Sequence[float],
                     gradient: Sequence[float], *, path: Path | str, metric: str = "J",
                     title: str | None = None, formats: Sequence[str] = ("png",)
                     ) -> SavedFigure:
    """Horizontal bars of the relative sensitivity p/J·∂J/∂p [-] of each parameter, largest
    |value| on top, with ∂J/∂p written beside each bar (where the metric is 0 the relative
    sensitivity is undefined: the bar is left out and the label says n/a)."""
    rel = np.asarray(relative, dtype=float)
    grad = np.asarray(gradient, dtype=float)
    if rel.shape != (len(parameters),) or grad.shape != rel.shape or not len(parameters):
        raise SimulationError(f"sensitivity_bars: {len(parameters)} parameters, "
                              f"{rel.size} relative sensitivities and {grad.size} gradients; "
                              "give one of each per parameter")
    order = sorted(range(rel.size), key=lambda j: abs(rel[j]) if np.isfinite(rel[j]) else -1.0)
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure((PANEL_SIZE[0], max(2.0, 0.32 * rel.size + 1.2)))
        ax = fig.add_subplot()
        values = [rel[j] if np.isfinite(rel[j]) else 0.0 for j in order]
        colors = [RUN_COLORS[0] if v >= 0 else RUN_COLORS[1] for v in values]
        ax.barh(range(len(order)), values, color=colors)
        ax.set_yticks(range(len(order)), [parameters[j] for j in order])
        ax.axvline(0.0, color="0.3", linewidth=0.8)
        for row, j in enumerate(order):
            label = f" ∂J/∂p = {grad[j]:.3g}" + ("" if np.isfinite(rel[j]) else " (n/a)")
            ax.annotate(label, (0.0, row), xytext=(3, 0), textcoords="offset points",
                        va="center", fontsize=8)
        ax.set_xlabel(f"relative sensitivity p/J ∂J/∂p of {metric} [-]")
        ax.grid(axis="y", visible=False)
        if title:
            ax.set_title(title)
    return _save(fig, path, formats)


# --------------------------------------------------------------------------- distributions
@dataclass(frozen=True)
class BoxPanel:
    """One panel of :func:`box_panels`: a box per group (``{label: values}``), its ``title``
    (with unit), horizontal reference lines, and a log scale where every value is positive and
    ``log`` asks for it (heavy tails)."""

    title: str
    groups: Mapping[str, Sequence[float]]
    lines: Sequence[HLine] = ()
    log: bool = False


def box_panels(panels: Sequence[BoxPanel], *, path: Path | str,
               whis: tuple[float, float] = (5, 95), formats: Sequence[str] = ("png",)
               ) -> SavedFigure:
    """Side-by-side box plots (whiskers at the ``whis`` percentiles, outliers as dots), one
    panel per :class:`BoxPanel`; an empty group is drawn as an empty box."""
    if not panels:
        raise SimulationError(f"box_panels: no panels to draw into {path}")
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure((3.0 * len(panels), 3.6))
        axes = fig.subplots(1, len(panels), squeeze=False)[0]
        for ax, panel in zip(axes, panels):
            data = [np.asarray(v, dtype=float) for v in panel.groups.values()]
            ax.boxplot([d if d.size else np.array([np.nan]) for d in data], whis=whis,
                       showfliers=True, flierprops={"markersize": 2})
            ax.set_xticks(range(1, len(data) + 1), list(panel.groups), fontsize=7)
            ax.set_title(panel.title, fontsize=9)
            if panel.log and any(d.size for d in data) and \
                    all(d.min() > 0 for d in data if d.size):
                ax.set_yscale("log")
            for line in panel.lines:
                ax.axhline(line.value, label=line.label, **line.style)
            ax.grid(alpha=0.3)
    return _save(fig, path, formats)


# -------------------------------------------------------------------------------------- fits
@dataclass(frozen=True)
class FitPanel:
    """One measured signal of :func:`fit_panels`: its label (with unit), the measured times
    [s] and values, and the fitted model's values at those times."""

    label: str
    time: Sequence[float]
    measured: Sequence[float]
    model: Sequence[float]


def fit_panels(panels: Sequence[FitPanel], *, path: Path | str, title: str | None = None,
               lags: int = 30, formats: Sequence[str] = ("png",)) -> SavedFigure:
    """One row per signal: the fit against the data, the residuals (model − data) over time,
    and their autocorrelation up to ``lags`` samples with the ±1.96/√N band of white noise."""
    if not panels:
        raise SimulationError(f"fit_panels: no signals to draw into {path}")
    with matplotlib.rc_context(_STYLE):
        fig = _new_figure((11.0, 2.4 * len(panels) + 0.6))
        axes = fig.subplots(len(panels), 3, squeeze=False)
        for row, panel in zip(axes, panels):
            t, y, m = (np.asarray(v, dtype=float) for v in (panel.time, panel.measured,
                                                           panel.model))
            row[0].plot(t, y, ".", color="tab:grey", markersize=2, label="data")
            row[0].plot(t, m, color=RUN_COLORS[0], label="fitted model")
            row[0].set_ylabel(panel.label)
            row[0].set_xlabel("time t [s]")
            e = m - y
            row[1].plot(t, e, ".", color=RUN_COLORS[1], markersize=2)
            row[1].axhline(0.0, color="tab:grey", linewidth=0.8)
            row[1].set_ylabel("residual")
            row[1].set_xlabel("time t [s]")
            c = e - e.mean()
            d = float(c @ c) or 1.0
            k = min(lags, max(c.size - 1, 0))
            acf = [float(c[:c.size - j] @ c[j:]) / d for j in range(k + 1)]
            row[2].bar(range(k + 1), acf, color=RUN_COLORS[2], width=0.6)
            band = 1.96 / np.sqrt(max(c.size, 1))
            row[2].axhline(band, color="tab:red", linewidth=0.8, linestyle="--")
            row[2].axhline(-band, color="tab:red", linewidth=0.8, linestyle="--")
            row[2].set_ylabel("autocorrelation")
            row[2].set_xlabel("lag [samples]")
        axes[0, 0].legend(loc="best")
        if title:
            fig.suptitle(title)
    return _save(fig, path, formats)
