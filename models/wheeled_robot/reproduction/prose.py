"""The report's claims, their verdicts and qualifications, the assumptions and the paper's errors."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from toolkit.report import NOT_EVALUATED, PASS, Check

from ..model.scenario import DEFAULT_OPTIONS, Scenario
from .checks import PLANAR_FORCE_IAE, PLANAR_IAE, ZERO_FORCE_ERROR, _Metrics, _defined, _num
from .runs import BASELINE, CONTROLLERS, METHOD, OBSTACLE_SCENARIOS, Reproduction, RunSpec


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
