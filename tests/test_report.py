"""``toolkit report`` end to end on shortened runs, and the report folder machinery under it."""

import contextlib
import csv
import dataclasses
import io
import json
import math
import re
from pathlib import Path

import pytest

from toolkit import cli
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.reproduction import reproduce as reproduction
from toolkit.report import (FAIL, MARKER_NAME, PASS, TESTED, Check, Document, ReportError,
                            ReportFolder, broken_links, compare_numbers, csv_text, json_text,
                            markdown_links, markdown_table, write_csv, write_json)
from toolkit.viz import rerun as rerun_viz

SCALE = 0.1

#: Every figure the report must contain, in the paper's order first.
PAPER_FIGURES = [
    "fig01_diagram.svg", "fig02_E1_x.png", "fig03_E1_y.png", "fig04_E1_phi.png",
    "fig05_E2_force_error_x.png", "fig06_E2_force_error_y.png", "fig07_E2_force_error_phi.png",
    "fig08_E1_theta_L.png", "fig09_E1_theta_R.png", "fig10_E3_pd_path3d.png",
    "fig11_E3_enn_fpd_path3d.png", "fig12_E4_pd_path3d.png", "fig13_E4_enn_fpd_path3d.png",
]
EXTRA_FIGURES = (
    [f"top_{n}.{ext}" for n in ("E3", "E4", "E3rc", "E4rc", "E3lit") for ext in ("png", "svg")]
    + ["clearance_E3.png", "clearance_E4.png", "switch_E3_E4.png", "learned_E1_E2.png",
       "learned_E3_E4.png", "sweep_E1_IAE_sum.png", "sweep_E1_ess_norm.png",
       "sweep_E3_IAE_sum.png", "sweep_E3_ess_norm.png", "robustness.png"])
#: The headless viewer's picture: in the report wherever a Vulkan driver is installed.
VIEWER_FIGURE = f"rerun_{reproduction.SCREENSHOT_SCENARIO}.png"
#: Beside it, the digest of the recording it shows.
VIEWER_SOURCE = f"rerun_{reproduction.SCREENSHOT_SCENARIO}.json"


@pytest.fixture(scope="module")
def run_report(tmp_path_factory):
    """``toolkit report`` at 0.1 of the spec's durations into a temporary folder:
    (folder, exit code, stdout, stderr)."""
    out = tmp_path_factory.mktemp("report") / "reports"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = cli.main(["report", "--duration-scale", str(SCALE), "--out", str(out)])
    return out, code, stdout.getvalue(), stderr.getvalue()


@pytest.fixture(scope="module")
def report(run_report):
    return run_report[:2]


@pytest.fixture(scope="module")
def markdown(report):
    out, _ = report
    return (out / reproduction.REPORT_NAME).read_text(encoding="utf-8")


# ------------------------------------------------------------------------ the paper report
@pytest.mark.slow
def test_progress_per_run_and_printed_summary(run_report):
    out, _, stdout, stderr = run_report
    n = len(reproduction.run_plan()) + 1
    assert re.search(r"toolkit report: plant WheeledRobot built in .*plant/derived: 2 FMUs", stderr)
    assert re.search(r"^plant: .*plant/derived \(C, shared library, FMI 2.0 and 3.0 FMUs\)$",
                     stdout, re.M)
    assert f"toolkit report: [1/{n}] E1 PD: 1 s" in stderr
    assert f"toolkit report: [{n}/{n}] E4 ENN+fuzzy again (A7: bit-identical repeat)" in stderr
    assert f"report: {out / reproduction.REPORT_NAME}" in stdout
    assert re.search(r"^Tier A \(must pass\): \d+ PASS", stdout, re.M)
    assert re.search(r"^Tier B \(paper claims, not gating\): ", stdout, re.M)
    assert re.search(r"^  B11  (PASS|FAIL|N/A) ", stdout, re.M)
    assert f"{n} runs in " in stdout and "(durations scaled by 0.1)" in stdout
    # wall times on the console and under the build folder, never in the report
    timings = reproduction.timings_file()
    assert re.search(rf"toolkit report: wall times \(not in the report; also in "
                     rf"{re.escape(str(timings))}\): plant and FMUs [\d.]+ s, runs [\d.]+ s, "
                     rf"figures [\d.]+ s", stderr)
    assert set(json.loads(timings.read_text(encoding="utf-8"))["seconds"]) >= {
        "plant and FMUs", "runs", "figures", "robustness section"}


def test_controllers_are_the_diagram_configurations():
    assert set(reproduction.CONTROLLER_LABELS) == set(fig1.CONTROLLERS)


@pytest.mark.slow
def test_every_figure_and_table_exists(report, vulkan):
    out, code = report
    assert code == 0          # shortened runs never gate, even where A8 cannot hold
    figures = out / "figures"
    expected = PAPER_FIGURES + EXTRA_FIGURES + ([VIEWER_FIGURE, VIEWER_SOURCE] if vulkan else [])
    for name in expected:
        path = figures / name
        assert path.is_file() and path.stat().st_size > (100 if name == VIEWER_SOURCE
                                                          else 1000), name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        elif name.endswith(".json"):
            assert json.loads(path.read_text(encoding="utf-8"))["image"] == VIEWER_FIGURE
        else:
            assert path.read_text(encoding="utf-8").lstrip().startswith(("<?xml", "<svg")), name
    assert sorted(p.name for p in figures.iterdir()) == sorted(expected)
    assert (out / "metrics.csv").is_file() and (out / "metrics.json").is_file()
    assert (out / MARKER_NAME).is_file()
    # nothing half written, no staging folders beside the report
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]


@pytest.mark.slow
@pytest.mark.needs_vulkan
def test_the_report_shows_the_viewer_screenshot(report, markdown):
    out, _ = report
    shot = out / "figures" / VIEWER_FIGURE
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000
    assert f"figures/{VIEWER_FIGURE}" in markdown_links(markdown)
    assert "No viewer screenshot" not in markdown


@pytest.mark.slow
def test_markdown_links_resolve_and_show_every_figure(report, markdown):
    out, _ = report
    assert broken_links(out / reproduction.REPORT_NAME) == []
    linked = set(markdown_links(markdown))
    for path in (out / "figures").iterdir():
        assert f"figures/{path.name}" in linked, path.name
    assert {"metrics.csv", "metrics.json"} <= linked
    # the paper's figures appear in the paper's order
    positions = [markdown.index(f"figures/{name}") for name in PAPER_FIGURES]
    assert positions == sorted(positions)


@pytest.mark.slow
def test_metrics_files_hold_every_run_and_agree(report):
    out, _ = report
    data = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    plan = reproduction.run_plan()
    assert list(data["runs"]) == [spec.key for spec in plan]
    assert len(plan) == 7 * 4 + 2 * 4          # all scenarios × controllers, plus the sweep
    assert data["duration_scale"] == SCALE
    assert list(data["tier_a"]) == [f"A{i}" for i in range(1, 10)]
    assert list(data["tier_b"]) == ["B1", "B2", "B3", "B4", "B4b", "B5", "B6", "B7", "B8", "B9",
                                    "B10", "B11"]
    e3 = data["runs"]["E3/enn_fpd"]["metrics"]
    assert e3["duration"] == pytest.approx(0.8) and e3["collision"] is False
    with open(out / "metrics.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert [r["run"] for r in rows] == list(data["runs"])
    assert "IAE_x [m·s]" in rows[0] and "tau_max [N.m]" in rows[0]
    row = next(r for r in rows if r["run"] == "E3/enn_fpd")
    assert float(row["IAE_x [m·s]"]) == e3["IAE_x"]      # same shortest repr in both files
    sweep = data["sweep"]
    assert sweep["values"] == [0.0005, 0.001, 0.002, 0.005, 0.01]
    assert set(sweep["scenarios"]) == {"E1", "E3"}
    # the sweep's default value is the plain run
    assert sweep["scenarios"]["E1"]["ess_norm"][2] == data["runs"]["E1/enn_fpd"]["metrics"][
        "ess_norm"]


@pytest.mark.slow
def test_report_states_every_check_claim_and_assumption(markdown):
    for check in [f"A{i}" for i in range(1, 10)] + ["B1", "B2", "B3", "B4", "B4b", "B5", "B6",
                                                   "B7", "B8", "B9", "B10", "B11"]:
        assert re.search(rf"\| {check} \| \*\*(PASS|FAIL|TESTED|N/A)\*\* \|", markdown), check
    for claim in reproduction.CLAIMS:
        assert f"### {claim.figures}: " in markdown
    assert "**Shortened run:** every duration is scaled by 0.1" in markdown
    for option in reproduction.DEFAULT_OPTIONS:
        assert f"`{option}`" in markdown, option
    for name in reproduction.SCENARIOS:
        assert f"### {name} (" in markdown
    # a failing check is explained with its numbers
    for match in re.finditer(r"\| (B\d+b?) \| \*\*FAIL\*\* \|", markdown):
        assert re.search(rf"\*\*[^*]*\b{match.group(1)}\b[^*]* FAIL\.\*\* \S", markdown)


@pytest.mark.slow
def test_shortened_runs_report_tier_a_facts(markdown):
    # the cheap correctness facts hold whatever the duration; A8 is explained, not hidden
    for check in ("A1", "A2", "A5", "A6", "A7", "A9"):
        assert f"| {check} | **PASS** |" in markdown
    assert "| A8 | **FAIL** |" in markdown
    assert "shortened to 0.1 of their duration" in markdown


@pytest.fixture(scope="module")
def tiny():
    """A reproduction at 0.02 of the spec's durations (no files)."""
    return reproduction.reproduce(0.02, progress=False)


@pytest.mark.slow
def test_two_reproductions_give_byte_identical_metrics(tiny):
    second = reproduction.reproduce(0.02, progress=False)
    assert json_text(reproduction.metrics_document(tiny), digits=None) == json_text(
        reproduction.metrics_document(second), digits=None)


#: What the toolkit's Vulkan probe says on a machine without a usable driver: the bare machine
#: (no loader libvulkan.so.1) or a loader whose driver is hidden (VK_ICD_FILENAMES).
NO_VULKAN_REASONS = ("the Vulkan loader libvulkan.so.1 is not installed",
                     "the Vulkan loader finds no driver, VK_ERROR_INCOMPATIBLE_DRIVER",
                     "the Vulkan loader finds no driver, VK_ERROR_INITIALIZATION_FAILED")


def hide_vulkan_driver(monkeypatch) -> str:
    """Hide any Vulkan driver from the viewer (a bare machine has none anyway); the one-line
    problem the toolkit's own probe reports for this machine then."""
    from toolkit.viz.rerun import VULKAN_PACKAGE, renderer_problem

    monkeypatch.setenv("VK_ICD_FILENAMES", "/nonexistent")
    problem = renderer_problem()
    assert problem in [f"no Vulkan driver for the headless viewer ({reason}); install one, "
                       f"e.g. `apt-get install {VULKAN_PACKAGE}`" for reason in NO_VULKAN_REASONS]
    return problem


def earlier_report(out, tiny, monkeypatch):
    """A report written where a Vulkan driver was: its screenshot (a stand-in picture) and the
    digest of the recording it shows beside it."""
    def screenshot(rrd, png, **options):
        png.write_bytes(b"\x89PNG\r\n\x1a\n an earlier machine's picture")
        return png

    with monkeypatch.context() as m:
        m.setattr(rerun_viz, "screenshot", screenshot)
        return reproduction.write_report(out, tiny)


def folder_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_a_report_written_twice_is_byte_identical_and_holds_no_wall_times(
        tiny, tmp_path, monkeypatch):
    out = tmp_path / "reports"
    first = earlier_report(out, tiny, monkeypatch)
    files = folder_bytes(out)
    assert f"figures/{VIEWER_FIGURE}" in files and f"figures/{VIEWER_SOURCE}" in files
    assert json.loads(files[f"figures/{VIEWER_SOURCE}"])["recording_digest"] == \
        rerun_viz.recording_digest(first.recordings.files[reproduction.SCREENSHOT_SCENARIO])
    second = earlier_report(out, tiny, monkeypatch)
    # Every recording is written anew (fresh Rerun ids and times), the report is the same.
    assert folder_bytes(out) == files
    text = files[reproduction.REPORT_NAME].decode("utf-8")
    assert not re.search(r"\btook \d|\(seed \d+, \d", text)
    # The wall times are on the console and in an untracked file under the build folder.
    timings = json.loads(reproduction.timings_file().read_text(encoding="utf-8"))
    assert timings["seconds"] == pytest.approx(second.timings, abs=1e-3)
    assert set(second.timings) >= {
        "figures", "Rerun recordings and screenshot", "robustness section"}
    assert any(k.startswith("robustness Monte Carlo E4") for k in second.timings)


@pytest.mark.slow
def test_without_vulkan_the_screenshot_stays_until_its_recording_changes(tiny, tmp_path,
                                                                          monkeypatch):
    """Without a driver the screenshot of an unchanged recording stays as it is; once the
    recording differs from the one it was rendered from, one line says the picture is
    missing (the line the toolkit's own probe gives for this machine)."""
    out = tmp_path / "reports"
    earlier_report(out, tiny, monkeypatch)
    before = folder_bytes(out)
    problem = hide_vulkan_driver(monkeypatch)
    written = reproduction.write_report(out, tiny)
    assert written.recordings.kept and written.recordings.message == ""
    assert folder_bytes(out) == before       # picture, digest and the report's text unchanged
    assert f"figures/{VIEWER_FIGURE}" in markdown_links(written.markdown.read_text("utf-8"))
    # The picture was rendered from another recording than the one written now.
    source = out / "figures" / VIEWER_SOURCE
    stored = json.loads(source.read_text(encoding="utf-8"))
    source.write_text(json.dumps({**stored, "recording_digest": "0" * 64}), encoding="utf-8")
    written = reproduction.write_report(out, tiny)
    text = written.markdown.read_text(encoding="utf-8")
    missing = [line for line in text.splitlines() if "No viewer screenshot" in line]
    assert missing == [f"No viewer screenshot in this report: {problem}, and run `toolkit "
                       "report` again."]
    assert written.recordings.message == missing[0] and not written.recordings.kept
    # the stale picture is gone and nothing links to it
    assert not (out / "figures" / VIEWER_FIGURE).exists() and VIEWER_FIGURE not in text
    assert not source.exists() and VIEWER_SOURCE not in text
    assert set(written.recordings.files) == set(reproduction.SCENARIOS)
    assert all(p.is_file() for p in written.recordings.files.values())
    assert broken_links(written.markdown) == []


@pytest.mark.slow
def test_tested_checks_name_tests_that_exist(tiny):
    here = Path(__file__).resolve().parent
    named = [t for c in tiny.tier_a if c.status == TESTED for t in c.values["tests"]]
    assert named
    for test in named:
        path, _, name = test.partition("::")
        assert path.startswith("tests/"), test
        source = here / path.removeprefix("tests/")
        assert source.is_file(), test
        assert re.search(rf"^def {re.escape(name.split('[')[0])}\(", source.read_text("utf-8"),
                         re.M), test


@pytest.mark.slow
@pytest.mark.parametrize("beside", ["tests folder", "empty tests folder", "no tests folder"])
def test_tested_checks_do_not_depend_on_what_lies_beside_the_package(tiny, tmp_path,
                                                                     monkeypatch, beside):
    # Where the package sits (a checkout, site-packages) must not change the report.
    fake = tmp_path / "models" / "wheeled_robot" / "reproduction.py"
    fake.parent.mkdir(parents=True)
    if beside == "tests folder":
        (tmp_path / "tests").mkdir()
        (tmp_path / "tests" / "test_plant.py").write_text("")
    elif beside == "empty tests folder":
        (tmp_path / "tests").mkdir()
    monkeypatch.setattr(reproduction, "__file__", str(fake))
    tests = ["tests/test_plant.py::test_A4_energy_is_conserved_without_torque"]
    check = reproduction._tested("A4", "claim", tests, "how")
    assert (check.status, check.values) == (TESTED, {"tests": tests})
    assert check.detail == "how; see `tests/test_plant.py::test_A4_energy_is_conserved_" \
        "without_torque`"


@pytest.mark.slow
def test_no_rerun_says_so(tiny, tmp_path):
    written = reproduction.write_report(tmp_path / "reports", tiny, rerun=False)
    assert written.recordings is None
    assert "Not written in this run (`--no-rerun`)." in written.markdown.read_text("utf-8")


@pytest.mark.slow
def test_a_tier_a_failure_on_full_runs_sets_the_exit_status(tiny, tmp_path, monkeypatch,
                                                             capsys):
    failing = Check("A8", "E3 and E4 limits", FAIL, "E3 PD: collision", "collided")
    full = dataclasses.replace(tiny, duration_scale=1.0, tier_a=tiny.tier_a[:7] + [failing]
                               + tiny.tier_a[8:])
    monkeypatch.setattr(reproduction, "reproduce", lambda *args, **kwargs: full)
    # the tuning section would take minutes
    monkeypatch.setattr("toolkit.models.wheeled_robot.reproduction.tuning.IN_REPORT", False)
    assert cli.main(["report", "--no-rerun", "--mc-runs", "2", "--out",
                     str(tmp_path / "r")]) == 1
    assert "  A8   FAIL   E3 and E4 limits" in capsys.readouterr().out
    assert (tmp_path / "r" / reproduction.REPORT_NAME).is_file()   # written all the same


# ------------------------------------------------------------------------------- the CLI
def test_cli_rejects_bad_durations(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["report", "--duration-scale", "0"])
    assert exc.value.code == 2
    assert "duration scale 0 must lie in (0, 1]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["report", "--quick", "--duration-scale", "0.5"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_cli_refuses_a_folder_it_did_not_write_before_running(tmp_path, capsys):
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "todo.txt").write_text("keep me")
    assert cli.main(["report", "--quick", "--out", str(foreign)]) == 1
    err = capsys.readouterr().err
    assert "holds files that no report wrote" in err and "[1/" not in err
    assert (foreign / "todo.txt").read_text() == "keep me"
    afile = tmp_path / "report.md"
    afile.write_text("x")
    assert cli.main(["report", "--quick", "--out", str(afile)]) == 1
    assert "is a file; give a folder with --out" in capsys.readouterr().err


def test_cli_refuses_an_unwritable_parent_folder_before_running(tmp_path, capsys):
    blocker = tmp_path / "taken"
    blocker.write_text("a file where the report's parent folder should be")
    assert cli.main(["report", "--quick", "--out", str(blocker / "report")]) == 1
    err = capsys.readouterr().err
    assert f"cannot write into the output folder {blocker}: it is a file" in err
    assert "plant" not in err and "[1/" not in err   # nothing was built or run
    assert blocker.read_text() == "a file where the report's parent folder should be"


def test_scaled_duration_is_checked():
    scenario = reproduction.load_scenario("E3")
    assert reproduction.scaled_duration(scenario, 0.25) == pytest.approx(2.0)
    with pytest.raises(ReportError, match=r"duration scale 1.5 must lie in \(0, 1\]"):
        reproduction.scaled_duration(scenario, 1.5)


# -------------------------------------------------------------------- documents and tables
def test_markdown_table_escapes_pipes_and_checks_widths():
    text = markdown_table(["a", "b|c"], [(1, "x|y")], ["l", "r"])
    assert text.splitlines() == ["| a | b\\|c |", "| --- | ---: |", "| 1 | x\\|y |"]
    with pytest.raises(ReportError, match="row 1 has 1 cells for 2 columns"):
        markdown_table(["a", "b"], [("only",)])
    with pytest.raises(ReportError, match="one alignment of l, r, c per column"):
        markdown_table(["a"], [], ["x"])


def test_document_links_relative_existing_files(tmp_path):
    (tmp_path / "figures").mkdir()
    image = tmp_path / "figures" / "a.png"
    image.write_bytes(b"png")
    doc = Document(tmp_path / "report.md", "Title")
    doc.heading("Section")
    doc.figure(image, "Fig. A", extra=[image])
    doc.checks([Check("B1", "claim", FAIL, "1 > 0", "because"),
                Check("B2", "other", FAIL, "2 > 0", "because"),
                Check("A1", "fact", PASS, "ok")])
    doc.write()
    text = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert text.startswith("# Title\n")
    assert "![Fig. A](figures/a.png)\n\n*Fig. A* ([PNG](figures/a.png))" in text
    assert "* **B1, B2 FAIL.** because" in text          # one note for a shared reason
    assert "| B1 | **FAIL** | claim | 1 > 0 |" in text
    with pytest.raises(ReportError, match=r"cannot link to .*missing.png: no such file"):
        doc.figure(tmp_path / "missing.png", "gone")
    with pytest.raises(ReportError, match="level 1 must be 2 to 6"):
        doc.heading("x", 1)
    with pytest.raises(ReportError, match="status 'OK' is not one of PASS, FAIL"):
        Check("X", "claim", "OK")


def test_markdown_links_skip_code_urls_and_anchors(tmp_path):
    text = ("![a](fig/a.png) [b](b.csv \"title\") `[c](c.md)`\n```\n[d](d.md)\n```\n"
            "[e](https://example.org/e) [f](#section) [g](missing.md#part) "
            "![ρ_min [m] \\] ok](h.png)")
    assert markdown_links(text) == ["fig/a.png", "b.csv", "https://example.org/e", "#section",
                                    "missing.md#part", "h.png"]
    md = tmp_path / "r.md"
    md.write_text(text, encoding="utf-8")
    (tmp_path / "b.csv").write_text("x")
    assert broken_links(md) == ["fig/a.png", "missing.md#part", "h.png"]


def test_json_and_csv_are_deterministic_and_keep_non_finite_numbers(tmp_path):
    data = {"b": 0.1 + 0.2, "a": [1, math.nan, math.inf], "flag": True}
    text = json_text(data)
    assert text == json_text(dict(data))
    assert list(json.loads(text)) == ["b", "a", "flag"]
    back = json.loads(text)
    assert back["b"] == 0.3 and math.isnan(back["a"][1]) and back["a"][2] == math.inf
    assert json.loads(json_text(data, digits=None))["b"] == 0.1 + 0.2
    path = write_json(tmp_path / "m.json", data)
    assert path.read_text(encoding="utf-8") == text
    rows = [{"run": "E1/pd", "x": 0.30000000000000004, "ok": False, "t": math.inf}]
    assert csv_text(["run", "x", "ok", "t"], rows) == "run,x,ok,t\nE1/pd,0.3,false,inf\n"
    write_csv(tmp_path / "m.csv", ["run", "x", "ok", "t"], rows)
    with pytest.raises(ReportError, match=r"columns \['y'\] that the header lacks"):
        csv_text(["run"], [{"run": 1, "y": 2}])


def test_tables_write_six_significant_digits_so_machines_agree():
    # Pairs of values the same report gave on two builds (the last bit differs).
    pairs = [(0.036715529995492734, 0.03671552999549274), (42.93259042772288, 42.93259042772287)]
    for a, b in pairs:
        assert json_text({"x": a}) == json_text({"x": b})
        assert csv_text(["x"], [{"x": a}]) == csv_text(["x"], [{"x": b}])
    assert json_text({"x": 1217710.2719930753, "y": -1.5200329268566026e-05, "n": 12345678,
                      "z": 0.0}) == '{\n "x": 1217710.0,\n "y": -1.52003e-05,\n "n": 12345678,' \
        '\n "z": 0.0\n}\n'
    assert csv_text(["x"], [{"x": 2 / 3}]) == "x\n0.666667\n"


def test_compare_numbers_tolerates_round_off_only():
    committed = {"runs": {"E1": {"IAE": 1.0, "t": math.inf, "u": math.nan, "n": 3}},
                 "ids": ["A1"]}
    assert compare_numbers({"runs": {"E1": {"IAE": 1.0 + 1e-12, "t": math.inf,
                                            "u": math.nan, "n": 3}}, "ids": ["A1"]},
                           committed) == []
    problems = compare_numbers({"runs": {"E1": {"IAE": 1.001, "t": 5.0, "u": math.nan,
                                                "extra": 1}}, "ids": ["A2"]}, committed)
    assert problems == [
        "/runs/E1/n: missing from the fresh result",
        "/runs/E1/IAE: 1.001, committed 1.0 (difference 0.001)",
        "/runs/E1/t: 5.0, committed inf",
        "/runs/E1/extra: new, not in the committed result",
        "/ids[0]: 'A2', committed 'A1'",
    ]


# ------------------------------------------------------------------------------ publishing
def make_report(folder, text="new"):
    (folder / "r.md").write_text(f"[data](data.txt) {text}", encoding="utf-8")
    (folder / "data.txt").write_text(text)


def test_report_folder_replaces_an_earlier_report(tmp_path):
    dest = tmp_path / "reports"
    with ReportFolder(dest) as folder:
        make_report(folder.path, "first")
    assert (dest / "data.txt").read_text() == "first" and (dest / MARKER_NAME).is_file()
    with ReportFolder(dest) as folder:
        make_report(folder.path, "second")
        (folder.path / "more.txt").write_text("2")
        assert (dest / "data.txt").read_text() == "first"     # untouched until the end
    assert (dest / "data.txt").read_text() == "second" and (dest / "more.txt").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]


def test_report_folder_keeps_files_no_report_wrote(tmp_path):
    """reports/benchmarks.md (written by benchmarks/run_all.py) survives a new report; a file
    only the previous report wrote does not."""
    dest = tmp_path / "reports"
    with ReportFolder(dest) as folder:
        make_report(folder.path, "first")
        (folder.path / "figures").mkdir()
        (folder.path / "figures" / "old.png").write_text("stale")
    (dest / "benchmarks.md").write_text("# Benchmarks")
    with ReportFolder(dest) as folder:
        make_report(folder.path, "second")
    assert (dest / "benchmarks.md").read_text() == "# Benchmarks"
    assert not (dest / "figures" / "old.png").exists()
    assert (dest / "data.txt").read_text() == "second"
    assert "data.txt" in (dest / MARKER_NAME).read_text().splitlines()


def test_a_failed_report_leaves_the_old_one_intact(tmp_path):
    dest = tmp_path / "reports"
    with ReportFolder(dest) as folder:
        make_report(folder.path, "old")
    with pytest.raises(RuntimeError, match="simulation failed"):
        with ReportFolder(dest) as folder:
            make_report(folder.path, "half")
            raise RuntimeError("simulation failed")
    assert (dest / "data.txt").read_text() == "old"
    with pytest.raises(ReportError, match=r"r.md: links to missing files data.txt; the report "
                       "was not published"):
        with ReportFolder(dest) as folder:
            (folder.path / "r.md").write_text("[data](data.txt)")
    assert (dest / "data.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]


def test_report_folder_refuses_folders_it_did_not_write(tmp_path):
    foreign = tmp_path / "src"
    foreign.mkdir()
    (foreign / "main.py").write_text("print()")
    with pytest.raises(ReportError, match=r"src holds files that no report wrote \(no "
                       r"\.toolkit-report marker\); choose an empty or new folder"):
        ReportFolder(foreign)
    empty = tmp_path / "empty"
    empty.mkdir()
    with ReportFolder(empty) as folder:
        make_report(folder.path)
    assert (empty / "data.txt").is_file()


def test_a_claim_part_that_does_not_hold_keeps_the_verdict_at_partly():
    fig5 = next(c for c in reproduction.CLAIMS if c.figures == "Fig. 5")
    passed = {"B7": Check("B7", "e_ssF_x halves", PASS, "", "", {})}
    assert reproduction.claim_verdict(fig5, passed) == reproduction.REPRODUCED
    assert reproduction.claim_verdict(fig5, passed, (True,)) == reproduction.REPRODUCED
    # "the F_y error remains zero" measured and false: not the whole claim reproduced
    assert reproduction.claim_verdict(fig5, passed, (False,)) == reproduction.PARTLY
    failed = {"B7": Check("B7", "e_ssF_x halves", FAIL, "", "", {})}
    assert reproduction.claim_verdict(fig5, failed, (False,)) == reproduction.NOT_REPRODUCED


@pytest.mark.slow
def test_fig5_verdict_counts_the_f_y_remark(tiny):
    fig5 = next(c for c in reproduction.CLAIMS if c.figures == "Fig. 5")
    enn, pd = (tiny.metric("E2", c, "ess_F_y") for c in ("enn_fpd", "pd"))
    assert reproduction.claim_findings(tiny, fig5) == (
        max(enn, pd) <= reproduction.ZERO_FORCE_ERROR,)
    row = next(r for r in reproduction._verdict_rows(tiny) if r[0] == "Fig. 5")
    checks = {c.id: c for c in tiny.tier_b}
    assert row[2] == "**" + reproduction.claim_verdict(
        fig5, checks, reproduction.claim_findings(tiny, fig5)) + "**"
