"""The cart–pole is the template a user copies: copied to a temporary folder under another name,
given a small pyproject.toml of its own, built and installed as a user would (``pip wheel``,
then ``pip install --target``; the project's venv is not touched), it gets the toolkit's
commands: ``list``, ``simulate``, ``export-fmu``, ``linearize`` and ``sweep`` run on it in
subprocesses that see the installed folder on PYTHONPATH, from an unrelated working directory.

Renaming is a text replacement of ``cart_pole`` by the new name in the copied files (the
package, model and experiment names); the copy must not reach back into the shipped package.
"""

from __future__ import annotations

import shutil
import subprocess
import textwrap
from pathlib import Path

import pytest
from user_packages import install, pyproject, run_toolkit

pytestmark = pytest.mark.slow   # a wheel build, an install and five commands (about 40 s)

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "models" / "cart_pole"
NAME = "my_pendulum"

SWEEP = """\
    duration = 0.5
    runs = 3
    objective = "max_abs_theta"
    [random."plant.m_pole"]
    distribution = "uniform"
    low = -0.2
    high = 0.2
    around = "scale"
    """


def copy_template(dest: Path) -> Path:
    """The cart–pole package copied to ``dest/NAME`` and renamed (text files), with a
    pyproject.toml beside it; returns the source folder to build."""
    src = dest / "src"
    shutil.copytree(TEMPLATE, src / NAME, ignore=shutil.ignore_patterns("__pycache__"))
    for f in (src / NAME).rglob("*"):
        if f.suffix in (".py", ".toml"):
            f.write_text(f.read_text(encoding="utf-8").replace("cart_pole", NAME),
                         encoding="utf-8")
    (src / "pyproject.toml").write_text(pyproject("my-pendulum", NAME, NAME))
    return src


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site folder holding the installed copy, an unrelated working folder)."""
    tmp = tmp_path_factory.mktemp("template")
    site = install(copy_template(tmp), tmp)
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return site, elsewhere


def _run(installed, *args: str, python: str | None = None) -> subprocess.CompletedProcess:
    return run_toolkit(*installed, *args, code=python)


def _ok(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 0, f"exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res.stdout


def test_the_copy_is_listed_beside_the_shipped_packages(installed):
    out = _ok(_run(installed, "list"))
    assert f"{NAME}: " in out and "cart_pole: " in out
    assert f"source: entry point {NAME} = {NAME}.package:package, distribution my-pendulum" \
        in out


def test_the_copy_needs_nothing_of_the_shipped_cart_pole(installed):
    """Building its plant and balance loop loads none of ``toolkit.models``: the template
    imports its own modules relatively, and the toolkit through its library."""
    code = (f"import sys; from {NAME}.package import package; p = package(); "
            "p.model(p.name); p.diagram('balance', p.check_experiment('heavy_pole')).flatten(); "
            "print([m for m in sys.modules if m.startswith('toolkit.models')])")
    assert _ok(_run(installed, python=code)).strip() == "[]"


def test_simulate_runs_an_experiment_of_the_copy(installed):
    _, cwd = installed
    out = _ok(_run(installed, "simulate", f"{NAME}:balance", "initial_tilt", "--no-progress",
                   "--out", "runs"))
    assert "max_abs_theta" in out
    assert (cwd / "runs" / "balance_initial_tilt.npz").is_file()
    assert (cwd / "runs" / "balance_initial_tilt.csv").stat().st_size > 0


def test_export_fmu_exports_the_copys_plant(installed):
    _, cwd = installed
    _ok(_run(installed, "export-fmu", f"{NAME}:{NAME}", "--fmi", "3", "--out", "fmu"))
    fmus = list((cwd / "fmu").glob("*.fmu"))
    assert len(fmus) == 1 and fmus[0].stat().st_size > 0


def test_linearize_gives_the_unstable_upright_pole(installed):
    out = _ok(_run(installed, "linearize", f"{NAME}:{NAME}"))
    poles = out.split("poles (not stable: some Re >= 0):")[1].split()
    assert [round(float(z), 2) for z in poles] == [-4.65, -0.09, 0.0, 4.64]


def test_sweep_runs_the_copys_balance_loop(installed):
    _, cwd = installed
    (cwd / "mass.toml").write_text(textwrap.dedent(SWEEP))
    _ok(_run(installed, "sweep", f"{NAME}:balance", "initial_tilt", "mass.toml",
             "--workers", "0", "--out", "sweep"))
    summary = (cwd / "sweep" / "summary.md").read_text()
    assert "| balance | 3 | 3 (100 %)" in summary
    assert (cwd / "sweep" / "results.parquet").stat().st_size > 0
