"""Our FMUs in tools nobody here wrote: fmpy's validator and simulator (Co-Simulation and Model
Exchange, FMI 2.0 and 3.0) and CasADi's FMU import (DaeBuilder calling the binary), on the
small systems of fmu_cases.py (the cart-pole plant, a forced pendulum, a sampled servo loop). The
robot's Fig. 1 closed loop as an FMU is tested in test_wr_fmi_tools.py."""

import shutil

import casadi as ca
import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from fmu_cases import built, rk4_reference, source
from toolkit.fmi.export import unpack_fmu

VERSIONS = pytest.mark.parametrize("version", [2, 3])
H = 1e-3


@pytest.mark.parametrize("case", ["pendulum", "cart_pole", "servo"])
@VERSIONS
def test_fmpy_validator_finds_no_problem(case, version):
    assert validate_fmu(str(built(case, version).path)) == []


def _plant_inputs(n):
    t = np.arange(n + 1) * H
    return t, np.column_stack([0.4 * np.sin(3 * t), 0.3 * np.cos(2 * t)])


@VERSIONS
def test_fmpy_cosimulation_matches_rk4_of_the_plant(version):
    plant = source("cart_pole")
    n = 2000
    t, forces = _plant_inputs(n)
    signals = np.array(list(zip(t, forces[:, 0], forces[:, 1])),
                       dtype=[("time", float), ("F", float), ("F_dist", float)])
    names = [v.name for v in plant.states]
    res = simulate_fmu(str(built("cart_pole", version).path), stop_time=n * H,
                       output_interval=H, input=signals, output=names + ["energy"])
    assert len(res) == n + 1 and np.allclose(res["time"], t, rtol=0, atol=1e-12)
    # fmpy applies the input at each communication point; the FMU holds it over the step.
    ref = rk4_reference(plant.ode, plant.x0, forces[:n], plant.p, H)
    got = np.column_stack([res[name] for name in names])
    assert np.max(np.abs(got - ref)) <= 1e-12
    energy = [float(plant.out(0, x, u, plant.p)[plant.index("energy")])
              for x, u in zip(ref, forces)]
    assert np.max(np.abs(res["energy"] - energy)) <= 1e-12


@VERSIONS
def test_fmpy_cosimulation_of_a_time_dependent_system(version):
    system = source("pendulum")
    n = 1500
    res = simulate_fmu(str(built("pendulum", version).path), stop_time=n * H,
                       output_interval=H, output=["theta", "omega"])
    ref = rk4_reference(system.dynamics, [0.4, -0.2], [[0.1]] * n, system.parameter_values, H)
    got = np.column_stack([res["theta"], res["omega"]])
    assert np.max(np.abs(got - ref)) <= 1e-12


@VERSIONS
def test_fmpy_model_exchange_with_cvode_matches_within_tolerance(version):
    plant = source("cart_pole")
    n = 2000
    constant = np.array([(0.0, 0.5, 0.2), (n * H, 0.5, 0.2)],
                        dtype=[("time", float), ("F", float), ("F_dist", float)])
    names = [v.name for v in plant.states]
    res = simulate_fmu(str(built("cart_pole", version).path), fmi_type="ModelExchange",
                       solver="CVode", relative_tolerance=1e-9, stop_time=n * H,
                       output_interval=10 * H, input=constant, output=names)
    # RK4 with 1 ms steps is accurate to ~1e-13 here: a reference for CVode's tolerance.
    ref = rk4_reference(plant.ode, plant.x0, [[0.5, 0.2]] * n, plant.p, H)[::10]
    got = np.column_stack([res[name] for name in names])
    assert got.shape == ref.shape
    scale = np.maximum(1.0, np.max(np.abs(ref), axis=0))
    assert np.max(np.abs(got - ref) / scale) <= 1e-6
    assert np.max(np.abs(got - ref)) > 0  # a different integrator, not the CS scheme


@VERSIONS
def test_fmpy_cosimulation_of_a_sampled_diagram_is_exact(version):
    flat = source("servo").flatten()
    n = 200
    x, expected_angle, expected_x = flat.x0, [], []
    for k in range(n + 1):
        x_next, y, _ = flat.evaluate(k * flat.sample_time, x)
        expected_angle.append(y[0])
        expected_x.append(x)
        x = x_next
    res = simulate_fmu(str(built("servo", version).path), stop_time=n * flat.sample_time,
                       output_interval=flat.sample_time,
                       output=["angle", "hold.x", "plant.x.theta", "plant.x.omega"])
    assert np.array_equal(res["angle"], expected_angle)
    got = np.column_stack([res["hold.x"], res["plant.x.theta"], res["plant.x.omega"]])
    assert np.array_equal(got, np.array(expected_x))


@VERSIONS
def test_model_without_inputs_and_outputs(version, tmp_path):
    from toolkit import Model
    from toolkit.fmi.export import build_fmu

    m = Model("Decay", "x' = -k x")
    k = m.parameter("k", 2.0, unit="1/s")
    x = m.state("x", start=1.0)
    m.der(x, -k * x)
    path = build_fmu(m.finalize(), version, tmp_path).path
    assert validate_fmu(str(path)) == []
    for kind, tolerance in (("CoSimulation", 1e-13), ("ModelExchange", 1e-8)):
        res = simulate_fmu(str(path), fmi_type=kind, stop_time=1.0, output_interval=0.01,
                           relative_tolerance=1e-10, output=["x"])
        assert abs(res["x"][-1] - np.exp(-2.0)) <= tolerance


def _casadi_import(version, tmp_path):
    """DaeBuilder on the unzipped FMU, without sources/ so it can only call the binary.

    ``debug`` makes CasADi instantiate with loggingOn, so the FMU's call trace (category
    logCalls) shows which FMI functions CasADi uses.
    """
    folder = unpack_fmu(built("cart_pole", version).path, tmp_path / f"cart_pole{version}")
    shutil.rmtree(folder / "sources")
    return ca.DaeBuilder("plant", str(folder), {"debug": True})


@VERSIONS
def test_casadi_import_gives_the_symbolic_rhs_and_jacobian(version, tmp_path, capfd):
    plant = source("cart_pole")
    dae = _casadi_import(version, tmp_path)
    assert dae.x() == [v.name for v in plant.states]
    assert dae.u() == [v.name for v in plant.inputs]
    assert dae.p() == list(plant.parameters)
    assert dae.y() == [v.name for v in plant.outputs]
    f = dae.create("f", ["x", "u", "p"], ["ode", "y"])
    jac = f.factory("plant_jacobian", ["x", "u", "p"], ["jac:ode:x", "jac:ode:u", "jac:y:x", "jac:y:u"])
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u = rng.normal(size=plant.nx), rng.normal(size=plant.nu)
        p = plant.p * (1 + 0.1 * rng.random(plant.p.size))
        xdot, y = (np.asarray(v).ravel() for v in f(x, u, p))
        assert np.allclose(xdot, np.asarray(plant.ode(0, x, u, p)).ravel(), rtol=1e-14, atol=1e-14)
        assert np.allclose(y, np.asarray(plant.out(0, x, u, p)).ravel(), rtol=1e-14, atol=1e-14)
        got = [np.asarray(v) for v in jac(x, u, p)]
        want = [np.asarray(v) for v in (*plant.ode_jac(0, x, u, p), *plant.out_jac(0, x, u, p))]
        for g, w in zip(got, want):
            # Exact to round-off: CasADi uses our AD, finite differences would be ~1e-8 off.
            assert np.allclose(g, w, rtol=1e-12, atol=1e-12)
    assert f"fmi{version}GetDirectionalDerivative(" in capfd.readouterr().out


def test_casadi_import_uses_the_fmi3_adjoint(tmp_path, capfd):
    plant = source("cart_pole")
    dae = _casadi_import(3, tmp_path)
    f = dae.create("f", ["x", "u", "p"], ["ode"])
    rev = f.reverse(1)
    rng = np.random.default_rng(4)
    x, u, seed = rng.normal(size=plant.nx), rng.normal(size=plant.nu), rng.normal(size=plant.nx)
    xdot = f(x, u, plant.p)
    x_bar, u_bar, _ = rev(x, u, plant.p, xdot, seed)
    want_x, want_u = plant.ode_adj(0, x, u, plant.p, seed)
    assert np.allclose(np.asarray(x_bar).ravel(), np.asarray(want_x).ravel(), rtol=1e-12,
                       atol=1e-12)
    assert np.allclose(np.asarray(u_bar).ravel(), np.asarray(want_u).ravel(), rtol=1e-12,
                       atol=1e-12)
    assert "fmi3GetAdjointDerivative(" in capfd.readouterr().out
