"""The Fig. 1 co-simulation (plant FMU + controller) of the robot's package (moved from
test_cosim.py, issue 19; the master itself is tested there on the cart-pole).

Tolerance of the closed-loop comparisons, per signal: ``|cosim - monolithic| <= REL * max(1,
max|monolithic|)`` with ``REL = 1e-9``. Why: with the master's ordering both runs perform the same
arithmetic on the same values in the same order, so what remains is round-off of separately
generated C (measured: 0 with the compiled controller; with the controller FMU at most ~5e-14
relative, e.g. 1.1e-12 N.m on |τ| <= 27.5 N.m over 2 s of E4, because the FMU evaluates its
outputs at its own time t_k-1 + H, one ulp from t0 + k·H). REL leaves four orders of headroom
for other compilers and flags, and sits five orders below what one sample of delay in the loop
does (measured 2.5e-4 m on Z, 0.61 N.m on τ: :func:`test_tolerance_detects_one_sample_of_delay`).
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from toolkit.blocks import Inport
from toolkit.cli import main
from toolkit.errors import DiagramError, FmiError, ScenarioError
from toolkit.fmi.cosim import DiagramParticipant, FmuParticipant, compare_results, cosimulate
from toolkit.models.wheeled_robot.control import cosim
from toolkit.models.wheeled_robot.control import fig1
from toolkit.result import SimResult

from test_cosim import DT

#: Relative round-off tolerance of co-simulation against the monolithic run (module docstring).
REL = 1e-9
SCENARIO, CONTROLLER, DURATION = "E4", "enn_fpd", 2.0


def within_round_off(diffs: dict[str, float], reference: SimResult) -> dict[str, float]:
    """The signals whose difference exceeds the tolerance (empty: all within)."""
    return {name: d for name, d in diffs.items()
            if d > REL * max(1.0, float(np.max(np.abs(reference[name]))))}


@pytest.fixture(scope="module")
def monolithic():
    return fig1.run(SCENARIO, CONTROLLER, duration=DURATION, progress=False)


def test_cosim_command_writes_nothing_when_interrupted(tmp_path, capsys, monkeypatch):
    # The robot's spelling of the command calls its co-simulation through the module.
    run = cosim.run

    def run_interrupted_after_first_chunk(*args, **kwargs):
        kwargs["on_chunk"] = lambda part: os.kill(os.getpid(), signal.SIGINT)
        return run(*args, **kwargs)

    monkeypatch.setattr(cosim, "run", run_interrupted_after_first_chunk)
    code = main(["cosim", SCENARIO, "--controller", "pd", "--duration", "1", "--out",
                 str(tmp_path), "--no-progress"])
    assert code == 130 and "interrupted" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_cosim_command_interrupted_in_the_monolithic_run_writes_nothing(tmp_path, capsys,
                                                                       monkeypatch):
    run = fig1.run

    def monolithic_interrupted(*args, **kwargs):   # as if Ctrl-C stopped the comparison run
        result = run(*args, **kwargs)
        result.metadata["interrupted"] = True
        return result

    monkeypatch.setattr(fig1, "run", monolithic_interrupted)
    code = main(["cosim", SCENARIO, "--controller", "pd", "--duration", "0.05", "--out",
                 str(tmp_path), "--no-progress"])
    assert code == 130
    assert "no result files (.npz, .csv) were written" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_fig1_with_compiled_controller_matches_monolithic(monolithic):
    res = cosim.run(SCENARIO, CONTROLLER, fmi_version=2, controller_as="compiled",
                    duration=DURATION, progress=False)
    assert res.names == monolithic.names and np.array_equal(res.time, monolithic.time)
    assert res.info == monolithic.info  # the signal contract
    diffs = compare_results(res, monolithic)
    assert within_round_off(diffs, monolithic) == {}, diffs
    assert max(diffs.values()) <= 1e-12  # measured: 0.0 (the same arithmetic, bit for bit)
    meta = res.metadata
    assert meta["controller"] == CONTROLLER and meta["scenario"]["name"] == SCENARIO
    assert meta["controller_as"] == "compiled" and meta["fmi_version"] == 2
    kinds = {p["name"]: p["kind"] for p in meta["cosimulation"]["participants"]}
    assert kinds == {"plant": "fmu", "controller": "compiled"}
    assert meta["cosimulation"]["evaluation_order"] == ["plant", "controller"]


def test_fig1_with_controller_fmu_matches_monolithic(monolithic):
    res = cosim.run(SCENARIO, CONTROLLER, fmi_version=2, controller_as="fmu",
                    duration=DURATION, progress=False)
    diffs = compare_results(res, monolithic)
    assert within_round_off(diffs, monolithic) == {}, diffs
    assert diffs["Z"] <= 1e-12 and diffs["tau"] <= 1e-10  # measured 2e-16 m, 1e-12 N.m
    participants = res.metadata["cosimulation"]["participants"]
    assert [(p["kind"], p["fmi_version"]) for p in participants] == [("fmu", "2.0")] * 2
    assert participants[1]["model_identifier"] == "fig1_E4_controller"
    assert res.metadata["cosimulation"]["evaluation_order"] == ["plant", "controller"]


def delayed_by_one_sample(version: int) -> SimResult:
    """The master's run of Fig. 1 with the plant fed τ_k-1 (the held output) instead of τ_k."""
    build = fig1.assemble(SCENARIO, CONTROLLER)
    flat = cosim.controller_flat(build)
    x0, p = cosim.controller_vectors(build, flat)
    plant = FmuParticipant("plant", cosim.plant_fmu(build, version),
                           start=cosim.plant_start(build))
    controller = DiagramParticipant("controller", flat, x0=x0, p=p)
    return cosimulate([plant, controller], cosim.connections(build, flat, held=True),
                      step_size=DT, duration=DURATION, record=cosim._record(build),
                      progress=False)


@pytest.mark.parametrize("scenario, controller, overrides", [
    ("E1", "pd", {}),  # no obstacle: no clearance signal
    ("E3rc", "fpd", {"plant_variant": "paper", "substeps": 2}),  # fixed_step = T_s / 2
])
def test_other_structures_co_simulate_exactly(scenario, controller, overrides):
    res = cosim.run(scenario, controller, fmi_version=3, duration=0.3, overrides=overrides,
                    progress=False)
    monolithic = fig1.run(scenario, controller, duration=0.3, overrides=overrides,
                          progress=False)
    assert res.names == monolithic.names
    diffs = compare_results(res, monolithic)
    assert max(diffs.values()) <= 1e-12, diffs  # measured: 0.0
    plant = res.metadata["cosimulation"]["participants"][0]
    assert plant["start_values"] > 0
    assert res.metadata["scenario"]["options"]["substeps"] == overrides.get("substeps", 1)


def test_tolerance_detects_one_sample_of_delay(monolithic):
    """Feeding the plant τ_k-1 instead of τ_k must fail the tolerance."""
    failing = within_round_off(compare_results(delayed_by_one_sample(2), monolithic),
                               monolithic)
    assert {"Z", "tau", "q", "wheel_rates", "F"} <= set(failing)
    assert failing["Z"] > 1e-5 and failing["tau"] > 1e-2  # measured 2.5e-4 m, 0.61 N.m


def test_controller_diagram_cuts_the_plant_out():
    build = fig1.assemble(SCENARIO, "pd")
    d = cosim.controller_diagram(build)
    assert fig1.PLANT not in d.blocks
    assert isinstance(d.blocks["Z"], Inport) and isinstance(d.blocks["wheel_rates"], Inport)
    flat = cosim.controller_flat(build)
    assert flat.inputs.component_names() == ["Z.x", "Z.y", "Z.phi", "wheel_rates.R",
                                             "wheel_rates.L"]
    outports = flat.outputs.names()
    signals = list(cosim.controller_signals(build))
    assert list(cosim.plant_signals(build)) == ["Z", "q", "wheel_rates"]
    assert set(signals) | {"Z", "q", "wheel_rates"} == set(build.diagram.recorded)
    assert outports[:3] == ["tau", "tau_held", "Z_d"]  # tau (to the plant) is also recorded
    assert outports == [name + held for name in dict.fromkeys(["tau", *signals])
                        for held in ("", "_held")]
    # The held output is the direct one a sample later (what fmucontainer reads after a step).
    x0, p = cosim.controller_vectors(build, flat)
    u = np.array([0.05, 0.02, 0.8, 0.3, 0.2])
    tau, held = flat.outputs["tau"], flat.outputs["tau_held"]
    x1, y0, _ = flat.evaluate(0.0, x0, u, p)
    _, y1, _ = flat.evaluate(DT, x1, u, p)
    assert np.any(y0[tau.start:tau.stop] != 0)
    assert np.array_equal(y1[held.start:held.stop], y0[tau.start:tau.stop])
    assert np.array_equal(y0[held.start:held.stop], [0.0, 0.0])
    assert cosim.connections(build, flat)[-2:] == [("controller.tau.R", "plant.tau_R"),
                                                   ("controller.tau.L", "plant.tau_L")]


def test_plant_block_names_the_variables_behind_its_ports():
    plant = fig1.assemble(SCENARIO, "pd").diagram.blocks[fig1.PLANT]
    assert plant.output_variables("Z") == ("x_task", "y_task", "phi_task")
    assert plant.output_variables("q") == ("x_axle", "y_axle", "phi", "theta_R", "theta_L")
    assert plant.input_variables("tau") == ("tau_R", "tau_L")
    with pytest.raises(DiagramError, match="block 'plant' has no output 'Zd'.*did you mean 'Z'"):
        plant.output_variables("Zd")
    with pytest.raises(DiagramError, match="block 'plant' has no input 'torque'"):
        plant.input_variables("torque")


def test_cosim_command_writes_the_run_and_prints_differences(tmp_path, capsys):
    code = main(["cosim", SCENARIO, "--controller", "pd", "--fmi", "3", "--duration", "0.3",
                 "--out", str(tmp_path), "--no-progress", "--rerun", "save"])
    out, err = capsys.readouterr()
    assert code == 0, err
    stem = tmp_path / f"{SCENARIO}_pd_cosim"
    result = SimResult.load(stem.with_suffix(".npz"))
    assert len(result) == 300
    assert result.info == fig1.build_diagram(SCENARIO, "pd").recorded_info()
    assert result.metadata["engine"] == "cosimulation"
    assert result.metadata["cosimulation"]["participants"][0]["fmi_version"] == "3.0"
    assert stem.with_suffix(".csv").read_text().startswith("# scenario_name = E4")
    assert stem.with_suffix(".rrd").stat().st_size > 0
    assert "co-simulation of the plant FMU (FMI 3.0) with the controller compiled" in out
    rows = {line.split()[0]: float(line.split()[1]) for line in out.splitlines()
            if line.startswith("  ") and not line.strip().startswith("signal")}
    assert set(rows) == set(result.names)
    monolithic = fig1.run(SCENARIO, "pd", duration=0.3, progress=False)
    assert within_round_off(rows, monolithic) == {}
    assert f"wrote {stem.with_suffix('.npz')}" in out


def test_cosim_recording_has_the_layout_of_the_scenarios_simulate_recording(tmp_path, capsys,
                                                                             monkeypatch):
    """Both robot spellings stream into Rerun with the same layout (whatever the package's is)."""
    from toolkit import runs as commands   # record_run makes every run's sink

    layouts = {}
    real = commands.sink_from_args

    def recording_sink(args, path, layout=None):
        layouts[path.stem] = layout
        return real(args, path, layout)

    monkeypatch.setattr(commands, "sink_from_args", recording_sink)
    for command in ("simulate", "cosim"):
        assert main([command, SCENARIO, "--controller", "pd", "--duration", "0.01", "--out",
                     str(tmp_path / command), "--no-progress", "--rerun", "save"]) == 0
    capsys.readouterr()
    assert set(layouts) == {f"{SCENARIO}_pd", f"{SCENARIO}_pd_cosim"}
    assert len({id(layout) for layout in layouts.values()}) == 1, layouts


def test_cosim_command_reports_bad_choices(tmp_path, capsys):
    assert main(["cosim", SCENARIO, "--controller-as", "container", "--out",
                 str(tmp_path)]) == 1
    assert "controller-as 'container' is not one of compiled, fmu" in capsys.readouterr().err
    assert main(["cosim", SCENARIO, "--controller", "pid", "--out", str(tmp_path)]) == 1
    assert "unknown controller 'pid'" in capsys.readouterr().err
    # Neither a setup nor a name the robot's package answers to: its names, the nearest first.
    assert main(["cosim", "E44", "--controller", "pd", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("toolkit cosim: error: SETUP 'E44' is not a connection file (.toml "
                          "with [[participant]] tables), an SSP system (.ssp) or an .fmu file, "
                          "nor a name a model "
                          "package answers to (wheeled_robot: E1, E2, ") and err.count("\n") == 1
    assert err.endswith("(did you mean 'E4'?)\n")
    assert not any(tmp_path.iterdir())  # nothing written


def test_model_layer_errors():
    with pytest.raises(ScenarioError, match="controller-as 'fmux' is not one of compiled, fmu"
                       ".*did you mean 'fmu'"):
        cosim.check_controller_as("fmux")
    with pytest.raises(FmiError, match="FMI version must be 2 or 3, got 4"):
        cosim.check_fmi_version(4)
    build = fig1.assemble(SCENARIO, "pd", {"integrator": "euler"})
    with pytest.raises(FmiError, match="plant FMU integrates with RK4, but the scenario's option "
                       "integrator = 'euler'"):
        cosim.plant_fmu(build, 3)
