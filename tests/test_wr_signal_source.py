"""Recorded signals of the robot's Fig. 1 diagram: their units and descriptions from the port
declarations reach the run, its CSV, the FMU and the co-simulation (the engine's part is checked on
a small diagram in test_signal_source.py)."""

import dataclasses

import numpy as np
import pytest
from test_signal_source import _csv_docs, _fmu_outputs

from toolkit.errors import ScenarioError
from toolkit.models.wheeled_robot.control import cosim
from toolkit.models.wheeled_robot.control import fig1
from toolkit.result import SignalInfo
from toolkit.simulation import simulate_python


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
