"""The report's acceptance criteria (spec §7.4): Tier A (correctness) and Tier B (the paper's claims)."""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from toolkit.metrics import format_metric
from toolkit.report import FAIL, NOT_EVALUATED, PASS, TESTED, Check, status_of

from ..control import fig1
from ..model.scenario import Scenario
from .runs import (BASELINE, CONTROLLER_LABELS, METHOD, OBSTACLE_SCENARIOS, REPEAT_SCENARIO,
                   Reproduction, RunSpec)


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

    from ..model.plant import controller_model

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

    from ..control import fuzzy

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
    from ..model.path import Arc, plan_path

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
    from toolkit.simulation import simulate, simulate_python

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
