"""Model packages: discovery by entry point and by file, what they offer, and bad input."""

import json
import sys
import textwrap
from importlib.metadata import EntryPoint
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from toolkit.cli import main
from toolkit.errors import ExperimentError, PackageError, SimulationError
from toolkit.experiment import InputTable, load_experiment
from toolkit.diagram import Diagram
from toolkit.model import FinalizedModel, Model
from toolkit.open_loop import simulate_model
from toolkit.packages import (ENTRY_POINT_GROUP, ModelPackage, Registry, entry_points,
                              find_model, load_file)
from toolkit.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


# That no module of toolkit/ imports the model packages when imported is
# tests/test_layering.py's (an ast walk, checked against Python there).


def test_toolkit_asks_its_forwarding_modules_for_no_forwarded_name():
    """A command module's ``__getattr__`` forwards names it lacks to the installed packages' hook
    modules (for old imports of a package's helpers): toolkit/ importing one, even inside a
    function, would import a package by the back door."""
    import ast
    import importlib

    checked = 0
    for path in sorted((ROOT / "toolkit").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.ImportFrom) and node.level == 0
                    and (node.module or "").startswith("toolkit.")):
                continue
            module = importlib.import_module(node.module)
            # a name the module declares public but loads on first use (PEP 562, e.g. the
            # Rerun SDK's) is its own, not one forwarded to a package
            defined = {**vars(module), **dict.fromkeys(getattr(module, "__all__", ()))}
            if "__getattr__" in defined:
                checked += 1
                forwarded = [a.name for a in node.names if a.name not in defined]
                assert not forwarded, (f"{path.relative_to(ROOT)}:{node.lineno}: imports "
                                       f"{', '.join(forwarded)} forwarded by {node.module}")
    assert checked > 0   # toolkit/commands/simulate.py forwards and is imported from


# ------------------------------------------------------------------------------- discovery
def test_the_shipped_packages_are_found_by_entry_point():
    eps = {ep.name: ep.value for ep in entry_points()}
    assert eps["wheeled_robot"] == "toolkit.models.wheeled_robot.package:package"
    assert eps["cart_pole"] == "toolkit.models.cart_pole.package:package"
    registry = Registry()
    cart = registry.package("cart_pole")
    assert list(cart.models) == ["cart_pole"] and list(cart.diagrams) == ["balance"]
    assert list(cart.experiment_files()) == ["force_disturbance", "heavy_pole", "initial_tilt"]
    robot = registry.package("wheeled_robot")
    assert {"E1", "E4"} <= set(robot.experiment_files())
    assert robot.experiment("E4").duration > 0   # read by the robot's own scenario reader
    found = registry.find("balance")
    assert (found.package.name, found.kind, found.name) == ("cart_pole", "diagram", "balance")
    assert registry.find("cart_pole:cart_pole").build().name == "CartPole"
    assert registry.find("wheeled_robot", ("model",)).build().name == "WheeledRobot"
    assert find_model("wheeled_robot_paper").name == "WheeledRobotPaper"
    fig1 = robot.diagram("fig1", robot.experiment("E1"))
    assert isinstance(fig1, Diagram) and "plant" in fig1.blocks


def test_unknown_names_get_a_did_you_mean():
    registry = Registry()
    with pytest.raises(PackageError, match=r"no installed package offers a model or diagram "
                       r"'cart_pol' \(did you mean 'cart_pole'\?\)"):
        registry.find("cart_pol")
    with pytest.raises(PackageError, match=r"no model package 'cartpole' is installed "
                       r"\(did you mean 'cart_pole'\?\)"):
        registry.find("cartpole:balance")
    with pytest.raises(PackageError, match=r"'cart_pole:balanse': model package 'cart_pole' has "
                       r"no model or diagram 'balanse' \(did you mean 'balance'\?\)"):
        registry.find("cart_pole:balanse")


def _fake_package(tmp_path, monkeypatch, name: str, source: str,
                  value: str | None = None) -> EntryPoint:
    """An entry point ``name`` to a module ``name``_pkg written into tmp_path."""
    module = f"{name}_pkg"
    (tmp_path / f"{module}.py").write_text(textwrap.dedent(source))
    monkeypatch.syspath_prepend(str(tmp_path))
    return EntryPoint(name, value or f"{module}:package", ENTRY_POINT_GROUP)


def test_an_entry_point_that_fails_to_import_names_package_file_line_and_name(tmp_path,
                                                                            monkeypatch, capsys):
    ep = _fake_package(tmp_path, monkeypatch, "broken", """\
        from toolkit.packages import ModelPackage

        import no_such_dependency_xyz

        package = ModelPackage("broken")
        """)
    with pytest.raises(PackageError) as info:
        Registry([ep]).package("broken")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("model package 'broken' (entry point broken = broken_pkg:package)"
                              ": importing broken_pkg:package failed at "
                              f"{tmp_path / 'broken_pkg.py'}:3: ModuleNotFoundError: No module "
                              "named 'no_such_dependency_xyz'")
    # The CLI lists what loads and names what does not, exiting 1.
    good = EntryPoint("cart_pole", "toolkit.models.cart_pole.package:package", ENTRY_POINT_GROUP)
    monkeypatch.setattr("toolkit.packages.entry_points", lambda: [ep, good])
    capsys.readouterr()
    assert main(["list"]) == 1
    out, err = capsys.readouterr()
    assert "cart_pole: inverted pendulum" in out and "broken" not in out
    assert err.startswith("toolkit list: error: model package 'broken' (entry point broken")
    assert err.count("\n") == 1
    # A name another package offers is still found, with a warning about the broken one.
    with pytest.warns(UserWarning, match="skipped model package 'broken'"):
        assert Registry().find("balance").package.name == "cart_pole"
    with pytest.raises(PackageError, match="importing broken_pkg:package failed"):
        Registry().find("nothing_offers_this")


def test_a_syntax_error_in_a_package_names_its_line(tmp_path, monkeypatch):
    ep = _fake_package(tmp_path, monkeypatch, "typo", "x = 1\ndef package(:\n    pass\n")
    with pytest.raises(PackageError, match=rf"typo_pkg.py:2: SyntaxError"):
        Registry([ep]).package("typo")


def test_an_entry_point_of_the_wrong_type_is_named(tmp_path, monkeypatch):
    ep = _fake_package(tmp_path, monkeypatch, "wrong", """\
        def package():
            return 42
        """)
    with pytest.raises(PackageError, match=r"^model package 'wrong' \(entry point wrong = "
                       r"wrong_pkg:package\): wrong_pkg:package gave a int, expected a "
                       r"toolkit.packages.ModelPackage"):
        Registry([ep]).package("wrong")


def test_a_model_factory_of_the_wrong_type_names_its_file_and_line(tmp_path, monkeypatch):
    ep = _fake_package(tmp_path, monkeypatch, "odd", """\
        from toolkit.packages import ModelPackage


        def not_a_model():
            return "a string"


        def not_a_diagram(experiment):
            return 3.0


        def package():
            return ModelPackage("odd", models={"plant": not_a_model},
                                diagrams={"loop": not_a_diagram, "bad_signature": not_a_model})
        """)
    pkg = Registry([ep]).package("odd")
    file = tmp_path / "odd_pkg.py"
    with pytest.raises(PackageError, match=rf"^model package 'odd': model 'plant' factory "
                       rf"not_a_model \({file}:4\) returned a str, expected a FinalizedModel"):
        pkg.model("plant")
    with pytest.raises(PackageError, match=rf"diagram 'loop' factory not_a_diagram \({file}:8\) "
                       r"returned a float, expected a Diagram or FlatDiagram"):
        pkg.diagram("loop")
    with pytest.raises(PackageError, match=rf"calling diagram 'bad_signature' factory not_a_model "
                       rf"\({file}:4\) failed: TypeError: .*; a diagram factory takes one "
                       r"argument, the experiment"):
        pkg.diagram("bad_signature")


def test_a_failing_factory_names_where_it_failed(tmp_path, monkeypatch):
    ep = _fake_package(tmp_path, monkeypatch, "fails", """\
        from toolkit.packages import ModelPackage


        def plant():
            return 1 / 0


        package = ModelPackage("fails", models={"plant": plant})
        """)
    with pytest.raises(PackageError, match=rf"model 'plant' factory plant failed at "
                       rf"{tmp_path / 'fails_pkg.py'}:5: ZeroDivisionError"):
        Registry([ep]).package("fails").model("plant")


def test_an_entry_point_must_be_named_after_its_package(tmp_path, monkeypatch):
    ep = _fake_package(tmp_path, monkeypatch, "alias", """\
        from toolkit.packages import ModelPackage
        package = ModelPackage("real_name")
        """)
    with pytest.raises(PackageError, match="calls itself 'real_name'"):
        Registry([ep]).package("alias")


def test_a_name_offered_twice_must_be_qualified(tmp_path, monkeypatch):
    ep = _fake_package(tmp_path, monkeypatch, "twin", """\
        from toolkit.models.cart_pole.plant import cart_pole_plant
        from toolkit.packages import ModelPackage
        package = ModelPackage("twin", models={"cart_pole": cart_pole_plant})
        """)
    good = EntryPoint("cart_pole", "toolkit.models.cart_pole.package:package", ENTRY_POINT_GROUP)
    with pytest.raises(PackageError, match=r"'cart_pole' is offered by several packages "
                       r"\(cart_pole:cart_pole \(model\), twin:cart_pole \(model\)\)"):
        Registry([good, ep]).find("cart_pole")
    assert Registry([good, ep]).find("twin:cart_pole").package.name == "twin"


# ------------------------------------------------------------------------------ one file
def _user_file(tmp_path) -> Path:
    path = tmp_path / "msd.py"
    path.write_text(textwrap.dedent("""\
        from toolkit import Diagram, Model
        from toolkit.blocks import Constant, PlantBlock


        def msd():
            m = Model("MassSpringDamper")
            k = m.parameter("k", 4.0, unit="N/m", min=0.0)
            c = m.parameter("c", 0.5, unit="N.s/m", min=0.0)
            x, v = m.state("x", start=1.0, unit="m"), m.state("v", unit="m/s")
            f = m.input("f", unit="N")
            m.der(x, v)
            m.der(v, f - k * x - c * v)
            return m.finalize()


        def loop():
            d = Diagram("msd_loop", 1e-3)
            d.add(PlantBlock("plant", msd()), Constant("force", 1.0))
            d.connect("force.y", "plant.u")
            return d


        def nothing():
            return None
        """))
    return path


def test_a_file_factory_becomes_a_package(tmp_path):
    path = _user_file(tmp_path)
    pkg = load_file(f"{path}:msd")
    assert pkg.name == "msd" and list(pkg.models) == ["msd"]
    assert pkg.model("msd").name == "MassSpringDamper"
    assert Registry([]).find(f"{path}:loop").build().name == "msd_loop"
    with pytest.raises(PackageError, match=rf"^file {path}: nothing\(\) \({path}:23\) returned "
                       "a NoneType, expected a FinalizedModel, a Diagram or a ModelPackage"):
        load_file(f"{path}:nothing")
    with pytest.raises(PackageError, match=r"has no function 'msdd' \(did you mean 'msd'\?\)"):
        load_file(f"{path}:msdd")


# ---------------------------------------------------------------------------- experiments
def _plant() -> FinalizedModel:
    m = Model("FirstOrder")
    a = m.parameter("a", 2.0, unit="1/s", min=0.0, description="decay rate")
    x = m.state("x", start=1.0, unit="m", min=-5.0, max=5.0)
    u = m.input("u", unit="m/s", min=-2.0, max=2.0)
    m.der(x, -a * x + u)
    m.output("double_x", 2 * x, unit="m")
    return m.finalize()


def _experiment(tmp_path, text: str):
    path = tmp_path / "run.toml"
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("table, line, message", [
    ("[parameters]\nb = 1.0\n", 5, r"'b' in \[parameters\] is not a parameter of model "
     r"FirstOrder; its parameters: a"),
    ("[parameters]\naa = 1.0\n", 5, r"'aa' in \[parameters\] is not a parameter of model "
     r"FirstOrder \(did you mean 'a'\?\)"),
    ("[start]\nxx = 1.0\n", 5, r"'xx' in \[start\] is not a state of model FirstOrder "
     r"\(did you mean 'x'\?\)"),
    ("[inputs]\nuu = 1.0\n", 5, r"'uu' in \[inputs\] is not an input of model FirstOrder "
     r"\(did you mean 'u'\?\)"),
    ("[parameters]\na = -1.0\n", 5, r"parameter 'a' = -1 is outside its bounds \[0, inf\]"),
    ("[start]\nx = 7.0\n", 5, r"state 'x' = 7 is outside its bounds \[-5, 5\]"),
    ("[inputs.u]\ntime = [0.0, 1.0]\nvalue = [0.0, -3.0]\n", 4,
     r"input 'u' = -3 is outside its bounds \[-2, 2\]"),
])
def test_an_experiment_naming_an_unknown_name_gives_file_line_and_name(tmp_path, table, line,
                                                                       message):
    path = _experiment(tmp_path, "duration = 1.0\nsample_time = 0.01\n\n" + table)
    exp = load_experiment(path, package="mine")
    with pytest.raises(ExperimentError, match=rf"^{path}:{line}: experiment 'run' of package "
                       rf"'mine': {message}"):
        exp.check(_plant())


@pytest.mark.parametrize("text, message", [
    ("durration = 1.0\n", r":1: field 'durration': unknown key in an experiment \(did you "
     r"mean 'duration'\?\)"),
    ("duration = 1.0005\nsample_time = 0.001\n", r":1: duration 1.0005 s is not a whole "
     r"number of samples of 0.001 s"),
    ("duration = -1.0\n", r":1: field 'duration' must be > 0 \[s\], got -1.0"),
    ("[inputs.u]\ntime = [0.0, 0.0]\nvalue = [1.0, 2.0]\n", r":2: field 'inputs.u.time' "
     r"must increase strictly"),
    ("[inputs.u]\ntime = [0.0]\nvalue = [1.0]\ninterpolation = 'lin'\n",
     r":4: field 'inputs.u.interpolation' = 'lin' is not one of hold, linear"),
    ("[inputs.u]\ntime = [0.0, 1.0]\nvalue = [1.0]\n", r":1: input table 'u' needs lists "
     r"time = \[...\] and value = \[...\] of equal, non-zero length"),
    ("[start]\nx = 'one'\n", r":2: field 'start.x' must be a number, got 'one'"),
])
def test_a_malformed_experiment_is_refused_with_file_and_line(tmp_path, text, message):
    path = _experiment(tmp_path, text)
    with pytest.raises(ExperimentError, match=rf"^{path}{message}"):
        load_experiment(path)


def test_an_experiment_naming_an_unknown_model_is_refused(tmp_path):
    folder = tmp_path / "experiments"
    folder.mkdir()
    (folder / "run.toml").write_text('model = "firstorder"\nduration = 1.0\n')
    pkg = ModelPackage("mine", models={"first_order": _plant}, experiments=folder)
    with pytest.raises(PackageError, match=rf"{folder / 'run.toml'}:1: experiment 'run' of "
                       r"package 'mine' names the model 'firstorder', which the package does "
                       r"not offer"):
        pkg.check_experiment("run")


# ---------------------------------------------------------------------- a model, simulated
@pytest.mark.parametrize("interpolation", ["hold", "linear"])
def test_an_input_table_as_expression_equals_its_numpy_values(interpolation):
    table = InputTable((0.5, 1.0, 2.0), (1.0, 3.0, -1.0), interpolation)
    t = ca.SX.sym("t")
    f = ca.Function("f", [t], [table.expression(t)])
    times = np.array([-1.0, 0.0, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0])
    got = np.array([float(f(ti)) for ti in times])
    assert np.array_equal(got, table.at(times))
    assert got[0] == 1.0 and got[-1] == -1.0     # held, not extrapolated, beyond the ends


def test_simulate_refuses_a_model_and_points_at_simulate_model():
    with pytest.raises(SimulationError, match=r"got a FinalizedModel; run a model alone with "
                       r"toolkit.open_loop.simulate_model"):
        simulate(_plant(), duration=1.0)


def test_a_model_alone_is_simulated_with_constant_and_table_inputs(tmp_path):
    plant = _plant()
    res = simulate_model(plant, duration=2.0, sample_time=1e-3, inputs={"u": 1.0})
    t = res.time
    # x' = -2x + 1 from 1: x = 1/2 + exp(-2t)/2; RK4 at 1 ms is exact to ~1e-13 here.
    assert np.max(np.abs(res["x"][:, 0] - (0.5 + 0.5 * np.exp(-2 * t)))) < 1e-12
    assert np.array_equal(res["double_x"], 2 * res["x"]) and np.all(res["u"] == 1.0)
    table = InputTable((0.0, 0.5, 1.0), (0.0, 3.0, -1.0), "hold")
    res = simulate_model(plant, duration=1.5, sample_time=1e-3, inputs={"u": table},
                         start={"x": 0.0}, parameters={"a": 0.0})
    assert np.array_equal(res["u"][:, 0], table.at(res.time))
    # With a = 0, x integrates the held input exactly: 3 * 0.5 - 1 * 0.5 at t = 1.5.
    assert abs(res.metadata["x_final"][0] - 1.0) < 1e-12
    with pytest.raises(SimulationError, match=r"model FirstOrder has no input 'v'; its inputs: u"):
        simulate_model(plant, duration=1.0, sample_time=1e-3, inputs={"v": 1.0})


def test_a_model_alone_is_simulated_from_an_experiment(tmp_path):
    path = _experiment(tmp_path, """\
        duration = 0.5
        sample_time = 0.01
        [parameters]
        a = 0.0
        [start]
        x = 2.0
        [inputs.u]
        time = [0.0, 0.5]
        value = [0.0, 1.0]
        interpolation = "linear"
        """)
    exp = load_experiment(path)
    res = simulate_model(_plant(), exp)
    assert len(res) == 50 and res.metadata["experiment"] == "run"
    assert np.allclose(res["u"][:, 0], 2 * res.time, rtol=0, atol=1e-15)
    # x = 2 + ∫ u dt with u held per sample: 2 + Σ_k 0.01 · 2 t_k.
    assert abs(res.metadata["x_final"][0] - (2 + 0.01 * np.sum(2 * res.time))) < 1e-12


# ------------------------------------------------------------------------------- commands
def test_toolkit_list_shows_the_shipped_packages(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "cart_pole: inverted pendulum on a cart" in out
    assert "wheeled_robot: differential-drive robot" in out
    for line in ("    cart_pole  The cart–pole plant", "    balance  The cart–pole balanced",
                 "    heavy_pole         a pole five times heavier", "    fig1  ", "    E4  "):
        assert line in out, line


def test_toolkit_list_check_builds_models_and_checks_experiments(tmp_path, capsys):
    path = _user_file(tmp_path)
    assert main(["list", "--check", "--file", f"{path}:msd"]) == 0
    out = capsys.readouterr().out
    assert "    msd  model MassSpringDamper: 2 states, 1 inputs, 0 outputs, 2 parameters" in out
    assert main(["list", "--file", f"{path}:nothing"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("toolkit list: error: file ") and err.count("\n") == 1


def test_toolkit_build_takes_a_file_factory(tmp_path, capsys):
    path = _user_file(tmp_path)
    out = tmp_path / "out"
    assert main(["build", f"{path}:msd", "--out", str(out), "--params",
                 str(_params(tmp_path))]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["model"]["ref"] == "msd:msd" and manifest["model"]["name"] == "MassSpringDamper"
    assert manifest["parameter_set"]["values"] == {"k": 9.0, "c": 0.5}
    assert "model MassSpringDamper: 2 states, 1 inputs, 0 outputs, 2 parameters" in \
        capsys.readouterr().out
    assert main(["build", f"{path}:loop"]) == 1
    assert f"'{path}:loop' is a diagram, not a model" in capsys.readouterr().err


def _params(tmp_path) -> Path:
    path = tmp_path / "stiff.toml"
    path.write_text("[parameters]\nk = 9.0\n")
    return path


def test_the_robot_builds_through_its_package_like_build_plant(tmp_path, capsys):
    assert main(["build", "wheeled_robot", "--params", "paper_tableI", "--out",
                 str(tmp_path / "generic")]) == 0
    captured = capsys.readouterr()
    assert "toolkit build: warning: WheeledRobot parameters (paper_tableI): unphysical" in \
        captured.err
    assert main(["build-plant", "--params", "paper_tableI", "--out",
                 str(tmp_path / "robot")]) == 0
    capsys.readouterr()
    generic = json.loads((tmp_path / "generic" / "manifest.json").read_text())
    robot = json.loads((tmp_path / "robot" / "manifest.json").read_text())
    assert generic["model"]["ref"] == "wheeled_robot:wheeled_robot"
    assert generic["parameter_set"]["values"] == robot["parameter_set"]["values"]
    assert generic["warnings"] == robot["warnings"] != []
    # The same model, the same generated code and library.
    assert [(a["kind"], a["sha256"]) for a in generic["artefacts"][:3]] == \
        [(a["kind"], a["sha256"]) for a in robot["artefacts"][:3]]
    assert main(["build", "wheeled_robot", "--params", "x.toml", "--experiment", "E4"]) == 1
    assert "give --params or --experiment, not both" in capsys.readouterr().err
