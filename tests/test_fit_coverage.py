"""The 95 % intervals of toolkit fit hold the true parameters in about 95 % of noisy repeats
(40 seeds here; benchmarks/fit_coverage.py prints the 200-seed table)."""

from toolkit.models.drivetrain.calibration.bench import coverage

SEEDS = range(100, 140)


def test_the_95_percent_intervals_hold_the_truth_in_a_binomially_sane_share_of_40_fits():
    inside = coverage(SEEDS)
    # Binomial(40, 0.95): mean 38, sd 1.4; P(fewer than 34) = 0.4 %: a sound interval passes
    # and one of half the width (about 68 % coverage: 27 of 40) does not.
    assert all(34 <= count <= 40 for count in inside.values()), inside
    assert 108 <= sum(inside.values()) <= 120, inside
