"""The benchmark scripts still run against today's code (at toy sizes, so only their plumbing
is checked: they compile and run what they compare and print their tables). The numbers
themselves are measured by ``benchmarks/run_all.py`` on a quiet machine, never in a test."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"


def run_benchmark(tmp_path: Path, script: str, *args: str, timeout: float = 300) -> str:
    # every folder a script makes (its own temporary build folders too) under tmp_path
    env = dict(os.environ, TOOLKIT_BUILD_DIR=str(tmp_path / "build"), TMPDIR=str(tmp_path),
               PYTHONPATH=str(BENCH) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, str(BENCH / script), *args], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{script} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res.stdout


def test_every_benchmark_run_all_names_exists():
    sys.path.insert(0, str(BENCH))
    try:
        import run_all
    finally:
        sys.path.remove(str(BENCH))
    for script, _, what in run_all.BENCHMARKS:
        assert (BENCH / script).is_file(), script
        assert what.strip(), script


def test_simulate_speed_on_the_robot(tmp_path):
    out = run_benchmark(tmp_path, "simulate_speed.py", "--diagram",
                        "toolkit.models.wheeled_robot.control.fig1:build_diagram", "--arg", "E4",
                        "--numpy", "numpy_closed_loop:numpy_hook", "--steps", "300",
                        "--python-steps", "20", "--repeats", "1")
    assert "final state: toolkit simulate == plain C loop (bitwise)" in out
    assert "numpy implementation" in out


@pytest.mark.slow
def test_enn_and_obstacle_scaling(tmp_path):
    out = run_benchmark(tmp_path, "enn_scaling.py", "--sizes", "8", "10", "--repeats", "1")
    assert "called" in out and "inline" in out
    out = run_benchmark(tmp_path, "obstacle_scaling.py", "--counts", "1", "20", "--steps", "50",
                        "--repeats", "1", "--unrolled-up-to", "1")
    assert "| 20 |" in out and "build time grows no faster" in out


def test_diagram_scaling(tmp_path):
    out = run_benchmark(tmp_path, "diagram_scaling.py", "--copies", "2", "4", "--repeats", "1")
    assert "| 4 | 36 | 44 |" in out
    assert "2 -> 4 copies (2x): time per copy build" in out
    assert "largest growth of the time per copy from 2 to 4 copies" in out


def test_acausal_scaling(tmp_path):
    out = run_benchmark(tmp_path, "acausal_scaling.py", "--sizes", "3", "6", "--speed-n", "5",
                        "--repeats", "1")
    assert "| 6 | 12 |" in out and "chain (seconds per step" in out and "ladder" in out
    assert "chain N = 5, 10 s at 1 ms: acausal" in out and "(goal <= 1.2)" in out


def test_gradient_cost(tmp_path):
    out = run_benchmark(tmp_path, "gradient_cost.py", "--filters", "10", "--steps", "100",
                        "--repeats", "1")
    assert "| parameters | forward / run | adjoint / run | central FD / run |" in out
    assert "forward and adjoint gradients" in out


def test_sweep_speed_on_the_cart_pole(tmp_path):
    out = run_benchmark(tmp_path, "sweep_speed.py", "--runs", "8", "--shell-runs", "1",
                        "--repeats", "1")
    assert "tables of (c) and (d) equal" in out
    assert "two-core ceiling" in out
