"""The robot's report figures (models/wheeled_robot/reproduction/plots.py): paths among
obstacles, clearances, the selection switch and the learned compensation."""

import numpy as np
import pytest
from test_plots import OBSTACLES, check_png, legend_texts, runs  # noqa: F401 (a fixture)

from toolkit.errors import ScenarioError, SimulationError
from toolkit.models.wheeled_robot.reproduction import plots as figures
from toolkit.viz import plots


def test_figures_are_byte_identical_when_redrawn(runs, tmp_path):
    # (the generic figures' half of this check is in test_plots.py)
    cyl_a = figures.path_3d(runs, OBSTACLES, 0.3, path=tmp_path / "c", formats=("png", "svg"))
    cyl_b = figures.path_3d(runs, OBSTACLES, 0.3, path=tmp_path / "d", formats=("png", "svg"))
    for p, q in zip(cyl_a.paths, cyl_b.paths):
        assert p.read_bytes() == q.read_bytes()


# ------------------------------------------------------------------------------------ paths
def test_path_3d_draws_cylinders_and_time_axis(runs, tmp_path):
    planned = runs["PD"]["Z_d"][:, :2]
    saved = figures.path_3d(runs, OBSTACLES, 0.3, planned_path=planned, title="Fig. 10",
                          path=tmp_path / "fig10")
    check_png(saved, (6.4, 5.2))
    ax = saved.figure.axes[0]
    assert ax.name == "3d"
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [m]", "y [m]", "t [s]")
    assert legend_texts(ax) == ["planned path (t = 0 plane)", "PD", "ENN+fuzzy", "obstacle",
                                "influence zone (ρ0 = 0.3 m)"]
    assert len(ax.collections) == 2 * len(OBSTACLES)      # obstacle and zone surfaces
    pd_line = ax.get_lines()[-2]
    x, y, t = pd_line.get_data_3d()
    np.testing.assert_array_equal(t, runs["PD"].time)
    np.testing.assert_array_equal(x, runs["PD"].component("Z", "x"))


def test_path_top_view_draws_obstacles_zones_and_clearance_circles(runs, tmp_path):
    saved = figures.path_top_view(runs, OBSTACLES, 0.3, desired_clearance=0.272,
                                planned_path=runs["PD"]["Z_d"][:, :2], path=tmp_path / "top")
    check_png(saved, (5.6, 5.0))
    ax = saved.figure.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
    radii = sorted(round(p.get_radius(), 6) for p in ax.patches)
    assert radii == [0.2, 0.2, 0.472, 0.472, 0.5, 0.5, 0.5, 0.5]
    assert "desired clearance ρ_d = 0.272 m" in legend_texts(ax)
    assert legend_texts(ax)[:3] == ["planned path", "PD", "ENN+fuzzy"]


# ------------------------------------------------------------------------ obstacle signals
def test_clearance_over_time_has_reference_lines(runs, tmp_path):
    saved = figures.clearance_over_time(runs, 0.272, influence_width=0.3, path=tmp_path / "clr")
    check_png(saved, plots.PANEL_SIZE)
    ax = saved.figure.axes[0]
    assert ax.get_ylabel() == "clearance ρ [m]"
    assert legend_texts(ax) == ["PD, obstacle o0", "PD, obstacle o1", "ENN+fuzzy, obstacle o0",
                                "ENN+fuzzy, obstacle o1", "desired ρ_d = 0.272 m",
                                "zone edge ρ0 = 0.3 m", "collision (ρ = 0)"]
    horizontal = {line.get_label(): line.get_ydata()[0] for line in ax.get_lines()[-3:]}
    assert horizontal == {"desired ρ_d = 0.272 m": 0.272, "zone edge ρ0 = 0.3 m": 0.3,
                          "collision (ρ = 0)": 0.0}


def test_switch_signal_one_panel_per_run(runs, tmp_path):
    saved = figures.switch_signal(runs, title="Selection switch S", path=tmp_path / "s")
    check_png(saved, (6.4, 3.1))
    axes = saved.figure.axes
    assert len(axes) == 2
    assert [legend_texts(ax) for ax in axes] == [["PD"], ["ENN+fuzzy"]]
    assert [t.get_text() for t in axes[0].get_yticklabels()] == ["0 force", "1 position"]
    assert axes[-1].get_xlabel() == "time t [s]"
    assert saved.figure.get_suptitle() == "Selection switch S"


def test_learned_compensation_grid(runs, tmp_path):
    saved = figures.learned_compensation(runs, path=tmp_path / "phi")
    check_png(saved, (9.6, 5.1))
    axes = saved.figure.axes
    assert [ax.get_ylabel() for ax in axes] == [
        "Phi_P.x [m]", "Phi_P.y [m]", "Phi_P.phi [rad]", "Phi_F.x [N]", "Phi_F.y [N]",
        "Phi_F.phi [rad]"]
    assert legend_texts(axes[0]) == ["PD", "ENN+fuzzy"]
    assert saved.figure.get_suptitle() == "Learned ENN compensation Φ"


# ---------------------------------------------------------------------------------- errors
def test_empty_or_wrong_results_are_refused(runs, tmp_path):
    with pytest.raises(SimulationError, match="compare_time_series: no runs given"):
        plots.compare_time_series({}, "Z", "x", path=tmp_path / "x")
    with pytest.raises(SimulationError, match="run 'PD' is a dict, not a SimResult"):
        figures.switch_signal({"PD": {}}, path=tmp_path / "x")


def test_bad_format_obstacle_and_planned_path_are_refused(runs, tmp_path):
    with pytest.raises(SimulationError, match=r"figure formats \('pdf',\).*choose from "
                                              r"\('png', 'svg'\)"):
        plots.compare_time_series(runs, "Z", "x", path=tmp_path / "x", formats=("pdf",))
    with pytest.raises(ScenarioError, match=r"obstacle 1 is \(0.3, 0.9, -0.2\): give \(x \[m\], "
                                            r"y \[m\], radius \[m\]\) with a positive radius"):
        figures.path_3d(runs, [OBSTACLES[0], (0.3, 0.9, -0.2)], 0.3, path=tmp_path / "x")
    with pytest.raises(ScenarioError, match=r"planned path has shape \(4,\): give at least two"):
        figures.path_top_view(runs, OBSTACLES, 0.3, planned_path=[0, 1, 2, 3],
                              path=tmp_path / "x")
