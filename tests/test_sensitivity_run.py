"""A run is made of objects (toolkit.sensitivity.experiment_run); names are resolved by the
resolver (toolkit.packages.package_run), never by the library."""

import ast
from pathlib import Path
from types import SimpleNamespace

import pytest

import toolkit.sensitivity as sens
from toolkit.packages import package_run
from toolkit.errors import SensitivityError
from toolkit.sensitivity import experiment_run

from test_system import spring_loop

HERE = Path(__file__)


def test_experiment_run_takes_the_diagram_object_and_its_experiment():
    label, run = experiment_run(spring_loop(), SimpleNamespace(name="push", duration=0.05))
    assert (label, run.name, run.n_steps) == ("push", "push", 50)
    label, run = experiment_run(spring_loop().flatten(), None, 0.01)
    assert (label, run.name, run.n_steps) == ("spring_loop", "spring_loop", 10)


def test_experiment_run_without_a_duration_names_the_target_in_one_line():
    with pytest.raises(SensitivityError, match=r"^diagram spring_loop runs without an "
                                               r"experiment: give its duration in seconds$"):
        experiment_run(spring_loop())
    with pytest.raises(SensitivityError, match=r"^model 'spring' runs without an experiment"):
        experiment_run(spring_loop(), owner="model 'spring'")


def test_the_command_resolves_a_file_factory_into_the_same_run():
    label, run, built = package_run(f"{HERE.parent / 'test_system.py'}:spring_loop",
                                    duration=0.01)
    direct = experiment_run(spring_loop(), None, 0.01)[1]
    assert label == "spring_loop" and run.n_steps == direct.n_steps == 10
    assert run.system.parameters.names == direct.system.parameters.names
    assert (run.x0 == direct.x0).all() and (run.p == direct.p).all()


def test_the_sensitivity_library_resolves_no_names():
    for file in sorted(Path(sens.__file__).parent.glob("*.py")):
        tree = ast.parse(file.read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import)
                     for a in n.names}
        assert not {m for m in imported if m and m.startswith(
            ("toolkit.packages", "toolkit.experiment", "toolkit.commands"))}, file.name
    assert not hasattr(sens, "package_run")
