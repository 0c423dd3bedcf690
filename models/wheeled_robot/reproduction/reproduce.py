"""The paper reproduction report: run every experiment, measure, check, and write the report.

This is the job behind ``toolkit report``. It runs the Fig. 1 diagram on every shipped scenario
with all four controllers (PD, FPD, ENN+PD, ENN+fuzzy) and an ENN learning-rate sweep, computes
the metrics of spec §7.3, evaluates the acceptance criteria of spec §7.4 (Tier A: correctness,
Tier B: the paper's claims) and writes ``paper-reproduction.md`` with its figures (in the paper's
order), the metrics as CSV and JSON, the assumptions made (spec [A] items) and, claim by claim,
whether it reproduced and why not::

    rep = reproduce()                     # all runs, metrics and checks; no files
    metrics_document(rep)                 # what reports/metrics.json holds
    write_report("reports", rep)          # the whole folder, atomically

Runs go through :func:`toolkit.models.wheeled_robot.control.fig1.run` (compiled once per scenario
structure, cached), so a report is deterministic: the same code gives the same numbers, and
``metrics.json`` is byte-identical between two runs.

The work is split by responsibility; this module runs it (:func:`reproduce`) and re-exports what
the command and the tests use:

* :mod:`.runs`: the run plan, :class:`Reproduction` (runs, summaries, results);
* :mod:`.checks`: Tier A (correctness) and Tier B (the paper's claims);
* :mod:`.prose`: claims and verdicts, qualifications, assumptions, the paper's errors;
* :mod:`.figures`: the report's figures (drawn by :mod:`.plots`);
* :mod:`.write`: Rerun recordings, metrics files and the markdown report.
"""

from __future__ import annotations

from typing import Callable

from toolkit.result import SimResult

# Most names below are re-exported: `toolkit report` and the tests use them from here.
from ..control import fig1
from ..model.body import SUMMARY_UNITS as BODY_SUMMARY_UNITS
from ..model.body import body_clearance
from ..model.body import summary as body_summary
from ..model.scenario import DEFAULT_OPTIONS, load_scenario
from .checks import (A5_STEPS, A5_TOLERANCE, A8_CLEARANCE_ERROR, A8_FINAL_ERROR, A8_SWITCHES,
                     A8_TORQUE, BETTER, EIGENVALUE_TOLERANCE, FORCE_COMPONENTS, PLANAR_FORCE_IAE,
                     PLANAR_IAE, POSE_IAE, SPEC_DYNAMICS_TABLE, UNDECIDED_COMPONENT, WORSE,
                     ZERO_FORCE_ERROR, _force_overshoot_check, _num, _tested, overshoot_outcome,
                     tier_a_checks, tier_b_checks)
from .figures import FigureFile, extra_figures, paper_figures, sweep_figures, sweep_table
from .metrics import summarize, summary_units
from .prose import (ASSUMPTIONS, CLAIMS, NOT_REPRODUCED, PAPER_ERRORS, PAPER_VALUE_OPTIONS, PARTLY,
                    RC_SCENARIOS, REPRODUCED, UNDECIDED, Assumption, Claim,
                    _avoidance_qualification, _selection_comparisons, _wheels_clear,
                    assumption_rows, claim_findings, claim_verdict)
from .runs import (BASELINE, BODY_CLEAR, CONTROLLER_LABELS, CONTROLLERS, LEARNING_RATE_SWEEP,
                   METHOD, OBSTACLE_SCENARIOS, QUICK_SCALE, REPEAT_SCENARIO, SCENARIOS,
                   Reproduction, RunSpec, Sweep, _identical, body_clear_plan, run_plan,
                   scaled_duration, sweep_key)
from .write import (FIGURES_DIR, METRICS_CSV, METRICS_FORMAT, METRICS_JSON, MODEL_DOCUMENT,
                    REPORT_NAME, SCREENSHOT_NAME, SCREENSHOT_SCENARIO, SCREENSHOT_SOURCE_NAME,
                    TABLE_KEYS, Recordings, WrittenReport, _verdict_rows, body_rows,
                    metrics_document, metrics_rows, recordings_dir, screenshot_source,
                    shown_recording, timings_file, write_recordings, write_report, write_timings)


def reproduce(duration_scale: float = 1.0, *, progress: bool = True,
              notify: Callable[[str], None] | None = None,
              sweep: Sweep = LEARNING_RATE_SWEEP) -> Reproduction:
    """Run every experiment and evaluate Tier A and Tier B; writes no report files.

    ``duration_scale`` (0, 1] shortens every run (1: the spec's durations). ``progress`` shows
    the simulation's status line per run; ``notify(text)`` receives one line before each run.
    """
    say = notify or (lambda text: None)
    scenarios = {name: load_scenario(name) for name in SCENARIOS}
    plan = run_plan(sweep)
    summaries, results, specs, body = {}, {}, {}, {}

    def simulate_run(spec: RunSpec) -> tuple[SimResult, dict[str, float]]:
        duration = scaled_duration(scenarios[spec.scenario], duration_scale)
        result = fig1.run(spec.scenario, spec.controller, duration=duration,
                          overrides=dict(spec.overrides) or None, progress=progress)
        return result, {**summarize(result), **body_summary(result)}

    for i, spec in enumerate(plan, start=1):
        duration = scaled_duration(scenarios[spec.scenario], duration_scale)
        say(f"[{i}/{len(plan) + 1}] {spec.label}: {duration:g} s")
        result, summaries[spec.key] = simulate_run(spec)
        specs[spec.key] = spec
        if not spec.overrides:
            results[spec.key] = result
            if scenarios[spec.scenario].obstacles:
                body[spec.key] = body_clearance(result)
    units = {**summary_units(results[RunSpec(SCENARIOS[0], BASELINE).key]),
             **BODY_SUMMARY_UNITS}

    extra = body_clear_plan()
    variants, variant_summaries, variant_results = {}, {}, {}
    for j, spec in enumerate(extra, start=1):
        duration = scaled_duration(scenarios[spec.scenario], duration_scale)
        say(f"[body clear {j}/{len(extra)}] {spec.label}: {duration:g} s")
        result, variant_summaries[spec.key] = simulate_run(spec)
        variants[spec.key], variant_results[spec.key] = spec, result
        body[spec.key] = body_clearance(result)

    say(f"[{len(plan) + 1}/{len(plan) + 1}] {REPEAT_SCENARIO} "
        f"{CONTROLLER_LABELS[METHOD]} again (A7: bit-identical repeat)")
    repeat_scenario = scenarios[REPEAT_SCENARIO]
    again = fig1.run(REPEAT_SCENARIO, METHOD, duration=scaled_duration(repeat_scenario,
                                                                      duration_scale),
                   overrides=None, progress=progress)
    identical, n_signals, worst = _identical(results[RunSpec(REPEAT_SCENARIO, METHOD).key], again)
    repeat = {"scenario": REPEAT_SCENARIO, "controller": METHOD, "identical": identical,
              "signals": n_signals, "max_abs_difference": worst}

    rep = Reproduction(duration_scale, scenarios, specs, summaries, units, results, repeat, sweep,
                       variants=variants, variant_summaries=variant_summaries,
                       variant_results=variant_results, body=body)
    rep.tier_a = tier_a_checks(rep)
    rep.tier_b = tier_b_checks(rep)
    return rep
