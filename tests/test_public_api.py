"""The public names of ``toolkit``: everything ``__all__`` promises imports, every lazily
re-exported name is in ``__all__``, and no module of the package is shadowed by a function of
the same name."""

import importlib
import pkgutil
import subprocess
import sys
import types

import toolkit



def test_every_name_in_all_imports_in_a_fresh_interpreter():
    code = ("import toolkit\n"
            "for name in toolkit.__all__:\n"
            "    assert getattr(toolkit, name) is not None, name\n"
            "from toolkit import *\n"
            "print(len(toolkit.__all__))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert int(res.stdout) == len(toolkit.__all__) >= 14


def test_every_lazily_exported_name_is_in_all():
    missing = sorted(set(toolkit._EXPORTS) - set(toolkit.__all__))
    assert not missing, f"re-exported but missing from toolkit.__all__: {missing}"
    assert {"linearize", "trim", "simulate"} <= set(toolkit.__all__)
    assert len(toolkit.__all__) == len(set(toolkit.__all__))


def test_import_toolkit_simulation_gives_the_module_and_toolkit_simulate_the_function():
    import toolkit.simulation as module

    assert isinstance(module, types.ModuleType) and module.__name__ == "toolkit.simulation"
    assert toolkit.simulate is module.simulate and callable(toolkit.simulate)
    assert not isinstance(toolkit.simulate, types.ModuleType)


def test_no_module_of_the_package_is_named_like_a_re_exported_name():
    modules = {m.name for m in pkgutil.iter_modules(toolkit.__path__)}
    shadowed = modules & set(toolkit._EXPORTS)
    assert not shadowed, (
        f"toolkit modules named like a re-exported function: {sorted(shadowed)}; rename the "
        "module (as simulate.py became simulation.py and linearize.py linearization.py)")


def test_import_toolkit_linearization_gives_the_module_and_toolkit_linearize_the_function():
    import toolkit.linearization as module

    assert isinstance(module, types.ModuleType) and module.__name__ == "toolkit.linearization"
    assert toolkit.linearize is module.linearize and toolkit.trim is module.trim
