"""FMUs none of our code wrote, built in the tests: a CasADi DaeBuilder plant (FMI 3.0 Model
Exchange) and a pythonfmu plant (FMI 2.0 Co-Simulation), both a mass–spring–damper

    dx/dt = v,   dv/dt = (F − k·x − c·v) / m,

and the files a connection file names: a PI controller (library blocks, FILE.py:FACTORY) and the
same loop written with our Model API for the monolithic reference.

Known defects of the foreign tools (CasADi 3.8.2, pythonfmu 0.7.0), worked around here and not
by relaxing the toolkit's checks:

* CasADi names two local variables ``__assign__der(x)__``: illegal under the structured naming
  convention it declares, so fmpy's validator (which the toolkit runs on every foreign FMU)
  rejects it. :func:`casadi_plant` renames them in the test (``repaired=True``).
* CasADi gives ``time`` the value reference 4294967295 and its binary crashes (no error status)
  on a value reference it does not know; the toolkit never reads ``time`` from an FMU (the
  result has its own time axis) and only calls declared value references.
* pythonfmu writes no ``InitialUnknowns`` (fmpy's validator rejects that) and no output
  dependencies (so every output may depend on every input): the connection files say
  ``validate = false`` and ``feedthrough = false`` for it.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import casadi as ca
from fmpy import __file__ as _fmpy_file

#: Plant numbers shared by every variant [kg, N/m, N.s/m, m].
MASS, STIFFNESS, DAMPING, X0 = 1.0, 4.0, 0.5, 0.2
SAMPLE_TIME = 1e-3

PYTHONFMU_SCRIPT = '''
from pythonfmu import Fmi2Causality, Fmi2Variability, Fmi2Slave, Integer, Real


class MsdPlant(Fmi2Slave):
    author = "toolkit tests"
    description = "mass-spring-damper, one classic RK4 step per communication step"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.m, self.k, self.c = {m!r}, {k!r}, {c!r}
        self.x, self.v, self.F, self.steps = {x0!r}, 0.0, 0.0, 0
        for name in ("m", "k", "c"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        self.register_variable(Real("F", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        self.register_variable(Real("v", causality=Fmi2Causality.output))
        self.register_variable(Integer("steps", causality=Fmi2Causality.output))

    def f(self, x, v):
        return v, (self.F - self.k * x - self.c * v) / self.m

    def do_step(self, current_time, step_size):
        h = step_size
        k1 = self.f(self.x, self.v)
        k2 = self.f(self.x + h / 2 * k1[0], self.v + h / 2 * k1[1])
        k3 = self.f(self.x + h / 2 * k2[0], self.v + h / 2 * k2[1])
        k4 = self.f(self.x + h * k3[0], self.v + h * k3[1])
        self.x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        self.v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.steps += 1
        return True
'''

CONTROLLER_FILE = '''
"""PI position control with velocity damping, from library blocks:
F = kp·(r − x) + z − kd·v,  z ← z + ki·h·(r − x)."""
import casadi as ca

from toolkit.blocks import Constant, Gain, Inport, Outport, PlantBlock, Sum, UnitDelay
from toolkit.diagram import Diagram
from toolkit.model import Model

H = {h!r}


def _pi(d, x, v, force):
    d.add(Constant("r", 0.5, unit="m"), Sum("e", "+-"), Gain("kp", 20.0), Gain("kd", 4.0),
          Gain("ki_h", 10.0 * H), Sum("acc", "++"), UnitDelay("z", 0.0), Sum("force", "++-"))
    d.connect("r.y", "e.u1"); d.connect(x, "e.u2"); d.connect("e.y", "kp.u", "ki_h.u")
    d.connect(v, "kd.u"); d.connect("ki_h.y", "acc.u1"); d.connect("z.y", "acc.u2")
    d.connect("acc.y", "z.u"); d.connect("kp.y", "force.u1"); d.connect("z.y", "force.u2")
    d.connect("kd.y", "force.u3"); d.connect("force.y", force)


def pi_controller():
    """The PI controller alone: Inports x [m], v [m/s], Outport F [N]."""
    d = Diagram("PiController", H)
    d.add(Inport("x", unit="m"), Inport("v", unit="m/s"), Outport("F", unit="N"))
    _pi(d, "x.y", "v.y", "F.u")
    return d


def pi_vector_input():
    """The PI controller with one Inport xv of width 2 (for the width-mismatch test)."""
    d = Diagram("PiVector", H)
    d.add(Inport("xv", 2, labels=("x", "v")), Outport("F", unit="N"))
    _pi(d, "xv.y[0]", "xv.y[1]", "F.u")
    return d


def msd():
    """The mass-spring-damper with our Model API."""
    m = Model("MassSpringDamper")
    mass = m.parameter("m", {m!r}, unit="kg", min=0.0)
    k = m.parameter("k", {k!r}, unit="N/m")
    c = m.parameter("c", {c!r}, unit="N.s/m")
    x, v = m.state("x", start={x0!r}, unit="m"), m.state("v", unit="m/s")
    F = m.input("F", unit="N")
    m.der(x, v)
    m.der(v, (F - k * x - c * v) / mass)
    return m.finalize()


def closed_loop():
    """The monolithic reference: our plant and the same PI blocks in one diagram."""
    d = Diagram("PiLoop", H)
    d.add(PlantBlock("plant", msd(), inputs={{"F": ["F"]}}, outputs={{"pos": ["x"], "vel": ["v"]}}))
    _pi(d, "plant.pos", "plant.vel", "plant.F")
    return d
'''


@contextlib.contextmanager
def _cwd(folder: Path):
    old = Path.cwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(old)


def casadi_plant(folder: Path, *, repaired: bool = True) -> Path:
    """The mass–spring–damper exported by CasADi's DaeBuilder (FMI 3.0 Model Exchange) into
    ``folder``; ``repaired`` renames CasADi's illegal local names (module doc)."""
    folder.mkdir(parents=True, exist_ok=True)
    dae = ca.DaeBuilder("msd_casadi")
    m = dae.add("m", "parameter", "tunable", {"start": MASS})
    k = dae.add("k", "parameter", "tunable", {"start": STIFFNESS})
    c = dae.add("c", "parameter", "tunable", {"start": DAMPING})
    force = dae.add("F", "input", {"start": 0.0})
    x = dae.add("x", "output", {"start": X0})
    v = dae.add("v", "output", {"start": 0.0})
    dae.eq(dae.der(x), v)
    dae.eq(dae.der(v), (force - k * x - c * v) / m)
    include = Path(_fmpy_file).parent / "c-code"
    with _cwd(folder):  # export_fmu writes into the current folder
        files = dae.export_fmu({"no_warning": True})
        files = dae.compile_fmu(files, {"include_dirs": [str(include)]})
        path = folder / dae.pack_fmu(files, {})
    if repaired:
        _rename_variables(path, {"__assign__der(x)__": "assign_der_x",
                                 "__assign__der(v)__": "assign_der_v"})
    return path


def _rename_variables(path: Path, renames: dict[str, str]) -> None:
    with zipfile.ZipFile(path) as z:
        entries = {info.filename: z.read(info.filename) for info in z.infolist()}
    text = entries["modelDescription.xml"].decode("utf-8")
    for old, new in renames.items():
        assert f'name="{old}"' in text, f"CasADi no longer writes {old}; drop the repair"
        text = text.replace(f'name="{old}"', f'name="{new}"')
    entries["modelDescription.xml"] = text.encode("utf-8")
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries.items():
            z.writestr(name, data)


def pythonfmu_plant(folder: Path) -> Path:
    """The mass–spring–damper as a pythonfmu Co-Simulation FMU (FMI 2.0), built with
    ``pythonfmu build`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / "msd_plant.py"
    script.write_text(PYTHONFMU_SCRIPT.format(m=MASS, k=STIFFNESS, c=DAMPING, x0=X0),
                      encoding="utf-8")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d",
                    str(folder)], check=True, capture_output=True, text=True)
    return folder / "MsdPlant.fmu"


def controller_file(folder: Path) -> Path:
    """``pi.py`` with the factories ``pi_controller``, ``pi_vector_input``, ``msd`` and
    ``closed_loop``."""
    path = folder / "pi.py"
    path.write_text(CONTROLLER_FILE.format(h=SAMPLE_TIME, m=MASS, k=STIFFNESS, c=DAMPING,
                                           x0=X0), encoding="utf-8")
    return path


def loop_file(folder: Path, plant: Path, *, extra: str = "", connections: str | None = None,
              name: str = "loop.toml", stop_time: float = 2.0) -> Path:
    """A connection file closing ``plant`` (an FMU in ``folder``) around ``pi.py``'s PI."""
    foreign = "validate = false\nfeedthrough = false\n" if plant.name == "MsdPlant.fmu" else ""
    wiring = connections if connections is not None else (
        '[[connection]]\nfrom = "{fmu}:x"\nto = "ctrl:x"\n\n'
        '[[connection]]\nfrom = "plant:v"\nto = "ctrl:v"\n\n'
        '[[connection]]\nfrom = "ctrl:F"\nto = "plant:F"\n').format(fmu=plant.name)
    text = (f'description = "a foreign plant under our PI controller"\n'
            f"step_size = {SAMPLE_TIME!r}\nstop_time = {stop_time!r}\n\n"
            f'[[participant]]\nname = "plant"\nfmu = "{plant.name}"\n{foreign}{extra}\n'
            f'[[participant]]\nname = "ctrl"\ndiagram = "pi.py:pi_controller"\n\n{wiring}')
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def line_of(path: Path, needle: str, nth: int = 1) -> int:
    """1-based line of the ``nth`` line of ``path`` containing ``needle``."""
    hits = [i for i, line in enumerate(path.read_text().splitlines(), 1) if needle in line]
    return hits[nth - 1]
