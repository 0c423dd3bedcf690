"""SSP 1.0 in and out: ``toolkit export-ssp`` writes a connection file as a standard .ssp
(schema-valid, read by FMPy and pyssp-standard), ``toolkit cosim SYSTEM.ssp`` runs one (ours, or
one written by hand), with the results of the connection file."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from foreign_fmus import SAMPLE_TIME, controller_file, line_of
from toolkit.cli import main
from toolkit.errors import FmiError
from toolkit.fmi.connections import load_connections, open_setup, run_master
from toolkit.fmi.ssp import load_ssp, ssp_diagrams
from toolkit.packages import build_diagram

DATA = Path(__file__).parent / "data"
#: The values the loop file sets: one FMU parameter, one diagram parameter.
STIFFNESS, KP = 5.0, 12.0


def loop_toml(folder: Path, plant: Path, name: str = "loop.toml") -> Path:
    text = (f'description = "our plant FMU under the PI diagram"\n'
            f"step_size = {SAMPLE_TIME!r}\nstop_time = 1.0\n\n"
            f'[[participant]]\nname = "plant"\nfmu = "{plant.name}"\n'
            f"[participant.start]\nk = {STIFFNESS!r}\n\n"
            f'[[participant]]\nname = "ctrl"\ndiagram = "pi.py:pi_controller"\n'
            f'[participant.parameters]\n"kp.k" = {KP!r}\n\n'
            '[[connection]]\nfrom = "plant:x"\nto = "ctrl:x"\n\n'
            '[[connection]]\nfrom = "plant:v"\nto = "ctrl:v"\n\n'
            '[[connection]]\nfrom = "ctrl:F"\nto = "plant:F"\n')
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


PLANT_FILE = '''
from toolkit.model import Model


def msd():
    """The mass-spring-damper with its position and velocity as outputs."""
    m = Model("MsdOutputs")
    mass = m.parameter("m", 1.0, unit="kg", min=0.0)
    k = m.parameter("k", 4.0, unit="N/m")
    c = m.parameter("c", 0.5, unit="N.s/m")
    x, v = m.state("x_state", start=0.2, unit="m"), m.state("v_state", unit="m/s")
    F = m.input("F", unit="N")
    m.der(x, v)
    m.der(v, (F - k * x - c * v) / mass)
    m.output("x", x, unit="m")
    m.output("v", v, unit="m/s")
    return m.finalize()
'''


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("ssp")
    controller_file(path)
    (path / "plant.py").write_text(PLANT_FILE, encoding="utf-8")
    assert main(["export-fmu", f"{path / 'plant.py'}:msd", "--fmi", "2", "--out", str(path),
                 "--fixed-step", repr(SAMPLE_TIME)]) == 0
    plant = next(path.glob("*_fmi2.fmu"))
    loop_toml(path, plant)
    return path


@pytest.fixture(scope="module")
def exported(folder):
    assert main(["export-ssp", str(folder / "loop.toml"), "--out", str(folder)]) == 0
    return folder / "loop.ssp"


def run_of(setup, finder):
    return run_master(open_setup(setup, finder), progress=False)


def test_round_trip_equals_the_connection_file(folder, exported):
    direct = run_of(load_connections(folder / "loop.toml"), build_diagram)
    setup = load_ssp(exported)
    via_ssp = run_of(setup, ssp_diagrams(setup))
    assert direct.names == via_ssp.names
    for name in direct.names:
        assert np.array_equal(direct[name], via_ssp[name]), name
    assert np.array_equal(direct.time, via_ssp.time)
