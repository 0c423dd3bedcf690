"""fmucontainer (fmu-manipulation-toolbox) packs FMUs of the toolkit's own small systems; fmpy
simulates the container (toolkit.fmi.container, toolkit.fmi.fmpy_run).

Two sampled FMUs: a set-point source (a constant on an Outport) and the servo loop of
fmu_cases.py, whose set-point input the source drives. Packed in sequential mode, source first,
the servo steps with the source's output of the same step, so the container reproduces the
servo diagram's own run with that set-point. The robot's Fig. 1 container (plant FMU and
controller FMU) is tested in test_wr_fmucontainer.py.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from fmu_cases import built, source
from toolkit.blocks import Constant, Outport
from toolkit.diagram import Diagram
from toolkit.errors import FmiError
from toolkit.fmi.container import pack_container
from toolkit.fmi.export import build_fmu, validate_fmu
from toolkit.fmi.fmpy_run import simulate_with_fmpy

VERSION = 3
SETPOINT, STEPS = 0.5, 120


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    """The FMUs packed: the set-point source and the servo loop (FMI 3.0, Co-Simulation)."""
    dt = source("servo").sample_time
    d = Diagram("setpoint_source", sample_time=dt)
    d.add(Constant("value", SETPOINT), Outport("setpoint", unit="rad"))
    d.connect("value.y", "setpoint.u")
    folder = tmp_path_factory.mktemp("setpoint")
    return {"source": build_fmu(d, VERSION, folder).path, "servo": built("servo", VERSION).path}


@pytest.fixture(scope="module")
def container(parts, tmp_path_factory):
    return pack_container(list(parts.items()), links=[("source.setpoint", "servo.setpoint")],
                          outputs={"angle": "servo.angle"},
                          step_size=source("servo").sample_time, fmi_version=VERSION,
                          out=tmp_path_factory.mktemp("container") / "servo_loop.fmu")


def test_container_packs_both_fmus_in_order(container):
    assert container.path.is_file() and validate_fmu(container.path) == []
    with zipfile.ZipFile(container.path) as zf:
        names = set(zf.namelist())
        config = zf.read("resources/container.txt").decode()
    assert {"resources/00/modelDescription.xml", "resources/01/modelDescription.xml"} <= names
    lines = [line for line in config.splitlines() if not line.startswith("#")]
    assert lines[0].split() == ["0", "0", "1"]  # flags: no threads, no profiling, sequential
    assert float(lines[1]) == source("servo").sample_time
    assert container.order == ("source", "servo") and container.sequential
    rows = container.description.read_text().splitlines()
    assert "LINK;source.fmu;setpoint;servo.fmu;setpoint" in rows


def test_container_simulated_by_fmpy_is_the_servo_run_with_that_setpoint(container):
    flat = source("servo").flatten()
    res = simulate_with_fmpy(container.path, step_size=flat.sample_time, n_steps=STEPS,
                             outputs=["angle"])
    x, expected = flat.x0, []
    for k in range(STEPS + 1):
        x_next, y, _ = flat.evaluate(k * flat.sample_time, x, [SETPOINT])
        expected.append(float(y[0]))
        x = x_next
    got = np.asarray(res["angle"]).ravel()
    assert got.shape == (STEPS + 1,)
    assert np.max(np.abs(got - expected)) <= 1e-12
    assert abs(got[-1] - got[0]) > 1e-2  # the loop really moves towards the set-point


def test_pack_container_errors(parts, tmp_path):
    fmus = [("servo", parts["servo"])]
    with pytest.raises(FmiError, match="container link 'source.setpoint': write 'fmu.variable' "
                       "with fmu one of servo"):
        pack_container(fmus, links=[("source.setpoint", "servo.setpoint")], outputs={},
                       step_size=1e-2, fmi_version=3, out=tmp_path / "c.fmu")
    with pytest.raises(FmiError, match="container: FMU 'plant': .*nowhere.fmu does not exist"):
        pack_container([("plant", tmp_path / "nowhere.fmu")], links=[], outputs={},
                       step_size=1e-2, fmi_version=3, out=tmp_path / "c.fmu")
    with pytest.raises(FmiError, match="container FMI version must be 2 or 3, got 1"):
        pack_container(fmus, links=[], outputs={}, step_size=1e-2, fmi_version=1,
                       out=tmp_path / "c.fmu")
    # An output the embedded FMU does not have: the tool logs an error, the build fails.
    with pytest.raises(FmiError, match="fmucontainer could not pack servo.*log:"):
        pack_container(fmus, links=[], outputs={"y": "servo.no_such_port"}, step_size=1e-2,
                       fmi_version=3, out=tmp_path / "c.fmu")
    assert not (tmp_path / "c.fmu").exists()
