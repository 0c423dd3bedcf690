"""The fit benchmarks still run and print their side-by-side tables (numbers: run_all.py)."""

from test_benchmarks import run_benchmark


def test_fit_against_scipy_finite_differences(tmp_path):
    out = run_benchmark(tmp_path, "fit.py", "--repeats", "1")
    assert out.count("scipy FD / toolkit fit:") == 3
    assert "toolkit fit " in out and "scipy exact " in out


def test_fit_coverage_table(tmp_path):
    out = run_benchmark(tmp_path, "fit_coverage.py", "--seeds", "5")
    assert "coverage of the 95 % intervals over 5 noise seeds" in out
    assert "motor.R" in out and "(goal: 95 ± 3 %)" in out
