"""The README's snippets run as written: a new user's path from the Model API to an FMU.

The section "Your own model, from equations to FMU" is executed in an empty folder: every fenced
block whose first line is ``# NAME.py`` or ``# NAME.toml`` is written to that file first, then,
in order, every other ``python`` block runs as a script there and every line of a ``sh`` block
as a command (``toolkit`` is this environment's). The Python snippets of the other sections run too.
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
FENCE = re.compile(r"^```(\w+)\n(.*?)^```$", re.M | re.S)
FILE_HEADER = re.compile(r"^# (\S+\.(?:py|toml))$")
WALKTHROUGH = "## Your own model, from equations to FMU"


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start:end if end >= 0 else len(text)]


def _blocks(text: str) -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for m in FENCE.finditer(text)]


def _env(folder: Path) -> dict:
    bin_dir = str(Path(sys.executable).parent)
    return dict(os.environ, PATH=bin_dir + os.pathsep + os.environ.get("PATH", ""),
                PYTHONPATH=str(folder), TOOLKIT_BUILD_DIR=str(folder / "build"))


def _run(argv: list[str], folder: Path, what: str) -> subprocess.CompletedProcess:
    res = subprocess.run(argv, cwd=folder, env=_env(folder), capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, f"README {what} failed ({res.returncode}):\n{res.stderr[-3000:]}"
    return res


def _execute(blocks: list[tuple[str, str]], tmp_path: Path) -> str:
    """Write the file blocks, then run the python blocks and the sh lines in order."""
    outputs = []
    for kind, body in blocks:
        header = FILE_HEADER.match(body.splitlines()[0])
        if header:
            (tmp_path / header.group(1)).write_text(body, encoding="utf-8")
    for kind, body in blocks:
        first = body.splitlines()[0]
        if FILE_HEADER.match(first):
            continue
        if kind == "python":
            script = tmp_path / f"snippet_{len(outputs)}.py"
            script.write_text(body, encoding="utf-8")
            outputs.append(_run([sys.executable, str(script)], tmp_path, "python snippet").stdout)
        elif kind == "sh":
            for line in body.splitlines():
                command = line.split("#", 1)[0].strip()
                if command:
                    outputs.append(_run(shlex.split(command), tmp_path, repr(command)).stdout)
        else:
            pytest.fail(f"a {kind} block without a '# FILE' header line: {first!r}")
    return "\n".join(outputs)


def test_the_walkthrough_runs_as_written(tmp_path):
    blocks = _blocks(_section(README.read_text(encoding="utf-8"), WALKTHROUGH))
    kinds = [kind for kind, _ in blocks]
    assert kinds.count("sh") >= 2 and "python" in kinds and "toml" in kinds, kinds
    text = _execute(blocks, tmp_path)
    # What the commands say they did, and what they wrote.
    assert "plant.position" in text                                  # the loop's signals
    assert "fmpy validation: no problems" in text                    # export-fmu
    assert "poles (stable: all Re < 0)" in text                      # linearize
    assert re.search(r"plant\.position\s+0\s", text)                 # cosim: master = container
    assert "50 runs, 0 failed" in text                               # sweep
    assert "p/J dJ/dp" in text                                       # sensitivity
    for path in ("build/runs/pi_loop_default.rrd", "build/fmu/MassSpringDamper_fmi3.fmu",
                 "build/sweep/results.parquet", "build/sweep/summary.md",
                 "build/tune/tune_parameters.toml"):
        assert (tmp_path / path).is_file(), path


def test_the_acausal_section_runs_as_written(tmp_path):
    blocks = _blocks(_section(README.read_text(encoding="utf-8"),
                              "## Model like Modelica: components and connectors"))
    text = _execute(blocks, tmp_path)
    assert "['l.i', " in text and "['v.v']" in text                  # states and the input
    assert "fmpy validation: no problems" in text                    # export-fmu
    assert "poles" in text                                           # linearize
    assert (tmp_path / "build/fmu/DCMotor_fmi2.fmu").is_file()


@pytest.mark.parametrize("heading", ["## The Model API in five lines", "## Block diagrams",
                                     "## Events and solvers"])
def test_the_other_python_snippets_run(tmp_path, heading):
    blocks = [body for kind, body in _blocks(_section(README.read_text(encoding="utf-8"),
                                                      heading)) if kind == "python"]
    assert blocks, heading
    for i, body in enumerate(blocks):
        script = tmp_path / f"snippet_{i}.py"
        script.write_text(body, encoding="utf-8")
        _run([sys.executable, str(script)], tmp_path, f"snippet of {heading}")
