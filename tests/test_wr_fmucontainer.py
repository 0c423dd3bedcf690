"""fmucontainer packs the plant FMU and the controller FMU of Fig. 1; fmpy simulates the container.

fmucontainer's step semantics (fmu-manipulation-toolbox 2.0, ``container.c``): an internal step
from t_k sets each FMU's inputs from the container's buffer, calls its doStep(t_k, H) and only
then copies its outputs into the buffer. Parallel mode (the default) does this for all FMUs at
once, so every link carries the value of the previous step; sequential mode steps the FMUs in
the order of the description, each after the outputs of the previous ones were copied.

Packed in sequential mode, controller first, with the plant fed from the controller's held
outputs (their value after the controller's step from t_k is τ_k), the container applies τ_k
over [t_k, t_k+1] like the monolithic diagram: no delay in the loop, so the comparison with
``fig1.run`` uses the co-simulation tolerance of ``test_wr_cosim.py`` (round-off; measured 0.0).
Packed in parallel mode it feeds the plant τ_k-1: one sample of delay. That run is compared with
the toolkit's master wired the same way (plant fed from the held output), which makes the same
delay, and must differ from the monolithic run beyond the tolerance.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from toolkit.errors import FmiError
from toolkit.fmi.cosim import compare_results, pack_container
from toolkit.fmi.export import validate_fmu
from toolkit.models.wheeled_robot.control import cosim
from toolkit.models.wheeled_robot.control import fig1

from test_wr_cosim import (CONTROLLER, DT, DURATION, SCENARIO, delayed_by_one_sample,
                           within_round_off)

VERSION = 3


@pytest.fixture(scope="module")
def monolithic():
    return fig1.run(SCENARIO, CONTROLLER, duration=DURATION, progress=False)


@pytest.fixture(scope="module")
def container():
    return cosim.pack(SCENARIO, CONTROLLER, fmi_version=VERSION, duration=DURATION)


def test_fmucontainer_packs_both_fmus_in_sequence(container):
    path = container.path
    assert path.is_file() and zipfile.is_zipfile(path)
    assert validate_fmu(path) == []  # fmpy's validator: no problem
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        config = zf.read("resources/container.txt").decode()
        description = zf.read("modelDescription.xml").decode()
    assert {"resources/00/modelDescription.xml", "resources/01/modelDescription.xml",
            f"binaries/x86_64-linux/{path.stem}.so"} <= names
    lines = [line for line in config.splitlines() if not line.startswith("#")]
    assert lines[0].split() == ["0", "0", "1"]  # flags: no threads, no profiling, sequential
    assert float(lines[1]) == DT  # internal step = the sample time
    assert lines[3].split()[0] == "controller.fmu" and lines[6].split()[0] == "plant.fmu"
    assert lines[4] == "fig1_E4_controller" and lines[7] == "WheeledRobot"
    assert 'fmiVersion="3.0"' in description and 'name="plant_x_task"' in description
    assert container.order == ("controller", "plant") and container.sequential
    rows = container.description.read_text().splitlines()
    assert rows[0] == "rule;from_fmu;from_port;to_fmu;to_port"
    assert "LINK;controller.fmu;tau_held.R;plant.fmu;tau_R" in rows
    assert "LINK;plant.fmu;x_task;controller.fmu;Z.x" in rows
    assert any(r.startswith("START;plant.fmu;fixed_step;0.001") for r in rows)


def test_container_simulated_by_fmpy_matches_monolithic(container, monolithic):
    res = cosim.run_container(SCENARIO, CONTROLLER, fmi_version=VERSION, duration=DURATION,
                              container=container)
    assert res.names == monolithic.names and np.array_equal(res.time, monolithic.time)
    assert res.info == monolithic.info
    diffs = compare_results(res, monolithic)
    assert within_round_off(diffs, monolithic) == {}, diffs
    assert max(diffs.values()) <= 1e-12  # measured: 0.0
    assert np.ptp(res["Z"][:, 0]) > 0.3  # the robot drives
    assert res.metadata["container"]["mode"] == "sequential"
    assert res.metadata["engine"] == "fmucontainer via fmpy"


def test_parallel_container_delays_the_loop_by_one_sample(monolithic):
    build = fig1.assemble(SCENARIO, CONTROLLER)
    parallel = cosim.pack(SCENARIO, CONTROLLER, fmi_version=VERSION, duration=DURATION,
                          sequential=False)
    assert parallel.path != cosim.container_path(build, VERSION)
    res = cosim.run_container(SCENARIO, CONTROLLER, fmi_version=VERSION, duration=DURATION,
                              container=parallel)
    # The toolkit's master with the plant fed the same way (τ_k-1) reproduces it ...
    delayed = delayed_by_one_sample(VERSION)
    assert within_round_off(compare_results(res, delayed), delayed) == {}
    # ... and both are a sample late against the monolithic run.
    late = within_round_off(compare_results(res, monolithic), monolithic)
    assert {"Z", "tau", "q", "wheel_rates"} <= set(late)
    assert res.metadata["container"]["mode"] == "parallel"


def test_pack_container_errors(container, tmp_path):
    fmus = [("controller", container.path)]
    with pytest.raises(FmiError, match="container link 'plant.x_task': write 'fmu.variable' "
                       "with fmu one of controller"):
        pack_container(fmus, links=[("plant.x_task", "controller.Z.x")], outputs={},
                       step_size=DT, fmi_version=3, out=tmp_path / "c.fmu")
    with pytest.raises(FmiError, match="container: FMU 'plant': .*nowhere.fmu does not exist"):
        pack_container([("plant", tmp_path / "nowhere.fmu")], links=[], outputs={},
                       step_size=DT, fmi_version=3, out=tmp_path / "c.fmu")
    with pytest.raises(FmiError, match="container FMI version must be 2 or 3, got 1"):
        pack_container(fmus, links=[], outputs={}, step_size=DT, fmi_version=1,
                       out=tmp_path / "c.fmu")
    # An output the embedded FMU does not have: the tool logs an error, the build fails.
    with pytest.raises(FmiError, match="fmucontainer could not pack controller.*log:"):
        pack_container(fmus, links=[], outputs={"y": "controller.no_such_port"}, step_size=DT,
                       fmi_version=3, out=tmp_path / "c.fmu")
    assert not (tmp_path / "c.fmu").exists()
