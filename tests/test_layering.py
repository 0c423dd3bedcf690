"""Layering of toolkit/ and models/: the import graph has no cycle, the bottom modules stay at
the bottom, and no module of toolkit/ loads models/ when imported.

The graph is built from the source files with ``ast`` (nothing is imported), so a cycle is found
however the modules happen to be imported at run time. Imports under ``if TYPE_CHECKING:`` are
left out: they never run. A deferred import (inside a function) is a dependency all the same; it
is how the cycles ``model <-> parameters`` and ``diagram <-> diagram_render`` used to hide.
What a module loads when imported follows its module-level imports only; one test checks that
against ``sys.modules`` in a fresh interpreter, the rest takes milliseconds.
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import subprocess
import sys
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
    **{("toolkit.simulation", n): "toolkit.progress" for n in ("Progress", "InterruptFlag")},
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
            new = succ.get(todo.pop(), set()) - seen
            seen |= new
            todo += new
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


def _is_model_package(name: str) -> bool:
    return name == "toolkit.models" or name.startswith("toolkit.models.")


@pytest.fixture(scope="module")
def all_edges() -> list[Edge]:
    """Edges between the modules of ``toolkit/`` and ``models/`` (as ``toolkit.models``)."""
    return import_edges(PACKAGES)


@pytest.fixture(scope="module")
def model_edges(all_edges) -> list[Edge]:
    return [e for e in all_edges if _is_model_package(e.src) and _is_model_package(e.dst)]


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


def test_deferred_imports_of_models_close_no_cycle_either(model_edges):
    """As for toolkit/: a cycle through a function-level import (a report importing its
    package to get the package object, say) is broken by passing the object or moving the
    shared code down."""
    cycles = find_cycles(model_edges)
    assert not cycles, "\n".join(map(_describe, cycles))


#: What a model package may not import from the engine: the command line (a package takes part
#: in commands through its hooks; the CLI resolves names, libraries take objects).
CLI_MODULES = ("toolkit.cli", "toolkit.commands")
#: The robot's sub-packages from the bottom up: each imports only those before it.
ROBOT = "toolkit.models.wheeled_robot"
ROBOT_LAYERS = ("model", "control", "reproduction")
#: Imports of the CLI by a model package that are known and due to go. Empty since the robot's
#: commands use the typed hooks and toolkit.runs (issue 19 item 2); it only ever shrinks.
KNOWN_CLI_IMPORTS: set[tuple[str, str]] = set()


def _package_of(module: str) -> str:
    """The model package a ``toolkit.models.*`` module belongs to, e.g.
    ``toolkit.models.cart_pole``."""
    return ".".join(module.split(".")[:3])


def model_import_problems(edges: list[Edge]) -> list[str]:
    """Imports of models/ that break its layering: a model package importing the CLI
    (:data:`CLI_MODULES`) or another model package, and a sub-package of the robot importing
    one above it in :data:`ROBOT_LAYERS`."""
    problems = []
    for e in edges:
        if not _is_model_package(e.src) or e.src == "toolkit.models":
            continue
        where = f"{e.src} -> {e.dst} at {e.where}"
        if any(e.dst == m or e.dst.startswith(m + ".") for m in CLI_MODULES):
            problems.append(f"{where}: a model package uses the toolkit's library, not its "
                            "command line")
        elif _is_model_package(e.dst) and e.dst != "toolkit.models" \
                and _package_of(e.dst) != _package_of(e.src):
            problems.append(f"{where}: a model package imports no other model package")
        elif e.src.startswith(ROBOT + ".") and e.dst.startswith(ROBOT + "."):
            src, dst = (m[len(ROBOT) + 1:].split(".")[0] for m in (e.src, e.dst))
            if src in ROBOT_LAYERS and dst in ROBOT_LAYERS \
                    and ROBOT_LAYERS.index(dst) > ROBOT_LAYERS.index(src):
                problems.append(f"{where}: the robot's {src}/ imports nothing of {dst}/ "
                                f"(layers: {' < '.join(ROBOT_LAYERS)})")
    return problems


def test_the_layering_rules_of_models_find_each_kind_of_stray_import():
    edges = [Edge(f"{ROBOT}.model.plant", f"{ROBOT}.control.fig1", "p.py:1", True),
             Edge(f"{ROBOT}.control.fig1", f"{ROBOT}.model.plant", "f.py:1", False),
             Edge("toolkit.models.cart_pole.report", "toolkit.commands.simulate", "r.py:2",
                  False),
             Edge("toolkit.models.cart_pole.control", "toolkit.models.drivetrain.plant",
                  "c.py:3", False),
             Edge("toolkit.models.cart_pole.report", "toolkit.models.cart_pole.plant",
                  "r.py:4", False),
             Edge("toolkit.models.cart_pole.plant", "toolkit.model", "p.py:5", False)]
    problems = model_import_problems(edges)
    assert len(problems) == 3, problems
    assert "model/ imports nothing of control/" in problems[0]
    assert "toolkit.commands.simulate at r.py:2: a model package uses" in problems[1]
    assert "imports no other model package" in problems[2]


def test_model_packages_import_the_toolkit_library_their_own_modules_and_below(all_edges):
    """models/ imports the toolkit's library, never its command line (``toolkit.cli``,
    ``toolkit.commands``), no model package imports another, and the robot's sub-packages stand
    in the order model < control < reproduction (the package's top, ``package`` and
    ``commands``, may use all three)."""
    known = {f"{a} -> {b} at" for a, b in KNOWN_CLI_IMPORTS}
    problems = [p for p in model_import_problems(all_edges)
                if not any(p.startswith(k) for k in known)]
    assert not problems, "\n".join(problems)


def library_imports(roots: dict[str, Path]) -> dict[str, set[str]]:
    """``{module: top-level names of the libraries it imports when it loads}`` (stdlib included,
    toolkit excluded) of every module under the ``{package: folder}`` map."""
    found = {}
    for name, folder in roots.items():
        for mod, f in module_files(folder, name).items():
            found[mod] = {n.split(".")[0]
                          for node, deferred in _imports(ast.parse(f.read_text(), str(f)).body)
                          if not deferred and (isinstance(node, ast.Import) or node.level == 0)
                          for n in ([a.name for a in node.names] if isinstance(node, ast.Import)
                                    else [node.module])} - {"toolkit"}
    return found


def loaded_when_imported(module: str, edges: list[Edge],
                         libraries: dict[str, set[str]]) -> dict[str, str]:
    """What importing ``module`` loads as the walk sees it: ``{module or library: the module that
    imports it}``, through module-level imports, transitively; importing a module runs every
    package ``__init__`` above it first."""
    succ: dict[str, list[str]] = {}
    for e in edges:
        if not e.deferred:
            succ.setdefault(e.src, []).append(e.dst)
    loaded, todo = {module: module}, [module]
    while todo:
        mod = todo.pop()
        parts = mod.split(".")
        above = [".".join(parts[:i]) for i in range(1, len(parts))]
        for lib in libraries.get(mod, ()):
            loaded.setdefault(lib, mod)
        for dst in above + succ.get(mod, []):
            if dst not in loaded:
                loaded[dst] = mod
                todo.append(dst)
    return loaded


def test_no_module_of_toolkit_imports_the_model_packages_when_imported(all_edges):
    """The engine reaches the model packages only through the registry, at run time: importing
    any module of toolkit/ loads none of models/ (``toolkit.models``)."""
    libraries = library_imports(PACKAGES)
    engine = sorted(module_files(ROOT / "toolkit"))
    assert "toolkit.packages" in engine and "toolkit.commands.list" in engine
    strays = []
    for mod in engine:
        loaded = loaded_when_imported(mod, all_edges, libraries)
        reached = sorted((m for m in loaded if _is_model_package(m)), key=len, reverse=True)
        if reached:
            chain = [reached[0]]
            while chain[-1] != mod:
                chain.append(loaded[chain[-1]])
            strays.append(f"{mod} loads models/ when imported: {' -> '.join(reversed(chain))}")
    assert not strays, "\n".join(strays)


def test_what_a_module_loads_follows_module_level_imports_and_the_packages_above():
    edges = [Edge("p.a", "q", "p/a.py:1", False), Edge("q", "r.s", "q.py:1", False),
             Edge("q", "t", "q.py:2", True), Edge("p", "u", "p/__init__.py:1", False)]
    loaded = loaded_when_imported("p.a", edges, {"r.s": {"numpy"}, "t": {"fmpy"}})
    assert loaded == {"p.a": "p.a", "p": "p.a", "u": "p", "q": "p.a", "r": "r.s", "r.s": "q",
                      "numpy": "r.s"}


#: Modules the walk is checked against Python on, in this order, in one fresh interpreter.
AGAINST_PYTHON = ("toolkit.commands.list", "toolkit.packages", "toolkit.simulation",
                  "toolkit.fmi.cosim", "toolkit.viz.plots", "toolkit.models.cart_pole.package")


def test_the_walk_agrees_with_what_python_imports(all_edges, tmp_path):
    """After ``import m`` the interpreter holds at least what the walk says ``m`` loads (each
    import only adds to ``sys.modules``, so one interpreter checks the modules in turn), and
    toolkit/'s modules load none of models/ there either."""
    script = ("import importlib, json, sys\n"
              f"for name in {list(AGAINST_PYTHON)!r}:\n"
              "    importlib.import_module(name)\n"
              "    print(json.dumps(sorted(sys.modules)))")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=tmp_path, env=dict(os.environ, TOOLKIT_BUILD_DIR=str(tmp_path)))
    assert res.returncode == 0, res.stderr
    libraries = library_imports(PACKAGES)
    for mod, line in zip(AGAINST_PYTHON, res.stdout.splitlines()[-len(AGAINST_PYTHON):]):
        held = set(json.loads(line))
        loaded = loaded_when_imported(mod, all_edges, libraries)
        assert len(loaded) > 5, f"the walk sees nearly nothing that {mod} imports"
        missing = sorted(set(loaded) - held)
        assert not missing, f"the walk says {mod} loads {missing}; Python does not"
        if not _is_model_package(mod):
            assert not {m for m in held if _is_model_package(m)}, mod
    assert "matplotlib" in loaded_when_imported("toolkit.viz.plots", all_edges, libraries)
    assert "casadi" in loaded_when_imported("toolkit.simulation", all_edges, libraries)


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
    # import_module: a package attribute may be a re-exported function of the same name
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


#: Test files outside the robot's own (``test_wr_*``) that may use the robot, and why: every
#: other engine test runs on the toolkit's own small models (issue 19: "engine tests on the
#: toolkit's own small models, not the robot").
ROBOT_USERS = {
    "test_plant.py": "the robot's plant tests, named by their path in its report",
    "test_report.py": "the main job: the robot's paper reproduction",
    "test_report_claims.py": "the main job's claims",
    "test_report_fresh.py": "the main job from a fresh build folder",
    "test_benchmarks.py": "runs the benchmark scripts, whose subject is the robot's E4",
    "test_diagram_solvers.py": "rk4 bit for bit on the robot's E1, the issue's check",
    "test_hooks.py": "the robot's hooks are the typed hooks' real users",
    "test_layering.py": "checks the robot's layers",
    "test_registry.py": "lists every shipped package",
    "test_rough_edges.py": "CLI refusals of the robot's own spellings",
    "test_schema.py": "reads every shipped TOML file, the robot's scenarios too",
    "test_startup.py": "checks that a command does not import the robot",
}


def test_engine_tests_do_not_use_the_robot():
    robot = "toolkit.models.wheeled_robot"
    users = sorted(f.name for f in (ROOT / "tests").glob("test_*.py")
                   if not f.name.startswith("test_wr_") and robot in f.read_text())
    assert [u for u in users if u not in ROBOT_USERS] == [], (
        "these engine test files use the robot: run them on a small model of the toolkit's "
        "own (the cart-pole, tests/fmu_cases.py, tests/small_models.py), or move robot "
        "tests to a test_wr_ file")
    assert set(ROBOT_USERS) - set(users) == set(), "stale entries in ROBOT_USERS"
