"""Every library the toolkit's own code imports is declared in pyproject.toml.

A library imported when a module loads is a dependency; one imported only inside a function
(an optional feature) belongs to an extra, and the code names that extra when it is missing.
"""

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

from toolkit.errors import FmiError
from toolkit.fmi import container

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]


def _distribution(requirement: str) -> str:
    return re.sub(r"[-_.]+", "-", re.split(r"[<>=!~;\[ ]", requirement.strip(), maxsplit=1)[0]
                  ).lower()


DEPENDENCIES = {_distribution(r) for r in PROJECT["dependencies"]}
EXTRAS = {name: {_distribution(r) for r in reqs}
          for name, reqs in PROJECT["optional-dependencies"].items()}


def third_party_imports() -> dict[str, set[tuple[str, bool]]]:
    """{distribution: {(file:line, imported when the module loads)}} of toolkit/ and models/."""
    owners = packages_distributions()
    found: dict[str, set[tuple[str, bool]]] = {}
    for folder in ("toolkit", "models"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            in_function = {id(node) for fn in ast.walk(tree)
                           if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
                           for node in ast.walk(fn)}
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top in sys.stdlib_module_names or top == "toolkit":
                        continue
                    for dist in owners.get(top, [top]):
                        found.setdefault(_distribution(dist), set()).add(
                            (f"{path.relative_to(ROOT)}:{node.lineno}",
                             id(node) not in in_function))
    return found


def test_libraries_imported_when_a_module_loads_are_dependencies():
    imports = third_party_imports()
    assert {"casadi", "numpy", "rerun-sdk", "pyarrow", "pillow"} <= set(imports)
    undeclared = {dist: sorted(where for where, eager in places if eager)
                  for dist, places in imports.items()
                  if dist not in DEPENDENCIES and any(eager for _, eager in places)}
    assert undeclared == {}, f"add these to [project] dependencies: {undeclared}"


def test_libraries_imported_on_demand_are_dependencies_or_extras():
    optional = set().union(*EXTRAS.values())
    undeclared = {dist: sorted(where for where, _ in places)
                  for dist, places in third_party_imports().items()
                  if dist not in DEPENDENCIES | optional}
    assert undeclared == {}, f"declare these in pyproject.toml: {undeclared}"


def test_the_test_extra_holds_every_optional_feature():
    for name, dists in EXTRAS.items():
        if name != "test":
            assert f"toolkit[{name}]" in PROJECT["optional-dependencies"]["test"], name


def test_a_missing_container_extra_is_named(monkeypatch):
    monkeypatch.setitem(sys.modules, "fmu_manipulation_toolbox", None)   # import fails
    with pytest.raises(FmiError, match=r"pip install 'toolkit\[container\]'"):
        container._fmucontainer_command()
