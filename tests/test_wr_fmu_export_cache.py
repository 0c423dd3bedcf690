"""The robot's FMU export compiles its model code once per structure (moved from
test_fmu_export_cache.py, issue 19): an FMU of another placement of the obstacles compiles none
of it, and the E4 FMU given E4_moved's numbers reproduces E4_moved's toolkit run. The same
features are tested on a small servo loop in test_fmu_export_cache.py.
"""

import numpy as np
from fmpy import read_model_description, simulate_fmu

from test_fmu_export_cache import STEPS, _compiled_files, assert_linked_from_cached_code
from test_wr_runtime_parameters import _moved_e4
from toolkit.fmi.export import build_fmu
from toolkit.models.wheeled_robot.control import fig1
from toolkit.simulation import simulate


def test_another_placement_compiles_no_model_code(tmp_path, monkeypatch):
    fig1._FLAT_CACHE.clear()
    e4 = build_fmu(fig1.build_diagram("E4"), 2, tmp_path / "e4")
    fig1._FLAT_CACHE.clear()   # as a fresh process: flattened again, C generated again
    moved_diagram = fig1.build_diagram(_moved_e4())
    calls = _compiled_files(monkeypatch)
    moved = build_fmu(moved_diagram, 2, tmp_path / "moved")
    assert moved.description.model_identifier == "fig1_E4_moved"
    start = assert_linked_from_cached_code(calls, e4, moved)
    # the values differ: the moved obstacle is a parameter start value of the new FMU
    assert start[e4]["force_field.obstacles[0]"] != start[moved]["force_field.obstacles[0]"]


def test_one_fmu_reproduces_another_experiments_run(tmp_path):
    """The E4 FMU (FMI 3.0) given E4_moved's start values gives E4_moved's recorded signals,
    as the toolkit's compiled run records them."""
    fig1._FLAT_CACHE.clear()
    e4, moved = fig1.experiment("E4"), fig1.experiment(_moved_e4())
    assert e4.structure == moved.structure
    fmu = build_fmu(e4.build.diagram, 3, tmp_path).path
    md = read_model_description(str(fmu))
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    dt = moved.flat.sample_time
    got = simulate_fmu(str(fmu), stop_time=(STEPS - 1) * dt, output_interval=dt,
                       output=outputs, start_values=moved.start_values())
    run = simulate(moved.flat, STEPS, x0=moved.x0, p=moved.p, record=moved.flat.recorded,
                   progress=False)
    expected = np.column_stack([run[name].reshape(STEPS, -1) for name in moved.flat.recorded])
    fmu_values = np.column_stack([got[name] for name in outputs])
    assert fmu_values.shape == expected.shape == (STEPS, len(outputs))
    scale = np.maximum(1.0, np.abs(expected))
    assert np.max(np.abs(fmu_values - expected) / scale) <= 1e-12
    # and it is not E4's run
    own = simulate(e4.flat, STEPS, x0=e4.x0, p=e4.p, record=e4.flat.recorded, progress=False)
    assert np.max(np.abs(own["Z"] - run["Z"])) > 1e-3
