"""Co-simulation master (toolkit.fmi.cosim) on small systems of the toolkit's own: the cart-pole
plant as an FMU (FMI 2.0 and 3.0) driven by a table of forces, and sampled gain diagrams.

The robot's Fig. 1 co-simulation (plant FMU + controller, the ``cosim`` command) is tested in
test_wr_cosim.py.
"""

from __future__ import annotations

import os
import signal
import warnings
import zipfile

import numpy as np
import pytest

from toolkit.blocks import Gain, Inport, Outport, PlantBlock
from toolkit.diagram import Diagram
from toolkit.errors import DiagramError, FmiError
from toolkit.fmi.cosim import (DiagramParticipant, FmuParticipant, SampledSource, cosimulate,
                               evaluation_order)
from toolkit.fmi.export import build_fmu
from toolkit.models.cart_pole.plant import cart_pole_plant
from toolkit.result import SimResult
from toolkit.simulation import simulate

DT = 1e-3
FORCES = ["F", "F_dist"]


@pytest.fixture(scope="module")
def plant():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cart_pole_plant()


@pytest.fixture(scope="module")
def plant_fmus(plant):
    return {v: build_fmu(plant, v).path for v in (2, 3)}


def force_connections() -> list[tuple[str, str]]:
    """The force table drives both force inputs of the cart-pole FMU."""
    return [(f"force.{name}", f"plant.{name}") for name in FORCES]


def force_table(n: int) -> np.ndarray:
    """Forces [N] on the cart (F, F_dist) at the n samples."""
    k = np.arange(n) * DT
    return np.column_stack([0.5 * np.sin(2 * np.pi * 3 * k) + 0.2,
                            0.4 * np.cos(2 * np.pi * 2 * k) - 0.1])


# -------------------------------------------------------------------------- plant alone
@pytest.mark.parametrize("version", [2, 3])
def test_plant_fmu_stepped_by_fmpy_matches_the_toolkit_simulation(plant, plant_fmus, version):
    """Same held forces per sample: the FMU's doStep and the diagram's RK4 agree to 1e-12."""
    n, x0 = 500, {"x": 0.1, "theta": -0.2, "v": 0.3}
    force = force_table(n)
    d = Diagram("plant_alone", DT)
    d.add(Inport("force", 2, unit="N"),
          PlantBlock("plant", plant, x0=x0,
                     outputs={"y": [v.name for v in plant.outputs],
                              "states": [v.name for v in plant.states]}))
    d.connect("force.y", "plant.u")
    reference = simulate(d.flatten(), n, u=force, progress=False,
                         record={"x": "plant.states", "y": "plant.y"})

    fmu = FmuParticipant("plant", plant_fmus[version], start=x0 | {"fixed_step": DT})
    source = SampledSource("force", force, FORCES, units="N")
    res = cosimulate([fmu, source], force_connections(),
                     step_size=DT, n_steps=n, progress=False,
                     record={"x": ("plant", [v.name for v in plant.states]),
                             "y": ("plant", list(fmu.outputs))})
    assert np.array_equal(res.time, reference.time)
    assert np.max(np.abs(res["x"] - reference["x"])) <= 1e-12  # measured: 0.0
    assert np.max(np.abs(res["y"] - reference["y"])) <= 1e-12
    assert np.ptp(res["x"][:, 1]) > 0.1  # the forces really swing the pole
    assert res.info["x"].units == ("m", "rad", "m/s", "rad/s")
    meta = res.metadata["cosimulation"]
    assert meta["evaluation_order"] == ["plant", "force"]  # neither has feedthrough
    fmu_meta = meta["participants"][0]
    assert fmu_meta["fmi_version"] == f"{version}.0" and fmu_meta["model_identifier"] == \
        "CartPole" and fmu_meta["kind"] == "fmu"
    assert res.metadata["engine"] == "cosimulation" and res.metadata["n_steps_done"] == n


def test_results_are_deterministic_and_chunked(plant_fmus):
    n = 120
    force = force_table(n)
    parts: list[SimResult] = []

    def run(on_chunk=None):
        fmu = FmuParticipant("plant", plant_fmus[3], start={"fixed_step": DT})
        source = SampledSource("force", force, FORCES)
        return cosimulate([source, fmu], force_connections(),
                          step_size=DT, n_steps=n, progress=False, chunk=50,
                          on_chunk=on_chunk, record={"v": ("plant", ["v", "omega"])})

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


# ----------------------------------------------------------------------- Fig. 1 closed loop
# ------------------------------------------------------------------------------ command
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
    with pytest.raises(FmiError, match="start value for 'thetaa'.*did you mean 'theta'"):
        FmuParticipant("plant", plant_fmus[3], start={"thetaa": 0.1})
    with pytest.raises(FmiError, match="start value of 'theta'.*nan is not finite"):
        FmuParticipant("plant", plant_fmus[3], start={"theta": float("nan")})
    with pytest.raises(FmiError, match="has no variable 'Z'"):
        FmuParticipant("plant", plant_fmus[3]).locate("Z")


def test_fmu_refusals_are_reported_with_the_fmus_reason(plant_fmus):
    """A start value the FMU refuses (m_cart < 0) fails at open with the FMU's own message."""
    for version in (2, 3):
        fmu = FmuParticipant("plant", plant_fmus[version], start={"m_cart": -1.0})
        with pytest.raises(FmiError, match=r"participant 'plant' \(CartPole_fmi\d.fmu, FMI "
                           r"\d.0\): setting start values of m_cart failed: .*value -1 for "
                           r"m_cart"):
            cosimulate([fmu], step_size=DT, n_steps=2, progress=False)


def test_failed_step_keeps_the_samples_before_it(plant_fmus):
    """A force that blows the state up: the FMU refuses the step, the master says where."""
    force = np.zeros((50, 2))
    force[20:] = [1e308, 1e308]
    fmu = FmuParticipant("plant", plant_fmus[3], start={"fixed_step": DT})
    source = SampledSource("force", force, FORCES)
    with pytest.raises(FmiError, match=r"macro step 20 \(t = 0.02 s\): participant 'plant'.*"
                       r"doStep from t = 0.02 s failed: .*became") as info:
        cosimulate([source, fmu], force_connections(),
                   step_size=DT, n_steps=50, progress=False,
                   record={"x": ("plant", "x")})
    partial = info.value.partial_result
    assert len(partial) == 20 and np.all(np.isfinite(partial["x"]))




def test_plant_block_names_the_variables_behind_its_ports(plant):
    """What the co-simulation wires a plant FMU by: the model variable behind each component."""
    block = PlantBlock("plant", plant, inputs={"force": ["F", "F_dist"]},
                       outputs={"tip": ["tip_x", "tip_y"], "pose": ["x", "theta"]})
    assert block.output_variables("tip") == ("tip_x", "tip_y")
    assert block.output_variables("pose") == ("x", "theta")   # states behind an output port
    assert block.input_variables("force") == ("F", "F_dist")
    with pytest.raises(DiagramError, match="block 'plant' has no output 'tipp'.*did you mean "
                                           "'tip'"):
        block.output_variables("tipp")
    with pytest.raises(DiagramError, match="block 'plant' has no input 'torque'"):
        block.input_variables("torque")
