"""One source of truth for recorded signals: names from ``Diagram.record``, components, units and
descriptions from the declaration of the port they record. The SimResult, the CSV header and the
FMU outputs all follow a change there, with no other edit.
"""

import dataclasses

import numpy as np
import pytest

from toolkit.blocks import Constant, Gain
from toolkit.diagram import Diagram
from toolkit.errors import ScenarioError
from toolkit.fmi.description import system_from_diagram
from toolkit.models.wheeled_robot.control import cosim
from toolkit.models.wheeled_robot.control import fig1
from toolkit.result import SignalInfo
from toolkit.simulation import simulate_python


def _csv_docs(result, path) -> dict[str, str]:
    """``{column: its '#' documentation line}`` of the CSV file ``result`` writes."""
    lines = result.to_csv(path).read_text().splitlines()
    docs = [line for line in lines if line.startswith("# ") and ": " in line]
    return {line[2:].split(": ", 1)[0]: line for line in docs}


def _fmu_outputs(flat) -> dict[str, tuple[str, str]]:
    """``{FMU output name: (unit, description)}`` of the diagram's FMU."""
    return {v.name: (v.unit, v.description) for v in system_from_diagram(flat).outputs}


def _source(unit: str) -> Diagram:
    d = Diagram("source", 0.1)
    d.add(Constant("c", [1.0, 2.0], unit=unit, labels=("x", "y"), description="a position"),
          Gain("g", 3.0, width=2, unit=unit))
    d.connect("c.y", "g.u")
    d.record("pos", "c.y").record("pos_y", "c.y[1]").record("tripled", "g.y")
    return d


@pytest.mark.parametrize("unit", ["m", "mm"])
def test_a_port_unit_reaches_result_csv_and_fmu_with_no_other_edit(unit, tmp_path):
    d = _source(unit)
    flat = d.flatten()
    result = simulate_python(flat, 2, record=flat.recorded)
    assert result.info == d.recorded_info()   # the diagram and its flattened step agree
    assert result.info["pos"] == SignalInfo("pos", ("x", "y"), (unit, unit), "a position")
    assert result.info["pos_y"] == SignalInfo("pos_y", ("y",), (unit,), "a position")
    docs = _csv_docs(result, tmp_path / "run.csv")
    assert docs["pos.x"] == f"# pos.x: a position [{unit}]"
    assert docs["pos_y.y"] == f"# pos_y.y: a position [{unit}]"
    assert docs["tripled.0"].endswith(f"[{unit}]")
    outputs = _fmu_outputs(flat)
    assert outputs["pos.x"] == (unit, "a position") and outputs["pos_y.y"] == (unit, "a position")
    assert outputs["tripled[0]"][0] == unit


def test_the_robot_port_unit_is_the_one_csv_and_fmu_show(tmp_path):
    build = fig1.assemble("E1", "pd")
    switch = build.diagram.blocks[fig1.SWITCH]
    assert build.diagram.recorded["S"] == f"{fig1.SWITCH}.S"
    switch.outputs["S"] = dataclasses.replace(switch.outputs["S"], unit="%")   # the only edit
    flat = build.diagram.flatten()
    x0, p = fig1.run_vectors(build, flat)
    result = simulate_python(flat, 2, x0=x0, p=p, record=flat.recorded)
    assert result.info["S"].units == ("%",) == build.diagram.recorded_info()["S"].units
    assert _csv_docs(result, tmp_path / "run.csv")["S"] == \
        "# S: selection switch: 1 position control, 0 force control [%]"
    assert _fmu_outputs(flat)["S"] == ("%", "selection switch: 1 position control, 0 force control")


def test_a_signal_recorded_on_the_robot_diagram_is_in_the_run_csv_fmu_and_cosim(tmp_path):
    plain = fig1.run("E4", "pd", duration=0.01, progress=False)
    build = fig1.assemble("E4", "pd")
    build.diagram.record("delta", f"{fig1.FORCE_FIELD}.delta")   # nothing else names it
    result = fig1.run(build, "pd", duration=0.01, progress=False)
    expected = SignalInfo("delta", ("",), ("m",), "largest influence-zone penetration")
    assert result.names[-1] == "delta" and result.info["delta"] == expected
    assert result.info == build.diagram.recorded_info()
    assert np.all(result["delta"] >= 0.0)
    assert _csv_docs(result, tmp_path / "run.csv")["delta"] == \
        "# delta: largest influence-zone penetration [m]"
    flat = fig1.experiment(build, "pd").flat
    assert _fmu_outputs(flat)["delta"] == ("m", "largest influence-zone penetration")
    assert "delta" in cosim.controller_signals(build)   # the controller side produces it
    # the same structure and compiled step; only the build that records it has it
    assert "delta" not in plain.names and result.names[:-1] == plain.names
    assert fig1.experiment(fig1.assemble("E4", "pd"), "pd").flat is \
        fig1.experiment("E4", "pd").flat


def test_cosim_refuses_a_recorded_slice_naming_the_whole_port():
    build = fig1.assemble("E1", "pd")
    build.diagram.record("Z_x", f"{fig1.PLANT}.Z[0]")
    with pytest.raises(ScenarioError, match=r"recorded signal 'Z_x' = 'plant.Z\[0\]': a "
                                            r"co-simulation records whole ports; record plant.Z"):
        cosim.plant_signals(build)
