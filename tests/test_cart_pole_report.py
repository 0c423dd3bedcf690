"""`toolkit report cart_pole`: written from an unrelated folder, every number recomputed here,
byte-identical on a second run."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit import metrics
from toolkit.cli import main
from toolkit.linearization import linearize
from toolkit.models.cart_pole.control import (POLE_BAND, balance_diagram, linearization,
                                              lqr_gain)
from toolkit.models.cart_pole.plant import cart_pole_plant
from toolkit.models.cart_pole.report import (MARKDOWN, number, response_start,
                                             textbook_difference)
from toolkit.packages import Registry
from toolkit.report import broken_links, markdown_links
from toolkit.result import SimResult
from toolkit.simulation import simulate
from toolkit.viz.rerun import check_complete

EXPERIMENTS = ("force_disturbance", "heavy_pole", "initial_tilt")


@pytest.fixture(scope="module")
def elsewhere(tmp_path_factory):
    return tmp_path_factory.mktemp("unrelated_folder")


@pytest.fixture(scope="module")
def report(tmp_path_factory, elsewhere):
    """The report written by the installed ``toolkit`` command run from an unrelated folder."""
    out = tmp_path_factory.mktemp("cart_pole_report") / "report"
    toolkit = Path(sys.executable).parent / "toolkit"
    proc = subprocess.run([str(toolkit), "report", "cart_pole", "--out", str(out)],
                          cwd=elsewhere, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert f"report of package cart_pole: {out / MARKDOWN}" in proc.stdout
    return out, (out / MARKDOWN).read_text(encoding="utf-8")


def _row(text: str, *first_cells: str, whole: bool = False) -> list[str]:
    """The cells of the one markdown table row that starts with ``first_cells`` (that is
    exactly them if ``whole``)."""
    head = "| " + " | ".join(first_cells) + " |"
    rows = [line for line in text.splitlines()
            if (line == head if whole else line.startswith(head))]
    assert len(rows) == 1, (head, rows)
    return [c.strip() for c in re.split(r"(?<!\\)\|", rows[0])[1:-1]]


def test_the_report_links_only_files_it_wrote(report):
    out, text = report
    assert broken_links(out / MARKDOWN) == []
    links = markdown_links(text)
    figures = [t for t in links if t.startswith("figures/") and t.endswith(".png")]
    assert figures == ["figures/theta.png", "figures/x.png", "figures/force.png"]
    for target in links:
        assert (out / target).stat().st_size > 0, target
    assert [t for t in links if t.endswith(".rrd")] == [f"rerun/{n}.rrd" for n in EXPERIMENTS]
    for name in EXPERIMENTS:
        check_complete(out / "rerun" / f"{name}.rrd")
    assert "fmu/CartPoleBalance_fmi3.fmu" in links


def test_the_design_numbers_are_the_packages(report):
    _, text = report
    plant = cart_pole_plant()
    a, b = linearization(plant)
    k = lqr_gain(plant).ravel()
    assert _row(text, "K") == ["K", *(number(v) for v in k)]
    for i, state in enumerate(("x", "theta", "v", "omega")):
        a_row = [state, *(number(v) for v in a[i])]
        assert _row(text, *a_row, whole=True) == a_row
        # B: the force and the disturbance act on the cart alike
        b_row = [state, number(b[i, 0]), number(b[i, 0])]
        assert _row(text, *b_row, whole=True) == b_row
    closed = sorted(np.linalg.eigvals(a - b @ k[None, :]), key=lambda z: (z.real, z.imag))
    assert f"{number(closed[0].real)}, " in text.split("Closed-loop poles")[1].split("\n")[0]
    assert all(z.real < 0 for z in closed)
    assert "all in the left half plane" in text
    sampled = linearize(balance_diagram())
    radius = np.max(np.abs(np.linalg.eigvals(sampled.A)))
    assert radius < 1
    assert f"spectral radius {number(radius)} (< 1: stable)" in text
    worst = textbook_difference()
    assert worst <= 1e-12
    assert f"= {number(worst)} (within 1e-12)" in text


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_the_experiment_numbers_equal_a_fresh_run(report, name):
    _, text = report
    pkg = Registry().package("cart_pole")
    exp = pkg.check_experiment(name)
    res = simulate(pkg.diagram("balance", exp).flatten(), duration=exp.duration, progress=False)
    theta, x = res["plant.state"][:, 1], res["plant.state"][:, 0]
    force = res["force_limit.y"][:, 0]
    start = response_start(exp)
    after = res.time >= start - 1e-9
    assert start == (1.1 if name == "force_disturbance" else 0.0)
    peak = np.max(np.abs(theta))
    expected = [name, number(start), number(peak), number(np.max(np.abs(x))),
                number(np.max(np.abs(force))),
                number(np.sum(np.abs(theta[after])) * exp.sample_time),
                number(np.sum(np.abs(x[after])) * exp.sample_time)]
    assert _row(text, name, "**PASS**") == [
        name, "**PASS**", "pole stays within its band",
        f"max \\|θ\\| = {number(peak)} rad ≤ {number(POLE_BAND)} rad"]
    got = _row(text, name, number(start))
    assert got[:7] == expected
    assert got[9] == number(np.sum(force ** 2) * exp.sample_time)
    assert got[10] == number(abs(theta[-1]))
    part = SimResult(res.time[after], {"plant.state": res["plant.state"][after]},
                     {"plant.state": res.info["plant.state"]}, dict(res.metadata))
    assert got[7] == number(metrics.settling_time(part, "plant.state", None)["theta"])
    assert got[8] == number(metrics.overshoot(part, "plant.state", None)["theta"])
    assert peak <= POLE_BAND


def test_the_fmu_check_is_clean_and_exact(report):
    _, text = report
    line = next(p for p in text.split("\n\n") if p.startswith("The balance loop of"))
    assert "fmpy's `validate_fmu`: no problems." in line
    found = dict(re.findall(r"(state|force) ([-0-9.e+]+)", line.split("max |difference|")[1]))
    assert set(found) == {"state", "force"}
    assert all(float(v) <= 1e-12 for v in found.values())


def test_two_runs_give_byte_identical_markdown_and_figures(report, elsewhere, tmp_path,
                                                           monkeypatch):
    out, text = report
    monkeypatch.chdir(elsewhere)
    again = tmp_path / "again"
    assert main(["report", "cart_pole", "--out", str(again)]) == 0
    assert (again / MARKDOWN).read_bytes() == (out / MARKDOWN).read_bytes()
    for png in ("theta", "x", "force"):
        assert (again / "figures" / f"{png}.png").read_bytes() == \
            (out / "figures" / f"{png}.png").read_bytes()
