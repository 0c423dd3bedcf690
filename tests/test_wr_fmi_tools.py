"""The robot's whole Fig. 1 closed loop as an FMU in fmpy (moved from test_fmi_tools.py, issue
19; our FMUs in fmpy and CasADi are tested there on the toolkit's small systems)."""

import fmpy
import numpy as np
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu


def test_fig1_closed_loop_exports_validates_and_cosimulates(tmp_path, capsys):
    """The paper's whole Fig. 1 controller as a sampled FMU (324 states), via the command."""
    from toolkit.cli import main
    from toolkit.models.wheeled_robot.control.fig1 import build_diagram

    from toolkit.models.wheeled_robot.control.fig1 import run

    assert main(["export-fmu", "fig1", "--experiment", "E4", "--controller", "enn_fpd",
                 "--fmi", "3", "--out", str(tmp_path)]) == 0
    # outputs: every recorded signal component (pose, reference, forces, torques, S, ...)
    assert "CoSimulation, 324 states, 0 inputs, 48 outputs" in capsys.readouterr().out
    path = tmp_path / "fig1_E4_fmi3.fmu"
    assert validate_fmu(str(path)) == []
    flat = build_diagram("E4", "enn_fpd").flatten()
    names = ["plant.x.x", "plant.x.y", "plant.x.phi", "enn_position.w[0]", "enn_force.c[3]"]
    columns = [flat.states.component_names().index(n) for n in names]
    n = 150
    outputs = [v.name for v in fmpy.read_model_description(str(path)).modelVariables
               if v.causality == "output"]
    res = simulate_fmu(str(path), stop_time=n * flat.sample_time,
                       output_interval=flat.sample_time, output=names + outputs)
    x, expected = flat.x0, []
    for k in range(n + 1):
        expected.append(x[columns])
        x = flat.evaluate(k * flat.sample_time, x)[0]
    got = np.column_stack([res[name] for name in names])
    assert np.max(np.abs(got - np.array(expected))) <= 1e-12
    assert np.ptp(got[:, 0]) > 0  # the robot moves
    # The outputs at t_k are the signals the toolkit's own (compiled) run records at t_k.
    ran = run("E4", "enn_fpd", duration=n * flat.sample_time, progress=False)
    want = np.column_stack([ran.data[name] for name in flat.recorded])
    fmu = np.column_stack([res[name] for name in outputs])[:n]
    assert outputs[:3] == ["Z.x", "Z.y", "Z.phi"] and "S" in outputs and "clearance.o1" in outputs
    assert want.shape == fmu.shape == (n, 48)
    # measured: identical (0.0); the band allows for round-off of another compiler
    assert np.max(np.abs(fmu - want) / np.maximum(1.0, np.abs(want))) <= 1e-12
