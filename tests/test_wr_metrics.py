"""The robot's metrics (models/wheeled_robot/reproduction/metrics.py) on signals with known
answers: its summary, clearances, switches and wheel undulation."""

import json
import math

import numpy as np
import pytest
from test_metrics import DT, POSE, TAU, circle, fig1_like_run, run  # noqa: F401 (a fixture)

from toolkit import metrics
from toolkit.errors import SimulationError
from toolkit.models.wheeled_robot.reproduction import metrics as wr_metrics
from toolkit.result import SimResult


def test_a_path_run_summary_leaves_overshoot_and_settling_undefined_alike():
    res = fig1_like_run()
    path_like = SimResult(res.time, {**res.data, "Z": res["Z_d"] - 0.01 * np.sin(res.time)[:, None],
                                     "F": res["F_d"] - 0.01 * np.sin(res.time)[:, None]},
                          dict(res.info), dict(res.metadata))
    summary = wr_metrics.summarize(path_like)
    for c in POSE:
        for key in (f"overshoot_{c}", f"t_settle_{c}", f"overshoot_F_{c}", f"t_settle_F_{c}"):
            assert math.isnan(summary[key]), key


# ----------------------------------------------------------------------- wheel undulation
def test_total_variation_of_monotone_and_zigzag_wheel_angles():
    t = np.arange(0.0, 3.0, DT)
    monotone = t ** 2
    # 0 → 3 → 1 → 4 in three equal legs: Σ|Δθ| = 8, net 4
    zigzag = np.interp(t, [0.0, 1.0, 2.0, t[-1]], [0.0, 3.0, 1.0, 4.0])
    q = np.column_stack([np.zeros((t.size, 3)), monotone, zigzag])
    res = run(t, {"q": (q, ("x", "y", "phi", "theta_R", "theta_L"), ("m", "m", "rad", "rad", "rad"))})
    tv = wr_metrics.wheel_undulation(res)
    assert tv["theta_R"] == pytest.approx(1.0, rel=1e-12)
    assert tv["theta_L"] == pytest.approx(2.0, rel=1e-12)


def test_circle_clearance_collision_and_zone_time(circle):
    assert wr_metrics.min_clearance(circle, "first") == pytest.approx(0.7, abs=1e-12)
    assert not wr_metrics.collided(circle, "first")
    assert wr_metrics.clearance_error(circle, signal="first") == pytest.approx(0.7 - 0.272,
                                                                             abs=1e-12)
    # inside the 0.9 m zone of obstacle 0 while |p − o| < 1.2: cos(angle) > (5 − 1.44)/4
    half_angle = math.acos((5 - 1.2 ** 2) / 4)
    assert wr_metrics.time_in_zones(circle, signal="first") == pytest.approx(
        4.0 * half_angle / math.pi, abs=2 * DT)
    assert wr_metrics.min_clearance(circle) == pytest.approx(-0.1, abs=1e-12)
    assert wr_metrics.collided(circle)


def test_clearance_metrics_without_scenario_metadata_name_the_argument():
    t = np.arange(3) * DT
    res = run(t, {"clearance": (np.ones((3, 1)), ("o0",), ("m",))})
    with pytest.raises(SimulationError, match="no scenario.desired_clearance: pass "
                                              "desired_clearance= explicitly"):
        wr_metrics.clearance_error(res)
    with pytest.raises(SimulationError, match="no scenario.influence_width: pass influence_width="):
        wr_metrics.time_in_zones(res)
    assert wr_metrics.clearance_error(res, desired_clearance=0.25) == pytest.approx(0.75)


# ---------------------------------------------------------------------------------- switch
def test_switch_count_of_hard_and_smoothed_switches():
    hard = np.array([1, 1, 0, 0, 1, 0, 1, 1], dtype=float)
    smooth = np.array([1, 0.9, 0.6, 0.4, 0.1, 0.3, 0.7, 1.0])      # 1 → 0 → 1 through ramps
    t = np.arange(hard.size) * DT
    res = run(t, {"S": (hard, ("",), ("1",)), "S_smooth": (smooth, ("",), ("1",))})
    assert wr_metrics.switch_count(res) == 4
    assert wr_metrics.switch_count(res, "S_smooth") == 2


def test_summarize_agrees_with_the_single_metrics_and_round_trips_through_json():
    res = fig1_like_run()
    summary = wr_metrics.summarize(res)
    assert summary["IAE_x"] == metrics.iae(res, "Z", "Z_d")["x"]
    assert summary["IAE_F_x"] == metrics.iae(res, "F", "F_d")["x"] == pytest.approx(2 * 3.0)
    assert summary["ess_F_norm"] == pytest.approx(2 * math.sqrt(2), rel=1e-6)
    assert summary["t_settle_y"] == pytest.approx(TAU * math.log(50), abs=DT)
    assert summary["t_settle_F_x"] == math.inf
    assert summary["TV_theta_R"] == pytest.approx(1.0)
    assert summary["effort"] == pytest.approx(5.0 * 3.0)
    assert summary["tau_max"] == 2.0
    assert summary["rho_min"] == 0.5 and summary["collision"] is False
    assert summary["rho_err"] == pytest.approx(0.23) and summary["t_zone"] == 0.0
    assert summary["switches"] == 0
    remaining = math.exp(-res.time[-1] / TAU)      # straight-line motion towards (2, 2)
    assert summary["path_length"] == pytest.approx(math.hypot(2, 2) * (1 - remaining), rel=1e-12)
    assert summary["e_final_xy"] == pytest.approx(math.hypot(2, 2) * remaining, rel=1e-9)
    # φ − its moving average over 2m+1 samples of π/4·(1 − e^{−t/τ}), exactly:
    half = 250
    window_gain = math.sinh((half + 0.5) * DT / TAU) / ((2 * half + 1) * math.sinh(DT / (2 * TAU)))
    t_eval = res.time[(res.time >= 1.0 - DT / 2) & (res.time <= 2.5 + DT / 2)]
    expected = math.pi / 4 * (window_gain - 1) * math.sqrt(np.mean(np.exp(-2 * t_eval / TAU)))
    assert summary["heading_osc"] == pytest.approx(expected, rel=1e-9)
    restored = json.loads(json.dumps(summary))
    assert list(restored) == list(summary)
    assert restored["t_settle_F_x"] == math.inf


def test_summary_keys_are_stable_when_optional_signals_are_missing():
    full = wr_metrics.summarize(fig1_like_run())
    bare = fig1_like_run(with_obstacles=False).select(["Z", "Z_d"])
    summary = wr_metrics.summarize(bare)
    assert list(summary) == list(full)
    for key in ("rho_min", "IAE_F_x", "tau_max", "TV_theta_L", "switches", "v_max"):
        assert math.isnan(summary[key]), key
    assert summary["IAE_x"] == full["IAE_x"]


def test_summary_units_name_every_key():
    res = fig1_like_run()
    units = wr_metrics.summary_units(res)
    assert list(units) == list(wr_metrics.summarize(res))
    assert units["IAE_x"] == "m·s" and units["IAE_phi"] == "rad·s"
    assert units["ISE_F_y"] == "N²·s" and units["effort"] == "(N.m)²·s"
    assert units["ess_norm"] == "m, rad" and units["t_settle_x"] == "s"


def test_metrics_table_is_markdown_with_readable_cells():
    pd_run, enn_run = wr_metrics.summarize(fig1_like_run()), wr_metrics.summarize(fig1_like_run())
    enn_run["collision"] = True
    table = metrics.metrics_table({"PD": pd_run, "ENN|fuzzy": enn_run},
                                  keys=["IAE_x", "t_settle_F_x", "collision", "switches", "v_max"],
                                  units=wr_metrics.summary_units(fig1_like_run()))
    lines = table.splitlines()
    assert lines[0] == "| metric | unit | PD | ENN\\|fuzzy |"
    assert lines[1] == "| --- | --- | --- | --- |"
    assert lines[2] == f"| IAE_x | m·s | {pd_run['IAE_x']:.4g} | {pd_run['IAE_x']:.4g} |"
    assert lines[3] == "| t_settle_F_x | s | > 3 | > 3 |"
    assert lines[4] == "| collision |  | no | yes |"
    assert lines[5] == "| switches |  | 0 | 0 |"
    assert len(lines) == 7
