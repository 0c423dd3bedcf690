"""What the report says is what its runs show: B4 over every force component, the Figs. 10–13
qualification derived from the metrics, the robot's body, and the model document it cites."""

import copy
import dataclasses
import re

import pytest

from toolkit.models.wheeled_robot.reproduction import reproduce as reproduction
from toolkit.report import FAIL, NOT_EVALUATED, PASS, broken_links, tally
from toolkit.result import SimResult

MODEL = reproduction.MODEL_DOCUMENT


# ------------------------------------------------------------------------------------- B4
@pytest.mark.parametrize("enn, pd, outcome", [
    (115.9, 87.54, reproduction.WORSE), (39.12, 41.07, reproduction.BETTER),
    (0.0, 0.0, reproduction.UNDECIDED_COMPONENT), (0.0, 4.9, reproduction.BETTER),
    (float("nan"), 1.0, None)])
def test_overshoot_outcome_of_one_component(enn, pd, outcome):
    assert reproduction.overshoot_outcome(enn, pd) == outcome


def _force_run(overshoots):
    """A Reproduction holding only E2's overshoots {component: (ENN+fuzzy, PD)} [%]."""
    summaries = {}
    for controller, index in (("enn_fpd", 0), ("pd", 1)):
        summaries[f"E2/{controller}"] = {
            **{f"overshoot_F_{c}": v[index] for c, v in overshoots.items()},
            **{f"ess_F_{c}": 0.5 for c in overshoots}, "duration": 10.0}
    empty = SimResult([0.0], {}, {}, {})
    return reproduction.Reproduction(1.0, {}, {}, summaries, {}, {"E2/enn_fpd": empty}, {},
                                     reproduction.LEARNING_RATE_SWEEP)


def test_b4_fails_on_a_worse_component_and_the_tally_counts_it():
    # the paper's E2 numbers: F_x worse, F_y 0 % against 0 %, F_φ better
    check = reproduction._force_overshoot_check(_force_run(
        {"x": (115.9, 87.54), "y": (0.0, 0.0), "phi": (39.12, 41.07)}))
    assert check.status == FAIL and tally([check])[FAIL] == 1
    assert "F_x: ENN+fuzzy 115.9 %, PD 87.54 % (worse)" in check.detail
    assert "F_y: neither crosses zero (ENN+fuzzy 0 %, PD 0 %): decides nothing" in check.detail
    assert "Decided on 2 of 3 components" in check.detail
    assert check.explanation.startswith("ENN+fuzzy overshoots more than PD on F_x")
    assert check.values["y"]["outcome"] == reproduction.UNDECIDED_COMPONENT


def test_b4_passes_only_on_decided_components_and_decides_nothing_on_zeros():
    passed = reproduction._force_overshoot_check(_force_run(
        {"x": (10.0, 20.0), "y": (0.0, 0.0), "phi": (39.0, 41.0)}))
    assert passed.status == PASS
    nothing = reproduction._force_overshoot_check(_force_run(
        {"x": (0.0, 0.0), "y": (0.0, 0.0), "phi": (0.0, 0.0)}))
    assert nothing.status == NOT_EVALUATED
    assert "no component's error crosses zero" in nothing.explanation


# ------------------------------------------------------------------- a tiny full report
@pytest.fixture(scope="module")
def tiny():
    """A reproduction at 0.02 of the spec's durations (no files)."""
    return reproduction.reproduce(0.02, progress=False)


@pytest.fixture(scope="module")
def written(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("claims") / "report"
    report = reproduction.write_report(out, tiny, rerun=False)
    return report.markdown, report.markdown.read_text(encoding="utf-8")


def _sections(document: str) -> set[str]:
    return {m.group(1) for m in re.finditer(r"^#{2,4} (\d+(?:\.\d+)*)\.? ", document, re.M)}


@pytest.mark.slow
def test_every_section_the_report_cites_is_in_the_model_document(written):
    path, markdown = written
    sections = _sections(MODEL.read_text(encoding="utf-8"))
    cited = set()
    for match in re.finditer(r"§(\d+(?:\.\d+)*)(?:[–-](\d+(?:\.\d+)*))?", markdown):
        cited.add(match.group(1))
        if match.group(2):   # a range "§8.18–8.20": its last section too
            cited.add(match.group(2))
    assert "7.4" in cited and "3.1" in cited and "8.21" in cited
    assert sorted(cited - sections) == []
    # the report links the document, and the link resolves
    assert re.search(r"\[MODEL\.md\]\([^)]*models/wheeled_robot/MODEL\.md\)", markdown)
    assert broken_links(path) == []


def test_the_model_document_speaks_of_the_project_only():
    text = MODEL.read_text(encoding="utf-8")
    for foreign in ("design review", "prototype", "the toolkit should", "paper-spec"):
        assert foreign not in text.lower(), foreign


@pytest.mark.slow
def test_b4_row_covers_every_force_component(written):
    _, markdown = written
    row = next(line for line in markdown.splitlines() if line.startswith("| B4 |"))
    for component in ("F_x", "F_y", "F_φ"):
        assert f"{component}: " in row
    # Fig. 5's "the transient is shorter" reads B4's F_x outcome, not a number typed in
    assert re.search(r"so ENN\+fuzzy's F_x transient (overshoots (no )?more than PD's|overshoots "
                     r"under neither controller|cannot be compared on this run);", markdown)


@pytest.mark.slow
def test_body_table_and_figure_show_task_point_wheels_and_footprint(written, tiny):
    path, markdown = written
    assert "### The robot's body" in markdown
    assert "The paper's avoidance protects a point." in markdown
    header = ("| scenario | controller | avoidance | obstacle | task point [m] | right wheel [m] "
              "| left wheel [m] | footprint circle [m] |")
    assert header in markdown
    rows = [line for line in markdown.splitlines() if line.startswith("| E4 | ")
            and "#1 (1.4, 1.35)" in line]
    assert len(rows) == 4     # PD and ENN+fuzzy, each without and with keep_body_clear
    kept = tiny.body["E4/enn_fpd/keep_body_clear=True"]
    assert reproduction._num(kept.minima["footprint"][1]) in rows[-1]
    figure = path.parent / "figures" / "clearance_E4.png"
    assert figure.is_file() and "the nearer wheel contact point (middle)" in markdown


def _changed(rep, **changes):
    """``rep`` with metrics replaced: {run key: {metric: value}}."""
    changed = dataclasses.replace(rep, summaries=copy.deepcopy(rep.summaries))
    for key, values in changes.items():
        changed.summaries[key].update(values)
    return changed


@pytest.mark.slow
def test_figs_10_13_qualification_follows_the_numbers(tiny):
    pd = tiny.summaries["E4rc/pd"]
    worse = _changed(tiny, **{"E4rc/enn_fpd": {"IAE_F_x": pd["IAE_F_x"] + 1.0,
                                               "IAE_F_y": pd["IAE_F_y"] + 1.0}})
    listed = [w for w in reproduction._selection_comparisons(worse)[1]
              if w.startswith("E4rc IAE_F ENN+fuzzy")]
    assert len(listed) == 1
    text = reproduction._avoidance_qualification(worse)
    assert "ENN+fuzzy is worse than PD on " in text and listed[0] in text
    better = _changed(tiny, **{f"{n}/enn_fpd": {k: 0.5 * tiny.summaries[f"{n}/pd"][k]
                                                for k in ("IAE_x", "IAE_y", "IAE_F_x",
                                                          "IAE_F_y")}
                               for n in reproduction.RC_SCENARIOS})
    assert "ENN+fuzzy is no worse than PD there either" in \
        reproduction._avoidance_qualification(better)
    # the sizes are the runs' own: move ρ_min by 2 mm and the text says so
    rho = tiny.summaries["E3/pd"]["rho_min"]
    moved = reproduction._avoidance_qualification(
        _changed(tiny, **{"E3/enn_fpd": {"rho_min": rho + 0.002}}))
    assert "+2 mm in ρ_min" in moved and "the largest of these differences is 2" in moved


@pytest.mark.slow
def test_figs_10_13_verdict_counts_the_body_and_the_selection(tiny):
    claim = next(c for c in reproduction.CLAIMS if c.figures == "Figs. 10–13")
    findings = reproduction.claim_findings(tiny, claim)
    assert findings == (not reproduction._selection_comparisons(tiny)[1],
                        reproduction._wheels_clear(tiny))
    checks = {c.id: dataclasses.replace(c, status=PASS) for c in tiny.tier_b}
    assert reproduction.claim_verdict(claim, checks, (True, False)) == reproduction.PARTLY
