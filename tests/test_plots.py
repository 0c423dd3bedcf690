"""Report figures: valid PNG/SVG files, labelled axes and legends, byte-identical re-runs. The
robot's own figures are checked in test_wr_plots.py."""

import math
import struct
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from toolkit.errors import SimulationError
from toolkit.result import SignalInfo, SimResult
from toolkit.viz import plots

DT = 1e-3
POSE = ("x", "y", "phi")
OBSTACLES = [(1.2, 0.3, 0.2), (0.3, 0.9, 0.2)]


def synthetic_run(wobble: float, duration: float = 4.0) -> SimResult:
    """A quarter-circle motion with a decaying wobble, plus force, clearance, switch and Φ."""
    t = np.arange(0.0, duration, DT)
    angle = np.clip(t / 3.0, 0.0, 1.0) * math.pi / 2
    x_d, y_d = 1.0 - np.cos(angle), np.sin(angle)
    decay = wobble * np.exp(-t)
    z = np.column_stack([x_d - decay * np.sin(5 * t), y_d + decay, angle + decay])
    clearance = np.column_stack([np.hypot(z[:, 0] - ox, z[:, 1] - oy) - r for ox, oy, r in OBSTACLES])
    signals = {
        "Z": (z, ("m", "m", "rad")),
        "Z_d": (np.column_stack([x_d, y_d, angle]), ("m", "m", "rad")),
        "F": (np.column_stack([2 * decay, decay, z[:, 2]]), ("N", "N", "rad")),
        "F_d": (np.tile([0.0, 0.0, math.pi / 4], (t.size, 1)), ("N", "N", "rad")),
        "Phi_P": (np.column_stack([np.tanh(t) * (k + 1) * wobble for k in range(3)]),
                  ("m", "m", "rad")),
        "Phi_F": (np.column_stack([-np.tanh(t) * (k + 1) * wobble for k in range(3)]),
                  ("N", "N", "rad")),
    }
    data = {n: a for n, (a, _) in signals.items()}
    info = {n: SignalInfo(n, POSE, u) for n, (_, u) in signals.items()}
    data["clearance"] = clearance
    info["clearance"] = SignalInfo("clearance", ("o0", "o1"), ("m", "m"))
    data["S"] = (clearance.min(axis=1) > 0.3).astype(float)
    info["S"] = SignalInfo("S", ("",), ("1",))
    return SimResult(t, data, info, {"sample_time": DT})


@pytest.fixture(scope="module")
def runs():
    return {"PD": synthetic_run(0.1), "ENN+fuzzy": synthetic_run(0.02)}


def png_size(path):
    """(width, height) in pixels from the PNG header, after checking the signature."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def check_png(saved, size_inches):
    path = saved.png
    assert path.suffix == ".png" and path.stat().st_size > 10_000
    assert png_size(path) == (round(size_inches[0] * plots.DPI), round(size_inches[1] * plots.DPI))
    pixels = matplotlib.image.imread(path)
    assert pixels.std() > 0.05      # drawn, not a blank canvas
    # atomic writes leave no temporary files behind
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]


def legend_texts(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


# -------------------------------------------------------------------------------- time series
def test_compare_time_series_labels_legend_and_files(runs, tmp_path):
    saved = plots.compare_time_series(runs, "Z", "x", reference="Z_d", title="Fig. 2: x(t)",
                                      path=tmp_path / "fig2_x", formats=("png", "svg"))
    assert saved.paths == (tmp_path / "fig2_x.png", tmp_path / "fig2_x.svg")
    check_png(saved, plots.PANEL_SIZE)
    ax = saved.figure.axes[0]
    assert ax.get_xlabel() == "time t [s]" and ax.get_ylabel() == "Z.x [m]"
    assert ax.get_title() == "Fig. 2: x(t)"
    assert legend_texts(ax) == ["PD", "ENN+fuzzy", "reference Z_d"]
    reference_line = ax.get_lines()[-1]
    assert reference_line.get_linestyle() == "--"
    np.testing.assert_array_equal(reference_line.get_ydata(), runs["PD"].component("Z_d", "x"))
    svg = saved.paths[1].read_text()
    assert svg.startswith("<?xml") and "<svg" in svg and "<dc:date>" not in svg


def test_figures_are_byte_identical_when_redrawn(runs, tmp_path):
    first = plots.compare_time_series(runs, "Z", "phi", reference="Z_d", path=tmp_path / "a",
                                      formats=("png", "svg"))
    second = plots.compare_time_series(runs, "Z", "phi", reference="Z_d", path=tmp_path / "b",
                                       formats=("png", "svg"))
    for p, q in zip(first.paths, second.paths):
        assert p.read_bytes() == q.read_bytes()
    discs = [plots.Disc(x, y, r, {"color": "0.5", "alpha": 0.3}) for x, y, r in OBSTACLES]
    cyl_a, cyl_b = (plots.paths_3d(runs, path=tmp_path / name, signal="Z", discs=discs,
                                   formats=("png", "svg")) for name in ("c", "d"))
    for p, q in zip(cyl_a.paths, cyl_b.paths):
        assert p.read_bytes() == q.read_bytes()


def test_compare_errors_plots_force_error(runs, tmp_path):
    saved = plots.compare_errors(runs, "x", signal="F", reference="F_d",
                                 title="Fig. 5: F_x error", path=tmp_path / "fig5")
    check_png(saved, plots.PANEL_SIZE)
    ax = saved.figure.axes[0]
    assert ax.get_ylabel() == "F_d.x − F.x [N]"
    assert legend_texts(ax) == ["PD", "ENN+fuzzy"]
    pd_line = ax.get_lines()[1]                     # after the zero line
    expected = runs["PD"].component("F_d", "x") - runs["PD"].component("F", "x")
    np.testing.assert_allclose(pd_line.get_ydata(), expected, rtol=0, atol=1e-15)


def test_signal_grid_hides_panels_of_narrower_signals(runs, tmp_path):
    saved = plots.signal_grid(runs, ["Z", "S"], path=tmp_path / "grid")
    visible = [ax for ax in saved.figure.axes if ax.get_visible()]
    assert [ax.get_ylabel() for ax in visible] == ["Z.x [m]", "Z.y [m]", "Z.phi [rad]", "S [1]"]
    assert visible[-1].get_xlabel() == "time t [s]" and visible[1].get_xlabel() == "time t [s]"


def test_sweep_plot_log_axis_and_baseline(tmp_path):
    saved = plots.sweep_plot([1e-4, 1e-3, 1e-2], {"ENN+fuzzy": [1.0, 0.7, 0.9]},
                             baselines={"PD": 1.2}, ylabel="IAE_x [m·s]", path=tmp_path / "sweep")
    check_png(saved, plots.PANEL_SIZE)
    ax = saved.figure.axes[0]
    assert ax.get_xscale() == "log"
    assert ax.get_xlabel() == "learning rate η [-]" and ax.get_ylabel() == "IAE_x [m·s]"
    assert legend_texts(ax) == ["ENN+fuzzy", "PD"]


def test_empty_or_wrong_results_are_refused(runs, tmp_path):
    with pytest.raises(SimulationError, match="compare_time_series: no runs given"):
        plots.compare_time_series({}, "Z", "x", path=tmp_path / "x")
    with pytest.raises(SimulationError, match="run 'PD' is a dict, not a SimResult"):
        plots.signal_grid({"PD": {}}, ["S"], path=tmp_path / "x")
    assert not list(tmp_path.iterdir())       # nothing written on failure


def test_bad_format_is_refused(runs, tmp_path):
    with pytest.raises(SimulationError, match=r"figure formats \('pdf',\).*choose from "
                                              r"\('png', 'svg'\)"):
        plots.compare_time_series(runs, "Z", "x", path=tmp_path / "x", formats=("pdf",))


def test_unknown_signal_and_component_are_named(runs, tmp_path):
    with pytest.raises(SimulationError, match="no signal 'Zed'"):
        plots.compare_time_series(runs, "Zed", "x", path=tmp_path / "x")
    with pytest.raises(SimulationError, match=r"signal 'F' has no component 'z'; it has "
                                              r"\('x', 'y', 'phi'\)"):
        plots.compare_errors(runs, "z", signal="F", reference="F_d", path=tmp_path / "x")
    assert not list(tmp_path.iterdir())       # nothing written on failure


def test_sweep_inputs_are_checked(tmp_path):
    with pytest.raises(SimulationError, match="series 'IAE' has 2 values for 3 parameter values"):
        plots.sweep_plot([1, 2, 3], {"IAE": [1, 2]}, path=tmp_path / "x")
    with pytest.raises(SimulationError, match=r"must be positive on a log axis; pass log_x=False"):
        plots.sweep_plot([0.0, 1.0], {"IAE": [1, 2]}, path=tmp_path / "x")
    with pytest.raises(SimulationError, match="sweep_plot: no series given"):
        plots.sweep_plot([1.0], {}, path=tmp_path / "x")
    with pytest.raises(SimulationError, match="signal_grid: no signals given"):
        plots.signal_grid({"a": synthetic_run(0.0, 0.01)}, [], path=tmp_path / "x")


def test_generic_figures_draw_a_users_own_signal_names(tmp_path):
    # The primitives know no robot: a user's planar signal "pos" (east, north) and state "mode".
    t = np.arange(0.0, 1.0, 0.01)
    run = SimResult(t, {"pos": np.column_stack([np.cos(t), np.sin(t)]),
                        "mode": (t > 0.5).astype(float)[:, None]},
                    {"pos": SignalInfo("pos", ("east", "north"), ("m", "m")),
                     "mode": SignalInfo("mode", ("on",), ("",))}, {"sample_time": 0.01})
    disc = plots.Disc(0.5, 0.5, 0.1, {"facecolor": "0.5"})
    key = plots.LegendKey("patch", "pond", {"facecolor": "0.5"})
    top = plots.map_view({"walk": run}, path=tmp_path / "map", signal="pos",
                         components=("east", "north"), discs=[disc], legend_keys=[key])
    labels = [t.get_text() for t in top.figure.axes[0].get_legend().get_texts()]
    assert labels == ["walk", "pond"] and len(top.figure.axes[0].patches) == 1
    cylinders = plots.paths_3d({"walk": run}, path=tmp_path / "3d", signal="pos",
                               components=("east", "north"),
                               discs=[plots.Disc(0.5, 0.5, 0.1, {"color": "0.5", "alpha": 0.3})])
    assert cylinders.png.is_file()
    limits = plots.components_with_limits(
        {"walk": run}, path=tmp_path / "lim", signal="pos", ylabel="position [m]",
        limits=[plots.HLine(0.0, "ground", {"color": "black"})])
    assert [t.get_text() for t in limits.figure.axes[0].get_legend().get_texts()] == [
        "walk, east", "walk, north", "ground"]
    steps = plots.state_steps({"walk": run}, path=tmp_path / "st", signal="mode",
                              states={0.0: "off", 1.0: "on"})
    assert [t.get_text() for t in steps.figure.axes[0].get_yticklabels()] == ["off", "on"]
    with pytest.raises(SimulationError, match="kind 'blob'"):
        plots.LegendKey("blob", "x", {}).handle()


def test_plots_module_names_no_robot_signal_or_obstacle():
    # Layering: the robot's figures live in models/wheeled_robot/reproduction/plots.py.
    source = Path(plots.__file__).read_text("utf-8")
    for word in ("obstacle", "clearance", "Phi_", '"Z"', '"Z_d"', '"F_d"', '"tau"', '"S"'):
        assert word not in source, word
