"""The cart–pole package: derived equations, LQR balance, experiments, FMUs under fmpy."""

import json
import os
import subprocess
import sys
import warnings

import casadi as ca
import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from toolkit.cli import main
from toolkit.errors import ExperimentError, ModelError, ToolkitWarning
from toolkit.experiment import InputTable
from toolkit.fmi.export import build_fmu
from toolkit.models.cart_pole import control as cart_pole_control
from toolkit.models.cart_pole.control import (DESIGN_LIMITS, FORCE_LIMIT, POLE_BAND,
                                              balance_diagram, balance_metrics, linearization,
                                              lqr_gain)
from toolkit.models.cart_pole.plant import (PARAMETERS, build_model, cart_pole_plant,
                                            textbook_accelerations)
from toolkit.open_loop import simulate_model
from toolkit.packages import Registry
from toolkit.simulation import simulate

RNG = np.random.default_rng(11)
NAMES = [p[0] for p in PARAMETERS]


@pytest.fixture(scope="module")
def package():
    return Registry().package("cart_pole")


def test_the_derived_equations_equal_the_textbook_closed_form():
    plant = cart_pole_plant()
    x, u, p = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("p", len(NAMES))
    par = dict(zip(NAMES, ca.vertsplit(p)))
    xdd, thdd = textbook_accelerations(x[1], x[2], x[3], u[0] + u[1], par)
    textbook = ca.Function("textbook", [x, u, p], [ca.vertcat(x[2], x[3], xdd, thdd)])
    worst = 0.0
    for _ in range(1000):
        xv = np.concatenate([RNG.uniform(-2, 2, 1), RNG.uniform(-np.pi, np.pi, 1),
                             RNG.uniform(-5, 5, 2)])
        uv = RNG.uniform(-20, 20, 2)
        pv = np.array([RNG.uniform(0.2, 5), RNG.uniform(0.05, 2), RNG.uniform(0.1, 2), 9.81,
                       RNG.uniform(0, 1)])
        derived = np.array(plant.ode(0, xv, uv, pv), dtype=float).ravel()
        closed = np.array(textbook(xv, uv, pv), dtype=float).ravel()
        worst = max(worst, np.max(np.abs(derived - closed) / np.maximum(1.0, np.abs(closed))))
    assert worst <= 1e-12


def test_energy_is_conserved_without_friction_and_force():
    plant = cart_pole_plant()
    res = simulate_model(plant, duration=2.0, sample_time=1e-3, start={"theta": 2.5, "v": 0.3},
                         parameters={"b_cart": 0.0})
    energy = res["energy"][:, 0]
    # RK4 at 1 ms on a swinging pole: the energy error stays below 1e-9 J over 2 s.
    assert np.max(np.abs(energy - energy[0])) < 1e-9
    assert np.ptp(res["theta"]) > 1.0   # it really swung


def test_the_lqr_gain_stabilises_the_upright_pole():
    plant = cart_pole_plant()
    a, b = linearization(plant)
    assert a.shape == (4, 4) and b.shape == (4, 1)
    k = lqr_gain(plant)
    assert np.all(np.linalg.eigvals(a - b @ k).real < 0)
    assert np.any(np.linalg.eigvals(a).real > 0)   # the upright pole is unstable open loop


def test_an_lqr_design_without_a_stabilising_solution_is_refused(monkeypatch):
    plant = cart_pole_plant()
    a, b = linearization(plant)
    # the force moves nothing: the unstable upright pole cannot be stabilised
    monkeypatch.setattr(cart_pole_control, "linearization", lambda model: (a, 0.0 * b))
    with pytest.raises(ModelError, match=r"model 'CartPole': the LQR Riccati equation has no "
                                         r"stabilising solution"):
        lqr_gain(plant)


@pytest.mark.parametrize("name", ["initial_tilt", "force_disturbance", "heavy_pole"])
def test_the_balance_experiments_keep_the_pole_within_its_band(package, name):
    exp = package.check_experiment(name)
    res = simulate(package.diagram("balance", exp).flatten(), duration=exp.duration,
                   progress=False)
    metrics = balance_metrics(res)
    assert metrics["max_abs_theta"] <= POLE_BAND
    assert metrics["final_abs_theta"] < 1e-3         # upright again at the end
    assert metrics["max_abs_x"] < 0.5                # and the cart stays near the origin
    assert metrics["max_abs_force"] <= FORCE_LIMIT
    state = res["plant.state"]
    if name == "force_disturbance":
        # Balanced until the push at 1 s, which tilts the pole away from the push (θ < 0).
        assert np.max(np.abs(state[res.time < 1.0])) == 0.0
        assert np.min(state[:, 1]) < -0.01


def test_without_the_controller_the_pole_falls():
    res = simulate_model(cart_pole_plant(), duration=1.5, sample_time=1e-3,
                         start={"theta": 0.1})
    assert np.max(np.abs(res["theta"])) > POLE_BAND


def test_an_experiment_driving_the_controllers_force_is_refused(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('model = "cart_pole"\nduration = 1.0\n\n[inputs]\nF = 3.0\n')
    from toolkit.experiment import load_experiment

    with pytest.raises(ExperimentError, match=rf"{path}:5: experiment 'bad': input 'F' is "
                       "driven by the balance controller"):
        balance_diagram(load_experiment(path))


def test_the_heavy_pole_experiment_changes_the_plant_not_the_gain(package):
    d = package.diagram("balance", package.experiment("heavy_pole"))
    assert d.block("plant").model.parameter_values()["m_pole"] == 0.5
    assert np.array_equal(d.block("state_feedback").params["k"].value,
                          lqr_gain(cart_pole_plant()).ravel())


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("cart_pole_build")
    assert main(["build", "cart_pole", "--out", str(out)]) == 0
    return out


def test_toolkit_build_writes_the_cart_pole_artefacts(built):
    manifest = json.loads((built / "manifest.json").read_text())
    assert manifest["format"] == "toolkit.ModelBuild/1"
    assert manifest["model"]["ref"] == "cart_pole:cart_pole"
    assert manifest["model"]["name"] == "CartPole"
    kinds = [a["kind"] for a in manifest["artefacts"]]
    assert kinds == ["c_source", "c_header", "shared_library", "fmu", "fmu"]
    assert sorted(p.name for p in built.iterdir()) == [
        "CartPole.c", "CartPole.h", "CartPole_fmi2.fmu", "CartPole_fmi3.fmu", "libCartPole.so",
        "manifest.json"]


@pytest.mark.parametrize("version", [2, 3])
def test_the_plant_fmu_validates_and_reproduces_simulate_in_fmpy_cs(built, version):
    fmu = built / f"CartPole_fmi{version}.fmu"
    assert validate_fmu(str(fmu)) == []
    dt, n = 1e-3, 1500
    push = InputTable((0.0, 0.5, 0.6), (0.0, 4.0, 0.0), "hold")
    ours = simulate_model(cart_pole_plant(), duration=n * dt, sample_time=dt,
                          start={"theta": 0.05}, inputs={"F_dist": push, "F": 0.5})
    t = np.arange(n + 1) * dt
    signals = np.array(list(zip(t, np.full(n + 1, 0.5), ours["F_dist"][:, 0].tolist() + [0.0])),
                       dtype=[("time", float), ("F", float), ("F_dist", float)])
    names = ["x", "theta", "v", "omega", "energy"]
    res = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=n * dt, output_interval=dt,
                       start_values={"theta": 0.05}, input=signals, output=names)
    for name in names:
        assert np.max(np.abs(res[name][:n] - ours[name][:, 0])) <= 1e-12, name


def test_the_closed_loop_fmu_reproduces_simulate_in_fmpy_cs(package, tmp_path):
    exp = package.experiment("force_disturbance")
    d = package.diagram("balance", exp)
    n = exp.n_steps()
    ours = simulate(d.flatten(), duration=exp.duration, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)   # the shipped diagram has outputs
        fmu = build_fmu(d, 3, tmp_path, fixed_step=exp.sample_time, stop_time=exp.duration).path
    assert validate_fmu(str(fmu)) == []
    outputs = [v.name for v in read_model_description(str(fmu)).modelVariables
               if v.causality == "output"]
    assert outputs == [f"state.{c}" for c in ("x", "theta", "v", "omega")] + ["force"]
    states = [f"plant.x.{name}" for name in ("x", "theta", "v", "omega")]
    res = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=exp.duration,
                       output_interval=exp.sample_time, output=states + outputs)
    got = np.column_stack([res[name][:n] for name in states])
    assert np.max(np.abs(got - ours["plant.state"])) <= 1e-12
    got = np.column_stack([res[name][:n] for name in outputs])
    assert np.max(np.abs(got - np.column_stack([ours["plant.state"], ours["force_limit.y"]]))) \
        <= 1e-12


def test_the_model_builds_fresh_each_time():
    # build_model() returns an unfinalized Model, so a package user can extend it.
    m = build_model()
    m.output("cart_speed_kmh", 3.6 * m.symbol("v"), unit="km/h")
    assert m.finalize().ny == 4


def test_the_lqr_gain_equals_python_controls_lqr():
    import control

    plant = cart_pole_plant()
    a, b = linearization(plant)
    q = np.diag([1.0 / DESIGN_LIMITS[n] ** 2 for n in ("x", "theta", "v", "omega")])
    r = np.array([[1.0 / DESIGN_LIMITS["F"] ** 2]])
    by_control = np.asarray(control.lqr(a, b, q, r)[0], dtype=float)
    k = lqr_gain(plant)
    assert k.shape == by_control.shape == (1, 4)
    assert np.max(np.abs(k - by_control)) <= 1e-9 * np.max(np.abs(by_control))


def test_simulating_the_balance_loop_does_not_import_python_control(tmp_path):
    # python-control takes over a second to import; the gain is designed without it
    script = ("import sys; from toolkit.cli import main; "
              f"code = main(['simulate', 'balance', 'initial_tilt', '--duration', '0.05', "
              f"'--out', {str(tmp_path / 'runs')!r}, '--no-progress']); "
              "print(sorted(m for m in sys.modules if m.split('.')[0] == 'control')); "
              "sys.exit(code)")
    res = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                         text=True, env=dict(os.environ, TOOLKIT_BUILD_DIR=str(tmp_path / "b")))
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-1] == "[]"
