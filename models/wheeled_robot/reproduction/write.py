"""The report's files: Rerun recordings, metrics.json/.csv and paper-reproduction.md."""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from toolkit import __version__
from toolkit.metrics import format_metric, metrics_table
from toolkit.paths import build_dir
from toolkit.report import Document, ReportFolder, tally_text, write_csv, write_json

from ..control import fig1
from ..model.body import PART_LABELS as BODY_PART_LABELS
from ..model.body import PARTS as BODY_PARTS
from ..model.scenario import DEFAULT_OPTIONS
from .checks import (A8_CLEARANCE_ERROR, A8_FINAL_ERROR, A8_SWITCHES, A8_TORQUE, BETTER, POSE_IAE,
                     UNDECIDED_COMPONENT, WORSE, ZERO_FORCE_ERROR, _Metrics, _num)
from .figures import FigureFile, extra_figures, paper_figures, sweep_figures, sweep_table
from .prose import (ASSUMPTIONS, CLAIMS, PAPER_ERRORS, PAPER_VALUE_OPTIONS, assumption_rows,
                    _avoidance_qualification, claim_findings, claim_verdict,
                    _force_y_error_is_zero, _option_text)
from .runs import (BASELINE, BODY_CLEAR, CONTROLLER_LABELS, CONTROLLERS, METHOD,
                   OBSTACLE_SCENARIOS, SCENARIOS, Reproduction, RunSpec, scaled_duration)
from .tuning import write_tuning_section

#: The model document the report cites as "spec §N" (at the package's top, shipped with it).
MODEL_DOCUMENT = Path(__file__).parents[1] / "MODEL.md"

#: Where the report, its figures and tables go (relative to the report folder).
REPORT_NAME = "paper-reproduction.md"
FIGURES_DIR = "figures"
METRICS_JSON, METRICS_CSV = "metrics.json", "metrics.csv"
METRICS_FORMAT = "toolkit.PaperReproductionMetrics/1"


# ---------------------------------------------------------------------------------- Rerun
#: Scenario whose recording the report shows as a headless screenshot of the Rerun viewer.
SCREENSHOT_SCENARIO = "E4"
#: The screenshot, and beside it the digest of the recording it shows (in the figures folder).
SCREENSHOT_NAME = f"rerun_{SCREENSHOT_SCENARIO}.png"
SCREENSHOT_SOURCE_NAME = f"rerun_{SCREENSHOT_SCENARIO}.json"
SCREENSHOT_SOURCE_FORMAT = "toolkit.ScreenshotSource/1"


@dataclass(frozen=True)
class Recordings:
    """Rerun recordings of the report (one per scenario, under build/) and the screenshot,
    with ``source``, the file beside it that names the recording it shows (its digest);
    ``kept`` when the viewer could not render and the previous screenshot shows the same
    recording."""

    files: dict[str, Path]
    screenshot: Path | None
    message: str
    source: Path | None = None
    kept: bool = False


def screenshot_source(png: Path, rrd: Path, digest: str) -> Path:
    """Write the JSON beside ``png`` naming the recording it was rendered from; returns it.

    ``digest`` is :func:`toolkit.viz.rerun.recording_digest` of ``rrd`` (a ``.rrd`` file is
    never byte-identical between two writes of the same runs: Rerun stamps fresh ids and
    times into it; the digest covers what it holds)."""
    return write_json(png.with_name(SCREENSHOT_SOURCE_NAME), {
        "format": SCREENSHOT_SOURCE_FORMAT, "image": png.name, "recording": rrd.name,
        "recording_digest": digest,
        "digest_of": "the recording's decoded content: every logged cell with its timelines, "
                     "without Rerun's ids and wall-clock times, floats rounded to about 7 "
                     "significant digits (toolkit.viz.rerun.recording_digest)"})


def shown_recording(figures: Path | None) -> str | None:
    """The digest of the recording the screenshot in ``figures`` shows (None: no screenshot,
    or no readable record of its recording beside it)."""
    if figures is None or not (figures / SCREENSHOT_NAME).is_file():
        return None
    try:
        data = json.loads((figures / SCREENSHOT_SOURCE_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != SCREENSHOT_SOURCE_FORMAT \
            or data.get("image") != SCREENSHOT_NAME:
        return None
    digest = data.get("recording_digest")
    return digest if isinstance(digest, str) else None


def recordings_dir() -> Path:
    """``build/rerun/report``: where the report's recordings go."""
    return build_dir() / "rerun" / "report"


def write_recordings(rep: Reproduction, figures: Path, *, previous: Path | None = None,
                     notify: Callable[[str], None] | None = None) -> Recordings:
    """One recording per scenario (all four controllers side by side), and a headless
    screenshot of the viewer showing :data:`SCREENSHOT_SCENARIO` into ``figures``, with the
    digest of that recording beside it (:func:`screenshot_source`).

    A screenshot showing the same picture as the one in the ``previous`` figures folder keeps
    its bytes (renderers differ in single pixels between machines). Where the viewer cannot
    render (no Vulkan driver) or fails, the previous screenshot is kept if it shows the same
    recording (the same digest); otherwise there is no screenshot, and the reason, in one
    line, is returned for the report. Failing to write a recording is an error.
    """
    from toolkit.viz import rerun as rerun_viz

    from .rerun_layout import LAYOUT

    say = notify or (lambda text: None)
    files = {}
    for name in SCENARIOS:
        runs = {CONTROLLER_LABELS[c]: rep.result(name, c) for c in CONTROLLERS}
        files[name] = rerun_viz.log_results(runs, recordings_dir() / f"{name}.rrd",
                                            layout=LAYOUT, application_id=f"toolkit_{name}",
                                            recording_name=f"{name}, four controllers")
    say(f"Rerun recordings in {recordings_dir()}; headless viewer screenshot of "
        f"{SCREENSHOT_SCENARIO} ...")
    rrd = files[SCREENSHOT_SCENARIO]
    digest = rerun_viz.recording_digest(rrd)
    try:
        shot = rerun_viz.screenshot(rrd, figures / SCREENSHOT_NAME,
                                    like=previous / SCREENSHOT_NAME if previous else None)
    except rerun_viz.RerunError as exc:
        no_renderer = isinstance(exc, rerun_viz.NoRendererError)
        why = exc.problem if no_renderer else str(exc)
        shown = shown_recording(previous)
        if shown == digest:
            shot = figures / SCREENSHOT_NAME
            shutil.copyfile(previous / SCREENSHOT_NAME, shot)
            say(f"no new viewer screenshot ({why}); the {SCREENSHOT_SCENARIO} recording is "
                "unchanged, so the report keeps the screenshot of it")
            return Recordings(files, shot, "", screenshot_source(shot, rrd, digest), kept=True)
        if shown is not None:
            say(f"the previous screenshot shows another {SCREENSHOT_SCENARIO} recording than "
                "this one; the report says why there is no new one instead")
        elif previous is not None and (previous / SCREENSHOT_NAME).is_file():
            say(f"the previous screenshot does not name the recording it shows (no "
                f"{SCREENSHOT_SOURCE_NAME} beside it); the report says why there is no new "
                "one instead")
        return Recordings(files, None, f"No viewer screenshot in this report: {why}, and run "
                          "`toolkit report` again." if no_renderer else
                          f"No viewer screenshot in this report: {why}")
    return Recordings(files, shot, "", screenshot_source(shot, rrd, digest))


# ------------------------------------------------------------------------ metrics files
def metrics_document(rep: Reproduction) -> dict:
    """What ``metrics.json`` holds: every run's metrics, the sweep, Tier A and Tier B.

    Only numbers the code computes from the runs (no times, versions or paths), so two runs of
    the same code give the same document, and CI can compare it with the committed one.
    """
    return {
        "format": METRICS_FORMAT,
        "duration_scale": rep.duration_scale,
        "units": dict(rep.units),
        "runs": {key: {"scenario": spec.scenario, "controller": spec.controller,
                       "overrides": dict(spec.overrides), "metrics": rep.summaries[key]}
                 for key, spec in rep.specs.items()},
        "sweep": {"option": rep.sweep.option, "controller": rep.sweep.controller,
                  "values": list(rep.sweep.values), "scenarios": sweep_table(rep)},
        "tier_a": {c.id: c.as_json() for c in rep.tier_a},
        "tier_b": {c.id: c.as_json() for c in rep.tier_b},
        "body_clearance": {key: clearance.as_json() for key, clearance in rep.body.items()},
        "body_clear_runs": {key: {"scenario": spec.scenario, "controller": spec.controller,
                                  "overrides": dict(spec.overrides),
                                  "metrics": rep.variant_summaries[key]}
                            for key, spec in rep.variants.items()},
    }


def metrics_rows(rep: Reproduction) -> tuple[list[str], list[dict]]:
    """Columns and rows of ``metrics.csv``: one row per run, one column per metric (with unit)."""
    first = next(iter(rep.summaries.values()))
    named = {k: f"{k} [{rep.units[k]}]" if rep.units.get(k) else k for k in first}
    columns = ["run", "scenario", "controller", "overrides"] + list(named.values())
    rows = []
    for key, spec in rep.specs.items():
        row = {"run": key, "scenario": spec.scenario, "controller": spec.controller,
               "overrides": ";".join(f"{k}={v!r}" for k, v in spec.overrides)}
        row.update({named[k]: v for k, v in rep.summaries[key].items()})
        rows.append(row)
    return columns, rows


#: Metrics shown in the report's tables, per scenario mode (all are in the CSV and JSON).
TABLE_KEYS = {
    "position": ("IAE_x", "IAE_y", "IAE_phi", "ess_x", "ess_y", "ess_phi", "ess_norm",
                 "overshoot_x", "overshoot_y", "overshoot_phi", "t_settle_x", "t_settle_y",
                 "t_settle_phi", "heading_osc", "TV_theta_R", "TV_theta_L", "effort",
                 "tau_max", "path_length", "v_max", "e_final_xy"),
    "force": ("IAE_F_x", "IAE_F_y", "IAE_F_phi", "ess_F_x", "ess_F_y", "ess_F_phi",
              "ess_F_norm", "overshoot_F_x", "overshoot_F_y", "overshoot_F_phi", "t_settle_F_x",
              "t_settle_F_y", "rho_min", "rho_min_wheel", "rho_min_body", "body_collision",
              "t_zone", "TV_theta_R", "TV_theta_L", "effort", "tau_max", "path_length",
              "v_max"),
    "hybrid": ("IAE_x", "IAE_y", "IAE_phi", "ess_norm", "IAE_F_x", "IAE_F_y", "ess_F_norm",
               "rho_min", "rho_err", "collision", "rho_min_wheel", "rho_min_body",
               "body_collision", "t_zone", "switches", "TV_theta_R", "TV_theta_L", "effort",
               "tau_max", "path_length", "v_max", "e_final_xy"),
}


# ---------------------------------------------------------------------------------- report
@dataclass(frozen=True)
class WrittenReport:
    """Where :func:`write_report` put the report, the recordings it wrote, and how long its
    parts took (``timings`` [s], also in :func:`timings_file`; never in the report)."""

    folder: Path
    markdown: Path
    recordings: Recordings | None
    timings: dict[str, float] = field(default_factory=dict)


def timings_file() -> Path:
    """``build/report/timings.json``: the wall times of the last report (the report itself
    depends on its inputs only, so two runs of the same code write the same files)."""
    return build_dir() / "report" / "timings.json"


def write_timings(timings: Mapping[str, float], notes: Mapping[str, str] | None = None) -> Path:
    """Write ``timings`` [s] (and ``notes``, e.g. whether the tuning came from the cache) to
    :func:`timings_file`; returns it."""
    path = timings_file()
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json(path, {"format": "toolkit.ReportTimings/1",
                             "seconds": {k: round(v, 3) for k, v in timings.items()},
                             "notes": dict(notes or {})}, digits=None)


def _verdict_rows(rep: Reproduction) -> list[tuple[str, str, str, str]]:
    checks = {c.id: c for c in rep.tier_b}
    return [(c.figures, c.quote, f"**{claim_verdict(c, checks, claim_findings(rep, c))}**",
             ", ".join(f"{i} {checks[i].status}" for i in c.checks)) for c in CLAIMS]


def _write_intro(doc: Document, rep: Reproduction, n_runs: int) -> None:
    scale = rep.duration_scale
    sample_times = sorted({s.sample_time for s in rep.scenarios.values()})
    variants = (f", and {len(rep.variants)} more with the robot's body kept clear"
                if rep.variants else "")
    doc.paragraph(
        "Generated by `toolkit report` from the code in this repository: every experiment of "
        "the paper *Elman Fuzzy Adaptive Control for Obstacle Avoidance of Mobile Robots Using "
        "Hybrid Force/Position Incorporation* as specified in the project's reading of it, "
        f"the model document {doc.link(MODEL_DOCUMENT, 'MODEL.md')} (“spec §N” below is its "
        "section N: the equations as implemented and every assumption the paper leaves open; "
        "§7 the experiments), simulated with the compiled Fig. 1 diagram (T_s = "
        + ", ".join(f"{1000 * t:g} ms" for t in sample_times) + "), measured (§7.3) "
        f"and checked (§7.4). {n_runs} runs{variants}, toolkit {__version__}.")
    if scale < 1.0:
        doc.paragraph(f"**Shortened run:** every duration is scaled by {scale:g}. The numbers "
                      "show that the pipeline works; they are not the reproduction. Run "
                      "`toolkit report` without `--duration-scale`/`--quick` for that.")
    doc.paragraph(f"**Tier A** (implementation correctness, must pass): {tally_text(rep.tier_a)}. "
                  f"**Tier B** (the paper's claims, reported, never gating): "
                  f"{tally_text(rep.tier_b)}.")
    doc.table(["figures", "the paper claims", "verdict", "checks"], _verdict_rows(rep))


def _write_setup(doc: Document, rep: Reproduction, diagram_file: Path | None) -> None:
    doc.heading("Experiments")
    rows = []
    for name, s in rep.scenarios.items():
        obstacles = "; ".join(f"({o.x:g}, {o.y:g}, R {o.radius:g})" for o in s.obstacles) or "–"
        rows.append((name, s.description, s.mode + (f", {s.selection} S" if s.mode == "hybrid"
                                                    else ""),
                     f"{scaled_duration(s, rep.duration_scale):g}", obstacles))
    doc.table(["scenario", "what", "mode", "T [s]", "obstacles (x, y, R) [m]"], rows)
    doc.paragraph(
        "Controllers (configurations of the same Fig. 1 diagram): **PD** — Table III gains, no "
        "compensation; **FPD** — self-tuning fuzzy PD; **ENN+PD** — PD with both Elman "
        "compensators; **ENN+fuzzy** — the paper's method, fuzzy PD with both Elman "
        "compensators. The paper compares PD with ENN+fuzzy; the two ablations separate the "
        "contributions of the fuzzy gains and the networks.")
    if "E1" in rep.scenarios and "E3" in rep.scenarios:
        step = [(rep.metric(n, c, "v_max"), rep.metric(n, c, "tau_max"))
                for n in ("E1", "E2") if n in rep.scenarios for c in ("pd", "enn_fpd")]
        path = [(rep.metric(n, c, "v_max"), rep.metric(n, c, "tau_max"))
                for n in ("E3", "E4") if n in rep.scenarios for c in ("pd", "enn_fpd")]
        e1 = rep.scenarios["E1"]
        jump = math.dist(e1.start[:2], e1.goal[:2])
        doc.paragraph(
            "E1 and E2 keep the paper's step set-points with the Table III gains, so they ask the "
            f"robot for a {_num(jump, 2)} m jump at once: PD and ENN+fuzzy reach "
            f"v_max up to {_num(max(v for v, _ in step))} m/s and τ_max up to "
            f"{_num(max(t for _, t in step))} N·m there, which no real drive delivers (spec "
            "§8.22). They test the controllers as the paper set them up, not physical motion. "
            "E3 and E4 follow planned references: v_max ≤ "
            f"{_num(max(v for v, _ in path))} m/s, τ_max ≤ {_num(max(t for _, t in path))} N·m.")
    if diagram_file is not None:
        doc.figure(diagram_file, "Fig. 1 — the hybrid force/position control scheme, drawn from "
                   "the wiring of the simulated diagram.")


def _write_claims(doc: Document, rep: Reproduction, figures: Mapping[str, list[FigureFile]]
                  ) -> None:
    doc.heading("The paper's claims, figure by figure")
    checks = {c.id: c for c in rep.tier_b}
    for claim in CLAIMS:
        verdict = claim_verdict(claim, checks, claim_findings(rep, claim))
        doc.heading(f"{claim.figures}: {claim.shows} — {verdict}", 3)
        doc.paragraph(f"The paper: {claim.quote}.")
        doc.checks([checks[i] for i in claim.checks])
        if claim.figures == "Fig. 5":
            m = _Metrics(rep)
            holds = ("it does" if _force_y_error_is_zero(rep) else
                     f"here it does not (threshold {ZERO_FORCE_ERROR:g} N)")
            b4 = checks["B4"].values.get("x", {})
            outcome = {BETTER: "overshoots no more than PD's", WORSE: "overshoots more than "
                       "PD's", UNDECIDED_COMPONENT: "overshoots under neither controller"}.get(
                           b4.get("outcome"), "cannot be compared on this run")
            doc.paragraph("“The F_y error remains zero”: "
                          + m.text("E2", "ess_F_y", "e_ssF_y") + f"; {holds}. "
                          "“The transient is shorter”: B4 (under Figs. 6–7) compares the "
                          "overshoot on every force component, F_x included: "
                          + m.text("E2", "overshoot_F_x") + f", so ENN+fuzzy's F_x transient "
                          f"{outcome}; " + m.text("E2", "t_settle_F_x") + ".")
        if claim.figures == "Figs. 10–13" and all(n in rep.scenarios
                                                 for n in OBSTACLE_SCENARIOS):
            doc.paragraph(_avoidance_qualification(rep))
        for fig in figures.get(claim.figures, ()):
            doc.figure(fig.image, fig.caption, extra=fig.extra)


def _write_metrics(doc: Document, rep: Reproduction, json_file: Path, csv_file: Path) -> None:
    doc.heading("Metrics of every run")
    doc.paragraph(
        f"All four controllers on every scenario (spec §7.3; e = Z_d − Z with the heading "
        f"wrapped, e_F = F_d − F; sums by the rectangle rule; e_ss = mean |e| over the last "
        f"10 %; \"> T\": never settles within the run). Every metric of every run, the sweep "
        f"and the checks are in {doc.link(csv_file)} and {doc.link(json_file)}.")
    for name, scenario in rep.scenarios.items():
        summaries = {CONTROLLER_LABELS[c]: rep.summaries[RunSpec(name, c).key]
                     for c in CONTROLLERS}
        doc.heading(f"{name} ({scenario.mode})", 3)
        doc.raw(metrics_table(summaries, TABLE_KEYS[scenario.mode], rep.units))


def body_rows(rep: Reproduction) -> list[tuple[str, ...]]:
    """The body-clearance table: per E3/E4 run (plain and body-clear) and obstacle, the
    minimum clearance [m] of the task point, each wheel contact point and the footprint."""
    rows = []
    for name in OBSTACLE_SCENARIOS:
        for overrides in ((), BODY_CLEAR):
            for controller in (BASELINE, METHOD):
                key = RunSpec(name, controller, overrides).key
                if key not in rep.body:
                    continue
                body = rep.body[key]
                for k, (ox, oy, radius) in enumerate(body.obstacles):
                    rows.append((name, CONTROLLER_LABELS[controller],
                                 "kept clear" if overrides else "paper (task point only)",
                                 f"#{k} ({ox:g}, {oy:g})",
                                 *(_num(body.minima[part][k]) for part in BODY_PARTS)))
    return rows


def _body_findings(rep: Reproduction) -> str:
    """The body paragraph's numbers: how far the wheels get in, and what keeping clear costs."""
    m, parts = _Metrics(rep), []
    for name in OBSTACLE_SCENARIOS:
        runs = []
        for controller in (BASELINE, METHOD):
            body = rep.body[RunSpec(name, controller).key]
            part, k = min(((p, k) for p in ("wheel_R", "wheel_L")
                           for k in range(len(body.obstacles))),
                          key=lambda pk: body.minima[pk[0]][pk[1]])
            value = body.minima[part][k]
            where = (f"enters obstacle #{k} by {_num(-100 * value, 2)} cm" if value < 0 else
                     f"keeps {_num(100 * value, 2)} cm from obstacle #{k}")
            runs.append(f"with {CONTROLLER_LABELS[controller]} the {BODY_PART_LABELS[part]}'s "
                        f"contact point {where} while the task point keeps "
                        f"{_num(body.minimum('task_point'))} m")
        parts.append(f"in {name} " + "; ".join(runs))
    radius = DEFAULT_OPTIONS["body_radius"]
    robot = rep.result(OBSTACLE_SCENARIOS[0], BASELINE).metadata["robot"]
    half_track = 0.5 * robot["l"]
    text = [f"The paper's avoidance protects a point. The virtual force, the switch S and the "
            f"planned path act on the task point P_d alone (spec §3), which keeps the desired "
            f"clearance ρ_d = {_num(rep.scenarios[OBSTACLE_SCENARIOS[0]].desired_clearance)} m "
            f"from each obstacle surface; the wheels sit half a track ({_num(half_track)} m) to "
            f"either side of the axle midpoint, d = {_num(robot['d'])} m behind P_d, and nothing "
            f"keeps them out: " + "; ".join(parts)
            + f". The table measures the body to the real obstacles (spec §3.1): both wheel "
            f"contact points and a footprint circle of radius `body_radius` (default "
            f"{radius:g} m" + (", the half-track: the smallest circle about the axle midpoint "
                               "that holds both wheel contact points"
                               if math.isclose(radius, half_track) else "")
            + ") around the axle midpoint; a negative clearance is a collision."]
    if rep.variants:
        kept, broken = [], []
        for key, spec in rep.variants.items():
            body, v = rep.body[key], rep.variant_summaries[key]
            label = f"{spec.scenario} {CONTROLLER_LABELS[spec.controller]}"
            kept.append(f"{label}: footprint {_num(body.minimum('footprint'))} m, wheels "
                        f"{_num(body.wheels)} m, path length {_num(v['path_length'])} m "
                        f"(without the option "
                        f"{_num(m(spec.scenario, spec.controller, 'path_length'))} m)")
            limits = _a8_failures(v)
            if limits:
                broken.append(f"{label} ({', '.join(limits)})")
        clear = all(rep.body[k].wheels > 0 and rep.body[k].minimum("footprint") > 0
                    for k in rep.variants)
        text.append(
            "The option `keep_body_clear = true` grows every obstacle by `body_radius` for the "
            "planner, the virtual force and the switch, so the task point keeps ρ_d from the "
            "grown surface and the footprint at least ρ_d − d from the real one (up to the "
            "tracking error): " + "; ".join(kept) + ". "
            + ("The body stays clear in every one of these runs." if clear else
               "The body still touches an obstacle in some of these runs.")
            + (" The price shows in the control: against the grown obstacles, A8's limits "
               "(spec §7.4) are missed by " + "; ".join(broken) + " — "
               + ("the grown obstacles' influence zones overlap in "
                  + ", ".join(sorted({rep.variants[k].scenario for k in rep.variants
                                      if _zones_overlap(rep, k)}))
                  + ", where the virtual forces of two obstacles add up. "
                  if any(_zones_overlap(rep, k) for k in rep.variants) else "")
               + "Keeping the body clear this way is an option to examine, not a fix of the "
               "paper's method." if broken else
               " Every one of them also meets A8's limits (spec §7.4) against the grown "
               "obstacles."))
    return " ".join(text)


def _a8_failures(metrics: Mapping[str, Any]) -> list[str]:
    """Which of A8's limits a run's metrics miss, as text (empty: all met)."""
    failures = []
    if metrics["collision"]:
        failures.append("collision")
    if metrics["rho_err"] > A8_CLEARANCE_ERROR:
        failures.append(f"|ρ_min − ρ_d| = {_num(metrics['rho_err'])} m")
    if metrics["e_final_xy"] > A8_FINAL_ERROR:
        failures.append(f"final ‖e_xy‖ = {_num(metrics['e_final_xy'])} m")
    if metrics["tau_max"] > A8_TORQUE:
        failures.append(f"τ_max = {_num(metrics['tau_max'])} N·m")
    if metrics["switches"] > A8_SWITCHES:
        failures.append(f"{format_metric('switches', metrics['switches'])} switches")
    return failures


def _zones_overlap(rep: Reproduction, key: str) -> bool:
    """Whether the influence zones of two obstacles, as the run ``key``'s avoidance saw them
    (grown by the footprint with keep_body_clear), overlap."""
    spec = rep.variants.get(key) or rep.specs[key]
    scenario = rep.scenarios[spec.scenario]
    grow = rep.body[key].body_radius if dict(spec.overrides).get("keep_body_clear") else 0.0
    reach = scenario.influence_width + grow
    rows = [(o.x, o.y, o.radius) for o in scenario.obstacles]
    return any(math.dist(a[:2], b[:2]) < a[2] + b[2] + 2 * reach
               for i, a in enumerate(rows) for b in rows[i + 1:])


def _write_body(doc: Document, rep: Reproduction) -> None:
    doc.heading("The robot's body", 3)
    doc.paragraph(_body_findings(rep))
    doc.table(["scenario", "controller", "avoidance", "obstacle"]
              + [f"{BODY_PART_LABELS[p]} [m]" for p in BODY_PARTS], body_rows(rep),
              ["l"] * 4 + ["r"] * len(BODY_PARTS))


def _write_sweep(doc: Document, rep: Reproduction, figures: Sequence[FigureFile]) -> None:
    sweep = rep.sweep
    doc.heading("ENN learning-rate sweep")
    doc.paragraph(
        f"{CONTROLLER_LABELS[sweep.controller]} on {', '.join(sweep.scenarios)} with "
        f"η ∈ {{{', '.join(f'{v:g}' for v in sweep.values)}}} (default "
        f"{DEFAULT_OPTIONS[sweep.option]:g}, option `{sweep.option}`): spec §4 asks to report "
        "the sensitivity rather than hard-wire one value.")
    table = sweep_table(rep)
    header = [sweep.label] + [f"{n} {what}" for n in table for what in ("ΣIAE", "|e_ss|")]
    rows = [[f"{v:g}"] + [_num(table[n][k][i]) for n in table for k in ("IAE_sum", "ess_norm")]
            for i, v in enumerate(sweep.values)]
    rows.append(["PD"] + [_num(float(sum(rep.metric(n, BASELINE, i) for i in POSE_IAE))
                               if k == "IAE_sum" else rep.metric(n, BASELINE, k))
                          for n in table for k in ("IAE_sum", "ess_norm")])
    doc.table(header, rows, ["l"] + ["r"] * (len(header) - 1))
    best = []
    for name, series in table.items():
        for key, what in (("IAE_sum", "ΣIAE"), ("ess_norm", "|e_ss|")):
            values = series[key]
            i = min(range(len(values)), key=values.__getitem__)
            best.append(f"{name}: the lowest {what} is {_num(values[i])} at η = "
                        f"{sweep.values[i]:g}")
    doc.paragraph("; ".join(best) + ".")
    for fig in figures:
        doc.figure(fig.image, fig.caption, extra=fig.extra)


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when inside it (reports name no machine)."""
    try:
        return Path(path).resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return str(path)


def _write_recordings(doc: Document, recordings: Recordings | None) -> None:
    doc.heading("Rerun recordings")
    if recordings is None:
        doc.paragraph("Not written in this run (`--no-rerun`).")
        return
    doc.paragraph(
        "One recording per scenario with the four controllers side by side (map, Figs. 2–9 "
        "style time series, switch events), written under the build folder: "
        + ", ".join(f"`{p.name}`" for p in recordings.files.values())
        + f" in `{_shown(recordings_dir())}`. Open one with `toolkit view FILE.rrd`.")
    if recordings.screenshot is not None:
        doc.figure(recordings.screenshot, f"The Rerun viewer with the {SCREENSHOT_SCENARIO} "
                   "recording, rendered headless; the JSON names the recording it shows (its "
                   "digest).", extra=[recordings.source] if recordings.source else ())
    else:
        doc.paragraph(recordings.message)


def _write_checks(doc: Document, rep: Reproduction) -> None:
    doc.heading("Tier A — implementation correctness")
    doc.paragraph("Must pass (spec §7.4). TESTED: checked by the named test of the test suite "
                  "(too slow or too internal to repeat here).")
    doc.checks(rep.tier_a)
    doc.heading("Tier B — the paper's claims")
    doc.paragraph("ENN+fuzzy against PD, exactly as spec §7.4 defines each check; reported, "
                  "never gating. Each failure is explained with the numbers that show why.")
    doc.checks(rep.tier_b)


def _write_assumptions(doc: Document, rep: Reproduction) -> None:
    doc.heading("Assumptions")
    doc.paragraph("Where the paper is silent, vague or wrong, the spec makes an assumption "
                  "([A]); each is a named setting. Options are keys of a scenario's `[options]` "
                  "table (defaults in `scenario.DEFAULT_OPTIONS`).")
    doc.table(["assumption", "spec", "set by (value)"], assumption_rows(rep.scenarios))
    doc.paragraph("Options that hold the paper's own values ([P], Table III gains): "
                  + ", ".join(_option_text(k, rep.scenarios) for k in PAPER_VALUE_OPTIONS) + ".")
    listed = {k for a in ASSUMPTIONS for k in a.options} | set(PAPER_VALUE_OPTIONS)
    others = [k for k in DEFAULT_OPTIONS if k not in listed]
    if others:
        doc.paragraph("Further options: " + ", ".join(_option_text(k, rep.scenarios)
                                                      for k in others) + ".")
    doc.heading("Errors of the paper corrected", 3)
    doc.bullets(PAPER_ERRORS)


def _write_howto(doc: Document) -> None:
    doc.heading("Reproducing this report")
    doc.paragraph(
        "`toolkit report` (or `make report` from a fresh clone) rebuilds this folder: it "
        "compiles the diagram once per scenario structure, runs every experiment, and replaces "
        "the folder only when everything succeeded. `toolkit report --quick` runs shortened "
        "durations for a smoke test; `--out DIR` writes elsewhere; `--no-rerun` skips the "
        "recordings. The test suite regenerates the metrics and fails if they differ from "
        "the committed `metrics.json` beyond round-off.")


def write_report(out: Path | str, rep: Reproduction, *, rerun: bool = True,
                 notify: Callable[[str], None] | None = None,
                 mc_runs: int | None = None,
                 timings: Mapping[str, float] | None = None) -> WrittenReport:
    """Write the report folder ``out`` (atomically replacing an earlier report).

    Holds :data:`REPORT_NAME`, ``figures/`` (PNG, SVG for the diagram and the top views),
    ``metrics.csv`` and ``metrics.json``. ``rerun`` also writes one recording per scenario under
    ``build/rerun/report`` and a viewer screenshot. Fig. 1 is drawn from the real wiring of
    the E3 diagram. ``mc_runs``: samples per controller of the robustness Monte Carlo
    (:func:`.robustness.mc_runs`). Wall times go to :func:`timings_file` (with ``timings``
    measured before, e.g. the runs), never into the report.
    """
    say = notify or (lambda text: None)
    seconds, notes = dict(timings or {}), {}
    clock = [time.perf_counter()]

    def lap(name: str) -> None:
        now = time.perf_counter()
        seconds[name], clock[0] = now - clock[0], now

    with ReportFolder(out) as folder:
        root = folder.path
        figures_dir = root / FIGURES_DIR
        figures_dir.mkdir()
        say("figures ...")
        diagram_file = fig1.diagram_svg(rep.scenarios["E3"], figures_dir / "fig01_diagram.svg")
        paper = paper_figures(rep, figures_dir)
        extra = extra_figures(rep, figures_dir)
        sweep = sweep_figures(rep, figures_dir)
        lap("figures")
        recordings = (write_recordings(rep, figures_dir, notify=say,
                                       previous=Path(out).absolute() / FIGURES_DIR)
                      if rerun else None)
        lap("Rerun recordings and screenshot")
        json_file = write_json(root / METRICS_JSON, metrics_document(rep))
        columns, rows = metrics_rows(rep)
        csv_file = write_csv(root / METRICS_CSV, columns, rows)

        doc = Document(root / REPORT_NAME, "Reproduction of the paper's experiments")
        _write_intro(doc, rep, len(rep.specs) + 1)
        _write_setup(doc, rep, diagram_file)
        _write_claims(doc, rep, paper)
        doc.heading("Beyond the paper's figures")
        for heading, text, figs in extra:
            doc.heading(heading, 3)
            if text:
                doc.paragraph(text)
            for fig in figs:
                doc.figure(fig.image, fig.caption, extra=fig.extra)
        _write_body(doc, rep)
        _write_sweep(doc, rep, sweep)
        tuning = write_tuning_section(doc, rep, notify=say)
        if tuning is not None:
            notes["tuning"] = "read from the cache" if tuning.cached else "computed"
        lap("tuning section")
        from .robustness import write_section as write_robustness   # its own Monte Carlo
        for mc in write_robustness(doc, rep, figures_dir, runs=mc_runs, notify=say):
            seconds[f"robustness Monte Carlo {mc.scenario} ({mc.runs} samples)"] = mc.seconds
        lap("robustness section")
        _write_recordings(doc, recordings)
        _write_metrics(doc, rep, json_file, csv_file)
        _write_checks(doc, rep)
        _write_assumptions(doc, rep)
        _write_howto(doc)
        doc.write()
    lap("the rest of the report")
    write_timings(seconds, notes)
    destination = Path(out).absolute()
    if recordings is not None and recordings.screenshot is not None:
        # it was written into the staging folder, which is now the destination
        moved = destination / FIGURES_DIR
        recordings = Recordings(recordings.files, moved / recordings.screenshot.name,
                                recordings.message, moved / recordings.source.name,
                                recordings.kept)
    return WrittenReport(destination, destination / REPORT_NAME, recordings, seconds)
