"""Co-simulation master (toolkit.fmi.cosim) and the Fig. 1 co-simulation (plant FMU + controller).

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
import warnings
import zipfile

import numpy as np
import pytest

from toolkit.blocks import Gain, Inport, Outport, PlantBlock
from toolkit.cli import main
from toolkit.diagram import Diagram
from toolkit.errors import DiagramError, FmiError, ScenarioError
from toolkit.fmi.cosim import (DiagramParticipant, FmuParticipant, SampledSource,
                               compare_results, cosimulate, evaluation_order)
from toolkit.fmi.export import build_fmu
from toolkit.models.wheeled_robot.control import cosim
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.model.plant import wheeled_robot_plant
from toolkit.result import SimResult
from toolkit.simulation import simulate

#: Relative round-off tolerance of co-simulation against the monolithic run (module docstring).
REL = 1e-9
SCENARIO, CONTROLLER, DURATION = "E4", "enn_fpd", 2.0
DT = 1e-3


def within_round_off(diffs: dict[str, float], reference: SimResult) -> dict[str, float]:
    """The signals whose difference exceeds the tolerance (empty: all within)."""
    return {name: d for name, d in diffs.items()
            if d > REL * max(1.0, float(np.max(np.abs(reference[name]))))}


@pytest.fixture(scope="module")
def plant():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return wheeled_robot_plant()


@pytest.fixture(scope="module")
def plant_fmus(plant):
    return {v: build_fmu(plant, v).path for v in (2, 3)}


@pytest.fixture(scope="module")
def monolithic():
    return fig1.run(SCENARIO, CONTROLLER, duration=DURATION, progress=False)


def torque_table(n: int) -> np.ndarray:
    k = np.arange(n) * DT
    return np.column_stack([0.5 * np.sin(2 * np.pi * 3 * k) + 0.2,
                            0.4 * np.cos(2 * np.pi * 2 * k) - 0.1])


# -------------------------------------------------------------------------- plant alone
@pytest.mark.parametrize("version", [2, 3])
def test_plant_fmu_stepped_by_fmpy_matches_the_toolkit_simulation(plant, plant_fmus, version):
    """Same held torques per sample: the FMU's doStep and the diagram's RK4 agree to 1e-12."""
    n, x0 = 500, {"x": 0.1, "y": -0.2, "phi": 0.3}
    tau = torque_table(n)
    d = Diagram("plant_alone", DT)
    d.add(Inport("tau", 2, unit="N.m"),
          PlantBlock("plant", plant, x0=x0,
                     outputs={"y": [v.name for v in plant.outputs],
                              "states": [v.name for v in plant.states]}))
    d.connect("tau.y", "plant.u")
    reference = simulate(d.flatten(), n, u=tau, progress=False,
                         record={"x": "plant.states", "y": "plant.y"})

    fmu = FmuParticipant("plant", plant_fmus[version], start=x0 | {"fixed_step": DT})
    source = SampledSource("torque", tau, ["tau_R", "tau_L"], units="N.m")
    res = cosimulate([fmu, source], [("torque.tau_R", "plant.tau_R"),
                                     ("torque.tau_L", "plant.tau_L")],
                     step_size=DT, n_steps=n, progress=False,
                     record={"x": ("plant", [v.name for v in plant.states]),
                             "y": ("plant", list(fmu.outputs))})
    assert np.array_equal(res.time, reference.time)
    assert np.max(np.abs(res["x"] - reference["x"])) <= 1e-12  # measured: 0.0
    assert np.max(np.abs(res["y"] - reference["y"])) <= 1e-12
    assert np.ptp(res["x"][:, 2]) > 0.1  # the torques really turn the robot
    assert res.info["x"].units[:3] == ("m", "m", "rad")
    meta = res.metadata["cosimulation"]
    assert meta["evaluation_order"] == ["plant", "torque"]  # neither has feedthrough
    fmu_meta = meta["participants"][0]
    assert fmu_meta["fmi_version"] == f"{version}.0" and fmu_meta["model_identifier"] == \
        "WheeledRobot" and fmu_meta["kind"] == "fmu"
    assert res.metadata["engine"] == "cosimulation" and res.metadata["n_steps_done"] == n


def test_results_are_deterministic_and_chunked(plant_fmus):
    n = 120
    tau = torque_table(n)
    parts: list[SimResult] = []

    def run(on_chunk=None):
        fmu = FmuParticipant("plant", plant_fmus[3], start={"fixed_step": DT})
        source = SampledSource("torque", tau, ["tau_R", "tau_L"])
        return cosimulate([source, fmu], [("torque.tau_R", "plant.tau_R"),
                                          ("torque.tau_L", "plant.tau_L")],
                          step_size=DT, n_steps=n, progress=False, chunk=50,
                          on_chunk=on_chunk, record={"v": ("plant", ["dtheta_R", "dtheta_L"])})

    first, second = run(parts.append), run()
    assert np.array_equal(first["v"], second["v"])  # bit for bit
    assert [len(p) for p in parts] == [50, 50, 20]
    assert np.array_equal(SimResult.concat(parts)["v"], first["v"])
    assert parts[1].time[0] == pytest.approx(50 * DT)


def test_ctrl_c_stops_between_steps_and_keeps_the_samples():
    source = SampledSource("src", np.arange(1000.0), ["v"])
    gain = gain_participant("g", 2.0)

    def interrupt(part):
        if part.time[0] == 0.0:
            os.kill(os.getpid(), signal.SIGINT)

    res = cosimulate([source, gain], [("src.v", "g.u")], step_size=DT, n_steps=1000,
                     chunk=100, progress=False, on_chunk=interrupt, record={"y": ("g", "y")})
    assert res.metadata["interrupted"] is True and len(res) == 100  # of 1000
    assert res["y"][:, 0].tolist() == (2.0 * np.arange(100)).tolist()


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


# ----------------------------------------------------------------------- Fig. 1 closed loop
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


# ------------------------------------------------------------------------------ command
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


# ------------------------------------------------------------------------------ errors
def gain_participant(name: str, k: float, dt: float = DT) -> DiagramParticipant:
    """A sampled diagram with direct feedthrough: y = k u."""
    d = Diagram(f"gain_{name}", dt)
    d.add(Inport("u"), Gain("k", k), Outport("y"))
    d.connect("u.y", "k.u")
    d.connect("k.y", "y.u")
    return DiagramParticipant(name, d.flatten(), compiled=False)


def test_algebraic_loop_between_participants_is_refused():
    a, b = gain_participant("a", 2.0), gain_participant("b", 0.5)
    with pytest.raises(FmiError, match="algebraic loop between participants a -> b -> a"):
        cosimulate([a, b], [("a.y", "b.u"), ("b.y", "a.u")], step_size=DT, n_steps=3,
                   progress=False)


def test_feedthrough_participants_run_after_their_sources():
    a, b = gain_participant("a", 2.0), gain_participant("b", 3.0)
    source = SampledSource("src", np.arange(4.0), ["v"])
    order = evaluation_order([b, a, source], [])
    assert [x.name for x in (b, a, source)][order[0]] == "src"
    res = cosimulate([b, a, source], [("src.v", "a.u"), ("a.y", "b.u")], step_size=DT,
                     n_steps=4, progress=False, record={"out": ("b", "y")})
    assert res["out"][:, 0].tolist() == [0.0, 6.0, 12.0, 18.0]  # no delay through a and b
    assert res.metadata["cosimulation"]["evaluation_order"] == ["src", "a", "b"]


@pytest.mark.parametrize("connections, match", [
    ([("src.speed", "nobody.u")], "unknown participant 'nobody'"),
    ([("src.sped", "a.u")], "participant 'src' has no output 'sped'.*did you mean 'speed'"),
    ([("a.u", "src.speed")], "has no output 'u'.*'u' is an input: a connection goes from an "
                             "output"),
    ([("src.speed", "a.u"), ("src.speed", "a.u")], "input 'a.u' is already driven by "
                                                   "'src.speed'"),
    ([("a.y", "a.u")], "connects participant 'a' to itself"),
    ([("src.speed",)], "give a pair"),
    ([("srcspeed", "a.u")], "'srcspeed' is not 'participant.variable'"),
])
def test_wiring_errors(connections, match):
    a, source = gain_participant("a", 1.0), SampledSource("src", np.zeros(3), ["speed"])
    with pytest.raises(FmiError, match=match):
        cosimulate([a, source], connections, step_size=DT, n_steps=3, progress=False)


def test_run_parameter_errors():
    a = gain_participant("a", 1.0)
    with pytest.raises(FmiError, match="macro step 0.002 s differs from the sample time 0.001 s"):
        cosimulate([a], step_size=2e-3, n_steps=2, progress=False)
    with pytest.raises(FmiError, match="duration 0.0015 s is not a whole number of macro steps"):
        cosimulate([a], step_size=DT, duration=0.0015, progress=False)
    with pytest.raises(FmiError, match="give exactly one of n_steps"):
        cosimulate([a], step_size=DT, progress=False)
    with pytest.raises(FmiError, match="participant names must be unique; a appear"):
        cosimulate([a, gain_participant("a", 2.0)], step_size=DT, n_steps=1, progress=False)
    with pytest.raises(FmiError, match="step_size must be a positive number"):
        cosimulate([a], step_size=-1.0, n_steps=1, progress=False)
    with pytest.raises(FmiError, match=r"t0: nan is not finite; give a finite number"):
        cosimulate([a], step_size=DT, n_steps=1, t0=float("nan"), progress=False)
    with pytest.raises(FmiError, match=r"record\['x'\]: unknown participant 'b'"):
        cosimulate([a], step_size=DT, n_steps=1, progress=False, record={"x": ("b", "y")})
    with pytest.raises(FmiError, match="participant 'a': no signal 'k.z'"):
        cosimulate([a], step_size=DT, n_steps=1, progress=False, record={"x": ("a", "k.z")})
    with pytest.raises(FmiError, match="participant name 'a.b' must be an identifier"):
        SampledSource("a.b", np.zeros(2), ["v"])
    with pytest.raises(FmiError, match=r"values have shape \(2, 1\), expected \(n_steps, 2\)"):
        SampledSource("s", np.zeros(2), ["v", "w"])
    short = SampledSource("s", np.zeros(2), ["v"])
    with pytest.raises(FmiError, match="the table has 2 rows, fewer than the macro steps"):
        cosimulate([short], step_size=DT, n_steps=3, progress=False)


def test_fmu_participant_errors(plant_fmus, tmp_path):
    with pytest.raises(FmiError, match="FMU .*missing.fmu does not exist; build it first"):
        FmuParticipant("plant", tmp_path / "missing.fmu")
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    with pytest.raises(FmiError, match="junk.fmu is not an FMU"):
        FmuParticipant("plant", junk)
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("readme.txt", "no model description")
    with pytest.raises(FmiError, match="cannot read the model description of .*empty.fmu"):
        FmuParticipant("plant", empty)
    with pytest.raises(FmiError, match="start value for 'phii'.*did you mean 'phi'"):
        FmuParticipant("plant", plant_fmus[3], start={"phii": 0.1})
    with pytest.raises(FmiError, match="start value of 'phi'.*nan is not finite"):
        FmuParticipant("plant", plant_fmus[3], start={"phi": float("nan")})
    with pytest.raises(FmiError, match="has no variable 'Z'"):
        FmuParticipant("plant", plant_fmus[3]).locate("Z")


def test_fmu_refusals_are_reported_with_the_fmus_reason(plant_fmus):
    """A start value the FMU refuses (m < 0) fails at open with the FMU's own message."""
    for version in (2, 3):
        fmu = FmuParticipant("plant", plant_fmus[version], start={"m": -1.0})
        with pytest.raises(FmiError, match=r"participant 'plant' \(WheeledRobot_fmi\d.fmu, FMI "
                           r"\d.0\): setting start values of m failed: .*m.*-1"):
            cosimulate([fmu], step_size=DT, n_steps=2, progress=False)


def test_failed_step_keeps_the_samples_before_it(plant_fmus):
    """A torque that blows the state up: the FMU refuses the step, the master says where."""
    tau = np.zeros((50, 2))
    tau[20:] = [1e308, -1e308]
    fmu = FmuParticipant("plant", plant_fmus[3], start={"fixed_step": DT})
    source = SampledSource("torque", tau, ["tau_R", "tau_L"])
    with pytest.raises(FmiError, match=r"macro step 20 \(t = 0.02 s\): participant 'plant'.*"
                       r"doStep from t = 0.02 s failed: .*became") as info:
        cosimulate([source, fmu], [("torque.tau_R", "plant.tau_R"),
                                   ("torque.tau_L", "plant.tau_L")],
                   step_size=DT, n_steps=50, progress=False,
                   record={"x": ("plant", "x")})
    partial = info.value.partial_result
    assert len(partial) == 20 and np.all(np.isfinite(partial["x"]))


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
