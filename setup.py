"""The package list, discovered (everything else is in pyproject.toml).

``toolkit/`` ships as it is; each other folder that ``[tool.setuptools] package-dir`` maps to a
package name of its own ships under that name with everything below it: ``models/`` as
``toolkit.models`` (``models/cart_pole/`` as ``toolkit.models.cart_pole``, and any model
package added there), ``fmu/`` as ``toolkit.fmu_runtime``. Folders of data (``scenarios/``,
``params/``, ...) are namespace packages, so that their files are package data like any other.
pyproject.toml alone cannot rename a discovered folder: its ``packages`` would be a list kept
by hand.
"""

import tomllib
from pathlib import Path

from setuptools import find_namespace_packages, setup

HERE = Path(__file__).resolve().parent
PACKAGE_DIR = tomllib.loads((HERE / "pyproject.toml").read_text())["tool"]["setuptools"][
    "package-dir"]


def packages(name: str, folder: str) -> list[str]:
    """``name`` and the dotted names of every folder below ``folder`` (not ``__pycache__``)."""
    below = find_namespace_packages(HERE / folder, exclude=["*__pycache__*"])
    return [name, *(f"{name}.{sub}" for sub in below)]


setup(packages=sorted({p for name, folder in PACKAGE_DIR.items() for p in packages(name, folder)}))
