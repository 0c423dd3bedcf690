"""Variable-step solvers in the compiled loop of a diagram (toolkit/drivers/hybrid.c).

The tolerances are measured: on the cart-pole closed loop (5 s, dt = 1 ms) RK4 at its sample
time is 8.7e-12 from a dopri5 run at rtol 1e-12, dopri5 at rtol 1e-8 is 3e-21 from it; on the
wheeled robot's E1 (2 s) RK4 is 3.8e-9 m (task position) from it, dopri5 at 1e-8 7e-13 m.
"""

import casadi as ca
import numpy as np
import pytest

from toolkit.blocks import PlantBlock
from toolkit.blocks.library import Constant, Integrator, TimeFunction
from toolkit.diagram import Diagram
from toolkit.errors import DiagramError, SimulationError
from toolkit.model import Model
from toolkit.models.wheeled_robot.control import fig1
from toolkit.packages import Registry
from toolkit.simulation import SimulationSettings, simulate


@pytest.fixture(scope="module")
def cart_pole():
    pkg = Registry().package("cart_pole")
    exp = pkg.check_experiment("initial_tilt")
    return pkg.diagram("balance", exp).flatten(), exp.duration


def _max_error(result, reference, names):
    return max(float(np.max(np.abs(result[n] - reference[n]))) for n in names)


def test_rk4_is_the_default_and_stays_bit_for_bit(cart_pole):
    flat, duration = cart_pole
    default = simulate(flat, duration=duration, progress=False)
    explicit = simulate(flat, duration=duration, progress=False, solver="rk4", rtol=1e-3)
    for name in default.data:
        assert np.array_equal(default[name], explicit[name]), name
    assert "solver" not in explicit.metadata and "solver_stats" not in explicit.metadata
    robot = fig1.flat_diagram("E1")
    a = simulate(robot, 300, progress=False)
    b = simulate(robot, SimulationSettings(n_steps=300, progress=False, solver="rk4"))
    for name in a.data:
        assert np.array_equal(a[name], b[name]), name


def test_dopri5_on_the_cart_pole_agrees_with_rk4_to_rk4s_accuracy(cart_pole):
    flat, duration = cart_pole
    run = lambda **kw: simulate(flat, duration=duration, progress=False, **kw)  # noqa: E731
    reference = run(solver="dopri5", rtol=1e-12, atol=1e-14)
    rk4 = run()
    dopri5 = run(solver="dopri5", rtol=1e-8, atol=1e-10)
    names = ["plant.state"]
    e_rk4, e_dp = _max_error(rk4, reference, names), _max_error(dopri5, reference, names)
    assert 1e-14 < e_rk4 < 1e-10            # RK4's error at dt = 1 ms (8.7e-12 measured)
    assert e_dp < 1e-3 * e_rk4              # the adaptive run is far closer than that
    assert dopri5.metadata["solver"] == "dopri5"
    stats = dopri5.metadata["solver_stats"]
    assert stats["accepted"] >= dopri5.time.size and stats["t_reached"] == pytest.approx(
        duration)
    # the sampled controller is the same in both: its force agrees to the plant's accuracy
    assert _max_error(rk4, reference, ["force_limit.y"]) < 1e-8


def test_dopri5_on_a_wheeled_robot_experiment_agrees_with_rk4():
    flat = fig1.flat_diagram("E1")
    run = lambda **kw: simulate(flat, 2000, progress=False, **kw)  # noqa: E731
    reference = run(solver="dopri5", rtol=1e-12, atol=1e-14)
    rk4, dopri5 = run(), run(solver="dopri5", rtol=1e-8, atol=1e-10)
    names = ["plant.Z", "plant.q"]
    e_rk4, e_dp = _max_error(rk4, reference, names), _max_error(dopri5, reference, names)
    assert e_rk4 < 1e-6                      # 3.3e-8 measured (plant.q)
    assert e_dp < 0.05 * e_rk4               # 4.2e-12 measured


def _integrator_of(fn, continuous_time):
    d = Diagram("zoh_probe", sample_time=0.1)
    d.add(TimeFunction("src", fn, continuous_time=continuous_time), Integrator("int"))
    d.connect("src.y", "int.u")
    return d.flatten()


@pytest.mark.parametrize("continuous_time", [False, True])
def test_sampled_signals_are_held_between_instants_and_continuous_ones_are_not(
        continuous_time):
    flat = _integrator_of(ca.sin, continuous_time)
    res = simulate(flat, 30, progress=False, solver="dopri5", rtol=1e-11, atol=1e-13)
    t = res.time
    if continuous_time:   # integrated as an ODE: 1 - cos(t), to the tolerance
        expected = 1.0 - np.cos(t)
    else:                 # held at each instant: the sum of dt*sin(t_k) before t
        expected = np.concatenate([[0.0], np.cumsum(0.1 * np.sin(t[:-1]))])
    assert np.max(np.abs(res["int.y"].ravel() - expected)) < 1e-10


def _fast_lag(pole):
    m = Model("fast_lag")
    a = m.parameter("a", pole, unit="1/s")
    x, u = m.state("x", start=0.0), m.input("u")
    m.der(x, -a * (x - u))
    m.output("y", x)
    d = Diagram("stiff_lag", sample_time=1e-3)
    d.add(Constant("ref", 1.0), PlantBlock("plant", m.finalize()))
    d.connect("ref.y", "plant.u")
    return d.flatten()


def test_rodas4_runs_a_stiff_diagram_that_rk4_cannot_at_its_sample_time():
    flat = _fast_lag(1e5)          # h*lambda = -100: far outside RK4's stability region
    with pytest.raises(SimulationError, match="non-finite"):
        simulate(flat, 200, progress=False)
    res = simulate(flat, 200, progress=False, solver="rodas4", rtol=1e-8, atol=1e-10)
    expected = 1.0 - np.exp(-1e5 * res.time)
    assert np.max(np.abs(res["plant.y"].ravel() - expected)) < 1e-7
    assert res.metadata["solver_stats"]["lu_factorizations"] > 0


def test_unknown_solvers_and_tolerances_are_refused_in_one_line(cart_pole):
    flat, _ = cart_pole
    with pytest.raises(SimulationError, match=r"solver 'dopri' is unknown; the solvers: rk4, "
                                              r"dopri5, rodas4.*dopri5"):
        simulate(flat, 10, progress=False, solver="dopri")
    with pytest.raises(SimulationError, match="rtol=2.0 is out of range"):
        simulate(flat, 10, progress=False, solver="dopri5", rtol=2.0)


def test_toolkit_simulate_takes_the_solver_and_its_tolerances(tmp_path, capsys):
    from toolkit.cli import main

    base = ["simulate", "cart_pole:balance", "initial_tilt", "--duration", "0.5",
            "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "rk4")]) == 0
    assert main([*base, "--solver", "dopri5", "--rtol", "1e-9", "--out",
                 str(tmp_path / "dp")]) == 0
    rk4 = np.load(tmp_path / "rk4" / "balance_initial_tilt.npz")
    dp = np.load(tmp_path / "dp" / "balance_initial_tilt.npz")
    assert not np.array_equal(rk4["signal/plant.state"], dp["signal/plant.state"])
    assert np.max(np.abs(rk4["signal/plant.state"] - dp["signal/plant.state"])) < 1e-9
    capsys.readouterr()
    assert main([*base, "--solver", "rodas4", "--rtol", "3", "--out", str(tmp_path)]) == 1
    assert "rtol=3.0 is out of range" in capsys.readouterr().err


def _ball_diagram(terminate_after=None):
    g, e = 9.81, 0.7
    m = Model("ball", "a ball dropped from 1 m onto a floor, restitution 0.7")
    h, v = m.state("h", start=1.0, unit="m"), m.state("v", unit="m/s")
    m.der(h, v)
    m.der(v, -m.parameter("g", g, unit="m/s2"))
    m.when(h, direction="falling", reinit={v: -m.parameter("e", e) * v}, name="bounce")
    if terminate_after is not None:
        m.when(m.time - terminate_after, direction="rising", terminate=True, name="stop")
    d = Diagram("ball_loop", sample_time=0.01)
    d.add(PlantBlock("plant", m.finalize(), outputs={"h": ["h"], "v": ["v"]}))
    return d.flatten(), g, e


def test_a_plants_state_events_are_located_in_a_variable_step_diagram_run():
    flat, g, e = _ball_diagram()
    with pytest.raises(DiagramError, match=r"block 'plant': model ball has events \(bounce\); "
                                           r"a diagram stepped with a fixed step cannot locate "
                                           r"them: run it with a variable-step solver"):
        simulate(flat, 10, progress=False)
    res = simulate(flat, 300, progress=False, solver="dopri5", rtol=1e-10, atol=1e-12)
    t1 = np.sqrt(2.0 / g)                       # the first landing, then flights 2 e^k v1 / g
    landings = t1 + np.concatenate([[0.0], np.cumsum(2.0 * e ** np.arange(1, 40) * t1)])
    zeno = t1 + 2.0 * e * t1 / (1.0 - e)
    # between the landings the height is the parabola from the last one, exactly
    t, h = res.time, res["plant.h"].ravel()
    k = np.searchsorted(landings, t, side="right") - 1
    start = np.where(k >= 0, landings[np.maximum(k, 0)], 0.0)
    v0 = np.where(k >= 0, e ** np.maximum(k + 1, 1) * g * t1, 0.0)
    exact = np.where(k >= 0, v0 * (t - start) - 0.5 * g * (t - start) ** 2,
                     1.0 - 0.5 * g * t ** 2)
    assert np.max(np.abs(h - exact)) < 1e-8
    # the event instants: the first 10 landings against the closed form to 1e-10 relative
    events = res.metadata["events"]
    assert {e["event"] for e in events} == {"plant.bounce"}
    assert len(events) == res.metadata["solver_stats"]["events"] > 10
    times = np.array([e["t"] for e in events[:10]])
    assert np.max(np.abs(times / landings[:10] - 1.0)) < 1e-10
    # the Zeno end: reported in one line, the run ends there without hanging
    assert res.metadata["stopped"].startswith("diagram ball_loop: events accumulate at t = ")
    assert abs(res.metadata["solver_stats"]["t_reached"] - zeno) < 1e-6
    assert res.time[-1] <= zeno < res.time[-1] + flat.sample_time
    # the same end whatever the chunking (the Zeno count is carried from call to call)
    split = simulate(flat, 300, progress=False, solver="dopri5", rtol=1e-10, atol=1e-12,
                     chunk=3)
    assert split.metadata["stopped"] == res.metadata["stopped"]
    assert split.metadata["events"] == res.metadata["events"]
    assert np.array_equal(split["plant.h"], res["plant.h"])


def test_an_event_that_terminates_ends_the_diagram_run_there():
    flat, _, _ = _ball_diagram(terminate_after=0.734)
    res = simulate(flat, 300, progress=False, solver="rodas4", rtol=1e-9, atol=1e-11)
    assert res.metadata["stopped"] == "diagram ball_loop: an event ended the run at t = 0.734 s"
    assert res.time[-1] == pytest.approx(0.73) and res.time.size == 74


def test_the_hybrid_loop_exports_its_entry_point_under_the_prefix_and_nothing_else(cart_pole):
    import re
    import subprocess

    from toolkit import drivers
    from toolkit.simulation import compile_hybrid

    flat, _ = cart_pole
    compiled = compile_hybrid(flat, "rodas4", 1e-6, 1e-9)
    out = subprocess.run(["nm", "-D", "--defined-only", str(compiled.loop.library.path)],
                         capture_output=True, text=True, check=True).stdout
    exported = set(re.findall(r" T (\w+)$", out, re.MULTILINE))
    prefix = f"{flat.c_name}_vs"
    assert {f"{prefix}_{e}" for e in drivers.ENTRY_POINTS["hybrid"]} <= exported
    assert all(s.startswith(prefix) for s in exported)
    # the solver core is pasted once, shared with the model loop ode.c
    text = compiled.loop.driver_c.read_text()
    assert text.count("static int dp_step(") == 1 and "ode_segment(&c, &m, &ev" in text


@pytest.mark.parametrize("case", ["sine", "stiff_lag", "ball"])
def test_a_variable_step_run_does_not_depend_on_its_chunks(case):
    # cases with several solver steps per sample, where a restart at a chunk would show
    flat, solver = {"sine": lambda: (_integrator_of(lambda t: ca.sin(5 * t), True), "dopri5"),
                    "stiff_lag": lambda: (_fast_lag(1e5), "rodas4"),
                    "ball": lambda: (_ball_diagram()[0], "dopri5")}[case]()
    whole = simulate(flat, 150, progress=False, solver=solver, rtol=1e-5, atol=1e-8)
    split = simulate(flat, 150, progress=False, solver=solver, rtol=1e-5, atol=1e-8, chunk=7)
    for name in whole.data:
        assert np.array_equal(whole[name], split[name]), name
    assert whole.metadata["solver_stats"] == split.metadata["solver_stats"]


def test_a_diagram_that_calls_blocks_runs_with_rk4_only():
    from toolkit.blocks import Gain

    class CalledGain(Gain):
        def called(self):
            return True

    d = Diagram("called_gain", sample_time=0.01)
    d.add(Constant("ref", 1.0), CalledGain("k", 2.0), Integrator("int"))
    d.connect("ref.y", "k.u")
    d.connect("k.y", "int.u")
    flat = d.flatten()
    assert simulate(flat, 10, progress=False)["int.y"][-1, 0] == pytest.approx(0.18)
    with pytest.raises(SimulationError, match=r"diagram called_gain: solver 'dopri5' cannot "
                                              r"run it: only its fixed-step step is known"):
        simulate(flat, 10, progress=False, solver="dopri5")
