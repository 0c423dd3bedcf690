"""Start-up: a command imports what it needs. ``toolkit --help`` and ``toolkit list`` import
none of the heavy libraries (the Rerun SDK alone takes half a second), ``import toolkit``
imports no CasADi, and a command line that names a command registers that command only.
Behaviour, checked in fresh processes (``sys.modules``); the times are
``benchmarks/startup.py``'s."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Libraries a command imports only when it uses them.
HEAVY = ("rerun", "matplotlib", "fmpy", "dask", "distributed", "control", "pyarrow", "PIL")


def loaded_after(code: str, tmp_path: Path) -> set[str]:
    """The modules a fresh interpreter holds after running ``code`` (its last stdout line)."""
    script = (f"import sys\n{code}\n"
              "print(' '.join(sorted(sys.modules)))")
    res = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                         text=True, env=dict(os.environ, TOOLKIT_BUILD_DIR=str(tmp_path / "b")))
    assert res.returncode == 0, res.stderr
    return set(res.stdout.splitlines()[-1].split())


def cli_run(*argv: str) -> str:
    return ("from toolkit.cli import main\n"
            f"try:\n    main({list(argv)!r})\nexcept SystemExit:\n    pass")


@pytest.mark.parametrize("argv", [["--help"], ["list"], []])
def test_help_and_list_import_no_heavy_library(argv, tmp_path):
    loaded = loaded_after(cli_run(*argv), tmp_path)
    assert sorted(m for m in loaded if m.split(".")[0] in HEAVY) == []


def test_list_loads_neither_the_other_commands_nor_the_robots_command_hooks(tmp_path):
    loaded = loaded_after(cli_run("list"), tmp_path)
    assert "toolkit.commands.list" in loaded
    assert not {"toolkit.commands.simulate", "toolkit.commands.build", "toolkit.simulation",
                "toolkit.models.wheeled_robot.commands",
                "toolkit.models.cart_pole.report"} & loaded


def test_import_toolkit_imports_no_casadi_and_its_names_load_on_use(tmp_path):
    assert "casadi" not in loaded_after("import toolkit", tmp_path)
    code = ("import toolkit.simulation, toolkit.linearization\n"
            "from toolkit import Diagram, Model, ToolkitError, linearize, simulate\n"
            "import toolkit\n"
            "assert callable(simulate) and simulate is toolkit.simulate\n"
            "assert simulate.__module__ == 'toolkit.simulation'\n"
            "assert linearize.__module__ == 'toolkit.linearization'\n"
            "assert Model.__name__ == 'Model' and issubclass(ToolkitError, Exception)\n"
            "assert {'Diagram', 'simulate', 'trim'} <= set(dir(toolkit))")
    assert "casadi" in loaded_after(code, tmp_path)
    res = subprocess.run([sys.executable, "-c", "import toolkit; toolkit.nosuch"],
                         capture_output=True, text=True)
    assert "module 'toolkit' has no attribute 'nosuch'" in res.stderr


def test_the_rerun_package_imports_the_sdk_when_a_recording_is_made(tmp_path):
    code = "from toolkit.viz.rerun import add_rerun_arguments, default_layout, verify"
    assert "rerun" not in loaded_after(code, tmp_path)
    code = ("from toolkit.viz import rerun as tvr\n"
            "assert tvr.rr.__name__ == 'rerun' and tvr.LiveSink.__module__.endswith('.live')")
    assert "rerun" in loaded_after(code, tmp_path)


def test_a_named_command_is_registered_alone_else_every_command(capsys):
    from toolkit.cli import build_parser, main

    def commands(argv):
        sub = next(a for a in build_parser(argv)._actions if a.dest == "command")
        return set(sub.choices)

    assert commands(["list"]) == {"list"}
    assert commands(["export-fmu", "cart_pole"]) == {"export-fmu"}
    everything = commands([])
    assert {"list", "simulate", "export-fmu", "build-plant"} <= everything
    assert commands(["--help"]) == commands(["build-plant"]) == everything
    with pytest.raises(SystemExit):   # the toolkit's own help: every command and its help line
        main(["--help"])
    out = capsys.readouterr().out
    for line in ("list       list the installed model packages", "simulate   simulate a package",
                 "build-plant\n               generate and compile the wheeled-robot plant"):
        assert line in out
    with pytest.raises(SystemExit):
        main(["simulte"])
    err = capsys.readouterr().err
    assert "invalid choice: 'simulte'" in err and "'build-plant'" in err


def test_the_startup_benchmark_prints_its_table(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "startup.py"),
                          "--repeats", "1"], cwd=tmp_path, capture_output=True, text=True,
                         env=dict(os.environ, TOOLKIT_BUILD_DIR=str(tmp_path / "build")))
    assert res.returncode == 0, res.stderr
    for row in ("`toolkit --help`", "`toolkit list`", '`python -c "import casadi, numpy"`',
                "`toolkit simulate balance initial_tilt (warm)`"):
        assert f"| {row} |" in res.stdout
