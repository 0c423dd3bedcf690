"""A model package installed as a user would install it, for the tests that run the toolkit's
commands on one (tests/test_user_package.py, tests/test_template.py).

The wheel is built in pip's usual isolated environment (the venv's old setuptools cannot make
wheels) and installed into a folder of its own (``pip install --target``): the project's venv is
not touched; the commands run in a subprocess that sees that folder on PYTHONPATH.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def pyproject(distribution: str, package: str, entry_point: str) -> str:
    """A pyproject.toml for the one-folder package ``package`` with its experiments as package
    data, registered as the model package ``entry_point`` (the toolkit's entry-point group)."""
    return f"""\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "{distribution}"
version = "0.1.0"

[project.entry-points."toolkit.model_packages"]
{entry_point} = "{package}.package:package"

[tool.setuptools]
packages = ["{package}"]

[tool.setuptools.package-data]
{package} = ["experiments/*.toml"]
"""


def install(src: Path, tmp: Path) -> Path:
    """Build the wheel of the project in ``src`` and install it under ``tmp``; returns the
    folder it is installed in (for PYTHONPATH)."""
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w",
                    str(tmp / "dist"), str(src)], check=True, capture_output=True, text=True)
    wheel = next((tmp / "dist").glob("*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target",
                    str(tmp / "site"), str(wheel)], check=True, capture_output=True, text=True)
    return tmp / "site"


def run_toolkit(site: Path, cwd: Path, *args, code: str | None = None):
    """``toolkit ARGS...`` (or the Python ``code`` with ARGS as its argv) in a subprocess that
    sees ``site`` on PYTHONPATH, in ``cwd``, with its build folder there."""
    env = dict(os.environ, PYTHONPATH=str(site), TOOLKIT_BUILD_DIR=str(cwd / "build"))
    code = code or "import sys; from toolkit.cli import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True)
