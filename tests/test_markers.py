"""The suite's markers: a misspelt one is an error (``--strict-markers``), and ``slow`` selects
the long tests out of a quick run (``-m "not slow"``) without leaving them out of ``make test``."""

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INI = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["pytest"][
    "ini_options"]


def run_pytest(tmp_path: Path, source: str, *args: str) -> subprocess.CompletedProcess:
    """Run pytest with the repository's settings on one test file holding ``source``."""
    (tmp_path / "test_it.py").write_text(source)
    return subprocess.run([sys.executable, "-m", "pytest", "-c", str(ROOT / "pyproject.toml"),
                           "--rootdir", str(tmp_path), "-p", "no:cacheprovider", "-q",
                           str(tmp_path / "test_it.py"), *args],
                          capture_output=True, text=True, cwd=tmp_path,
                          env={k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"})


def test_a_misspelt_marker_fails_the_run(tmp_path):
    res = run_pytest(tmp_path, "import pytest\n@pytest.mark.slwo\ndef test_a():\n    pass\n")
    assert res.returncode != 0
    assert "'slwo' not found in `markers` configuration option" in res.stdout + res.stderr


def test_not_slow_leaves_the_slow_tests_out_and_the_default_runs_them(tmp_path):
    source = ("import pytest\n@pytest.mark.slow\ndef test_long():\n    pass\n"
              "def test_short():\n    pass\n")
    quick = run_pytest(tmp_path, source, "-m", "not slow")
    assert quick.returncode == 0 and "1 passed, 1 deselected" in quick.stdout, quick.stdout
    full = run_pytest(tmp_path, source)
    assert full.returncode == 0 and "2 passed" in full.stdout, full.stdout
    make_test = re.search(r"^test:.*\n\t.*-m pytest(.*)", (ROOT / "Makefile").read_text(),
                          re.M).group(1)
    assert " -m " not in f" {INI['addopts']} {make_test} "   # nothing deselected by default
