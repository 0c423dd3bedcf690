"""The FMU runtime under AddressSanitizer and UndefinedBehaviorSanitizer: fixed probes and a
short seeded fuzz run (300 random call sequences per FMI version, ME and CS).

The harness (``tests/fmu_fuzz.c``) and its build live in ``benchmarks/fmu_fuzz.py``, which
runs the long version (10,000 sequences).
"""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("fmu_fuzz", ROOT / "benchmarks" / "fmu_fuzz.py")
fmu_fuzz = importlib.util.module_from_spec(_spec)
sys.modules["fmu_fuzz"] = fmu_fuzz
_spec.loader.exec_module(fmu_fuzz)


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def harness(request, tmp_path_factory):
    return fmu_fuzz.build_harnesses(tmp_path_factory.mktemp(f"fuzz{request.param}"),
                                    request.param)


def _clean(result) -> None:
    assert result.sanitizer_reports == 0, result.stderr[-3000:]
    assert not result.crashed, result.stderr[-3000:]


@pytest.mark.parametrize("kind", ["ME", "CS"])
def test_calls_on_a_freed_instance_are_refused_without_reading_it(harness, kind):
    result = fmu_fuzz.run(harness.binary, "stale", kind)
    _clean(result)
    assert result.returncode == 0 and "stale probe: 0 failures" in result.stdout, result.stdout


def test_failing_evaluation_in_do_step_restores_the_state_and_enters_error_mode(harness):
    result = fmu_fuzz.run(harness.wrapped, "failstep")
    _clean(result)
    assert "status 3, 0 failures" in result.stdout, result.stdout
    assert result.returncode == 0


def test_instances_created_and_freed_in_four_threads_at_once(harness):
    """The registry of live instances is shared: ThreadSanitizer sees no race on it."""
    result = fmu_fuzz.run(harness.threaded, "threads")
    _clean(result)
    assert result.returncode == 0 and "threads probe: 0 failures" in result.stdout, result.stdout


def test_random_call_sequences(harness):
    result = fmu_fuzz.run(harness.binary, "fuzz", "7", "300", timeout=120)
    _clean(result)
    counts = result.counts()
    assert counts["sequences"] == 300 and counts["violations"] == 0, result.stderr[-3000:]
    assert counts["ok"] > 1000 and counts["error"] > 1000  # both legal and illegal calls
    assert counts["steps"] > 100  # the running modes are reached
    assert result.returncode == 0
