"""Self-tuning fuzzy PD gain scheduling: rule tables, memberships and inference (spec §5).

Per task axis, the normalised error E = 3e/e_s and error rate EC = 3ė/ė_s are fuzzified by seven
triangular sets NB…PB centred at −3…3 (unit spacing, saturated shoulders: a Ruspini partition),
combined by the product t-norm and defuzzified as the weighted average of singleton consequents
(zero-order Sugeno). Since the memberships sum to one, the result is exactly the bilinear
interpolation of the rule table, ΔK ∈ [−1, 1]. Gains: K = K0 (1 + range·ΔK).

Only fmin, fmax and fabs appear, so the scheduler compiles into one branch-free SX expression.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from toolkit.errors import ModelError

#: Linguistic terms in order, with their singleton value (rows: E, columns: EC).
TERMS = ("NB", "NM", "NS", "ZO", "PS", "PM", "PB")
_TERM_VALUE = {term: value for value, term in zip(range(-3, 4), TERMS)}

#: The ΔKp rule table of spec §5, verbatim (row = E, column = EC, both NB…PB).
DELTA_KP_TEXT = """
NB: PB PB PM PM PS ZO ZO
NM: PB PB PM PS PS ZO NS
NS: PM PM PM PS ZO NS NS
ZO: PM PM PS ZO NS NM NM
PS: PS PS ZO NS NS NM NM
PM: PS ZO NS NM NM NM NB
PB: ZO ZO NM NM NM NB NB
"""

#: The ΔKd rule table of spec §5, verbatim.
DELTA_KD_TEXT = """
NB: PS NS NB NB NB NM PS
NM: PS NS NB NM NM NS ZO
NS: ZO NS NM NM NS NS ZO
ZO: ZO NS NS NS NS NS ZO
PS: ZO ZO ZO ZO ZO ZO ZO
PM: PB NS PS PS PS PS PB
PB: PB PM PM PM PS PS PB
"""


def parse_rule_table(text: str) -> np.ndarray:
    """A 7×7 integer table (values −3…3) from rows written ``E: EC_NB … EC_PB``."""
    rows = [line.partition(":") for line in text.strip().splitlines()]
    heads = [head.strip() for head, _, _ in rows]
    if heads != list(TERMS):
        raise ModelError(f"fuzzy rule table: rows are labelled {heads}; label the seven rows "
                         f"{', '.join(TERMS)} in this order, each as 'TERM: 7 terms'")
    table = []
    for head, _, body in rows:
        terms = body.split()
        unknown = [t for t in terms if t not in _TERM_VALUE]
        if unknown or len(terms) != 7:
            raise ModelError(f"fuzzy rule table, row {head.strip()}: expected 7 terms out of "
                             f"{', '.join(TERMS)}, got {body.strip()!r}")
        table.append([_TERM_VALUE[t] for t in terms])
    return np.array(table, dtype=float)


DELTA_KP = parse_rule_table(DELTA_KP_TEXT)
DELTA_KD = parse_rule_table(DELTA_KD_TEXT)

#: Centres of the seven triangular membership functions (normalised units).
CENTRES = np.arange(-3.0, 4.0)


def memberships(x) -> ca.SX:
    """Degrees μ_j(x) = max(0, 1 − |sat(x, −3, 3) − c_j|) of the seven sets NB…PB (7×1).

    ``x`` is a normalised input (E or EC, dimensionless).
    """
    saturated = ca.fmin(ca.fmax(x, -3), 3)
    return ca.vertcat(*[ca.fmax(0, 1 - ca.fabs(saturated - c)) for c in CENTRES])


def infer(error, error_rate, table: np.ndarray) -> ca.SX:
    """ΔK = Σ_j Σ_k μ_j(E) μ_k(EC) R[j, k] / 3 ∈ [−1, 1] for normalised E, EC (dimensionless).

    The weight sum Σ μ_j μ_k is one (Ruspini partition), so no division is needed.
    """
    mu_e = memberships(error)
    mu_ec = memberships(error_rate)
    return ca.mtimes([mu_e.T, ca.DM(table), mu_ec]) / 3


def scheduled_gains(e, edot, e_scale, edot_scale, kp0, kd0, gain_range):
    """Fuzzy-scheduled PD gains (Kp, Kd), each 3×1, for per-axis errors e and rates ė.

    ``e``, ``e_scale`` in the error's units; ``edot``, ``edot_scale`` in its rate's units;
    ``kp0`` [1/s²] and ``kd0`` [1/s] the nominal (Table III) gains; ``gain_range`` the relative
    range (0.3 = ±30 %; 0 gives the fixed nominal gains).
    """
    kp, kd = [], []
    for i in range(3):
        big_e = 3 * e[i] / e_scale[i]
        big_ec = 3 * edot[i] / edot_scale[i]
        kp.append(kp0[i] * (1 + gain_range * infer(big_e, big_ec, DELTA_KP)))
        kd.append(kd0[i] * (1 + gain_range * infer(big_e, big_ec, DELTA_KD)))
    return ca.vertcat(*kp), ca.vertcat(*kd)
