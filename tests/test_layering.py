"""Layering of toolkit/: the import graph has no cycle, and the bottom modules stay at the bottom.

The graph is built from the source files with ``ast`` (nothing is imported), so a cycle is found
however the modules happen to be imported at run time. Imports under ``if TYPE_CHECKING:`` are
left out: they never run. A deferred import (inside a function) is a dependency all the same; it
is how the cycles ``model <-> parameters`` and ``diagram <-> diagram_render`` used to hide.
"""

from __future__ import annotations

import ast
import importlib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Bottom modules and every toolkit module each may reach through its imports (transitively).
BOTTOM = {
    "toolkit.errors": set(),
    "toolkit.paths": set(),
    "toolkit.graph": set(),
    "toolkit.progress": set(),
    "toolkit.names": {"toolkit.errors"},
    "toolkit.layout": {"toolkit.errors", "toolkit.names", "toolkit.result", "toolkit.paths"},
}

#: Helpers that moved to a bottom module: ``(old module, name) -> new module``. The old module
#: re-exports them for code outside this repository; code inside imports them from their home.
MOVED = {
    **{("toolkit.model", n): "toolkit.names" for n in ("did_you_mean", "check_name",
                                                        "check_prefix_name")},
    **{("toolkit.simulate", n): "toolkit.progress" for n in ("Progress", "InterruptFlag")},
    **{("toolkit.codegen", n): "toolkit.progress" for n in ("BuildStatus", "STATUS_AFTER")},
    **{("toolkit.diagram", n): "toolkit.layout" for n in ("Slot", "Layout")},
    ("toolkit.diagram", "depth_first"): "toolkit.graph",
    ("toolkit.blocks.base", "per_component_units"): "toolkit.layout",
    **{(m, "component_labels"): "toolkit.names" for m in ("toolkit.blocks.base",
                                                          "toolkit.layout")},
}


@dataclass(frozen=True)
class Edge:
    src: str
    dst: str
    where: str      # file:line of the import
    deferred: bool  # inside a function


#: The folders of the repository's Python code and the package each ships as (setup.py).
PACKAGES = {"toolkit": ROOT / "toolkit", "toolkit.models": ROOT / "models"}


def module_files(package_dir: Path, package: str | None = None) -> dict[str, Path]:
    """``{dotted module name: source file}`` of every module under ``package_dir``, which ships
    as ``package`` (by default the folder's name)."""
    mods = {}
    for f in sorted(package_dir.rglob("*.py")):
        parts = f.relative_to(package_dir).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(((package or package_dir.name),) + parts)] = f
    return mods


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(body: list[ast.stmt], deferred: bool = False):
    """Every import statement in ``body``, recursively, skipping ``if TYPE_CHECKING:`` blocks."""
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node, deferred
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from _imports(node.orelse, deferred)
        else:
            inner = deferred or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                  ast.Lambda))
            for field in ("body", "orelse", "finalbody", "handlers", "cases"):
                for child in getattr(node, field, []) or []:
                    if isinstance(child, (ast.excepthandler, ast.match_case)):
                        yield from _imports(child.body, inner)
                    elif isinstance(child, ast.stmt):
                        yield from _imports([child], inner)


def _bound_before_imports(init: Path) -> set[str]:
    """Names a package's ``__init__`` binds before its first import (e.g. ``__version__``):
    Python runs that much of it before any submodule, so a submodule reading them closes no
    cycle."""
    names: set[str] = set()
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            break
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {t.id for t in targets if isinstance(t, ast.Name)}
    return names


def import_edges(package_dir: Path | dict[str, Path]) -> list[Edge]:
    """Edges ``module -> module it imports`` between the modules under ``package_dir`` (or
    under every folder of a ``{package: folder}`` map)."""
    roots = package_dir if isinstance(package_dir, dict) else {package_dir.name: package_dir}
    mods, folder = {}, {}
    for name, d in roots.items():
        for m, f in module_files(d, name).items():
            mods[m], folder[m] = f, d
    edges = []
    for mod, f in mods.items():
        is_pkg = f.name == "__init__.py"
        package = mod if is_pkg else mod.rpartition(".")[0]
        for node, deferred in _imports(ast.parse(f.read_text(), str(f)).body):
            where = f"{f.relative_to(folder[mod].parent)}:{node.lineno}"
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name in mods]
            else:
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                whole = [a.name for a in node.names if a.name != "*"]
                targets = [f"{base}.{n}" for n in whole if f"{base}.{n}" in mods]
                rest = [n for n in whole if f"{base}.{n}" not in mods]
                if base in mods and (rest or not whole):
                    ancestor = mod.startswith(base + ".")
                    early = (_bound_before_imports(mods[base])
                             if ancestor and mods[base].name == "__init__.py" else set())
                    if not (ancestor and whole and set(rest) <= early):
                        targets.append(base)
            edges += [Edge(mod, t, where, deferred) for t in targets if t != mod]
    return edges


def find_cycle(edges: list[Edge]) -> list[Edge] | None:
    """One cycle of the graph as its edges in order, or None when the graph is acyclic."""
    succ: dict[str, list[Edge]] = {}
    for e in edges:
        succ.setdefault(e.src, []).append(e)
        succ.setdefault(e.dst, [])
    state: dict[str, int] = {}
    for root in sorted(succ):
        if root in state:
            continue
        path: list[Edge] = []
        stack = [(root, iter(succ[root]))]
        state[root] = 1
        while stack:
            node, it = stack[-1]
            e = next(it, None)
            if e is None:
                state[node] = 2
                stack.pop()
                if path:
                    path.pop()
            elif state.get(e.dst) == 1:  # e.dst is on the current path: a cycle
                on_path = [root] + [p.dst for p in path]
                return path[on_path.index(e.dst):] + [e]
            elif e.dst not in state:
                state[e.dst] = 1
                path.append(e)
                stack.append((e.dst, iter(succ[e.dst])))
    return None


def find_cycles(edges: list[Edge]) -> list[list[Edge]]:
    """One cycle per strongly connected part of the graph (modules that reach each other), so
    that a failure names every cycle at once, not only the first."""
    succ: dict[str, set[str]] = {}
    for e in edges:
        succ.setdefault(e.src, set()).add(e.dst)
    reach: dict[str, set[str]] = {}
    for node in succ:
        seen, todo = set(), [node]
        while todo:
            todo += [d for d in succ.get(todo.pop(), ()) if d not in seen and not seen.add(d)]
        reach[node] = seen
    parts = {frozenset(n for n in reach[node] if node in reach.get(n, ()))
             for node in reach if node in reach[node]}
    return [find_cycle([e for e in edges if e.src in part and e.dst in part])
            for part in sorted(parts, key=sorted)]


def _describe(cycle: list[Edge]) -> str:
    return "import cycle: " + " -> ".join([cycle[0].src] + [e.dst for e in cycle]) + "\n" + \
        "\n".join(f"  {e.src} -> {e.dst} at {e.where}{' (deferred)' if e.deferred else ''}"
                  for e in cycle)


@pytest.fixture(scope="module")
def edges() -> list[Edge]:
    return import_edges(ROOT / "toolkit")


def test_find_cycle_reports_the_edges_of_a_cycle():
    chain = [Edge("a", "b", "a.py:1", False), Edge("b", "c", "b.py:2", True),
             Edge("c", "b", "c.py:3", False), Edge("c", "d", "c.py:4", False)]
    cycle = find_cycle(chain)
    assert [(e.src, e.dst) for e in cycle] == [("b", "c"), ("c", "b")]
    assert "import cycle: b -> c -> b" in _describe(cycle)
    assert find_cycle([e for e in chain if e.dst != "b" or e.src == "a"]) is None


def test_the_graph_sees_deferred_imports_and_skips_type_checking_ones(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('__version__ = "1"\nfrom pkg.a import f\n')
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from pkg.b import T\ndef f():\n    from pkg import b\n"
                              "    from pkg import __version__\n")
    (pkg / "b.py").write_text("from . import a\n")
    found = {(e.src, e.dst, e.deferred) for e in import_edges(pkg)}
    assert found == {("pkg", "pkg.a", False), ("pkg.a", "pkg.b", True),
                     ("pkg.b", "pkg.a", False)}


def test_module_level_imports_of_toolkit_form_no_cycle(edges):
    cycle = find_cycle([e for e in edges if not e.deferred])
    assert cycle is None, _describe(cycle)


def test_deferred_imports_close_no_cycle_either(edges):
    """A cycle hidden in a function-level import is still a cycle: break it by moving the
    shared code down into a bottom module, not by deferring the import."""
    cycle = find_cycle(edges)
    assert cycle is None, _describe(cycle)


@pytest.fixture(scope="module")
def model_edges() -> list[Edge]:
    """Edges between the modules of ``models/`` (shipped as ``toolkit.models``)."""
    return [e for e in import_edges(PACKAGES)
            if e.src.startswith("toolkit.models") and e.dst.startswith("toolkit.models")]


def test_find_cycles_names_every_cycle():
    chain = [Edge("a", "b", "a.py:1", False), Edge("b", "a", "b.py:1", True),
             Edge("b", "c", "b.py:2", False), Edge("c", "d", "c.py:1", False),
             Edge("d", "c", "d.py:1", False)]
    assert [[(e.src, e.dst) for e in c] for c in find_cycles(chain)] == [
        [("a", "b"), ("b", "a")], [("c", "d"), ("d", "c")]]
    assert find_cycles(chain[2:4]) == []


def test_module_level_imports_of_models_form_no_cycle(model_edges):
    assert len(model_edges) > 50   # the walk sees models/ (toolkit.models.* names) at all
    cycles = find_cycles([e for e in model_edges if not e.deferred])
    assert not cycles, "\n".join(map(_describe, cycles))


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "known cycles through deferred imports in models/: wheeled_robot reproduction -> "
    "reproduction_write -> tuning -> reproduction, cart_pole package <-> report, drivetrain "
    "package <-> report (issue 19 item 5 breaks them; remove this mark then)"))
def test_deferred_imports_of_models_close_no_cycle_either(model_edges):
    cycles = find_cycles(model_edges)
    assert not cycles, "\n".join(map(_describe, cycles))


@pytest.mark.parametrize("module", sorted(BOTTOM))
def test_bottom_modules_import_nothing_above_them(edges, module):
    succ: dict[str, list[Edge]] = {}
    for e in edges:
        succ.setdefault(e.src, []).append(e)
    assert module in module_files(ROOT / "toolkit"), f"{module} is missing"
    seen, todo, via = set(), [module], {}
    while todo:
        for e in succ.get(todo.pop(), []):
            if e.dst not in seen:
                seen.add(e.dst)
                via[e.dst] = e
                todo.append(e.dst)
    above = sorted(seen - BOTTOM[module])
    assert not above, (f"{module} reaches {', '.join(above)} (e.g. {via[above[0]].src} -> "
                       f"{above[0]} at {via[above[0]].where}); a bottom module may import only "
                       f"{', '.join(sorted(BOTTOM[module])) or 'nothing from toolkit'}")


def test_moved_helpers_are_imported_from_their_new_module():
    stale = []
    for top in ("toolkit", "models"):
        for f in sorted((ROOT / top).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.ImportFrom) and node.module:
                    for a in node.names:
                        home = MOVED.get((node.module, a.name))
                        if home:
                            stale.append(f"{f.relative_to(ROOT)}:{node.lineno}: import {a.name} "
                                         f"from {home}, not {node.module}")
    assert not stale, "\n".join(stale)


def test_the_old_import_locations_still_work():
    # import_module: the package attribute toolkit.simulate is the function, not the module
    for (old, name), new in MOVED.items():
        moved = getattr(importlib.import_module(new), name)
        assert getattr(importlib.import_module(old), name) is moved, (old, name)


#: Third-party libraries whose API moves between releases, and the only modules that import them.
OWNERS = {"matplotlib": ("toolkit/viz/plots.py",), "rerun": ("toolkit/viz/rerun/",),
          "fmpy": ("toolkit/fmi/",), "dask": ("toolkit/sweep/run.py",),
          "distributed": ("toolkit/sweep/run.py",)}


def test_only_their_owner_modules_import_matplotlib_rerun_fmpy_and_dask():
    strays = []
    for folder in ("toolkit", "models"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    tops = [a.name.split(".")[0] for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    tops = [node.module.split(".")[0]]
                else:
                    continue
                for top in tops:
                    if top in OWNERS and not rel.startswith(OWNERS[top]):
                        strays.append(f"{rel}:{node.lineno} imports {top} (only "
                                      f"{', '.join(OWNERS[top])} may)")
    assert not strays, "\n".join(strays)
