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

Runs go through :func:`toolkit.models.wheeled_robot.fig1.run` (compiled once per scenario
structure, cached), so a report is deterministic: the same code gives the same numbers, and
``metrics.json`` is byte-identical between two runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from toolkit import __version__
from toolkit.metrics import format_metric, metrics_table, summarize, summary_units
from toolkit.paths import build_dir
from toolkit.report import (FAIL, NOT_EVALUATED, PASS, TESTED, Check, Document, ReportError,
                            ReportFolder, status_of, tally_text, write_csv, write_json)
from toolkit.result import SimResult
from toolkit.viz import plots

from . import fig1
from .body import SUMMARY_UNITS as BODY_SUMMARY_UNITS
from .body import PART_LABELS as BODY_PART_LABELS
from .body import PARTS as BODY_PARTS
from .body import BodyClearance, body_clearance
from .body import summary as body_summary
from .body import with_body_signals
from .scenario import DEFAULT_OPTIONS, Scenario, load_scenario

#: The four controller configurations of the Fig. 1 diagram, and their display labels.
CONTROLLERS = fig1.CONTROLLERS
CONTROLLER_LABELS = {"pd": "PD", "fpd": "FPD", "enn_pd": "ENN+PD", "enn_fpd": "ENN+fuzzy"}
#: The paper's comparison: Table III PD against its method, ENN+fuzzy.
BASELINE, METHOD = "pd", "enn_fpd"

#: Scenarios of the report, in the order of the metrics tables (spec §7.1).
SCENARIOS = ("E1", "E2", "E3", "E4", "E3rc", "E4rc", "E3lit")
#: Scenarios whose runs make up Tier A's A8 (and Tier B's B10, B11).
OBSTACLE_SCENARIOS = ("E3", "E4")
#: Scenario run twice for A7 (the most stateful run: path, switch, both ENNs learning).
REPEAT_SCENARIO = "E4"

#: Duration scale of ``toolkit report --quick`` [-].
QUICK_SCALE = 0.2

#: The model document the report cites as "spec §N" (beside this module, shipped with it).
MODEL_DOCUMENT = Path(__file__).with_name("MODEL.md")

#: Where the report, its figures and tables go (relative to the report folder).
REPORT_NAME = "paper-reproduction.md"
FIGURES_DIR = "figures"
METRICS_JSON, METRICS_CSV = "metrics.json", "metrics.csv"
METRICS_FORMAT = "toolkit.PaperReproductionMetrics/1"


@dataclass(frozen=True)
class Sweep:
    """A one-parameter sweep of a scenario option for one controller on some scenarios."""

    option: str
    values: tuple[float, ...]
    scenarios: tuple[str, ...]
    controller: str
    label: str


#: The ENN learning-rate sweep (spec §4: "sweep η and report it rather than hard-wiring one").
LEARNING_RATE_SWEEP = Sweep("enn_learning_rate", (0.0005, 0.001, 0.002, 0.005, 0.01),
                            ("E1", "E3"), METHOD, "ENN learning rate η [-]")

# ---------------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunSpec:
    """One simulation: a scenario, a controller and scenario-option overrides."""

    scenario: str
    controller: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        """Stable name of the run: ``E3/enn_fpd`` or ``E1/enn_fpd/enn_learning_rate=0.005``."""
        return "/".join([self.scenario, self.controller]
                        + [f"{k}={v!r}" for k, v in self.overrides])

    @property
    def label(self) -> str:
        """``E3 ENN+fuzzy`` (with the overrides, if any)."""
        extra = "".join(f", {k} = {v:g}" if isinstance(v, float) else f", {k} = {v}"
                        for k, v in self.overrides)
        return f"{self.scenario} {CONTROLLER_LABELS[self.controller]}{extra}"


def run_plan(sweep: Sweep = LEARNING_RATE_SWEEP) -> list[RunSpec]:
    """Every run of the report: each scenario with each controller, then the sweep's extra runs
    (a sweep value equal to the scenario's own setting reuses the plain run)."""
    plan = [RunSpec(s, c) for s in SCENARIOS for c in CONTROLLERS]
    for name in sweep.scenarios:
        own = load_scenario(name).options[sweep.option]
        plan += [RunSpec(name, sweep.controller, ((sweep.option, value),))
                 for value in sweep.values if value != own]
    return plan


#: The option override of the body-clear variants, and the runs that show it (MODEL.md §3.1).
BODY_CLEAR = (("keep_body_clear", True),)


def body_clear_plan() -> list[RunSpec]:
    """E3 and E4 with PD and ENN+fuzzy, obstacles grown by the footprint for the avoidance.

    Kept apart from :func:`run_plan` (the paper's runs and the sweep): they answer a question
    the paper does not ask, whether the robot's body, not just its task point, stays clear."""
    return [RunSpec(s, c, BODY_CLEAR) for s in OBSTACLE_SCENARIOS for c in (BASELINE, METHOD)]


def sweep_key(sweep: Sweep, scenario: Scenario, value: float) -> str:
    """Key of the run of ``sweep`` at ``value`` on ``scenario``."""
    overrides = () if value == scenario.options[sweep.option] else ((sweep.option, value),)
    return RunSpec(scenario.name, sweep.controller, overrides).key


@dataclass
class Reproduction:
    """Everything a report shows: runs, their metrics, the checks. Built by :func:`reproduce`."""

    duration_scale: float
    scenarios: dict[str, Scenario]
    specs: dict[str, RunSpec]
    summaries: dict[str, dict[str, float]]
    units: dict[str, str]
    results: dict[str, SimResult]            # plain runs only (sweep runs are not kept)
    repeat: dict[str, Any]
    sweep: Sweep
    tier_a: list[Check] = field(default_factory=list)
    tier_b: list[Check] = field(default_factory=list)
    #: the body-clear variants (:func:`body_clear_plan`): specs, metrics and results by key
    variants: dict[str, RunSpec] = field(default_factory=dict)
    variant_summaries: dict[str, dict[str, float]] = field(default_factory=dict)
    variant_results: dict[str, SimResult] = field(default_factory=dict)
    #: per-obstacle body clearance of every kept run with obstacles (plain and variants)
    body: dict[str, BodyClearance] = field(default_factory=dict)

    def metric(self, scenario: str, controller: str, key: str) -> float:
        """One metric of a plain run (see :func:`toolkit.metrics.summarize` for the keys)."""
        return self.summaries[RunSpec(scenario, controller).key][key]

    def result(self, scenario: str, controller: str) -> SimResult:
        """The SimResult of a plain run."""
        return self.results[RunSpec(scenario, controller).key]

    def variant(self, scenario: str, controller: str) -> SimResult:
        """The SimResult of the body-clear variant of a run."""
        return self.variant_results[RunSpec(scenario, controller, BODY_CLEAR).key]

    def variant_metric(self, scenario: str, controller: str, key: str) -> float:
        """One metric of the body-clear variant of a run."""
        return self.variant_summaries[RunSpec(scenario, controller, BODY_CLEAR).key][key]

    def pair(self, scenario: str) -> dict[str, SimResult]:
        """PD and ENN+fuzzy runs of a scenario, labelled for figures."""
        return {CONTROLLER_LABELS[c]: self.result(scenario, c) for c in (BASELINE, METHOD)}


def scaled_duration(scenario: Scenario, scale: float) -> float:
    """The run duration [s] of ``scenario`` at duration ``scale``, a whole number of samples."""
    if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
        raise ReportError(f"duration scale {scale!r} must lie in (0, 1]; 1 runs the spec's "
                          "durations, 0.2 is --quick")
    steps = max(2, int(round(scenario.duration * scale / scenario.sample_time)))
    return steps * scenario.sample_time


def _identical(first: SimResult, second: SimResult) -> tuple[bool, int, float]:
    """(bit-identical?, number of signals compared, max |difference|)."""
    same = first.names == second.names and np.array_equal(first.time, second.time)
    worst = 0.0
    for name in first.names:
        a, b = first[name], second[name] if name in second else None
        if b is None or a.shape != b.shape:
            return False, len(first.names), math.inf
        same = same and np.array_equal(a, b, equal_nan=True)
        finite = np.isfinite(a) & np.isfinite(b)
        if finite.any():
            worst = max(worst, float(np.max(np.abs(a[finite] - b[finite]))))
    return same, len(first.names), worst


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


# ---------------------------------------------------------------------------------- Tier A
#: Spec §1.5 table, as printed: D11, D12, the eigenvalues of D and the Coriolis coefficient
#: per (parameter set, variant). Kept as text: the printed digits set the tolerance of A1.
SPEC_DYNAMICS_TABLE = {
    ("paper_tableI", "paper"): ("1.299197", "-1.093347", "0.20585", "2.392544", "0.013608"),
    ("paper_tableI", "derived"): ("1.282925", "-1.077075", "0.20585", "2.36", "0.010800"),
    ("consistent", "paper"): ("1.64085", "-1.01835", "0.6225", "2.6592", "0.21360"),
    ("consistent", "derived"): ("1.49125", "-0.86875", "0.6225", "2.36", "0.010800"),
}
#: A2's tolerance on the eigenvalues of D (spec §7.4).
EIGENVALUE_TOLERANCE = 1e-6


def _printed_tolerance(text: str) -> float:
    """Half a unit of the last printed digit of a number written as ``text``."""
    decimals = len(text.partition(".")[2])
    return 0.5 * 10.0 ** (-decimals)


def _code(text: str) -> str:
    return f"`{text}`"


def _tested(check_id: str, claim: str, tests: Sequence[str], how: str) -> Check:
    """A criterion the test suite checks (too slow or too internal to re-run in a report).

    Names the tests without looking for them, so the report says the same wherever the package
    is installed; the suite checks that every named test exists (tests/test_report.py).
    """
    return Check(check_id, claim, TESTED, how + "; see " + ", ".join(_code(t) for t in tests),
                 values={"tests": list(tests)})


def _dynamics_checks() -> tuple[Check, Check]:
    """A1 and A2 from the plant's own derivation (controller_model evaluates D and n of it)."""
    import warnings

    from toolkit.errors import ToolkitWarning

    from .plant import controller_model

    a1_rows, a2_rows, a1_ok, a2_ok = [], [], True, True
    a1_values, a2_values = {}, {}
    for (params, variant), printed in SPEC_DYNAMICS_TABLE.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ToolkitWarning)   # paper_tableI: m < m_c, on purpose
            model = controller_model(variant, params)
        D, k = model.D_hat, model.coriolis_coefficient
        got = (D[0, 0], D[0, 1], k)
        expected = [float(printed[i]) for i in (0, 1, 4)]
        tolerance = [_printed_tolerance(printed[i]) for i in (0, 1, 4)]
        deviation = [abs(g - e) for g, e in zip(got, expected)]
        ok = all(d <= t for d, t in zip(deviation, tolerance)) and D[1, 1] == D[0, 0]
        a1_ok &= ok
        case = f"{params}/{variant}"
        a1_values[case] = {"D11": got[0], "D12": got[1], "coriolis": got[2],
                           "max_deviation": max(deviation)}
        a1_rows.append(f"{case}: D11 = {got[0]:.7g}, D12 = {got[1]:.7g}, k = {got[2]:.6g}")
        eig = np.linalg.eigvalsh(D)
        table_eig = sorted(float(printed[i]) for i in (2, 3))
        eig_dev = float(np.max(np.abs(eig - table_eig)))
        asym = float(abs(D[0, 1] - D[1, 0]))
        ok2 = eig_dev <= EIGENVALUE_TOLERANCE and eig.min() > 0 and asym <= 1e-15
        a2_ok &= ok2
        a2_values[case] = {"eigenvalues": eig.tolist(), "max_deviation": eig_dev,
                           "asymmetry": asym}
        a2_rows.append(f"{case}: eig = ({eig[0]:.7g}, {eig[1]:.7g}), |Δ| ≤ {eig_dev:.1e}")
    a1 = Check("A1", "D and n of the derived plant equal the §1.5 closed forms (both variants, "
               "both parameter sets)", status_of(a1_ok),
               "; ".join(a1_rows) + ": equal to the spec's table to its printed digits. The "
               "closed forms to 1e-12 at random states: "
               + _code("tests/test_plant.py::test_A1_derived_D_and_n_equal_closed_forms"),
               "" if a1_ok else "D or the Coriolis coefficient differs from the spec's table "
               "beyond its printed digits: the plant derivation and §1.5 disagree.",
               a1_values)
    a2 = Check("A2", f"D symmetric positive definite, eigenvalues as in §1.5 to "
               f"{EIGENVALUE_TOLERANCE:g}", status_of(a2_ok), "; ".join(a2_rows),
               "" if a2_ok else "an eigenvalue of D differs from the spec's table or D is not "
               "symmetric positive definite.", a2_values)
    return a1, a2


def _fuzzy_check() -> Check:
    """A6 on the scheduler's own SX functions: partition of unity, table interpolation."""
    import casadi as ca

    from . import fuzzy

    e, ec = ca.SX.sym("E"), ca.SX.sym("EC")
    mu = ca.Function("mu", [e], [fuzzy.memberships(e)])
    tables = {"dKp": fuzzy.DELTA_KP, "dKd": fuzzy.DELTA_KD}
    infer = {name: ca.Function(name, [e, ec], [fuzzy.infer(e, ec, table)])
             for name, table in tables.items()}
    x = np.linspace(-5.0, 5.0, 2001)
    partition = float(np.max(np.abs(np.array(mu.map(x.size)(x)).sum(axis=0) - 1.0)))
    nodes = np.arange(-3.0, 4.0)
    grid_dev = 0.0
    for name, table in tables.items():
        f = infer[name]
        for j, node_e in enumerate(nodes):
            for k, node_ec in enumerate(nodes):
                grid_dev = max(grid_dev, abs(float(f(node_e, node_ec)) - table[j, k] / 3))
                if j < 6 and k < 6:   # centre of a cell: the mean of its four corners
                    corners = table[j:j + 2, k:k + 2].mean() / 3
                    grid_dev = max(grid_dev, abs(float(f(node_e + 0.5, node_ec + 0.5)) - corners))
        # beyond the outer sets the inputs saturate: the edge of the table
        grid_dev = max(grid_dev, abs(float(f(-7.0, 9.0)) - table[0, 6] / 3))
    origin = {name: float(f(0.0, 0.0)) for name, f in infer.items()}
    ok = (partition <= 1e-15 and grid_dev <= 1e-15 and origin["dKp"] == 0.0
          and abs(origin["dKd"] + 1.0 / 3.0) <= 1e-15)
    detail = (f"max |Σμ − 1| = {partition:.1e} on 2001 points in [−5, 5]; ΔK at the 49 nodes, "
              f"36 cell centres and beyond the shoulders deviates from the table by ≤ "
              f"{grid_dev:.1e}; ΔKp(0, 0) = {origin['dKp']:g}, ΔKd(0, 0) = {origin['dKd']:.6f}. "
              "Random points: "
              + _code("tests/test_wr_fuzzy.py::test_inference_equals_bilinear_interpolation_of"
                      "_the_tables"))
    return Check("A6", "Σμ = 1; fuzzy ΔK is the bilinear interpolation of the table; "
                 "ΔK(0, 0) = 0 (ΔKp) and −1/3 (ΔKd)", status_of(ok), detail,
                 "" if ok else "the fuzzy scheduler does not interpolate its rule table.",
                 {"partition_error": partition, "table_deviation": grid_dev,
                  "dKp_origin": origin["dKp"], "dKd_origin": origin["dKd"]})


def _path_check(scenarios: Mapping[str, Scenario]) -> Check:
    """A9 on the planner's paths of the obstacle scenarios."""
    from .path import Arc, plan_path

    rows, values, ok = [], {}, True
    for name in OBSTACLE_SCENARIOS:
        scenario = scenarios[name]
        rho_d = scenario.desired_clearance
        obstacles = [(o.x, o.y, o.radius) for o in scenario.obstacles]
        path = plan_path(scenario.start[:2], scenario.goal[:2], obstacles, rho_d)
        clearance_dev = max(abs(path.clearance(o) - rho_d) for o in obstacles)
        arc_dev = 0.0
        for segment in path.segments:
            if isinstance(segment, Arc):
                radius = next(o[2] for o in obstacles if (o[0], o[1]) == tuple(segment.centre))
                arc_dev = max(arc_dev, abs(segment.radius - radius - rho_d))
        gap = heading_jump = 0.0
        for a, b in zip(path.segments[:-1], path.segments[1:]):
            gap = max(gap, math.dist(a.end, b.start))
            jump = b.start_heading - a.end_heading
            heading_jump = max(heading_jump, abs(math.atan2(math.sin(jump), math.cos(jump))))
        case_ok = clearance_dev <= 1e-12 and arc_dev <= 1e-12 and gap <= 1e-12 \
            and heading_jump <= 1e-12
        ok &= case_ok
        values[name] = {"length": path.length, "segments": len(path.segments),
                        "clearance_deviation": clearance_dev, "arc_radius_deviation": arc_dev,
                        "junction_gap": gap, "junction_heading_jump": heading_jump}
        rows.append(f"{name}: {len(path.segments)} segments, L = {path.length:.4f} m, "
                    f"|clearance − ρ_d| ≤ {max(clearance_dev, arc_dev):.1e} m, junction gap ≤ "
                    f"{gap:.1e} m, heading jump ≤ {heading_jump:.1e} rad")
    return Check("A9", "planned path: clearance ρ_d on the arcs, tangent at every junction (C¹)",
                 status_of(ok), "; ".join(rows),
                 "" if ok else "the planned path leaves the ρ_d circle or kinks at a junction.",
                 values)


#: A5: samples compared and the allowed difference between compiled C and SX evaluation.
A5_STEPS, A5_TOLERANCE = 3000, 1e-12


def _codegen_check(scenario: Scenario) -> Check:
    """A5 on the Fig. 1 step of ``scenario`` with ENN+fuzzy: free symbols, C against SX."""
    from toolkit.simulate import simulate, simulate_python

    build = fig1.assemble(scenario, METHOD)
    flat = fig1.flat_diagram(scenario)
    x0, p = fig1.run_vectors(build, flat)
    free = flat.step.has_free()
    compiled = simulate(flat, A5_STEPS, x0=x0, p=p, progress=False)
    symbolic = simulate_python(flat, A5_STEPS, x0=x0, p=p)
    worst = max(float(np.max(np.abs(compiled[n] - symbolic[n]))) for n in compiled.names)
    worst = max(worst, float(np.max(np.abs(np.subtract(compiled.metadata["x_final"],
                                                       symbolic.metadata["x_final"])))))
    ok = not free and worst <= A5_TOLERANCE
    return Check("A5", "the step function has no free symbols; generated C = SX evaluation to "
                 f"{A5_TOLERANCE:g} over {A5_STEPS} steps", status_of(ok),
                 f"{scenario.name} {CONTROLLER_LABELS[METHOD]}: step {flat.step.name()} with "
                 f"{flat.step.n_instructions()} SX instructions, "
                 f"{'free symbols' if free else 'no free symbols'}; max |C − SX| over "
                 f"{len(compiled.names)} signals and the final state = {worst:g}",
                 "" if ok else "the generated C and the symbolic step disagree, or the step "
                 "has free symbols.",
                 {"free_symbols": free, "instructions": flat.step.n_instructions(),
                  "max_abs_difference": worst})


#: A8's limits (spec §7.4).
A8_CLEARANCE_ERROR = 0.01      # |ρ_min − ρ_d| [m]
A8_FINAL_ERROR = 0.01          # final ‖e_xy‖ [m]
A8_TORQUE = 100.0              # τ_max [N·m]
A8_SWITCHES = 10


def _obstacle_check(rep: Reproduction) -> Check:
    """A8 from the E3/E4 runs of PD and ENN+fuzzy."""
    rows, values, failures, ok = [], {}, [], True
    for name in OBSTACLE_SCENARIOS:
        for controller in (BASELINE, METHOD):
            m = rep.summaries[RunSpec(name, controller).key]
            criteria = {
                "no collision": not m["collision"],
                f"|ρ_min − ρ_d| ≤ {A8_CLEARANCE_ERROR:g} m": m["rho_err"] <= A8_CLEARANCE_ERROR,
                f"final ‖e_xy‖ ≤ {A8_FINAL_ERROR:g} m": m["e_final_xy"] <= A8_FINAL_ERROR,
                f"τ_max ≤ {A8_TORQUE:g} N·m": m["tau_max"] <= A8_TORQUE,
                f"≤ {A8_SWITCHES} switches": m["switches"] <= A8_SWITCHES,
            }
            run_ok = all(criteria.values())
            ok &= run_ok
            label = f"{name} {CONTROLLER_LABELS[controller]}"
            values[f"{name}/{controller}"] = {
                "collision": m["collision"], "rho_min": m["rho_min"], "rho_err": m["rho_err"],
                "e_final_xy": m["e_final_xy"], "tau_max": m["tau_max"],
                "switches": m["switches"], "passed": run_ok}
            rows.append(f"{label}: ρ_min = {m['rho_min']:.4f} m (|ρ_min − ρ_d| = "
                        f"{m['rho_err']:.4f}), final ‖e_xy‖ = {m['e_final_xy']:.4f} m, "
                        f"τ_max = {m['tau_max']:.1f} N·m, {m['switches']} switches")
            failures += [f"{label}: not {what}" for what, held in criteria.items() if not held]
    explanation = ""
    if not ok:
        explanation = "; ".join(failures) + "."
        if rep.duration_scale < 1.0:
            explanation += (f" The runs were shortened to {rep.duration_scale:g} of their "
                            "duration, so the robot has not reached the goal yet; A8 holds for "
                            "the full durations only.")
    return Check("A8", "E3 and E4, PD and ENN+fuzzy: no collision, |ρ_min − ρ_d| ≤ 0.01 m, final "
                 "‖e_xy‖ ≤ 0.01 m, τ_max ≤ 100 N·m, ≤ 10 switches", status_of(ok),
                 "; ".join(rows), explanation, values)


def tier_a_checks(rep: Reproduction) -> list[Check]:
    """Tier A of spec §7.4 (implementation correctness), A1–A9."""
    a1, a2 = _dynamics_checks()
    a3 = _tested("A3", "full KKT model and reduced model agree to 1e-9 over 5 s; max |A q̇| ≤ "
                 "1e-10", ["tests/test_plant.py::test_A3_full_KKT_model_agrees_with_reduced_model"],
                 "5000 RK4 steps of both models, four variant/parameter cases")
    a4 = _tested("A4", "τ = 0: |ΔE| ≤ 1e-9 J over 5 s (RK4, 1 ms)",
                 ["tests/test_plant.py::test_A4_energy_is_conserved_without_torque"],
                 "reduced and full model, four cases")
    a5 = _codegen_check(rep.scenarios[REPEAT_SCENARIO])
    repeat = rep.repeat
    a7_ok = bool(repeat["identical"])
    a7 = Check("A7", "the same seed gives bit-identical runs", status_of(a7_ok),
               f"{repeat['scenario']} {CONTROLLER_LABELS[repeat['controller']]} run twice: "
               f"{repeat['signals']} signals, max |difference| = "
               f"{repeat['max_abs_difference']:g}" + (", bit-identical" if a7_ok else ""),
               "" if a7_ok else "a repeated run differs: some state or cache leaks between runs.",
               dict(repeat))
    return [a1, a2, a3, a4, a5, _fuzzy_check(), a7, _obstacle_check(rep),
            _path_check(rep.scenarios)]


# ---------------------------------------------------------------------------------- Tier B
def _defined(*values: float) -> bool:
    return all(not (isinstance(v, float) and math.isnan(v)) for v in values)


def _holds(condition: Callable[[], bool], *values: float) -> bool | None:
    """``condition()`` if every value is defined, else None (not evaluable)."""
    return bool(condition()) if _defined(*values) else None


def _all(conditions: Sequence[bool | None]) -> bool | None:
    if any(c is None for c in conditions):
        return None
    return all(conditions)


def _ratio(a: float, b: float) -> float:
    if not _defined(a, b) or math.isinf(a) or math.isinf(b):
        return math.nan
    return a / b if b != 0 else (math.inf if a > 0 else math.nan)


def _num(value: float, digits: int = 4) -> str:
    return format_metric("", value, digits=digits)


class _Metrics:
    """Metric look-up for the Tier B checks, with the display conventions they share."""

    def __init__(self, rep: Reproduction):
        self.rep = rep

    def __call__(self, scenario: str, controller: str, key: str) -> float:
        return self.rep.metric(scenario, controller, key)

    def pair(self, scenario: str, key: str) -> tuple[float, float]:
        """(ENN+fuzzy, PD) values of a metric."""
        return self(scenario, METHOD, key), self(scenario, BASELINE, key)

    def text(self, scenario: str, key: str, label: str | None = None) -> str:
        """``IAE_x: ENN+fuzzy 0.12, PD 0.34 m·s``."""
        enn, pd = self.pair(scenario, key)
        duration = self(scenario, METHOD, "duration")
        unit = self.rep.units.get(key, "")
        return (f"{label or key}: ENN+fuzzy {format_metric(key, enn, duration)}, PD "
                f"{format_metric(key, pd, duration)}" + (f" {unit}" if unit and unit != "1"
                                                         else ""))

    def sum_of(self, scenario: str, controller: str, keys: Sequence[str]) -> float:
        return float(sum(self(scenario, controller, k) for k in keys))


#: A steady-state force error below this counts as "zero" for Fig. 5's F_y remark [N].
ZERO_FORCE_ERROR = 0.01

#: Components summed into the composite errors of B2 and B10.
POSE_IAE = ("IAE_x", "IAE_y", "IAE_phi")
PLANAR_IAE = ("IAE_x", "IAE_y")
PLANAR_FORCE_IAE = ("IAE_F_x", "IAE_F_y")


def _position_diagnosis(rep: Reproduction) -> str:
    """What heading oscillation and wheel undulation say about the E1 runs (for failures)."""
    m = _Metrics(rep)
    osc_enn, osc_pd = m.pair("E1", "heading_osc")
    tv = {c: m.pair("E1", f"TV_{w}") for c, w in (("R", "theta_R"), ("L", "theta_L"))}
    ess = {c: m.pair("E1", f"ess_{c}") for c in ("x", "y", "phi")}
    parts = ["E1 final errors (mean |e| over the last 10 %): " + ", ".join(
        f"{c} ENN+fuzzy {_num(e)} / PD {_num(p)}" for c, (e, p) in ess.items())
        + " (m, m, rad)."]
    if _defined(osc_enn, osc_pd):
        parts.append(f"Heading oscillation (RMS of φ about its 0.5 s moving average): ENN+fuzzy "
                     f"{_num(osc_enn)} rad, PD {_num(osc_pd)} rad "
                     f"({_num(_ratio(osc_enn, osc_pd), 3)}×).")
    parts.append("Wheel-angle total variation (1 = monotone rotation): " + ", ".join(
        f"θ{c} ENN+fuzzy {_num(e)} / PD {_num(p)}" for c, (e, p) in tv.items()) + ".")
    worse_motion = (_defined(osc_enn, osc_pd) and osc_enn > 1.2 * osc_pd) or any(
        _defined(e, p) and e > 1.2 * p for e, p in tv.values())
    smaller_error = sum(e < p for e, p in ess.values() if _defined(e, p)) >= 2
    if smaller_error and worse_motion:
        parts.append("Where ENN+fuzzy gets closer to the set-point it does so by moving more: "
                     "the heading swings and the wheels reverse more than under PD. A "
                     "differential-drive robot can only creep sideways by such back-and-forth "
                     "steering, so this is the compensator exploiting the nonholonomic "
                     "structure, not a better-damped regulator (spec §8.21).")
    else:
        parts.append("The residual error is structural: with two wheels and a three-dimensional "
                     "task the J⁺ law has a one-parameter family of equilibria at rest (spec "
                     "§2.1), so where the robot stops depends on its transient, and no "
                     "continuous time-invariant compensator can drive x, y and φ to zero "
                     "together (Brockett's condition, spec §8.21).")
    return " ".join(parts)


def _force_diagnosis(rep: Reproduction) -> str:
    """The E2 force errors of both controllers and how much the force ENN learned."""
    pairs = {c: _Metrics(rep).pair("E2", f"ess_F_{c}") for c in ("x", "y", "phi")}
    symbol = {"x": "F_x", "y": "F_y", "phi": "F_φ"}
    parts = ["E2 steady-state force errors: " + ", ".join(
        f"{symbol[c]} ENN+fuzzy {_num(e)} / PD {_num(p)}" for c, (e, p) in pairs.items())
        + " (N, N, rad)."]
    better = [symbol[c] for c, (e, p) in pairs.items() if _defined(e, p) and e < p]
    worse = [symbol[c] for c, (e, p) in pairs.items() if _defined(e, p) and e >= p]
    if better and worse:
        parts.append(f"ENN+fuzzy lowers the error on {', '.join(better)} and not on "
                     f"{', '.join(worse)}: two wheels cannot serve three force components at "
                     "once (J⁺ is a least-squares compromise, spec §2.1), so a gain on one axis "
                     "can cost another.")
    result = rep.result("E2", METHOD)
    if "Phi_F" in result:
        peak = np.max(np.abs(result["Phi_F"]), axis=0)
        parts.append("Largest learned force compensation |Φ_F|: " + ", ".join(
            f"{c} {_num(float(v), 3)}" for c, v in zip(("x", "y", "φ"), peak)) + " (N, N, rad).")
    return " ".join(parts)


def _avoidance_diagnosis(rep: Reproduction) -> str:
    """Clearance, switches and torque of both controllers in E3 and E4."""
    m = _Metrics(rep)
    rows = []
    for name in OBSTACLE_SCENARIOS:
        for controller in (BASELINE, METHOD):
            rows.append(f"{name} {CONTROLLER_LABELS[controller]}: ρ_min "
                        f"{_num(m(name, controller, 'rho_min'))} m, "
                        f"{format_metric('switches', m(name, controller, 'switches'))} switches, "
                        f"τ_max {_num(m(name, controller, 'tau_max'))} N·m")
    return "; ".join(rows) + "."


def _shortened_note(rep: Reproduction) -> str:
    if rep.duration_scale >= 1.0:
        return ""
    return (f" (These runs were shortened to {rep.duration_scale:g} of the spec's durations; "
            "the verdict holds for this run only.)")


def _check(rep: Reproduction, check_id: str, claim: str, condition: bool | None, detail: str,
           why: Callable[[], str], values: Mapping[str, Any]) -> Check:
    status = status_of(condition)
    explanation = ""
    if status == FAIL:
        explanation = why() + _shortened_note(rep)
    elif status == NOT_EVALUATED:
        explanation = ("a metric it needs is undefined for this run (e.g. the run is shorter "
                       "than the metric's evaluation window)." + _shortened_note(rep))
    return Check(check_id, claim, status, detail, explanation, values)


#: Outcomes of one component of a "≤ on every component" comparison (B4).
BETTER, WORSE, UNDECIDED_COMPONENT = "no worse", "worse", "decides nothing"
#: The force components of Figs. 5–7, with their symbols.
FORCE_COMPONENTS = {"x": "F_x", "y": "F_y", "phi": "F_φ"}


def overshoot_outcome(enn: float, pd: float) -> str | None:
    """B4's verdict on one component: :data:`BETTER` (ENN+fuzzy ≤ PD), :data:`WORSE`, or
    :data:`UNDECIDED_COMPONENT` when neither controller's error crosses zero (0 % and 0 %: the
    component says nothing about overshoot); None when a value is undefined."""
    if not _defined(enn, pd):
        return None
    if enn == 0.0 and pd == 0.0:
        return UNDECIDED_COMPONENT
    return BETTER if enn <= pd else WORSE


def _force_overshoot_check(rep: Reproduction) -> Check:
    """B4 over every force component of Figs. 5–7: passes only if none is worse, and a
    component where neither controller overshoots is counted as deciding nothing."""
    m = _Metrics(rep)
    pairs = {c: m.pair("E2", f"overshoot_F_{c}") for c in FORCE_COMPONENTS}
    outcomes = {c: overshoot_outcome(e, p) for c, (e, p) in pairs.items()}
    parts = []
    for c, (e, p) in pairs.items():
        symbol, outcome = FORCE_COMPONENTS[c], outcomes[c]
        if outcome == UNDECIDED_COMPONENT:
            parts.append(f"{symbol}: neither crosses zero (ENN+fuzzy {_num(e)} %, PD {_num(p)} "
                         "%): decides nothing")
        else:
            parts.append(f"{symbol}: ENN+fuzzy {_num(e)} %, PD {_num(p)} %"
                         + (f" ({outcome})" if outcome else ""))
    decided = [c for c, o in outcomes.items() if o in (BETTER, WORSE)]
    worse = [FORCE_COMPONENTS[c] for c, o in outcomes.items() if o == WORSE]
    if any(o is None for o in outcomes.values()):
        status, explanation = NOT_EVALUATED, (
            "an overshoot is undefined for this run (a component without an initial error)."
            + _shortened_note(rep))
    elif worse:
        status = FAIL
        explanation = (f"ENN+fuzzy overshoots more than PD on {', '.join(worse)}; B4 passes "
                       "only if no component is worse. " + _force_diagnosis(rep)
                       + _shortened_note(rep))
    elif not decided:
        status, explanation = NOT_EVALUATED, (
            "no component's error crosses zero under either controller: nothing to compare.")
    else:
        status, explanation = PASS, ""
    undecided = [FORCE_COMPONENTS[c] for c, o in outcomes.items() if o == UNDECIDED_COMPONENT]
    detail = "; ".join(parts) + (f". Decided on {len(decided)} of {len(pairs)} components"
                                 if undecided else "")
    return Check("B4", "Figs. 5–7: E2 overshoot of the force error (how far e_F crosses zero, "
                 "% of e_F(0)) of ENN+fuzzy ≤ PD's on every component (F_x, F_y, F_φ)",
                 status, detail, explanation,
                 {c: {"enn_fpd": e, "pd": p, "outcome": outcomes[c]}
                  for c, (e, p) in pairs.items()})


def tier_b_checks(rep: Reproduction) -> list[Check]:
    """Tier B of spec §7.4: the paper's claims, B1–B11, ENN+fuzzy against PD. Never gating."""
    m = _Metrics(rep)
    checks = []

    enn, pd = m.pair("E1", "ess_norm")
    checks.append(_check(
        rep, "B1", "Figs. 2–3: E1 |e_ss|(ENN+fuzzy) ≤ 0.5·|e_ss|(PD)",
        _holds(lambda: enn <= 0.5 * pd, enn, pd),
        m.text("E1", "ess_norm", "|e_ss|") + f"; ratio {_num(_ratio(enn, pd), 3)} (≤ 0.5)",
        lambda: _position_diagnosis(rep), {"enn_fpd": enn, "pd": pd, "ratio": _ratio(enn, pd)}))

    enn, pd = m.sum_of("E1", METHOD, POSE_IAE), m.sum_of("E1", BASELINE, POSE_IAE)
    checks.append(_check(
        rep, "B2", "E1 ΣIAE(ENN+fuzzy) ≤ 0.7·ΣIAE(PD) (ΣIAE = IAE_x + IAE_y + IAE_φ)",
        _holds(lambda: enn <= 0.7 * pd, enn, pd),
        f"ΣIAE: ENN+fuzzy {_num(enn)}, PD {_num(pd)}; ratio {_num(_ratio(enn, pd), 3)} (≤ 0.7)",
        lambda: _position_diagnosis(rep), {"enn_fpd": enn, "pd": pd, "ratio": _ratio(enn, pd)}))

    settle = {c: m.pair("E1", f"t_settle_{c}") for c in ("x", "y")}
    checks.append(_check(
        rep, "B3", "Fig. 3: E1 settling time (2 % band) of ENN+fuzzy < PD's on x and y",
        _all([_holds(lambda e=e, p=p: e < p, e, p) for e, p in settle.values()]),
        "; ".join(m.text("E1", f"t_settle_{c}") for c in settle),
        lambda: ("An error that never stays inside 2 % of its initial value reads \"> T\"; "
                 "two runs that both never settle do not satisfy \"<\". "
                 + _position_diagnosis(rep)),
        {c: {"enn_fpd": e, "pd": p} for c, (e, p) in settle.items()}))

    checks.append(_force_overshoot_check(rep))

    over = {c: m.pair("E1", f"overshoot_{c}") for c in ("x", "y", "phi")}
    checks.append(_check(
        rep, "B4b", "Figs. 2–4: E1 position overshoot (x, y, φ) of ENN+fuzzy ≤ PD's",
        _all([_holds(lambda e=e, p=p: e <= p, e, p) for e, p in over.values()]),
        "; ".join(m.text("E1", f"overshoot_{c}") for c in over),
        lambda: _position_diagnosis(rep),
        {c: {"enn_fpd": e, "pd": p} for c, (e, p) in over.items()}))

    enn, pd = m.pair("E1", "heading_osc")
    checks.append(_check(
        rep, "B5", "Fig. 4: E1 heading oscillation RMS of ENN+fuzzy ≤ PD's",
        _holds(lambda: enn <= pd, enn, pd), m.text("E1", "heading_osc", "heading oscillation"),
        lambda: _position_diagnosis(rep), {"enn_fpd": enn, "pd": pd}))

    fx, fy = m("E2", BASELINE, "ess_F_x"), m("E2", BASELINE, "ess_F_y")
    checks.append(_check(
        rep, "B6", "Figs. 6–7: E2 PD steady-state force error e_ssF_x or e_ssF_y ≥ 0.3 N "
        "(paper: ≈ 0.6)", _holds(lambda: fx >= 0.3 or fy >= 0.3, fx, fy),
        f"PD e_ssF_x = {_num(fx)} N, e_ssF_y = {_num(fy)} N",
        lambda: ("PD does not show the paper's steady-state force error. Here the force branch "
                 "compensates the load exactly by the feed-forward Jᵀĥ = Jᵀh (spec §1.6), so "
                 "an uncompensated load, one way such an error could arise, is absent; what "
                 "remains comes from the model mismatch D̂ ≠ D and the J⁺ compromise. "
                 + _force_diagnosis(rep)),
        {"pd_ess_F_x": fx, "pd_ess_F_y": fy}))

    enn, pd = m.pair("E2", "ess_F_x")
    checks.append(_check(
        rep, "B7", "Fig. 5: E2 e_ssF_x(ENN+fuzzy) ≤ 0.6·e_ssF_x(PD)",
        _holds(lambda: enn <= 0.6 * pd, enn, pd),
        m.text("E2", "ess_F_x", "e_ssF_x") + f"; ratio {_num(_ratio(enn, pd), 3)} (≤ 0.6)",
        lambda: _force_diagnosis(rep), {"enn_fpd": enn, "pd": pd, "ratio": _ratio(enn, pd)}))

    enn, pd = m.pair("E2", "ess_F_norm")
    checks.append(_check(
        rep, "B8", "Figs. 6–7: E2 ‖e_ssF‖(ENN+fuzzy) ≤ 0.5·‖e_ssF‖(PD)",
        _holds(lambda: enn <= 0.5 * pd, enn, pd),
        m.text("E2", "ess_F_norm", "‖e_ssF‖") + f"; ratio {_num(_ratio(enn, pd), 3)} (≤ 0.5)",
        lambda: _force_diagnosis(rep), {"enn_fpd": enn, "pd": pd, "ratio": _ratio(enn, pd)}))

    tv = {w: m.pair("E1", f"TV_{w}") for w in ("theta_R", "theta_L")}
    checks.append(_check(
        rep, "B9", "Figs. 8–9: E1 wheel-angle total variation of ENN+fuzzy ≤ PD's (both wheels)",
        _all([_holds(lambda e=e, p=p: e <= p, e, p) for e, p in tv.values()]),
        "; ".join(m.text("E1", f"TV_{w}") for w in tv), lambda: _position_diagnosis(rep),
        {w: {"enn_fpd": e, "pd": p} for w, (e, p) in tv.items()}))

    conditions, rows, values = [], [], {}
    for name in OBSTACLE_SCENARIOS:
        for what, keys in (("IAE_xy", PLANAR_IAE), ("IAE_F", PLANAR_FORCE_IAE)):
            enn, pd = m.sum_of(name, METHOD, keys), m.sum_of(name, BASELINE, keys)
            conditions.append(_holds(lambda e=enn, p=pd: e <= p, enn, pd))
            rows.append(f"{name} {what}: ENN+fuzzy {_num(enn)}, PD {_num(pd)}")
            values[f"{name}/{what}"] = {"enn_fpd": enn, "pd": pd}
    checks.append(_check(
        rep, "B10", "Figs. 10–13: E3 and E4 IAE_xy (m·s) and IAE_F (N·s, x + y) of ENN+fuzzy ≤ "
        "PD's", _all(conditions), "; ".join(rows), lambda: _avoidance_diagnosis(rep), values))

    conditions, rows, values = [], [], {}
    for name in OBSTACLE_SCENARIOS:
        collided = [m(name, c, "collision") for c in (BASELINE, METHOD)]
        enn, pd = m.pair(name, "v_max")
        spread = abs(enn - pd) / pd if pd > 0 else math.nan
        conditions += [not any(collided), _holds(lambda s=spread: s <= 0.05, spread)]
        rows.append(f"{name}: collision PD {format_metric('collision', collided[0])}, "
                    f"ENN+fuzzy {format_metric('collision', collided[1])}; v_max ENN+fuzzy "
                    f"{_num(enn)} m/s, PD {_num(pd)} m/s (differ by {100 * spread:.2f} %)")
        values[name] = {"collision_pd": collided[0], "collision_enn_fpd": collided[1],
                        "v_max_enn_fpd": enn, "v_max_pd": pd, "v_max_spread": spread}
    checks.append(_check(
        rep, "B11", "Figs. 10–13: both controllers avoid the obstacles in E3 and E4, v_max "
        "differs by ≤ 5 %", _all(conditions), "; ".join(rows), lambda: _avoidance_diagnosis(rep),
        values))
    return checks


# ------------------------------------------------------------------------------------ claims
@dataclass(frozen=True)
class Claim:
    """A claim of the paper (spec §7.2) and the Tier B checks that test it."""

    figures: str
    shows: str
    quote: str
    checks: tuple[str, ...]


CLAIMS = (
    Claim("Fig. 2", "x(t) in E1", "with ENN+fuzzy, “the error almost reaches zero”",
          ("B1", "B2")),
    Claim("Fig. 3", "y(t) in E1", "the error is “greatly reduced or even eliminated”, and the "
          "settling (“adjusting”) time decreases", ("B1", "B3")),
    Claim("Fig. 4", "φ(t) in E1", "“with the decrease in amplitude fluctuations, the stability "
          "becomes strengthened”", ("B5", "B4b")),
    Claim("Fig. 5", "the F_x error in E2", "the f_x error is “dramatically improved”; “the F_y "
          "error remains zero”; the transient is shorter", ("B7",)),
    Claim("Figs. 6–7", "the F_y and F_φ errors in E2", "PD shows overshoot and a steady-state "
          "error of about 0.6; ENN+fuzzy has much smaller overshoot", ("B4", "B6", "B8")),
    Claim("Figs. 8–9", "the wheel angles θL, θR in E1", "under PD the wheel angles show “large "
          "fluctuation amplitude and unstable undulates”", ("B9",)),
    Claim("Figs. 10–13", "the 3-D paths (x(t), y(t), t) in E3 and E4", "ENN+fuzzy is “more "
          "accurate”, with a smoother curve and better avoidance; with one and with two "
          "obstacles it “can successfully avoid obstacles, and the moving speed is consistent”",
          ("B10", "B11")),
)

REPRODUCED, PARTLY, NOT_REPRODUCED, UNDECIDED = (
    "reproduced", "partly reproduced", "not reproduced", "not evaluated")


def claim_verdict(claim: Claim, checks: Mapping[str, Check],
                  findings: Sequence[bool] = ()) -> str:
    """reproduced (every check passes), not reproduced (none does), partly, or not evaluated.

    ``findings`` are other parts of the claim measured outside Tier B (True: the part holds);
    one that does not hold keeps a claim whose checks all pass at "partly reproduced".
    """
    statuses = [checks[c].status for c in claim.checks]
    if all(s == PASS for s in statuses):
        return REPRODUCED if all(findings) else PARTLY
    if all(s == NOT_EVALUATED for s in statuses):
        return UNDECIDED
    if not any(s == PASS for s in statuses):
        return NOT_REPRODUCED
    return PARTLY


def _force_y_error_is_zero(rep: Reproduction) -> bool:
    """Fig. 5's “the F_y error remains zero”: e_ssF_y ≤ ZERO_FORCE_ERROR for both controllers."""
    enn, pd = _Metrics(rep).pair("E2", "ess_F_y")
    return max(enn, pd) <= ZERO_FORCE_ERROR


def claim_findings(rep: Reproduction, claim: Claim) -> tuple[bool, ...]:
    """The parts of ``claim`` measured outside its Tier B checks (see :func:`claim_verdict`).

    Fig. 5: “the F_y error remains zero”. Figs. 10–13: ENN+fuzzy is no worse than PD with the
    Raibert–Craig selection too (the paper does not say which selection it means), and the
    robot avoids the obstacles with its wheels, not only with its task point.
    """
    if claim.figures == "Fig. 5" and "E2" in rep.scenarios:
        return (_force_y_error_is_zero(rep),)
    if claim.figures == "Figs. 10–13":
        return (not _selection_comparisons(rep)[1], _wheels_clear(rep))
    return ()


#: The Raibert–Craig variants of the obstacle scenarios (spec §2.4), for the Figs. 10–13 claim.
RC_SCENARIOS = ("E3rc", "E4rc")


def _planar_errors(rep: Reproduction, name: str) -> dict[str, tuple[float, float]]:
    """B10's composite errors of a scenario: {"IAE_xy": (ENN+fuzzy, PD), "IAE_F": ...}."""
    m = _Metrics(rep)
    return {what: (m.sum_of(name, METHOD, keys), m.sum_of(name, BASELINE, keys))
            for what, keys in (("IAE_xy", PLANAR_IAE), ("IAE_F", PLANAR_FORCE_IAE))}


def _selection_comparisons(rep: Reproduction) -> tuple[list[str], list[str]]:
    """B10's comparison on the Raibert–Craig scenarios: (every comparison, those where
    ENN+fuzzy is worse than PD), as text."""
    units = {"IAE_xy": "m·s", "IAE_F": "N·s"}
    every, worse = [], []
    for name in RC_SCENARIOS:
        if name not in rep.scenarios:
            continue
        for what, (enn, pd) in _planar_errors(rep, name).items():
            text = f"{name} {what} ENN+fuzzy {_num(enn)}, PD {_num(pd)} {units[what]}"
            every.append(text)
            if _defined(enn, pd) and enn > pd:
                worse.append(text + (f" ({_num(_change(enn, pd), 3)} % more)" if pd > 0 else ""))
    return every, worse


def _wheels_clear(rep: Reproduction) -> bool:
    """Both wheel contact points stay outside every obstacle in E3 and E4 (PD and ENN+fuzzy)."""
    return all(rep.body[RunSpec(n, c).key].wheels > 0.0
               for n in OBSTACLE_SCENARIOS for c in (BASELINE, METHOD))


def _millimetres(value: float) -> str:
    return _num(1000.0 * value, 3)


def _signed_mm(value: float) -> str:
    return ("+" if value > 0 else "") + _millimetres(value) + " mm"


def _change(value: float, reference: float) -> float:
    """Relative change of ``value`` against ``reference`` [%]."""
    return 100.0 * (value / reference - 1.0) if reference else math.nan


def _signed(percent: float) -> str:
    return ("+" if percent > 0 else "") + _num(percent, 2) + " %"


def _avoidance_qualification(rep: Reproduction) -> str:
    """What the numbers behind the Figs. 10–13 verdict show: how small the differences are,
    which half of the method makes them, the Raibert–Craig runs and the robot's body."""
    m = _Metrics(rep)
    checks = {c.id: c for c in rep.tier_b}
    sizes, largest = [], 0.0
    for name in OBSTACLE_SCENARIOS:
        duration = m(name, METHOD, "duration")
        mean = {c: m.sum_of(name, c, PLANAR_IAE) / duration for c in (BASELINE, METHOD)}
        rho = {c: m(name, c, "rho_min") for c in (BASELINE, METHOD)}
        final = {c: m(name, c, "e_final_xy") for c in (BASELINE, METHOD)}
        differences = [v[METHOD] - v[BASELINE] for v in (mean, rho, final)]
        largest = max(largest, *(abs(v) for v in differences))
        sizes.append(f"{name}: {_signed_mm(differences[0])} in mean |e_x| + mean |e_y| (PD "
                     f"{_millimetres(mean[BASELINE])} mm), {_signed_mm(differences[1])} in ρ_min, "
                     f"{_signed_mm(differences[2])} in the final ‖e_xy‖ (PD "
                     f"{_millimetres(final[BASELINE])} mm)")
    extent = min(m(n, BASELINE, "path_length") for n in OBSTACLE_SCENARIOS)
    size = ("every one of these differences is below a millimetre" if largest < 1e-3 else
            f"the largest of these differences is {_millimetres(largest)} mm")
    if largest < 0.01 * extent:
        size += (f", under 1 % of the {_num(extent, 3)} m path and invisible in Figs. 10–13, "
                 "where the two paths lie on top of each other")
    passed = all(checks[i].status == PASS for i in ("B10", "B11") if i in checks)
    parts = [("B10 and B11 pass, but what they measure is small" if passed else
              "What B10 and B11 measure is small") + ". ENN+fuzzy against PD, "
             + "; ".join(sizes) + f": {size}."]

    enn_alone, fuzzy_alone, fuzzy_on_enn, rows = [], [], [], []
    for name in OBSTACLE_SCENARIOS:
        for what, keys in (("IAE_xy", PLANAR_IAE), ("IAE_F", PLANAR_FORCE_IAE)):
            v = {c: m.sum_of(name, c, keys) for c in CONTROLLERS}
            changes = (_change(v["enn_pd"], v["pd"]), _change(v["fpd"], v["pd"]),
                       _change(v["enn_fpd"], v["enn_pd"]))
            if not all(math.isfinite(c) for c in changes):
                continue   # an error that is zero for PD (e.g. never inside a zone): no ratio
            enn_alone.append(changes[0])
            fuzzy_alone.append(changes[1])
            fuzzy_on_enn.append(changes[2])
            rows.append(f"{name} {what}: ENN alone {_signed(changes[0])}, fuzzy alone "
                        f"{_signed(changes[1])}, fuzzy on top of the ENN {_signed(changes[2])}")
    fuzzy_effects = [abs(c) for c in fuzzy_alone + fuzzy_on_enn]
    if enn_alone and all(c < 0 for c in enn_alone) \
            and max(fuzzy_effects) < 0.5 * min(abs(c) for c in enn_alone):
        source = (f"the improvement is the Elman networks': they alone lower these errors by "
                  f"{_num(min(abs(c) for c in enn_alone), 2)}–"
                  f"{_num(max(abs(c) for c in enn_alone), 2)} %, while the self-tuning fuzzy "
                  f"gains, the other half of the paper's method, change them by at most "
                  f"{_num(max(fuzzy_effects), 2)} %, alone or on top of the networks")
    else:
        source = "both halves of the method contribute to the differences"
    parts.append(f"Against the ablations (FPD: fuzzy gains alone, ENN+PD: networks alone) — "
                 f"{'; '.join(rows)} — {source}.")

    every, worse = _selection_comparisons(rep)
    if every:
        parts.append("With the Raibert–Craig selection (spec §2.4: the contact normal under force "
                     "control, the rest under position control), the same comparison gives "
                     + "; ".join(every) + ": "
                     + (f"ENN+fuzzy is worse than PD on {'; '.join(worse)}, so “more accurate” "
                        "depends on a switch rule the paper does not give."
                        if worse else "ENN+fuzzy is no worse than PD there either."))
    wheels = {n: min(rep.body[RunSpec(n, c).key].wheels for c in (BASELINE, METHOD))
              for n in OBSTACLE_SCENARIOS}
    inside = [f"{n} by {_num(-100 * w, 2)} cm" for n, w in wheels.items() if w <= 0]
    parts.append("“Can successfully avoid obstacles” holds for the task point, the one point the "
                 "avoidance protects: "
                 + (f"the inner wheel's contact point enters the obstacle ({', '.join(inside)}; "
                    "see “The robot's body” below)." if inside else
                    "the wheels stay clear too (see “The robot's body” below)."))
    return " ".join(parts)


# ------------------------------------------------------------------------------- assumptions
@dataclass(frozen=True)
class Assumption:
    """A spec [A] item: what is assumed, where the spec says so, and where it is set."""

    text: str
    spec: str
    options: tuple[str, ...] = ()        # scenario [options] keys (scenario.DEFAULT_OPTIONS)
    setting: str = ""                    # where it is set when it is not an option


ASSUMPTIONS = (
    Assumption("Plant: the derived model, (x, y) = axle midpoint P0 (the paper's mixed frames "
               "kept as the \"paper\" variant)", "§1.5, §8.5", ("plant_variant",)),
    Assumption("Plant parameters `consistent`: Table I except m = m_c + 2·(2 I_w/r²) = "
               "9.3889 kg (Table I's m < m_c is unphysical)", "§1.7, §8.8", ("plant_params",)),
    Assumption("Controller model D̂ = eq. (11) with Table I values: a deliberate mismatch, the "
               "“uncertainty” the ENN compensates", "§1.7", ("ctrl_model_variant",
                                                              "ctrl_params")),
    Assumption("Ĉ = 0 in the controller (eq. 12)", "§1.5", ("C_hat",)),
    Assumption("External load h = (f1, f2, u) constant from t = 0 at the task point, exerted by "
               "the robot on the environment", "§1.6", ("load",)),
    Assumption("Feed-forward Jᵀĥ with ĥ = h, in the force branch only (eq. 18)", "§1.6",
               ("h_ff",)),
    Assumption("Lateral offset a = 0", "§1.1, §8.11",
               setting="plant parameter `a` in `params/consistent.toml`"),
    Assumption("Task point P_d, d = 0.2 m ahead of the axle; unweighted J⁺ = (JᵀJ)⁻¹Jᵀ",
               "§2.1", ("task_point",)),
    Assumption("Heading error wrapped with atan2", "§2.2",
               setting="fixed in the Fig. 1 error block"),
    Assumption("Switch: scalar S = 0 inside any influence zone, else 1, no hysteresis; "
               "Raibert–Craig selection as the option of E3rc/E4rc", "§2.4, §8.15",
               setting="scenario key `selection` (scalar | rc)"),
    Assumption("Virtual force F = Σ k_e δ_i u_i with δ_i the penetration of an influence zone of "
               "width ρ0; k_e and ρ0", "§3, §8.18",
               setting="scenario `[force]` `stiffness`, `influence_width`"),
    Assumption("Desired clearance ρ_d = ρ0 − f_nd/k_e with f_nd = ‖(f_xd, f_yd)‖ = 2√2 N",
               "§3", setting="scenario `[force]` `desired_normal_force`"),
    Assumption("The robot's body: wheel contact points at ±l/2 beside the axle midpoint and a "
               "footprint circle about it; the avoidance protects the task point only, as the "
               "paper's does, unless the obstacles are grown by the footprint", "§3.1",
               ("body_radius", "keep_body_clear")),
    Assumption("Ḟ := K_e Ż; on the path F_d = F(Z_d(t)), Ḟ_d = K_e Ż_d, F̈_d = K_e Z̈_d",
               "§2.3", setting="fixed in the Fig. 1 reference and force blocks"),
    Assumption("E1/E2: step set-points; E3/E4: planned shortest path at clearance ρ_d with a "
               "min-jerk time law over T_r, ending at the heading the path leaves (a goal "
               "heading is refused for a path); E3lit: straight min-jerk line", "§2.6, §8.23",
               setting="scenario `[reference]` `kind`, `goal`, `ramp_time`"),
    Assumption("Feasible heading reference: the look-ahead point's internal dynamics integrated "
               "along the path, not the path tangent", "§2.6",
               setting="fixed in the Fig. 1 reference block"),
    Assumption("ENN output per axis (3 outputs), not one scalar broadcast to all axes",
               "§4, §8.16", ("enn_out",)),
    Assumption("ENN: 8 tanh hidden units with context, Φ_max·tanh output, first-order output "
               "filter", "§4", ("enn_hidden", "enn_phi_max", "enn_filter_time")),
    Assumption("ENN online learning: sign-based plant Jacobian, truncated back-propagation, "
               "rate η", "§4", ("enn_learning_rate",)),
    Assumption("ENN initialisation U(−0.1, 0.1) with output layer 0, seeds 0 (position) and 1 "
               "(force)", "§4", ("enn_seed_position", "enn_seed_force")),
    Assumption("ENN and fuzzy input scales e_s, ė_s", "§4, §5",
               setting="fixed in the Fig. 1 diagram"),
    Assumption("Fuzzy PD: 7 triangular sets on [−3, 3], standard ΔKp/ΔKd tables, product "
               "inference and weighted average, gains K0(1 ± range)", "§5", ("fuzzy_range",)),
    Assumption("Sample time T_s = 1 ms with zero-order-hold torque", "§6",
               setting="scenario key `sample_time`"),
    Assumption("Plant integration: RK4, one step per sample", "§6", ("integrator", "substeps")),
    Assumption("No torque saturation (τ_max is reported instead)", "§2.5",
               setting="fixed (the paper gives none)"),
    Assumption("Obstacle geometry, start pose and durations of E1–E4", "§7.1, §8.19",
               setting="scenario files `models/wheeled_robot/scenarios/*.toml`"),
)


#: Scenario options that hold values the paper gives (not assumptions).
PAPER_VALUE_OPTIONS = ("Kp0", "Kd0")


def _option_text(key: str, scenarios: Mapping[str, Scenario]) -> str:
    default = DEFAULT_OPTIONS[key]
    changed = [name for name, s in scenarios.items() if s.options[key] != default]
    text = f"`{key}` = `{default!r}`"
    if changed:
        text += " (changed in " + ", ".join(
            f"{n}: `{scenarios[n].options[key]!r}`" for n in changed) + ")"
    return text


def assumption_rows(scenarios: Mapping[str, Scenario]) -> list[tuple[str, str, str]]:
    """(assumption, spec section, where it is set with its value) for the report table."""
    rows = []
    for a in ASSUMPTIONS:
        where = ", ".join(_option_text(k, scenarios) for k in a.options) or a.setting
        if a.options and a.setting:
            where += "; " + a.setting
        rows.append((a.text, a.spec, where))
    return rows


#: The paper's errors the implementation corrects (spec §8), one line each.
PAPER_ERRORS = (
    "Eq. (10): r/(2cosφ), r/(2sinφ) are (r/2)cosφ, (r/2)sinφ; the corrected W has no "
    "singularity and satisfies A·W = 0 (§8.1).",
    "Eq. (3): M(3,2) = m_c d cosφ, not sinφ (symmetry); eq. (4): φ̇², not θ̇² (§8.2, §8.3).",
    "M and C are written for the axle midpoint but W for the point P_d: the paper's eq. (11) "
    "implies a centre of mass 0.97 m ahead of the axle with Table I; the plant uses the "
    "consistent derived model (§8.5).",
    "Table I: m = 0.13 kg < m_c = 0.5 kg is unphysical (§8.8).",
    "Eq. (16): the J̇J⁺K_e⁻¹Ḟ term is scaled by K_e⁻¹ twice; corrected to J⁺(K_e⁻¹a_F − J̇v̇) "
    "(§8.13).",
    "Eq. (18): Φ_f and Φ_P are swapped between the branches; the rule for S is not given "
    "(§8.14, §8.15).",
    "A scalar Φ is added to a 3-vector (§8.16); the virtual force, obstacle positions, start "
    "pose, durations, ENN and fuzzy details are not given (§8.18–8.20).",
    "Step set-points with Table III gains demand speeds and torques no real drive delivers "
    "(measured under Experiments); E1/E2 keep them as the paper's literal experiments (§8.22).",
)


# ----------------------------------------------------------------------------------- figures
@dataclass(frozen=True)
class FigureFile:
    """A figure of the report: its image, caption and further formats of the same figure."""

    image: Path
    caption: str
    extra: tuple[Path, ...] = ()


def _figure(saved: plots.SavedFigure, caption: str) -> FigureFile:
    return FigureFile(saved.png, caption, tuple(p for p in saved.paths if p.suffix != ".png"))


def _obstacles(scenario: Scenario) -> list[tuple[float, float, float]]:
    return [(o.x, o.y, o.radius) for o in scenario.obstacles]


def _planned_path(result: SimResult):
    path = result.metadata.get("path")
    return path if path is not None and len(path) >= 2 else None


def paper_figures(rep: Reproduction, folder: Path) -> dict[str, list[FigureFile]]:
    """Figs. 2–13 of the paper from this run, keyed by the claims' figure labels."""
    e1, e2 = rep.pair("E1"), rep.pair("E2")
    figures: dict[str, list[FigureFile]] = {}
    for number, (component, symbol) in enumerate((("x", "x"), ("y", "y"), ("phi", "φ")), 2):
        saved = plots.compare_time_series(
            e1, "Z", component, reference="Z_d", path=folder / f"fig{number:02d}_E1_{component}",
            title=f"Fig. {number} — E1 {symbol}(t)")
        figures[f"Fig. {number}"] = [_figure(saved, (
            f"Fig. {number} — E1 task-point {symbol}(t) of PD and ENN+fuzzy; the step set-point "
            "dashed."))]
    force = []
    for number, (component, symbol) in enumerate((("x", "x"), ("y", "y"), ("phi", "φ")), 5):
        saved = plots.compare_errors(e2, component, path=folder / f"fig{number:02d}_E2_"
                                     f"force_error_{component}",
                                     title=f"Fig. {number} — E2 F_{symbol} error")
        force.append(_figure(saved, f"Fig. {number} — E2 force error e_F = F_d − F, component "
                             f"{symbol}, of PD and ENN+fuzzy."))
    figures["Fig. 5"], figures["Figs. 6–7"] = force[:1], force[1:]
    wheels = []
    for number, (component, symbol) in enumerate((("theta_L", "θL"), ("theta_R", "θR")), 8):
        saved = plots.compare_time_series(e1, "q", component,
                                          path=folder / f"fig{number:02d}_E1_{component}",
                                          title=f"Fig. {number} — E1 wheel angle {symbol}(t)")
        wheels.append(_figure(saved, f"Fig. {number} — E1 wheel angle {symbol}(t) of PD and "
                              "ENN+fuzzy."))
    figures["Figs. 8–9"] = wheels
    paths = []
    number = 10
    for name in OBSTACLE_SCENARIOS:
        scenario = rep.scenarios[name]
        for controller in (BASELINE, METHOD):
            label = CONTROLLER_LABELS[controller]
            result = rep.result(name, controller)
            saved = plots.path_3d({label: result}, _obstacles(scenario), scenario.influence_width,
                                  planned_path=_planned_path(result),
                                  path=folder / f"fig{number}_{name}_{controller}_path3d",
                                  title=f"Fig. {number} — {name} {label}: (x(t), y(t), t)")
            paths.append(_figure(saved, (
                f"Fig. {number} — {name} with {label}: the task point's path over time, "
                "obstacles as grey cylinders inside their influence zones, the planned path "
                "dashed at t = 0.")))
            number += 1
    figures["Figs. 10–13"] = paths
    return figures


def _clearance_summary(rep: Reproduction, name: str) -> str:
    """``ρ_min: PD 0.2715 m, ...; collision: none`` for a caption."""
    rho = ", ".join(f"{CONTROLLER_LABELS[c]} {_num(rep.metric(name, c, 'rho_min'))}"
                    for c in CONTROLLERS)
    collided = [CONTROLLER_LABELS[c] for c in CONTROLLERS if rep.metric(name, c, "collision")]
    return (f"Minimum clearance ρ_min [m]: {rho} (ρ_d = {rep.scenarios[name].desired_clearance:.4g}"
            f"); collision: {', '.join(collided) if collided else 'none'}.")


def extra_figures(rep: Reproduction, folder: Path) -> list[tuple[str, str, list[FigureFile]]]:
    """Figures beyond the paper's: (heading, text, figures) per group."""
    groups = []
    tops = []
    for name in SCENARIOS:
        scenario = rep.scenarios[name]
        if not scenario.obstacles or scenario.mode != "hybrid":
            continue
        runs = {CONTROLLER_LABELS[c]: rep.result(name, c) for c in CONTROLLERS}
        saved = plots.path_top_view(runs, _obstacles(scenario), scenario.influence_width,
                                    planned_path=_planned_path(rep.result(name, METHOD)),
                                    desired_clearance=scenario.desired_clearance,
                                    path=folder / f"top_{name}", formats=("png", "svg"),
                                    title=f"{name} — top view, all four controllers")
        tops.append(_figure(saved, f"{name} — {scenario.description}. Start dot, end cross. "
                            + _clearance_summary(rep, name)))
    groups.append(("Top views of the obstacle scenarios",
                   "All four controllers; the dotted circle is the desired clearance ρ_d the "
                   "planned path keeps, the dashed one the edge of the influence zone.", tops))
    clearance = []
    for name in OBSTACLE_SCENARIOS:
        scenario = rep.scenarios[name]
        runs = {label: with_body_signals(result) for label, result in rep.pair(name).items()}
        if rep.variants:
            runs.update({f"{CONTROLLER_LABELS[c]}, body kept clear":
                         with_body_signals(rep.variant(name, c)) for c in (BASELINE, METHOD)})
        radius = scenario.options["body_radius"]
        saved = plots.clearance_over_time(
            runs, scenario.desired_clearance, influence_width=scenario.influence_width,
            path=folder / f"clearance_{name}", title=f"{name} — clearance to the obstacles",
            panels=[("clearance_task", "task point P_d (the point the avoidance protects)"),
                    ("clearance_wheels", "nearer wheel contact point"),
                    ("clearance_footprint", f"footprint circle, radius {radius:g} m about "
                     "the axle midpoint")])
        clearance.append(_figure(saved, (
            f"{name} — clearance ρ(t) to each real obstacle surface of the task point (top), "
            "the nearer wheel contact point (middle) and the footprint circle (bottom), PD and "
            "ENN+fuzzy" + (", each also with the option keep_body_clear (obstacles grown by "
                           "the footprint radius for the avoidance)" if rep.variants else "")
            + ". Below zero the part is inside the obstacle.")))
    runs = {f"{name} {CONTROLLER_LABELS[c]}": rep.result(name, c)
            for name in OBSTACLE_SCENARIOS for c in (BASELINE, METHOD)}
    saved = plots.switch_signal(runs, path=folder / "switch_E3_E4",
                                title="Selection switch S (1 position, 0 force)")
    clearance.append(_figure(saved, "The switch S of eq. (18): force control inside an "
                             "influence zone, position control elsewhere."))
    groups.append(("Clearance and switching", "", clearance))
    learned = []
    for names in (("E1", "E2"), OBSTACLE_SCENARIOS):
        runs = {f"{n} ENN+fuzzy": rep.result(n, METHOD) for n in names}
        saved = plots.learned_compensation(runs, path=folder / f"learned_{'_'.join(names)}",
                                           title=f"Learned ENN compensation Φ, "
                                           f"{' and '.join(names)}")
        learned.append(_figure(saved, f"{' and '.join(names)} — the compensations Φ_P "
                               "(position ENN) and Φ_F (force ENN) in physical units, per task "
                               "axis."))
    groups.append(("What the Elman networks learn", "", learned))
    return groups


def sweep_table(rep: Reproduction) -> dict[str, dict[str, list[float]]]:
    """ΣIAE and |e_ss| per sweep value, per swept scenario."""
    sweep = rep.sweep
    table = {}
    for name in sweep.scenarios:
        scenario = rep.scenarios[name]
        keys = [sweep_key(sweep, scenario, v) for v in sweep.values]
        table[name] = {
            "IAE_sum": [float(sum(rep.summaries[k][i] for i in POSE_IAE)) for k in keys],
            "ess_norm": [rep.summaries[k]["ess_norm"] for k in keys],
        }
    return table


def sweep_figures(rep: Reproduction, folder: Path) -> list[FigureFile]:
    """ΣIAE and |e_ss| against the swept value, PD dashed, one figure per scenario and metric."""
    sweep, table, figures = rep.sweep, sweep_table(rep), []
    for name, series in table.items():
        for key, what in (("IAE_sum", "ΣIAE = IAE_x + IAE_y + IAE_φ"),
                          ("ess_norm", "|e_ss| = ‖e_ss‖₂")):
            baseline = (float(sum(rep.metric(name, BASELINE, i) for i in POSE_IAE))
                        if key == "IAE_sum" else rep.metric(name, BASELINE, key))
            saved = plots.sweep_plot(sweep.values, {f"{name} {CONTROLLER_LABELS[sweep.controller]}":
                                                    series[key]},
                                     baselines={f"{name} PD": baseline}, xlabel=sweep.label,
                                     ylabel=what, path=folder / f"sweep_{name}_{key}",
                                     title=f"{name} — {what} against η")
            figures.append(_figure(saved, f"{name} — {what} of ENN+fuzzy against the learning "
                                   "rate η; PD dashed."))
    return figures


# ---------------------------------------------------------------------------------- Rerun
#: Scenario whose recording the report shows as a headless screenshot of the Rerun viewer.
SCREENSHOT_SCENARIO = "E4"


@dataclass(frozen=True)
class Recordings:
    """Rerun recordings of the report (one per scenario, under build/) and the screenshot."""

    files: dict[str, Path]
    screenshot: Path | None
    message: str


def recordings_dir() -> Path:
    """``build/rerun/report``: where the report's recordings go."""
    return build_dir() / "rerun" / "report"


def write_recordings(rep: Reproduction, figures: Path, *, previous: Path | None = None,
                     notify: Callable[[str], None] | None = None) -> Recordings:
    """One recording per scenario (all four controllers side by side), and a headless
    screenshot of the viewer showing :data:`SCREENSHOT_SCENARIO` into ``figures``.

    A machine on which the viewer cannot render (no Vulkan driver) or whose viewer fails gets
    no screenshot; the reason, in one line, is returned for the report. A screenshot showing
    the same picture as the one in the ``previous`` figures folder keeps its bytes (renderers
    differ in single pixels between machines). Failing to write a recording is an error.
    """
    from toolkit.viz import rerun as rerun_viz

    say = notify or (lambda text: None)
    files = {}
    for name in SCENARIOS:
        runs = {CONTROLLER_LABELS[c]: rep.result(name, c) for c in CONTROLLERS}
        files[name] = rerun_viz.log_results(runs, recordings_dir() / f"{name}.rrd",
                                            application_id=f"toolkit_{name}",
                                            recording_name=f"{name}, four controllers")
    say(f"Rerun recordings in {recordings_dir()}; headless viewer screenshot of "
        f"{SCREENSHOT_SCENARIO} ...")
    name = f"rerun_{SCREENSHOT_SCENARIO}.png"
    try:
        shot = rerun_viz.screenshot(files[SCREENSHOT_SCENARIO], figures / name,
                                    like=previous / name if previous is not None else None)
    except rerun_viz.NoRendererError as exc:
        return Recordings(files, None, f"No viewer screenshot in this report: {exc.problem}, "
                          "and run `toolkit report` again.")
    except rerun_viz.RerunError as exc:
        return Recordings(files, None, f"No viewer screenshot in this report: {exc}")
    return Recordings(files, shot, "")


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
    """Where :func:`write_report` put the report, and the recordings it wrote."""

    folder: Path
    markdown: Path
    recordings: Recordings | None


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
                   "recording, rendered headless.")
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
                 mc_runs: int | None = None) -> WrittenReport:
    """Write the report folder ``out`` (atomically replacing an earlier report).

    Holds :data:`REPORT_NAME`, ``figures/`` (PNG, SVG for the diagram and the top views),
    ``metrics.csv`` and ``metrics.json``. ``rerun`` also writes one recording per scenario under
    ``build/rerun/report`` and a viewer screenshot. Fig. 1 is drawn from the real wiring of
    the E3 diagram. ``mc_runs``: samples per controller of the robustness Monte Carlo
    (:func:`.robustness.mc_runs`).
    """
    say = notify or (lambda text: None)
    with ReportFolder(out) as folder:
        root = folder.path
        figures_dir = root / FIGURES_DIR
        figures_dir.mkdir()
        say("figures ...")
        diagram_file = fig1.diagram_svg(rep.scenarios["E3"], figures_dir / "fig01_diagram.svg")
        paper = paper_figures(rep, figures_dir)
        extra = extra_figures(rep, figures_dir)
        sweep = sweep_figures(rep, figures_dir)
        recordings = (write_recordings(rep, figures_dir, notify=say,
                                       previous=Path(out).absolute() / FIGURES_DIR)
                      if rerun else None)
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
        from .robustness import write_section as write_robustness   # its own Monte Carlo
        write_robustness(doc, rep, figures_dir, runs=mc_runs, notify=say)
        _write_recordings(doc, recordings)
        _write_metrics(doc, rep, json_file, csv_file)
        _write_checks(doc, rep)
        _write_assumptions(doc, rep)
        _write_howto(doc)
        doc.write()
    destination = Path(out).absolute()
    if recordings is not None and recordings.screenshot is not None:
        # it was written into the staging folder, which is now the destination
        recordings = Recordings(recordings.files, destination / FIGURES_DIR
                                / recordings.screenshot.name, recordings.message)
    return WrittenReport(destination, destination / REPORT_NAME, recordings)
