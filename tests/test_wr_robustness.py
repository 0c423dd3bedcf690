"""The robustness Monte Carlo of the reproduction report (issue 12 item 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from toolkit.models.wheeled_robot.reproduction import robustness as rb
from toolkit.models.wheeled_robot.model.body import DEFAULT_BODY_RADIUS, clearances
from toolkit.packages import resolve_run
from toolkit.report import Document
from toolkit.result import SignalInfo, SimResult

pytest.importorskip("pyarrow")

RHO_D = 0.25


@pytest.fixture(scope="module")
def small_mc(tmp_path_factory):
    """Two 8-sample Monte Carlos of E3 with the same seed, in this process."""
    base = tmp_path_factory.mktemp("mc")
    return [rb.run_monte_carlo("E3", 8, base / name, seed=5, workers=0) for name in ("a", "b")]


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


def test_a_seed_gives_the_same_table_twice(small_mc):
    first, second = small_mc
    assert len(first.rows) == 16 and {r["variant"] for r in first.rows} == {"pd", "enn_fpd"}
    assert _strip(first.rows) == _strip(second.rows)
    assert rb.claim_counts(first.rows, first.desired_clearance) == \
        rb.claim_counts(second.rows, second.desired_clearance)


def test_the_hook_measures_each_run_against_its_sampled_obstacles(small_mc):
    rows = small_mc[0].rows
    good = [r for r in rows if r["status"] == "ok"]
    assert good, "every run of the small Monte Carlo failed"
    for r in good:
        # the body metrics need the run's sampled obstacle, which only the run's parameters give
        assert math.isfinite(r["rho_min_body"]) and math.isfinite(r["rho_min_wheel"])
        assert r["collision_task"] == float(r["rho_min_task"] <= 0.0)
    xs = {r["force_field.obstacles[0]"] for r in rows}
    assert len(xs) == 8 and all(abs(x - 1.0) <= 0.05 for x in xs)   # E3's obstacle at x = 1.0
    for pd, enn in rb.pairs(rows):   # both controllers see the same worlds
        assert pd["plant.m"] == enn["plant.m"] and pd["x0:plant.x[2]"] == enn["x0:plant.x[2]"]


def _row(run, variant, status="ok", **metrics):
    return {"run": run, "variant": variant, "status": status, "plant.m": 9.0 + run % 4, **metrics}


def _table():
    """Four samples; sample 3's ENN+fuzzy run diverged."""
    pd = [dict(IAE_xy=1.0, IAE_F=2.0, v_max=1.00, collision_task=0.0, collision_body=1.0,
               rho_min_task=0.20, tau_max=10.0),
          dict(IAE_xy=1.0, IAE_F=2.0, v_max=1.00, collision_task=0.0, collision_body=0.0,
               rho_min_task=0.20, tau_max=10.0),
          dict(IAE_xy=1.0, IAE_F=2.0, v_max=1.00, collision_task=1.0, collision_body=1.0,
               rho_min_task=-0.01, tau_max=10.0),
          dict(IAE_xy=1.0, IAE_F=2.0, v_max=1.00, collision_task=0.0, collision_body=0.0,
               rho_min_task=0.20, tau_max=10.0)]
    enn = [dict(IAE_xy=0.5, IAE_F=1.0, v_max=1.04, collision_task=0.0, collision_body=0.0,
                rho_min_task=0.24, tau_max=12.0),     # every comparison holds but torque
           dict(IAE_xy=2.0, IAE_F=1.0, v_max=1.10, collision_task=0.0, collision_body=0.0,
                rho_min_task=0.30, tau_max=8.0),      # IAE_xy, v_max and clearance fail
           dict(IAE_xy=0.5, IAE_F=3.0, v_max=1.00, collision_task=0.0, collision_body=0.0,
                rho_min_task=0.26, tau_max=9.0),      # IAE_F fails, PD collides
           {}]
    rows = [_row(i, "pd", **m) for i, m in enumerate(pd)]
    rows += [_row(4 + i, "enn_fpd", **m) for i, m in enumerate(enn[:3])]
    rows.append(_row(7, "enn_fpd", status="failed"))
    return rows


def test_paired_claims_are_counted_per_sample_and_failures_do_not_hold():
    counts = {c.claim.id: (c.holds, c.total, c.failed) for c in rb.claim_counts(_table(), RHO_D)}
    assert counts == {
        "B10 IAE_xy": (2, 4, 1), "B10 IAE_F": (2, 4, 1), "B10": (1, 4, 1),
        "B11 avoid": (2, 4, 1), "B11 v_max": (2, 4, 1), "B11": (1, 4, 1),
        # |ρ_min − ρ_d|: PD 0.05, 0.05, 0.26 against ENN+fuzzy 0.01, 0.05, 0.01
        "clearance": (3, 4, 1), "body": (1, 4, 1), "torque": (2, 4, 1)}


def test_pairs_refuse_rows_drawn_differently():
    rows = _table()
    rows[4]["plant.m"] = 1.0
    with pytest.raises(ValueError, match="drawn differently"):
        rb.pairs(rows)
    with pytest.raises(ValueError, match="not paired"):
        rb.pairs(_table()[:-1])


def _mc(rows, scenario="E3"):
    return rb.MonteCarlo(scenario, rows, 4, RHO_D, 1.5, 7)


def test_the_section_shows_the_counts_and_percentiles_of_the_table(tmp_path):
    rows = _table()
    doc = Document(tmp_path / "r.md", "t")
    rb.section(doc, [_mc(rows)], rb.figure([_mc(rows)], tmp_path / "robustness.png"))
    text = doc.text()
    assert "## Robustness of the paper's claims" in text
    assert "| E3 | B10 | both of the above | yes | 1 / 4 | 25 % | 1 |" in text
    assert "| E3 | clearance |" in text and "| 3 / 4 | 75 % | 1 |" in text
    # ENN+fuzzy's good runs: τ_max 12, 8, 9 -> median 9; PD's clearance errors 0.05, 0.05,
    # 0.05, 0.26 -> median 0.05; three of four ENN+fuzzy runs good
    p50 = rb.PERCENTILES.index(50)
    assert rb.percentiles(_mc(rows).of("enn_fpd"), "tau_max", RHO_D)[p50] == 9.0
    line = next(l for l in text.splitlines() if l.startswith("| E3 | ENN+fuzzy | τ_max"))
    assert line.split("|")[3 + p50 + 1].strip() == "9" and line.rstrip().endswith("| 3 / 4 |")
    line = next(l for l in text.splitlines() if l.startswith("| E3 | PD |") and "ρ_d" in l)
    assert line.split("|")[-3 - len(rb.PERCENTILES) + p50 + 1].strip() == "0.05"
    assert "* E3, ENN+fuzzy: 1 of 4 runs failed: run 7: failed\n" in text
    assert "* E3, PD: 0 of 4 runs failed\n" in text
    assert (tmp_path / "robustness.png").stat().st_size > 0


def test_run_metrics_body_clearance_matches_the_body_module():
    t = np.arange(5) * 0.01
    q = np.column_stack([np.linspace(0, 0.4, 5), np.zeros(5), np.zeros(5), np.zeros(5),
                         np.zeros(5)])
    z = q[:, :2] + [0.2, 0.0]
    obstacle = (0.5, 0.45, 0.2)
    task = clearances(z, [obstacle])
    info = {n: SignalInfo(n, tuple(f"c{i}" for i in range(w)), ("",) * w, "")
            for n, w in (("plant.q", 5), ("plant.Z", 3), ("force_field.clearance", 1))}
    result = SimResult(t, {"plant.q": q, "plant.Z": np.column_stack([z, np.zeros(5)]),
                           "force_field.clearance": task}, info,
                       {"sample_time": 0.01, "parameters": {
                           "plant.l": 0.5, "force_field.obstacles[0]": obstacle[0],
                           "force_field.obstacles[1]": obstacle[1],
                           "force_field.obstacles[2]": obstacle[2]}})
    m = rb.run_metrics(result)
    assert m["rho_min_task"] == pytest.approx(task.min())
    assert m["rho_min_body"] == pytest.approx(
        clearances(q[:, :2], [obstacle], DEFAULT_BODY_RADIUS).min())
    # the left wheel (y = +0.25) passes nearest: at x = 0.4 it is 0.2236 from the centre
    assert m["rho_min_wheel"] == pytest.approx(math.hypot(0.1, 0.2) - 0.2)
    assert m["collision_body"] == 0.0 and m["collision_task"] == 0.0


PACKAGE = '''
from pathlib import Path

from toolkit.blocks import Constant, Gain, Integrator, Sum
from toolkit.diagram import Diagram
from toolkit.packages import ModelPackage

CALLS = Path(__file__).with_name("calls.txt")


def build(experiment=None):
    with CALLS.open("a") as f:
        f.write("built\\n")
    d = Diagram("wr_robustness_loop", sample_time=1e-3)
    d.add(Constant("r", 1.0), Sum("e", "+-", continuous_time=True),
          Gain("k", 2.0, continuous_time=True), Integrator("x"))
    d.connect("r.y", "e.u1")
    d.connect("e.y", "k.u")
    d.connect("k.y", "x.u")
    d.connect("x.y", "e.u2")
    return d


def hook(result):
    return {"k_seen": result.metadata["parameters"]["k.k"]}


def loop():
    return ModelPackage("wr_loop", diagrams={"loop": build}, metrics=hook)
'''


def test_a_sweep_shows_the_hook_each_runs_parameters_and_flattens_once(tmp_path):
    from toolkit.sweep.run import SweepSettings, read_table, run_sweep

    (tmp_path / "pkg.py").write_text(PACKAGE)
    (tmp_path / "s.toml").write_text('''duration = 0.01
runs = 3
[random."k.k"]
distribution = "uniform"
low = 1.0
high = 3.0
[[variant]]
name = "a"
set = { "r.value" = 1.0 }
[[variant]]
name = "b"
set = { "r.value" = 2.0 }
''')
    run_sweep(SweepSettings(*resolve_run(f"{tmp_path / 'pkg.py'}:loop"), tmp_path / "s.toml",
                            tmp_path / "out", workers=0, progress=False))
    rows = read_table(tmp_path / "out").to_pylist()
    assert len(rows) == 6 and all(r["k_seen"] == r["k.k"] for r in rows)
    # both variants differ only in runtime values: the diagram is built and flattened once
    assert (tmp_path / "calls.txt").read_text().count("built") == 1


def test_the_hook_on_an_unperturbed_run_gives_the_reports_metrics(tmp_path):
    from toolkit.models.wheeled_robot.control import fig1
    # what the report uses
    from toolkit.models.wheeled_robot.reproduction.reproduce import summarize
    from toolkit.models.wheeled_robot.model.body import summary
    from toolkit.sweep.run import SweepSettings, read_table, run_sweep

    pd = ", ".join(f'"{k}" = 0.0' for k in ("fuzzy_position.fuzzy_gain", "fuzzy_force.fuzzy_gain",
                                             "enn_position.enable", "enn_force.enable"))
    (tmp_path / "nominal.toml").write_text(
        f'duration = 2.0\n[[variant]]\nname = "pd"\nset = {{ {pd} }}\n')
    run_sweep(SweepSettings(*resolve_run("wheeled_robot:fig1", "E3"), tmp_path / "nominal.toml",
                            tmp_path / "out", workers=0, progress=False))
    (row,) = read_table(tmp_path / "out").to_pylist()
    single = fig1.run("E3", "pd", duration=2.0, progress=False)
    report = {**summarize(single), **summary(single)}
    expected = {"IAE_xy": report["IAE_x"] + report["IAE_y"],
                "IAE_F": report["IAE_F_x"] + report["IAE_F_y"], "tau_max": report["tau_max"],
                "v_max": report["v_max"], "rho_min_task": report["rho_min_task"],
                "rho_min_wheel": report["rho_min_wheel"], "rho_min_body": report["rho_min_body"]}
    assert {k: row[k] for k in expected} == pytest.approx(expected, rel=1e-9, abs=1e-12)
