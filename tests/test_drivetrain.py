"""The drivetrain package: the acausal plant against its hand-derived ODE, the PI speed loop, and
every generic command on it (list, simulate with a Rerun recording and view, export-fmu with
fmpy, linearize, sweep, tune, report)."""

import re
import tomllib

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from toolkit import Model
from toolkit.cli import main
from toolkit.errors import ExperimentError
from toolkit.experiment import InputTable, load_experiment
from toolkit.models.drivetrain.control import (SPEED_REFERENCE, pi_gains, speed_loop,
                                               speed_metrics)
from toolkit.models.drivetrain.package import SWEEP, TUNING
from toolkit.models.drivetrain.plant import drivetrain_plant
from toolkit.open_loop import simulate_model
from toolkit.packages import Registry
from toolkit.result import SimResult
from toolkit.simulation import simulate

RNG = np.random.default_rng(18)
STATES = ["motor.l.i", "motor.rotor.w", "shaft.phi_rel", "load.phi", "load.w"]
INPUTS = ["motor.v", "load_torque.tau"]


def by_hand(x, u, p):
    """The drivetrain's ODE and some of its outputs, derived on paper (numpy only).

    Armature: L di/dt = v − R i − k ω_m. Rotor: J_m dω_m/dt = k i + τ_s/N, where the shaft
    torque τ_s = c (φ_rel − φ_rel0) + d w_rel, w_rel = ω_l − ω_m/N, acts on the gear output
    and is reflected through the ideal gear (N·τ_a + τ_b = 0). Load: J_l dω_l/dt = τ_load − τ_s.
    """
    i, w_m, phi_rel, phi_l, w_l = x
    v, tau_load = u
    R, L, k, J_m = p["motor.R"], p["motor.L"], p["motor.k"], p["motor.J"]
    N, c, d, phi0, J_l = p["gear.ratio"], p["shaft.c"], p["shaft.d"], p["shaft.phi_rel0"], \
        p["load.J"]
    w_rel = w_l - w_m / N
    tau_s = c * (phi_rel - phi0) + d * w_rel
    di = (v - R * i - k * w_m) / L
    dw_m = (k * i + tau_s / N) / J_m
    dw_l = (tau_load - tau_s) / J_l
    xdot = np.array([di, dw_m, w_rel, w_l, dw_l])
    outputs = {"shaft.tau": tau_s, "shaft.w_rel": w_rel, "motor.emf.w": w_m,
               "motor.emf.v": k * w_m, "motor.emf.i": i, "motor.emf.flange.tau": -k * i,
               "motor.r.v": R * i, "motor.l.v": v - R * i - k * w_m, "motor.src.i": -i,
               "motor.g.p.i": 0.0, "motor.rotor.a": dw_m, "load.a": dw_l,
               "gear.phi_b": phi_l - phi_rel, "motor.rotor.phi": N * (phi_l - phi_rel),
               "gear.flange_a.tau": -tau_s / N, "load_torque.flange.tau": -tau_load}
    return xdot, outputs


def hand_a_matrix(p):
    """∂ẋ/∂x of :func:`by_hand`, differentiated on paper."""
    R, L, k, J_m = p["motor.R"], p["motor.L"], p["motor.k"], p["motor.J"]
    N, c, d, J_l = p["gear.ratio"], p["shaft.c"], p["shaft.d"], p["load.J"]
    return np.array([
        [-R / L, -k / L, 0, 0, 0],
        [k / J_m, -d / (N * N * J_m), c / (N * J_m), 0, d / (N * J_m)],
        [0, -1 / N, 0, 0, 1],
        [0, 0, 0, 0, 1],
        [0, d / (N * J_l), -c / J_l, 0, -d / J_l]])


def hand_model() -> Model:
    """The same ODE written with the Model API, from :func:`by_hand` on SX symbols."""
    plant = drivetrain_plant()
    m = Model("DrivetrainByHand")
    p = {name: m.parameter(name.replace(".", "_"), var.value, unit=var.unit)
         for name, var in plant.parameters.items()}
    x = [m.state(f"x{j}", unit=plant.states[j].unit) for j in range(5)]
    u = [m.input(name.replace(".", "_"), unit=unit) for name, unit in zip(INPUTS, ("V", "N.m"))]
    xdot, _ = by_hand(x, u, p)
    for state, rate in zip(x, xdot):
        m.der(state, rate)
    return m.finalize()


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------------- the plant
def test_the_compiled_plant_selects_the_states_and_names_every_variable():
    plant = drivetrain_plant()
    assert [v.name for v in plant.states] == STATES
    assert [(v.name, v.unit) for v in plant.inputs] == [("motor.v", "V"),
                                                        ("load_torque.tau", "N.m")]
    assert list(plant.parameters) == ["motor.R", "motor.L", "motor.k", "motor.J", "gear.ratio",
                                      "shaft.c", "shaft.d", "shaft.phi_rel0", "load.J"]
    outputs = {v.name: v.unit for v in plant.outputs}
    assert outputs["motor.emf.w"] == "rad/s" and outputs["shaft.tau"] == "N.m"
    assert outputs["motor.r.v"] == "V" and outputs["motor.emf.flange.tau"] == "N.m"


def test_ode_and_outputs_equal_the_hand_derived_equations_at_random_points():
    plant = drivetrain_plant()
    names = list(plant.parameters)
    out_index = {v.name: v.index for v in plant.outputs}
    worst_ode = worst_out = 0.0
    for _ in range(300):
        x = RNG.uniform(-1, 1, 5) * [20.0, 500.0, 0.2, 10.0, 50.0]
        u = RNG.uniform(-1, 1, 2) * [24.0, 2.0]
        pv = plant.p * RNG.uniform(0.2, 5.0, len(names))
        pv[names.index("shaft.phi_rel0")] = RNG.uniform(-0.1, 0.1)
        par = dict(zip(names, pv))
        xdot, outputs = by_hand(x, u, par)
        got = np.array(plant.ode(0, x, u, pv), dtype=float).ravel()
        worst_ode = max(worst_ode, np.max(np.abs(got - xdot) / np.maximum(1, np.abs(xdot))))
        y = np.array(plant.out(0, x, u, pv), dtype=float).ravel()
        for name, want in outputs.items():
            worst_out = max(worst_out, abs(y[out_index[name]] - want) / max(1, abs(want)))
    assert worst_ode <= 1e-10 and worst_out <= 1e-10


def test_the_plant_simulates_like_a_hand_written_model_of_the_same_ode():
    plant, twin = drivetrain_plant(), hand_model()
    voltage = InputTable((0.0, 0.05), (12.0, 24.0), "hold")
    load = InputTable((0.0, 0.1), (0.0, -1.0), "hold")
    common = dict(duration=0.2, sample_time=1e-4, progress=False)
    ours = simulate_model(plant, inputs={"motor.v": voltage, "load_torque.tau": load},
                          **common)
    theirs = simulate_model(twin, inputs={"motor_v": voltage, "load_torque_tau": load},
                            **common)
    for j, name in enumerate(STATES):
        a, b = ours[name][:, 0], theirs[f"x{j}"][:, 0]
        assert np.max(np.abs(a - b)) <= 1e-10 * max(1.0, np.max(np.abs(b))), name
    assert np.max(ours["load.w"]) > 10.0   # it really spun up


# --------------------------------------------------------------------------- the speed loop
def test_the_experiments_reach_the_reference_and_reject_the_load_step():
    package = Registry().package("drivetrain")
    assert list(package.experiment_files()) == ["heavy_load", "load_step", "speed_step"]
    exp = package.check_experiment("heavy_load")
    d = package.diagram("speed_loop", exp)
    assert d.block("plant").model.parameter_values()["load.J"] == 9e-3
    kp, ki = pi_gains()
    assert d.block("kp").params["k"].value[0] == kp and d.block("ki").params["k"].value[0] == ki
    m = speed_metrics(simulate(d.flatten(), duration=exp.duration, progress=False))
    assert abs(m["final_speed"] - SPEED_REFERENCE) < 0.01 and m["overshoot"] < 20.0


def test_an_experiment_driving_the_motor_voltage_is_refused(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('model = "drivetrain"\nduration = 1.0\n\n[inputs]\n"motor.v" = 3.0\n')
    with pytest.raises(ExperimentError, match=rf"{path}:5: experiment 'bad': input 'motor.v' is "
                       "driven by the speed controller"):
        speed_loop(load_experiment(path))


# ------------------------------------------------------------------------------ the commands
def test_toolkit_list_shows_the_drivetrain(capsys):
    code, out, err = _run(capsys, "list")
    assert code == 0, err
    assert "drivetrain: 24 V DC motor, gear and elastic shaft from acausal components" in out
    section = out[out.index("drivetrain:"):]
    for name in ("speed_loop", "load_step", "speed_step", "heavy_load"):
        assert name in section


def test_toolkit_simulate_runs_the_speed_loop_with_the_load_step(capsys, tmp_path):
    code, out, err = _run(capsys, "simulate", "drivetrain:speed_loop", "load_step", "--out",
                          tmp_path, "--rerun", "save", "--no-progress")
    assert code == 0, err
    rrd = tmp_path / "speed_loop_load_step.rrd"
    code, view, err = _run(capsys, "view", rrd, "--verify")
    assert code == 0 and "rerun rrd verify accepts the file" in view, err
    assert "drivetrain:speed_loop, experiment load_step: diagram Drivetrain_speed_loop; 1 s " \
           "at 1 ms" in out
    res = SimResult.load(tmp_path / "speed_loop_load_step.npz")
    speed = res["plant.speed"][:, 0]
    assert abs(speed[-1] - SPEED_REFERENCE) < 0.01
    before, after = speed[(res.time > 0.4) & (res.time < 0.5)], speed[res.time >= 0.5]
    assert np.max(np.abs(before - SPEED_REFERENCE)) < 0.05 < SPEED_REFERENCE - np.min(after)
    m = speed_metrics(res)
    assert re.search(rf"^  load_drop\s+{m['load_drop']:.6g}$", out, re.M)


def test_export_fmu_of_the_plant_validates_and_fmpy_reproduces_simulate(capsys, tmp_path):
    code, out, err = _run(capsys, "export-fmu", "drivetrain", "--fmi", "3", "--fixed-step",
                          "1e-4", "--out", tmp_path)
    assert code == 0, err
    assert "FMI 3.0, ModelExchange + CoSimulation, 5 states, 2 inputs" in out
    fmu = str(tmp_path / "Drivetrain_fmi3.fmu")
    assert validate_fmu(fmu) == []
    plant, dt, n = drivetrain_plant(), 1e-4, 2000
    inputs = {"motor.v": 12.0, "load_torque.tau": -0.5}
    signals = np.array([(0.0, 12.0, -0.5), (n * dt, 12.0, -0.5)],
                       dtype=[("time", float), ("motor.v", float), ("load_torque.tau", float)])
    names = STATES + ["shaft.tau", "motor.emf.w"]
    ours = simulate_model(plant, duration=n * dt, sample_time=dt, inputs=inputs)
    cs = simulate_fmu(fmu, fmi_type="CoSimulation", stop_time=n * dt, output_interval=dt,
                      input=signals, output=names)
    for name in names:   # the same RK4 steps: round-off apart
        assert np.max(np.abs(cs[name][:n] - ours[name][:, 0])) <= 1e-11, name
    fine = simulate_model(plant, duration=n * dt, sample_time=dt, substeps=10, inputs=inputs)
    me = simulate_fmu(fmu, fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
                      stop_time=n * dt, output_interval=dt, input=signals, output=names)
    for name in names:   # CVode against RK4 at 10 µs
        want = fine[name][:, 0]
        assert np.max(np.abs(me[name][:n] - want)) <= 1e-7 * max(1.0, np.max(np.abs(want))), \
            name
    assert ours["load.w"][-1, 0] > 5.0


def test_toolkit_linearize_gives_the_poles_of_the_hand_derived_a(capsys):
    code, out, err = _run(capsys, "linearize", "drivetrain", "--outputs", "load.w,shaft.tau")
    assert code == 0, err
    a = hand_a_matrix(drivetrain_plant().parameter_values())
    from toolkit.linearization import linearize

    lin = linearize(drivetrain_plant(), np.zeros(5), np.zeros(2))
    assert list(lin.states) == STATES
    assert np.max(np.abs(lin.A - a)) <= 1e-10 * np.max(np.abs(a))
    assert "C (2 x 5):" in out
    printed = out[out.index("\npoles"):].splitlines()[2:7]
    got = np.array(sorted((complex(line.strip().replace(" ", "")) for line in printed),
                          key=lambda z: (z.real, z.imag)))
    want = np.array(sorted(np.linalg.eigvals(a), key=lambda z: (z.real, z.imag)))
    assert np.all(np.abs(got - want) <= 1e-5 * np.abs(want) + 1e-9)   # printed to 6 digits
    assert np.sum(np.abs(want.imag) > 200) == 2   # the shaft's torsional mode, near 41 Hz


def test_toolkit_sweep_runs_the_package_sweep_and_its_rows_replay(capsys, tmp_path):
    import pyarrow.parquet as pq

    code, out, err = _run(capsys, "sweep", "drivetrain:speed_loop", "speed_step", SWEEP,
                          "--runs", "3", "--workers", "0", "--out", tmp_path)
    assert code == 0, err
    rows = pq.read_table(tmp_path / "results.parquet").to_pylist()
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    assert len({r["plant.load.J"] for r in rows}) == 3
    row = rows[0]
    replay = tmp_path / "replay.toml"
    replay.write_text('model = "drivetrain"\ndiagram = "speed_loop"\nduration = 0.6\n'
                      'sample_time = 0.001\n[parameters]\n' + "".join(
                          f'"{k[len("plant."):]}" = {row[k]!r}\n'
                          for k in ("plant.load.J", "plant.shaft.c", "plant.motor.R")))
    exp = load_experiment(replay)
    m = speed_metrics(simulate(speed_loop(exp).flatten(), duration=exp.duration,
                               progress=False))
    for key in ("ise", "overshoot", "peak_current", "final_speed"):
        assert row[key] == pytest.approx(m[key], rel=1e-9), key


def test_toolkit_tune_improves_the_pi_gains_within_the_current_limit(capsys, tmp_path):
    code, out, err = _run(capsys, "tune", TUNING, "--out", tmp_path)
    assert code == 0, err
    tuned = tomllib.loads((tmp_path / "pi_gains_parameters.toml").read_text())
    assert tuned["objective_after"] < 0.9 * tuned["objective_before"]
    kp, ki = pi_gains()
    assert (tuned["parameters"]["kp.k"], tuned["parameters"]["ki.k"]) != (kp, ki)
    assert "constraint softpeak(plant.current, beta=2) on load_step" in out
    assert "VIOLATED" not in out


def test_toolkit_report_drivetrain_writes_its_figures_and_no_times(capsys, tmp_path):
    code, out, err = _run(capsys, "report", "drivetrain", "--out", tmp_path / "r")
    assert code == 0, err
    md = (tmp_path / "r" / "drivetrain.md").read_text()
    for figure in ("speed", "current", "torsion"):
        assert f"](figures/{figure}.png)" in md
        assert (tmp_path / "r" / "figures" / f"{figure}.png").stat().st_size > 10_000
    assert "(within 1e-10)" in md and "fmpy's `validate_fmu`: no problems" in md
    assert "**FAIL**" not in md and md.count("**PASS**") == 3
    assert "< 1: stable" in md
    # no wall-clock time: no durations of our own runs, no dates
    assert not re.search(r"\b(took|elapsed|wall|seconds|runs/s)\b|\d{4}-\d\d-\d\d|\d\d:\d\d",
                         md)
