"""The committed report is current: the full-duration metrics, regenerated now, equal the
committed ``reports/metrics.json`` to round-off, and Tier A holds on the real scenarios."""

import json
from pathlib import Path

import pytest

from toolkit.models.wheeled_robot.reproduction import reproduce as reproduction
from toolkit.report import FAIL, broken_links, compare_numbers, json_text

REPORTS = Path(__file__).resolve().parents[1] / "reports"
# metrics.json holds six significant digits (toolkit.report.SIGNIFICANT_DIGITS): a value this
# machine computes a bit differently from the committing one may round to the neighbouring
# sixth digit, one unit of it is at most 1e-5 of the value. Values at round-off level (e.g. a
# deviation of 2e-16) may differ entirely: ATOL.
RTOL, ATOL = 1e-5, 1e-12


@pytest.fixture(scope="module")
def fresh():
    """Every experiment at the spec's full durations (about 20 s: compiled, cached steps)."""
    return reproduction.reproduce(1.0, progress=False)


@pytest.mark.slow
def test_committed_metrics_equal_a_fresh_reproduction(fresh):
    committed_file = REPORTS / reproduction.METRICS_JSON
    assert committed_file.is_file(), (
        f"{committed_file} is missing: run `toolkit report` and commit reports/")
    committed = json.loads(committed_file.read_text(encoding="utf-8"))
    regenerated = json.loads(json_text(reproduction.metrics_document(fresh)))
    problems = compare_numbers(regenerated, committed, rtol=RTOL, atol=ATOL)
    assert not problems, (
        f"reports/metrics.json is stale ({len(problems)} differences; run `toolkit report` and "
        "commit reports/):\n" + "\n".join(problems[:30]))


def test_committed_report_links_resolve():
    report = REPORTS / reproduction.REPORT_NAME
    assert report.is_file(), f"{report} is missing: run `toolkit report` and commit reports/"
    assert broken_links(report) == []
    assert "**Shortened run:**" not in report.read_text(encoding="utf-8")


@pytest.mark.slow
@pytest.mark.parametrize("controller", [reproduction.BASELINE, reproduction.METHOD])
@pytest.mark.parametrize("scenario", reproduction.OBSTACLE_SCENARIOS)
def test_A8_obstacle_runs_meet_every_limit(fresh, scenario, controller):
    m = fresh.metric
    assert m(scenario, controller, "collision") is False
    assert m(scenario, controller, "rho_min") > 0.0
    assert m(scenario, controller, "rho_err") <= reproduction.A8_CLEARANCE_ERROR
    assert m(scenario, controller, "e_final_xy") <= reproduction.A8_FINAL_ERROR
    assert m(scenario, controller, "tau_max") <= reproduction.A8_TORQUE
    assert 1 <= m(scenario, controller, "switches") <= reproduction.A8_SWITCHES   # it did switch


@pytest.mark.slow
def test_no_tier_a_check_fails_on_the_full_runs(fresh):
    failed = {c.id: c.explanation for c in fresh.tier_a if c.status == FAIL}
    assert failed == {}
    assert [c.id for c in fresh.tier_a] == [f"A{i}" for i in range(1, 10)]
    assert fresh.repeat["identical"] is True
