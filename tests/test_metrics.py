"""Metrics on signals with known answers (first-order, ramp, second-order, circle, TV); the
robot's own metrics are checked in test_wr_metrics.py."""

import math
from pathlib import Path

import numpy as np
import pytest

from toolkit import metrics
from toolkit.errors import SimulationError
from toolkit.result import SignalInfo, SimResult

DT = 1e-3
POSE = ("x", "y", "phi")
POSE_UNITS = ("m", "m", "rad")


def run(time, signals, metadata=None):
    """A SimResult from ``{name: (array, components, units)}``."""
    data = {n: np.asarray(a, dtype=float) for n, (a, _, _) in signals.items()}
    info = {n: SignalInfo(n, tuple(c), tuple(u)) for n, (_, c, u) in signals.items()}
    return SimResult(time, data, info, dict(metadata or {}))


def pose_run(time, z, z_d, **extra):
    signals = {"Z": (z, POSE, POSE_UNITS), "Z_d": (z_d, POSE, POSE_UNITS)}
    signals.update(extra)
    return run(time, signals, {"sample_time": DT})


# ------------------------------------------------------------------------ first-order step
TAU, T_END = 0.5, 10.0
STEP = np.array([2.0, -1.5, math.pi / 4])   # x rises, y falls, phi rises


@pytest.fixture(scope="module")
def first_order():
    t = np.arange(0.0, T_END, DT)
    z = STEP * (1.0 - np.exp(-t / TAU))[:, None]
    return pose_run(t, z, np.tile(STEP, (t.size, 1)))


def test_first_order_iae_is_tau_times_step(first_order):
    values = metrics.iae(first_order, "Z", "Z_d")
    for k, c in enumerate(POSE):
        # rectangle rule on e^{-t/τ}: τ·(1 + T_s/(2τ)) to second order
        assert values[c] == pytest.approx(TAU * abs(STEP[k]), rel=1.1e-3)
        assert values[c] > TAU * abs(STEP[k])


def test_first_order_ise_is_half_tau_times_step_squared(first_order):
    values = metrics.ise(first_order, "Z", "Z_d")
    for k, c in enumerate(POSE):
        assert values[c] == pytest.approx(TAU * STEP[k] ** 2 / 2, rel=2.1e-3)


def test_first_order_settling_time_is_tau_ln50(first_order):
    values = metrics.settling_time(first_order, "Z", "Z_d")
    for c in POSE:
        assert values[c] == pytest.approx(TAU * math.log(50), abs=DT)
        assert values[c] >= TAU * math.log(50)


def test_first_order_has_no_overshoot_and_no_steady_state_error(first_order):
    assert metrics.overshoot(first_order, "Z", "Z_d") == {"x": 0.0, "y": 0.0, "phi": 0.0}
    ess = metrics.steady_state_error(first_order, "Z", "Z_d")
    assert max(ess.values()) < 3 * math.exp(-9.0 / TAU)   # last 10 %: t ≥ 9 s
    assert metrics.steady_state_error_norm(first_order, "Z", "Z_d") == pytest.approx(
        math.hypot(*ess.values()), rel=1e-15)


# ------------------------------------------------------------------------------------ ramp
@pytest.fixture(scope="module")
def ramp_lag():
    """A ramp reference z_d = v·t tracked with a constant lag L: e = v·L throughout."""
    n, speed, lag = 2000, np.array([1.0, 0.5, 0.0]), 0.1
    t = np.arange(n) * DT
    z_d = np.outer(t, speed)
    return pose_run(t, z_d - speed * lag, z_d), speed * lag, n


def test_ramp_errors_are_constant_lag(ramp_lag):
    res, lag, n = ramp_lag
    assert metrics.iae(res, "Z", "Z_d")["x"] == pytest.approx(lag[0] * n * DT, rel=1e-12)
    assert metrics.steady_state_error(res, "Z", "Z_d")["y"] == pytest.approx(lag[1], rel=1e-12)
    assert metrics.final_position_error(res, "Z", "Z_d") == pytest.approx(
        math.hypot(lag[0], lag[1]), rel=1e-12)


def test_ramp_error_never_settles_and_formats_as_greater_than_T(ramp_lag):
    res, _, n = ramp_lag
    settle = metrics.settling_time(res, "Z", "Z_d")
    assert settle["x"] == math.inf and settle["y"] == math.inf
    assert metrics.format_metric("t_settle_x", settle["x"], metrics.run_duration(res)) == "> 2"


def test_without_an_initial_error_overshoot_and_settling_time_are_both_undefined():
    """A run along a path starts on its reference: e(0) = 0, then the error grows and decays
    (or stays, or stays zero). Neither metric has a step to measure against: both nan."""
    t = np.arange(0.0, 4.0, DT)
    bump = 0.05 * np.sin(math.pi * t / 2.0) ** 2 * (t < 2.0)     # leaves 0, comes back to 0
    lag = 0.02 * (1.0 - np.exp(-t / TAU))                      # leaves 0, never comes back
    z_d = np.column_stack([t, 0.5 * t, np.full(t.size, 0.3)])
    z = z_d - np.column_stack([bump, lag, np.zeros(t.size)])   # phi: no error at all
    res = pose_run(t, z, z_d)
    settle, over = metrics.settling_time(res, "Z", "Z_d"), metrics.overshoot(res, "Z", "Z_d")
    for c in POSE:
        assert math.isnan(settle[c]) and math.isnan(over[c]), c
        assert metrics.format_metric(f"t_settle_{c}", settle[c], 4.0) == "n/a"
        assert metrics.format_metric(f"overshoot_{c}", over[c], 4.0) == "n/a"
    assert "no initial error" in metrics.NO_STEP
    # With an initial error (a decaying one here) both are defined again.
    stepped = pose_run(t, z_d - 0.1 * np.exp(-t / TAU)[:, None], z_d)
    assert metrics.settling_time(stepped, "Z", "Z_d")["x"] == pytest.approx(TAU * math.log(50),
                                                                            abs=DT)
    assert metrics.overshoot(stepped, "Z", "Z_d")["x"] == 0.0


def test_rectangle_rule_on_a_ramp_error_is_exact():
    n = 1000
    t = np.arange(n) * DT
    zeros = np.zeros(n)
    res = run(t, {"e": (t, ("",), ("m",)), "z": (zeros, ("",), ("m",))})
    # Σ_k (k·T_s)·T_s for k = 0..n-1
    assert metrics.iae(res, "e", None)[""] == pytest.approx(DT * DT * n * (n - 1) / 2, rel=1e-12)
    assert metrics.ise(res, "e", None)[""] == pytest.approx(
        DT ** 3 * (n - 1) * n * (2 * n - 1) / 6, rel=1e-12)


def test_ramp_path_length_and_peak_speed():
    t = np.arange(0.0, 1.0, DT)
    velocity = np.array([3.0, 4.0, 0.0])
    z = np.outer(t, velocity)
    res = pose_run(t, z, z, Zdot=(np.tile(velocity, (t.size, 1)), POSE, ("m/s", "m/s", "rad/s")))
    assert metrics.path_length(res, "Z") == pytest.approx(5.0 * t[-1], rel=1e-12)
    assert metrics.peak_speed(res, "Zdot") == pytest.approx(5.0, rel=1e-15)


# ---------------------------------------------------------------------- second-order step
ZETA, OMEGA = 0.3, 4.0


def second_order_error(t):
    """Error of an underdamped unit step response: e = 1 − y."""
    omega_d = OMEGA * math.sqrt(1 - ZETA ** 2)
    return np.exp(-ZETA * OMEGA * t) * (np.cos(omega_d * t)
                                        + ZETA / math.sqrt(1 - ZETA ** 2) * np.sin(omega_d * t))


def analytic_settling_time():
    """Last crossing of |e| = 0.02, by bisection between the last peak above it and the next zero."""
    omega_d = OMEGA * math.sqrt(1 - ZETA ** 2)
    k = 0
    while abs(second_order_error(np.array((k + 1) * math.pi / omega_d))) > 0.02:
        k += 1
    lo = k * math.pi / omega_d                       # the last peak above the band ...
    psi = math.atan2(ZETA, math.sqrt(1 - ZETA ** 2))
    hi = (k * math.pi + math.pi / 2 + psi) / omega_d  # ... and the zero after it
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if abs(second_order_error(np.array(mid))) > 0.02:
            lo = mid
        else:
            hi = mid
    return hi


@pytest.mark.parametrize("set_point", [1.5, -0.8])
def test_second_order_overshoot_and_settling_time(set_point):
    t = np.arange(0.0, 6.0, DT)
    y = set_point * (1.0 - second_order_error(t))
    zeros = np.zeros_like(t)
    z = np.column_stack([y, zeros, zeros])
    z_d = np.column_stack([np.full_like(t, set_point), zeros, zeros])
    res = pose_run(t, z, z_d)
    expected_overshoot = 100 * math.exp(-ZETA * math.pi / math.sqrt(1 - ZETA ** 2))   # 37.23 %
    assert metrics.overshoot(res, "Z", "Z_d")["x"] == pytest.approx(expected_overshoot, abs=1e-3)
    assert metrics.settling_time(res, "Z", "Z_d")["x"] == pytest.approx(analytic_settling_time(),
                                                                       abs=DT)


def test_heading_error_is_wrapped():
    t = np.arange(3) * DT
    z = np.tile([0.0, 0.0, -math.pi + 0.1], (3, 1))
    z_d = np.tile([0.0, 0.0, math.pi - 0.1], (3, 1))
    res = pose_run(t, z, z_d)
    assert metrics.tracking_error(res, "Z", "Z_d")[:, 2] == pytest.approx(-0.2, abs=1e-12)
    assert metrics.tracking_error(res, "Z", "Z_d", wrap_angles=False)[:, 2] == pytest.approx(
        2 * math.pi - 0.2)


# ------------------------------------------------------------------------ heading oscillation
def test_heading_oscillation_of_a_sine_is_its_rms_and_of_a_drift_is_zero():
    t = np.arange(0.0, 5.0, DT)
    amplitude = 0.05
    wobble = 0.3 + amplitude * np.sin(2 * math.pi * 10.0 * t)   # 5 periods per 0.5 s window
    drift = 0.2 * t
    zeros = np.zeros_like(t)
    res = pose_run(t, np.column_stack([zeros, zeros, wobble]), np.zeros((t.size, 3)),
                   drift=(np.column_stack([zeros, zeros, drift]), POSE, POSE_UNITS))
    assert metrics.heading_oscillation(res, "Z", "phi") == pytest.approx(amplitude / math.sqrt(2),
                                                                       rel=2e-3)
    assert metrics.heading_oscillation(res, "drift", "phi") == pytest.approx(0.0, abs=1e-12)


def test_heading_oscillation_of_a_short_run_names_the_window():
    t = np.arange(0.0, 1.2, DT)
    res = pose_run(t, np.zeros((t.size, 3)), np.zeros((t.size, 3)))
    with pytest.raises(SimulationError, match=r"run lasts 1\.2 s: heading oscillation needs "
                                              r"samples in \[1 s, T - 0\.5 s\]"):
        metrics.heading_oscillation(res, "Z", "phi")


def test_total_variation_of_a_wheel_that_returns_or_rests():
    t = np.arange(5) * DT
    q = np.column_stack([[0, 1, 2, 1, 0], [0, 0, 0, 0, 0]])
    res = run(t, {"w": (q, ("a", "b"), ("rad", "rad"))})
    tv = metrics.total_variation(res, "w", ("a", "b"))
    assert tv["a"] == math.inf and math.isnan(tv["b"])


# ------------------------------------------------------------------------------- effort
def test_control_effort_and_peak_torque_of_constant_torques():
    t = np.arange(500) * DT
    tau = np.tile([3.0, -4.0], (t.size, 1))
    res = run(t, {"tau": (tau, ("R", "L"), ("N.m", "N.m"))})
    assert metrics.control_effort(res, "tau") == pytest.approx(25.0 * 500 * DT, rel=1e-12)
    assert metrics.peak_magnitude(res, "tau") == 4.0


# ------------------------------------------------------------------------ circle and obstacles
RADIUS, OMEGA_C = 1.0, 2 * math.pi / 4.0            # one lap in 4 s
OBSTACLES = [(2.0, 0.0, 0.3), (0.0, -1.5, 0.6)]     # the second one is entered by 0.1 m


@pytest.fixture(scope="module")
def circle():
    t = np.arange(0.0, 4.0, DT)
    angle = OMEGA_C * t
    x, y = RADIUS * np.cos(angle), RADIUS * np.sin(angle)
    z = np.column_stack([x, y, angle + math.pi / 2])
    zdot = np.column_stack([-RADIUS * OMEGA_C * np.sin(angle), RADIUS * OMEGA_C * np.cos(angle),
                            np.full_like(t, OMEGA_C)])
    clearance = np.column_stack([np.hypot(ox - x, oy - y) - r for ox, oy, r in OBSTACLES])
    scenario = {"desired_clearance": 0.272, "influence_width": 0.9, "duration": 4.0}
    return run(t, {"Z": (z, POSE, POSE_UNITS), "Z_d": (z, POSE, POSE_UNITS),
                   "Zdot": (zdot, POSE, ("m/s", "m/s", "rad/s")),
                   "clearance": (clearance, ("o0", "o1"), ("m", "m")),
                   "first": (clearance[:, :1], ("o0",), ("m",))},
               {"sample_time": DT, "scenario": scenario})


def test_circle_path_length_and_speed(circle):
    # 3999 chords of 1/4000 of a lap each
    assert metrics.path_length(circle, "Z") == pytest.approx(
        3999 * 2 * RADIUS * math.sin(math.pi / 4000), rel=1e-12)
    assert metrics.peak_speed(circle, "Zdot") == pytest.approx(RADIUS * OMEGA_C, rel=1e-12)


# ------------------------------------------------------------------------------------ summary
def fig1_like_run(with_obstacles=True):
    t = np.arange(0.0, 3.0, DT)
    n = t.size
    z_d = np.tile([2.0, 2.0, math.pi / 4], (n, 1))
    z = z_d * (1.0 - np.exp(-t / TAU))[:, None]
    force = np.column_stack([np.zeros(n), np.zeros(n), z[:, 2]])
    signals = {
        "Z": (z, POSE, POSE_UNITS), "Z_d": (z_d, POSE, POSE_UNITS),
        "Zdot": (np.gradient(z, DT, axis=0), POSE, ("m/s", "m/s", "rad/s")),
        "F": (force, POSE, ("N", "N", "rad")),
        "F_d": (np.tile([2.0, 2.0, math.pi / 4], (n, 1)), POSE, ("N", "N", "rad")),
        "tau": (np.tile([1.0, 2.0], (n, 1)), ("R", "L"), ("N.m", "N.m")),
        "q": (np.column_stack([z, 5 * t, 4 * t]), POSE + ("theta_R", "theta_L"),
              POSE_UNITS + ("rad", "rad")),
        "S": (np.ones(n), ("",), ("1",)),
    }
    scenario = {"duration": 3.0, "influence_width": 0.3, "desired_clearance": 0.27}
    if with_obstacles:
        signals["clearance"] = (np.full((n, 1), 0.5), ("o0",), ("m",))
    return run(t, signals, {"sample_time": DT, "scenario": scenario})


def test_metrics_table_of_hand_made_summaries_is_markdown_with_readable_cells():
    slow = {"IAE_x": 0.123456, "t_settle_x": math.inf, "hit": False, "count": 3, "gap": math.nan}
    fast = dict(slow, IAE_x=0.5, t_settle_x=1.25, hit=True)
    table = metrics.metrics_table({"slow": slow, "fast|er": fast, "": slow},
                                  keys=["IAE_x", "t_settle_x", "hit", "count", "gap"],
                                  units={"IAE_x": "m·s", "t_settle_x": "s"})
    lines = table.splitlines()
    assert lines[0] == "| metric | unit | slow | fast\\|er |  |"
    assert lines[1] == "| --- | --- | --- | --- | --- |"
    assert lines[2] == "| IAE_x | m·s | 0.1235 | 0.5 | 0.1235 |"
    assert lines[4] == "| hit |  | no | yes | no |"
    assert lines[5] == "| count |  | 3 | 3 | 3 |"
    assert len(lines) == 7


# -------------------------------------------------------------------------------- errors
def test_reference_with_other_components_is_refused():
    t = np.arange(3) * DT
    res = run(t, {"Z": (np.zeros((3, 3)), POSE, POSE_UNITS),
                  "tau": (np.zeros((3, 2)), ("R", "L"), ("N.m", "N.m"))})
    with pytest.raises(SimulationError, match=r"reference 'tau' has components \('R', 'L'\) but "
                                              r"signal 'Z' has \('x', 'y', 'phi'\)"):
        metrics.iae(res, "Z", "tau")


def test_single_sample_run_is_refused():
    res = run([0.0], {"Z": (np.zeros((1, 3)), POSE, POSE_UNITS)})
    with pytest.raises(SimulationError, match="1 sample\\(s\\); metrics need a run of at least 2"):
        metrics.iae(res, "Z", None)


def test_unknown_signal_is_named():
    res = fig1_like_run()
    with pytest.raises(SimulationError, match="no signal 'Zd'.*did you mean 'Z_d'"):
        metrics.iae(res, "Z", "Zd")


def test_bad_steady_state_fraction_and_empty_table_are_refused():
    with pytest.raises(SimulationError, match=r"steady-state fraction 0 must lie in \(0, 1\]"):
        metrics.steady_state_error(fig1_like_run(), "Z", "Z_d", fraction=0)
    with pytest.raises(SimulationError, match="metrics_table got no runs"):
        metrics.metrics_table({})


# ------------------------------------------------------------------------------- layering
def test_generic_metrics_work_on_a_users_own_signal_names():
    # A user's model with its own names: position "pos" (east, north) against "goal", input "u".
    t = np.arange(0.0, 2.0, DT)
    goal = np.tile([1.0, -2.0], (t.size, 1))
    pos = goal * (1.0 - np.exp(-t / TAU))[:, None]
    res = run(t, {"pos": (pos, ("east", "north"), ("m", "m")),
                  "goal": (goal, ("east", "north"), ("m", "m")),
                  "u": (np.full((t.size, 1), 3.0), ("force",), ("N",))}, {"sample_time": DT})
    iae = metrics.iae(res, "pos", "goal")
    assert set(iae) == {"east", "north"}
    assert iae["north"] == pytest.approx(2.0 * DT * np.exp(-t / TAU).sum(), rel=1e-12)
    assert metrics.settling_time(res, "pos", "goal")["east"] == pytest.approx(
        TAU * math.log(50.0), abs=DT)
    assert metrics.control_effort(res, "u") == pytest.approx(9.0 * t.size * DT, rel=1e-12)
    assert metrics.path_length(res, "pos", ("east", "north")) > 0.0
    entries = metrics.error_entries(res, "pos", "goal", "", ("east", "north"))
    assert [key for key, _, _ in entries][:2] == ["IAE_east", "IAE_north"]
    assert dict((k, u) for k, _, u in entries)["IAE_east"] == "m·s"


def test_toolkit_metrics_names_no_robot_signal():
    # The robot's signal names and obstacle metrics live in
    # models/wheeled_robot/reproduction/metrics.py.
    source = Path(metrics.__file__).read_text("utf-8")
    for word in ('"Z"', '"Z_d"', '"F_d"', '"tau"', '"q"', '"S"', "theta_", "clearance",
                 "obstacle"):
        assert word not in source, word
