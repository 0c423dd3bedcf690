"""Co-simulation with FMUs none of our code wrote (CasADi's DaeBuilder, pythonfmu), closed around
our compiled PI controller, in the fixed-step master and in fmucontainer.

The foreign FMUs and their known defects: ``tests/foreign_fmus.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from foreign_fmus import (DAMPING, MASS, STIFFNESS, X0, casadi_plant, controller_file,
                          loop_file, pythonfmu_plant)
from toolkit.cli import main
from toolkit.errors import FmiError
from toolkit.fmi.connections import (agreement, container_obstacle, load_connections,
                                     open_setup, run_container, run_master)
from toolkit.fmi.cosim import SampledSource, cosimulate
from toolkit.fmi.foreign import ModelExchangeParticipant, open_fmu
from toolkit.packages import build_diagram, load_file
from toolkit.simulation import simulate



@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """One folder with both foreign FMUs and pi.py, shared by the module's tests."""
    path = tmp_path_factory.mktemp("foreign")
    casadi_plant(path / "casadi")
    pythonfmu_plant(path)
    controller_file(path)
    (path / "msd_casadi.fmu").write_bytes((path / "casadi" / "msd_casadi.fmu").read_bytes())
    return path


def monolithic(folder, duration=2.0):
    """The same loop in one compiled diagram (our plant written with the Model API)."""
    flat = load_file(f"{folder / 'pi.py'}:closed_loop").diagram("closed_loop").flatten()
    return simulate(flat, duration=duration, progress=False,
                    record={"plant.x": "plant.pos", "plant.v": "plant.vel", "ctrl.F": "force.y"})


def test_casadi_model_exchange_plant_under_our_pi_matches_the_monolithic_run(folder):
    setup = load_connections(loop_file(folder, folder / "msd_casadi.fmu"))
    opened = open_setup(setup, build_diagram)
    plant = opened.participants[0]
    assert isinstance(plant, ModelExchangeParticipant) and plant.state_names == ("x", "v")
    assert not plant.feedthrough  # from CasADi's ModelStructure: x, v depend on the states
    master = run_master(opened, progress=False)
    mono = monolithic(folder)
    diffs = agreement(master, mono)
    print("CasADi ME plant + compiled PI vs monolithic:", diffs)
    # Same RK4 at the same step, inputs held over the same sample, same evaluation order: the
    # two differ only by round-off of separately generated C (measured: 0 here, bit-identical).
    # The loop moves x from 0.2 m to about 0.46 m, so 1e-12 m is round-off, not dynamics.
    assert set(diffs) == {"plant.x", "plant.v", "ctrl.F"}
    assert max(diffs.values()) <= 1e-12
    assert abs(master["plant.x"][-1, 0] - X0) > 0.2  # the controller did move the mass
    # fmucontainer embeds Co-Simulation FMUs only: the command says so and runs the master.
    assert "Model Exchange" in container_obstacle(opened)


def _exact_step_response(t, force=1.0):
    """x(t) of the mass-spring-damper from x(0) = X0, v(0) = 0 under constant F [m]."""
    wn, zeta = np.sqrt(STIFFNESS / MASS), DAMPING / (2 * np.sqrt(STIFFNESS * MASS))
    wd, xs = wn * np.sqrt(1 - zeta ** 2), force / STIFFNESS
    a = X0 - xs
    return xs + np.exp(-zeta * wn * t) * (a * np.cos(wd * t) + zeta * wn * a / wd * np.sin(wd * t))


@pytest.mark.parametrize("substeps", [1, 4])
def test_model_exchange_rk4_is_fourth_order_and_equals_our_rk4_with_substeps(folder, substeps):
    from toolkit.open_loop import simulate_model

    step, n = 0.05, 40  # coarse on purpose: the integration error must be visible

    def run(h, count):
        plant = open_fmu("plant", folder / "msd_casadi.fmu", substeps=substeps)
        force = SampledSource("force", np.ones(count), ["F"])
        return cosimulate([plant, force], [("force.F", "plant.F")], step_size=h, n_steps=count,
                          progress=False)

    coarse, fine = run(step, n), run(step / 2, 2 * n)
    exact = _exact_step_response(coarse.time)
    err_coarse = np.max(np.abs(coarse["plant.x"][:, 0] - exact))
    err_fine = np.max(np.abs(fine["plant.x"][::2, 0] - exact))
    print(f"substeps={substeps}: RK4 error {err_coarse:.3g} m at H={step}, {err_fine:.3g} m at "
          f"H/2, ratio {err_coarse / err_fine:.1f}")
    assert 12 < err_coarse / err_fine < 20  # O(h^4): halving the step divides it by ~16
    # The same scheme as our diagrams' RK4 with the same substeps: round-off apart.
    mono = load_file(f"{folder / 'pi.py'}:msd").model("msd")
    ours = simulate_model(mono, duration=step * n, sample_time=step, inputs={"F": 1.0},
                          substeps=substeps)
    assert np.max(np.abs(coarse["plant.x"][:, 0] - ours["x"].ravel())) <= 1e-14
    assert np.max(np.abs(coarse["plant.v"][:, 0] - ours["v"].ravel())) <= 1e-14


def test_casadi_defects_are_refused_by_our_checks_not_hidden(folder, tmp_path):
    raw = casadi_plant(tmp_path / "raw", repaired=False)
    with pytest.raises(FmiError, match=r"fails fmpy's validator: .*__assign__der\(x\)__.*"
                                        r"not a legal variable name"):
        open_fmu("plant", raw)
    # CasADi's binary crashes on value references it does not know, and gives `time` one:
    # the master never reads it (time is the result's axis), it refuses to record it.
    plant = open_fmu("plant", folder / "msd_casadi.fmu")
    with pytest.raises(FmiError, match="no variable 'time'"):
        plant.locate("time")


def test_pythonfmu_plant_runs_in_the_master_and_in_fmucontainer_with_the_same_result(folder):
    setup = load_connections(loop_file(folder, folder / "MsdPlant.fmu"))
    opened = open_setup(setup, build_diagram)
    assert [p.kind for p in opened.participants] == ["fmu", "compiled"]
    assert container_obstacle(opened) is None
    master = run_master(opened, progress=False)
    container = run_container(open_setup(setup, build_diagram), folder / "container")
    assert container.metadata["engine"] == "fmucontainer via fmpy"
    assert container.metadata["order"] == ["ctrl", "plant"]
    diffs = agreement(master, container)
    print("pythonfmu plant + PI, master vs fmucontainer:", diffs)
    # The container steps our PI's FMU (held outputs) then the plant, with the values the
    # master hands over: the same arithmetic, so round-off at most (measured: 0).
    # plant.steps is the plant's Integer output: recorded, in the container too.
    assert set(diffs) == {"plant.x", "plant.v", "plant.steps", "ctrl.F"}
    assert max(diffs.values()) <= 1e-12
    # Both are the closed loop, not a plant left alone: the monolithic run agrees too (the
    # pythonfmu plant's RK4 is ours, written in Python: round-off of a different evaluation).
    assert max(agreement(master, monolithic(folder)).values()) <= 1e-12
    assert abs(container["plant.x"][-1, 0] - X0) > 0.2


def test_cli_runs_a_connection_file_in_master_and_container(folder, tmp_path, capsys):
    loop = loop_file(folder, folder / "MsdPlant.fmu", name="cli_loop.toml", stop_time=0.5)
    assert main(["cosim", str(loop), "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "plant (fmu), ctrl (compiled)" in out
    assert "max |master - fmucontainer|" in out
    rows = {line.split()[0]: float(line.split()[1]) for line in out.splitlines()
            if line.strip().startswith(("plant.", "ctrl."))}
    assert set(rows) == {"plant.x", "plant.v", "plant.steps", "ctrl.F"} and max(rows.values()) <= 1e-12
    assert (tmp_path / "cli_loop_cosim.npz").is_file()
    assert (tmp_path / "cli_loop_cosim.csv").is_file()


def test_cli_takes_an_fmu_as_an_fmu(folder, tmp_path, capsys):
    code = main(["cosim", str(folder / "msd_casadi.fmu"), "--duration", "0.2", "--out",
                 str(tmp_path), "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "UTF-8" not in captured.err + captured.out
    assert "msd_casadi (fmu-me)" in captured.out
    assert "fmucontainer: not run: participant 'msd_casadi' is a Model Exchange FMU" in captured.out
    # An invalid FMU alone is refused in one line naming it, unless asked to run it anyway.
    assert main(["cosim", str(folder / "MsdPlant.fmu"), "--duration", "0.1", "--out",
                 str(tmp_path), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "MsdPlant.fmu fails fmpy's validator" in err
    assert main(["cosim", str(folder / "MsdPlant.fmu"), "--duration", "0.1", "--no-validate",
                 "--out", str(tmp_path), "--no-progress"]) == 0


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_interface_of_our_own_fmu_in_both_fmi_versions(folder, tmp_path, version):
    """The Model Exchange path for FMI 2.0 and 3.0, on our exported plant (ME + CS): the
    master's RK4 over its ME interface equals our simulation; a start value of a state is set
    through the continuous-state vector."""
    from toolkit.fmi.export import build_fmu
    from toolkit.open_loop import simulate_model

    model = load_file(f"{folder / 'pi.py'}:msd").model("msd")
    fmu = build_fmu(model, version, tmp_path).path
    plant = open_fmu("plant", fmu, interface="ME", start={"x": 0.35, "k": 6.0}, substeps=2)
    assert isinstance(plant, ModelExchangeParticipant)
    assert plant.fmi_version.startswith(str(version))
    force = SampledSource("force", np.full(500, 0.5), ["F"])
    res = cosimulate([plant, force], [("force.F", "plant.F")], step_size=2e-3, n_steps=500,
                     record={"x": ("plant", "x"), "v": ("plant", "v")}, progress=False)
    ours = simulate_model(model, duration=1.0, sample_time=2e-3, inputs={"F": 0.5},
                          start={"x": 0.35}, parameters={"k": 6.0}, substeps=2)
    assert res["x"][0, 0] == 0.35
    assert np.max(np.abs(res["x"] - ours["x"])) <= 1e-14
    assert np.max(np.abs(res["v"] - ours["v"])) <= 1e-14
