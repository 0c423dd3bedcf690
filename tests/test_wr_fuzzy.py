"""Fuzzy PD gain scheduler of the wheeled robot (spec §5, acceptance A6)."""

import casadi as ca
import numpy as np
import pytest

from toolkit.errors import ModelError
from toolkit.models.wheeled_robot.control import fuzzy

E_SYM, EC_SYM = ca.SX.sym("E"), ca.SX.sym("EC")
MU = ca.Function("mu", [E_SYM], [fuzzy.memberships(E_SYM)])
DKP = ca.Function("dkp", [E_SYM, EC_SYM], [fuzzy.infer(E_SYM, EC_SYM, fuzzy.DELTA_KP)])
DKD = ca.Function("dkd", [E_SYM, EC_SYM], [fuzzy.infer(E_SYM, EC_SYM, fuzzy.DELTA_KD)])


def bilinear(table, e, ec):
    """Reference: bilinear interpolation of a 7×7 table on the grid −3…3, inputs saturated."""
    e, ec = np.clip(e, -3, 3), np.clip(ec, -3, 3)
    j, k = min(int(np.floor(e)) + 3, 5), min(int(np.floor(ec)) + 3, 5)
    fe, fc = e - (j - 3), ec - (k - 3)
    value = ((1 - fe) * (1 - fc) * table[j, k] + fe * (1 - fc) * table[j + 1, k]
             + (1 - fe) * fc * table[j, k + 1] + fe * fc * table[j + 1, k + 1])
    return value / 3


def test_rule_tables_are_the_spec_tables():
    # Spot checks read off the spec by hand (row E, column EC; NB=−3 … PB=+3).
    assert fuzzy.DELTA_KP[0].tolist() == [3, 3, 2, 2, 1, 0, 0]          # NB: PB PB PM PM PS ZO ZO
    assert fuzzy.DELTA_KP[6].tolist() == [0, 0, -2, -2, -2, -3, -3]     # PB: ZO ZO NM NM NM NB NB
    assert fuzzy.DELTA_KD[0].tolist() == [1, -1, -3, -3, -3, -2, 1]     # NB: PS NS NB NB NB NM PS
    assert fuzzy.DELTA_KD[5].tolist() == [3, -1, 1, 1, 1, 1, 3]         # PM: PB NS PS PS PS PS PB
    assert fuzzy.DELTA_KD[4].tolist() == [0] * 7                        # PS: all ZO
    # Along e = 0, ΔKp is antisymmetric in ė. (The full table is antisymmetric under
    # (e, ė) → (−e, −ė) only up to one linguistic step in four entry pairs, e.g. (NS, NS) = PM
    # but (PS, PS) = NS; the verbatim table is kept.)
    np.testing.assert_array_equal(fuzzy.DELTA_KP[3], -fuzzy.DELTA_KP[3, ::-1])
    assert np.count_nonzero(fuzzy.DELTA_KP + fuzzy.DELTA_KP[::-1, ::-1]) == 8


def test_memberships_sum_to_one_everywhere():
    x = np.linspace(-5, 5, 2001)
    mu = np.array(MU.map(x.size)(x))
    np.testing.assert_allclose(mu.sum(axis=0), 1.0, atol=1e-15)
    assert mu.min() >= 0 and mu.max() <= 1
    # Each centre belongs fully to its own set; the shoulders saturate beyond ±3.
    for j, c in enumerate(fuzzy.CENTRES):
        assert float(MU(c)[j]) == 1.0
    assert float(MU(-4.2)[0]) == 1.0 and float(MU(7.0)[6]) == 1.0


def test_inference_equals_bilinear_interpolation_of_the_tables():
    rng = np.random.default_rng(3)
    points = rng.uniform(-4, 4, size=(400, 2))
    points[:20] = rng.integers(-3, 4, size=(20, 2))        # grid nodes too
    for e, ec in points:
        assert float(DKP(e, ec)) == pytest.approx(bilinear(fuzzy.DELTA_KP, e, ec), abs=1e-14)
        assert float(DKD(e, ec)) == pytest.approx(bilinear(fuzzy.DELTA_KD, e, ec), abs=1e-14)


def test_delta_k_at_the_origin_and_by_hand():
    assert float(DKP(0, 0)) == 0.0
    assert float(DKD(0, 0)) == pytest.approx(-1 / 3, abs=1e-15)
    # E = 0.5 (ZO 0.5, PS 0.5), EC = −0.25 (NS 0.25, ZO 0.75):
    # ΔKp = (0.5·0.25·(+1) + 0.5·0.75·0 + 0.5·0.25·0 + 0.5·0.75·(−1)) / 3 = −1/12.
    assert float(DKP(0.5, -0.25)) == pytest.approx(-1 / 12, abs=1e-15)
    # ΔKd = (0.5·0.25·(−1) + 0.5·0.75·(−1) + 0) / 3 = −1/6.
    assert float(DKD(0.5, -0.25)) == pytest.approx(-1 / 6, abs=1e-15)
    # Far corner: NB, NB is PB (+3) for ΔKp, i.e. ΔK = +1.
    assert float(DKP(-10, -10)) == 1.0


def test_scheduled_gains_stay_in_range_and_reduce_to_nominal_at_zero_range():
    e, edot = ca.SX.sym("e", 3), ca.SX.sym("edot", 3)
    gain_range = ca.SX.sym("range")
    kp, kd = fuzzy.scheduled_gains(e, edot, [2, 2, np.pi / 4], [2, 2, np.pi], [3000, 2000, 1000],
                                   [80, 60, 15], gain_range)
    f = ca.Function("gains", [e, edot, gain_range], [kp, kd])
    rng = np.random.default_rng(5)
    for _ in range(50):
        ev, edv = rng.normal(0, 2, 3), rng.normal(0, 4, 3)
        kp_v, kd_v = (np.array(v).ravel() for v in f(ev, edv, 0.3))
        assert np.all(kp_v >= 0.7 * np.array([3000, 2000, 1000]) - 1e-9)
        assert np.all(kp_v <= 1.3 * np.array([3000, 2000, 1000]) + 1e-9)
        assert np.all((kd_v >= 0.7 * np.array([80, 60, 15]) - 1e-9)
                      & (kd_v <= 1.3 * np.array([80, 60, 15]) + 1e-9))
        kp0, kd0 = (np.array(v).ravel() for v in f(ev, edv, 0.0))
        np.testing.assert_array_equal(kp0, [3000, 2000, 1000])
        np.testing.assert_array_equal(kd0, [80, 60, 15])


def test_malformed_rule_tables_are_refused_with_the_row_named():
    with pytest.raises(ModelError, match="label the seven rows NB, NM, NS, ZO, PS, PM, PB"):
        fuzzy.parse_rule_table(fuzzy.DELTA_KP_TEXT.replace("NM:", "XX:"))
    bad = fuzzy.DELTA_KD_TEXT.replace("ZO: ZO NS NS NS NS NS ZO", "ZO: ZO NS NS NS NS QQ ZO")
    with pytest.raises(ModelError, match=r"row ZO: expected 7 terms .*'ZO NS NS NS NS QQ ZO'"):
        fuzzy.parse_rule_table(bad)
    short = fuzzy.DELTA_KD_TEXT.replace("PB: PB PM PM PM PS PS PB", "PB: PB PM")
    with pytest.raises(ModelError, match="row PB: expected 7 terms"):
        fuzzy.parse_rule_table(short)
