"""The wheel is the product: built from the tracked files, installed (not editable) into a fresh
virtual environment, and run from a folder outside the source tree.

How, and why it is honest:

* the wheel is built by ``pip wheel --no-deps`` from a copy of the files ``git ls-files`` lists
  (working-tree contents), so that nothing untracked or left in ``build/`` can slip in. pip
  builds it in an isolated environment: ``[build-system] requires`` setuptools 77 or newer
  (the test environment's own setuptools may be older), from pip's cache or the index;
* its file list must be exactly the tracked files of ``toolkit/``, ``models/`` (as
  ``toolkit/models/``) and ``fmu/`` (as ``toolkit/fmu_runtime/``): every module, scenario,
  parameter set and C file, and nothing else; the build prints no setuptools warning;
* the venv is made by the base interpreter (``sys._base_executable``), without the system's or
  the test environment's packages, and the wheel is installed into it with ``--no-deps``. The
  third-party dependencies (casadi, numpy, fmpy, ...: a gigabyte) are not installed again: a
  ``.pth`` file puts the test environment's site-packages folder *after* the venv's own. A path
  line of a ``.pth`` file only extends ``sys.path``; the ``.pth`` files inside that folder are
  not run, so the editable install's import hook (which maps ``toolkit`` to this checkout) is
  not installed, and ``toolkit`` (module and distribution metadata alike) comes from the venv.
  The test checks it: every ``toolkit`` module a command loads lies in the venv.

Slow-ish (a wheel build, a venv, two compilations: about half a minute), marked ``slow``; it
runs in CI like every other test.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from toolkit.result import SimResult

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
#: Source folder -> where its files land in the wheel.
SHIPPED = {"toolkit/": "toolkit/", "models/": "toolkit/models/", "fmu/": "toolkit/fmu_runtime/"}

DECAY = '''\
"""A user's model in a file of its own: x' = -x / tau from x = 1."""
from toolkit import Model


def decay():
    """First-order decay."""
    m = Model("Decay")
    tau = m.parameter("tau", 0.5, unit="s", min=1e-6, description="time constant")
    x = m.state("x", start=1.0, unit="1", description="the decaying quantity")
    m.der(x, -x / tau)
    m.output("y", 2 * x, unit="1", description="twice x")
    return m.finalize()
'''


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True)
    return [name for name in out.stdout.decode().split("\0") if name]


def shipped_name(tracked: str) -> str | None:
    """Where a tracked file lands in the wheel (None: not shipped)."""
    for folder, target in SHIPPED.items():
        if tracked.startswith(folder):
            return target + tracked[len(folder):]
    return None


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> tuple[Path, str]:
    """(the wheel built from a copy of the tracked files, pip's build log)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for name in tracked_files():
        if (ROOT / name).is_file():   # a tracked file deleted in the working tree is not shipped
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--verbose",
                          "--disable-pip-version-check", "-w", str(tmp / "dist"), str(src)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    (built,) = (tmp / "dist").glob("toolkit-*.whl")
    return built, res.stdout + res.stderr


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv holding the wheel (not editable); third-party packages: see the module doc."""
    where = tmp_path_factory.mktemp("venv") / "venv"
    subprocess.run([sys._base_executable, "-m", "venv", "--without-pip", str(where)],
                   check=True, capture_output=True)
    python = where / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; "
                                "print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    ours = sysconfig.get_paths()["purelib"]   # the test environment's third-party packages
    (site / "zz_test_environment.pth").write_text(ours + "\n")
    res = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                          "--no-deps", "--no-index", "--disable-pip-version-check", "--quiet",
                          str(wheel[0])], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return where


def run_in(venv: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["TOOLKIT_BUILD_DIR"] = str(cwd / "build")
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True)


def test_the_wheel_holds_exactly_the_tracked_modules_and_data(wheel):
    names = {n for n in zipfile.ZipFile(wheel[0]).namelist() if ".dist-info/" not in n}
    expected = {shipped_name(f) for f in tracked_files() if (ROOT / f).is_file()} - {None}
    assert "toolkit/sweep/run.py" in expected and "toolkit/fmu_runtime/fmu_core.c" in expected
    assert sorted(expected - names) == [], "tracked but not in the wheel"
    assert sorted(names - expected) == [], "in the wheel but not tracked there"


def test_the_wheel_builds_without_a_setuptools_warning(wheel):
    assert sorted(set(re.findall(r"\b\w*Warning\b", wheel[1]))) == []


def test_the_installed_wheel_runs_list_a_simulation_and_an_fmu_export(venv, tmp_path):
    from fmpy import simulate_fmu

    work = tmp_path / "elsewhere"   # outside the source tree
    work.mkdir()
    assert not work.resolve().is_relative_to(ROOT)
    (work / "decay.py").write_text(DECAY)
    toolkit, python = str(venv / "bin" / "toolkit"), str(venv / "bin" / "python")

    res = run_in(venv, work, toolkit, "list")
    assert res.returncode == 0, res.stderr
    assert "cart_pole:" in res.stdout and "wheeled_robot:" in res.stdout
    assert "initial_tilt" in res.stdout and "E4 " in res.stdout   # the shipped experiments

    res = run_in(venv, work, toolkit, "simulate", "decay.py:decay", "--duration", "1",
                 "--out", "runs", "--no-progress")
    assert res.returncode == 0, res.stderr
    run = SimResult.load(work / "runs" / "decay_default.npz")
    assert np.max(np.abs(run["x"][:, 0] - np.exp(-run.time / 0.5))) < 1e-9

    res = run_in(venv, work, toolkit, "export-fmu", "decay.py:decay", "--fmi", "3",
                 "--out", "fmus")
    assert res.returncode == 0, res.stderr
    assert "fmpy validation: no problems" in res.stdout
    out = simulate_fmu(str(work / "fmus" / "Decay_fmi3.fmu"), fmi_type="CoSimulation",
                       stop_time=1.0, output_interval=1e-3, output=["x"])
    assert abs(out["x"][-1] - np.exp(-out["time"][-1] / 0.5)) < 1e-9

    # every toolkit module a command loads, and the package metadata, come from the venv
    probe = textwrap.dedent(f"""
        import sys
        from importlib import metadata
        from toolkit.cli import main
        main(["simulate", "decay.py:decay", "--duration", "0.01", "--out", "probe",
              "--no-progress"])
        files = [m.__file__ for n, m in list(sys.modules.items())
                 if n.split(".")[0] == "toolkit" and getattr(m, "__file__", None)]
        files.append(str(metadata.distribution("toolkit").locate_file("toolkit")))
        print(sorted(f for f in files if not f.startswith({str(venv)!r})))
        print(len(files))
        """)
    res = run_in(venv, work, python, "-c", probe)
    assert res.returncode == 0, res.stderr
    outside, count = res.stdout.strip().splitlines()[-2:]
    assert outside == "[]" and int(count) > 10
