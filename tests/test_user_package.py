"""A user's own model package, pip-installed, gets the toolkit's commands like the shipped ones.

The test writes a throw-away package (a servo plant, a PI loop around it, the PI controller
alone, two experiments) into a temporary folder, builds its wheel and installs it into a folder
of its own (``pip install --target``; the project's venv is not touched), then runs ``toolkit
list``, ``build``, ``export-fmu``, ``cosim`` (the exported plant FMU wired to the controller
diagram by a connection file), ``simulate`` and ``view --screenshot`` (where Vulkan exists) in
a subprocess that sees that folder on PYTHONPATH, from an unrelated working directory.
"""

import json
import textwrap

import pytest
from fmpy.validation import validate_fmu
from user_packages import install, pyproject, run_toolkit

PACKAGE = {
    "pyproject.toml": pyproject("rig-models", "rig_models", "rig"),
    "rig_models/__init__.py": '"""Servo models of the test rig."""\n',
    "rig_models/package.py": """\
        from pathlib import Path

        from toolkit import Diagram, Model
        from toolkit.blocks import Gain, Inport, Integrator, Outport, PlantBlock, Step, Sum
        from toolkit.packages import ModelPackage


        def servo():
            \"\"\"A DC servo: J w' = k i - b w, angle theta.\"\"\"
            m = Model("RigServo")
            j = m.parameter("J", 0.01, unit="kg.m2", min=1e-9, description="rotor inertia")
            b = m.parameter("b", 0.1, unit="N.m.s", min=0.0, description="viscous friction")
            k = m.parameter("k", 0.05, unit="N.m/A", min=0.0, description="torque constant")
            theta = m.state("theta", unit="rad")
            w = m.state("w", unit="rad/s")
            i = m.input("i", unit="A")
            m.der(theta, w)
            m.der(w, (k * i - b * w) / j)
            m.output("speed_rpm", w * 60 / 6.283185307179586, unit="rpm")
            return m.finalize()


        def _pi(d, speed, current):
            d.add(Step("ref", 0.1, 0.0, 10.0), Sum("e", "+-"), Gain("kp", 2.0),
                  Gain("ki", 20.0), Integrator("int"), Sum("i", "++"))
            d.connect("ref.y", "e.u1"); d.connect(speed, "e.u2")
            d.connect("e.y", "kp.u", "ki.u"); d.connect("ki.y", "int.u")
            d.connect("kp.y", "i.u1"); d.connect("int.y", "i.u2"); d.connect("i.y", current)


        def servo_pi(experiment=None):
            \"\"\"The servo's speed under PI control, stepped to 10 rad/s.\"\"\"
            d = Diagram("rig_servo_pi", 1e-3)
            d.add(PlantBlock("plant", servo(), outputs={"w": ["w"]}))
            _pi(d, "plant.w", "plant.u")
            return d


        def speed_pi(experiment=None):
            \"\"\"The PI speed controller alone: Inport speed_rpm [rpm], Outport current [A].\"\"\"
            d = Diagram("rig_speed_pi", 1e-3)
            d.add(Inport("speed_rpm", unit="rpm"), Gain("to_rad_s", 6.283185307179586 / 60),
                  Outport("current", unit="A"))
            d.connect("speed_rpm.y", "to_rad_s.u")
            _pi(d, "to_rad_s.y", "current.u")
            return d


        def package():
            return ModelPackage("rig", "servo models of the test rig",
                                models={"servo": servo},
                                diagrams={"servo_pi": servo_pi, "speed_pi": speed_pi},
                                experiments=Path(__file__).parent / "experiments")
        """,
    "rig_models/experiments/spin_up.toml": """\
        description = "1 A from rest, a lighter rotor"
        model = "servo"
        duration = 0.5
        sample_time = 0.001
        [parameters]
        J = 0.005
        [inputs]
        i = 1.0
        """,
    "rig_models/experiments/typo.toml": """\
        description = "names a parameter the servo does not have"
        model = "servo"
        duration = 0.5

        [parameters]
        inertia = 0.02
        """,
}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site folder holding the installed user package, an unrelated working folder)."""
    tmp = tmp_path_factory.mktemp("user_package")
    src = tmp / "src"
    for name, text in PACKAGE.items():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_text(textwrap.dedent(text))
    site = install(src, tmp)
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return site, elsewhere


def _toolkit(installed, *args):
    return run_toolkit(*installed, *args)


def test_the_installed_package_appears_in_toolkit_list(installed):
    res = _toolkit(installed, "list")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "rig: servo models of the test rig" in out
    assert "  source: entry point rig = rig_models.package:package, distribution rig-models " \
           "0.1.0" in out
    for line in ("    servo  A DC servo: J w' = k i - b w, angle theta.",
                 "    servo_pi  The servo's speed under PI control, stepped to 10 rad/s.",
                 "    spin_up  1 A from rest, a lighter rotor"):
        assert line in out, line
    assert "cart_pole: " in out and "wheeled_robot: " in out   # the shipped ones beside it


def test_toolkit_list_check_names_the_experiment_at_fault(installed):
    res = _toolkit(installed, "list", "--check")
    assert res.returncode == 1
    errors = [line for line in res.stderr.splitlines() if line.startswith("toolkit list: ")]
    assert len(errors) == 1, res.stderr
    site, _ = installed
    typo = site / "rig_models" / "experiments" / "typo.toml"
    assert errors[0] == (
        f"toolkit list: error: {typo}:6: experiment 'typo' of package 'rig': 'inertia' in "
        "[parameters] is not a parameter of model RigServo; its parameters: J, b, k")
    assert "    servo  model RigServo: 2 states, 1 inputs, 1 outputs, 3 parameters" in res.stdout
    assert "    spin_up  1 A from rest, a lighter rotor" in res.stdout
    assert "    typo     FAILED (see the error below)" in res.stdout


def test_toolkit_build_builds_the_users_model(installed):
    _, cwd = installed
    res = _toolkit(installed, "build", "servo", "--experiment", "spin_up")
    assert res.returncode == 0, res.stderr
    out_dir = cwd / "build" / "models" / "rig" / "servo"
    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["model"]["ref"] == "rig:servo"
    assert manifest["parameter_set"]["values"]["J"] == 0.005
    fmus = [out_dir / a["path"] for a in manifest["artefacts"] if a["kind"] == "fmu"]
    assert [f.name for f in fmus] == ["RigServo_fmi2.fmu", "RigServo_fmi3.fmu"]
    for fmu in fmus:
        assert validate_fmu(str(fmu)) == []
    assert (out_dir / "libRigServo.so").is_file()
    assert f"files in {out_dir}" in res.stdout
    assert res.stdout.endswith("fmpy validation of the FMUs: no problems\n")


def test_toolkit_build_names_a_diagram_or_unknown_model(installed):
    res = _toolkit(installed, "build", "rig:servo_pi")
    assert res.returncode == 1
    assert res.stderr.strip().startswith(
        "toolkit build: error: 'rig:servo_pi' is a diagram, not a model: toolkit build generates "
        "and compiles a model (its C, library and FMUs); export a diagram with `toolkit "
        "export-fmu rig:servo_pi`")
    res = _toolkit(installed, "build", "rig:servo_p")
    assert res.stderr.strip() == (
        "toolkit build: error: 'rig:servo_p': model package 'rig' has no model 'servo_p' "
        "(did you mean 'servo'?); it offers: servo")


def _loop_file(cwd, fmu, stop_time):
    """A connection file closing the exported plant FMU around the package's PI diagram."""
    loop = cwd / "servo_loop.toml"
    loop.write_text(textwrap.dedent(f"""\
        description = "the rig's servo FMU under the rig's PI speed controller"
        step_size = 0.001
        stop_time = {stop_time}

        [[participant]]
        name = "plant"
        fmu = "{fmu.relative_to(cwd)}"

        [[participant]]
        name = "ctrl"
        diagram = "rig:speed_pi"

        [[connection]]
        from = "plant:speed_rpm"
        to = "ctrl:speed_rpm"

        [[connection]]
        from = "ctrl:current"
        to = "plant:i"
        """))
    return loop


def test_cosim_closes_the_exported_plant_fmu_around_the_packages_controller(installed):
    from toolkit.result import SimResult

    _, cwd = installed
    res = _toolkit(installed, "export-fmu", "rig:servo", "--fmi", "3", "--out", "fmus")
    assert res.returncode == 0, res.stderr
    loop = _loop_file(cwd, cwd / "fmus" / "RigServo_fmi3.fmu", 0.5)
    res = _toolkit(installed, "cosim", loop.name, "--out", "runs", "--no-progress")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert out.startswith("servo_loop.toml: plant (fmu), ctrl (compiled); 0.5 s in macro steps "
                          "of 1 ms\n")
    rows = {line.split()[0]: float(line.split()[1]) for line in out.splitlines()
            if line.strip().startswith(("plant.", "ctrl."))}
    # The container steps the controller's FMU and the plant's with the values the master hands
    # over: the same arithmetic in the same order, so round-off at most.
    assert set(rows) == {"plant.speed_rpm", "ctrl.current"} and max(rows.values()) <= 1e-12
    master = SimResult.load(cwd / "runs" / "servo_loop_cosim.npz")
    assert len(master) == 500
    # The same loop run monolithically by `toolkit simulate`: the PI settles at 10 rad/s in both.
    res = _toolkit(installed, "simulate", "rig:servo_pi", "--duration", "0.5", "--out", "runs",
                   "--no-progress")
    assert res.returncode == 0, res.stderr
    monolithic = SimResult.load(cwd / "runs" / "servo_pi_default.npz")
    w = master["plant.speed_rpm"] * 6.283185307179586 / 60
    print("rig servo loop, max |cosim - monolithic| of w [rad/s]:",
          abs(w - monolithic["plant.w"]).max())
    # The master's order (the plant's output at the communication point, then the PI, then the
    # plant's step with that current) is the diagram's, and the FMU steps the plant with the
    # simulation's integrator: round-off of the rpm conversion only (measured: 3.6e-15).
    assert abs(w - monolithic["plant.w"]).max() <= 1e-12
    assert w[-1, 0] == pytest.approx(10.0, abs=0.5)
    assert (cwd / "runs" / "servo_loop_cosim.csv").is_file()


@pytest.mark.needs_vulkan
def test_view_screenshots_the_recording_of_the_users_diagram(installed):
    import numpy as np
    from PIL import Image

    _, cwd = installed
    res = _toolkit(installed, "simulate", "rig:servo_pi", "--duration", "0.3", "--out", "shots",
                   "--rerun", "save", "--no-progress")
    assert res.returncode == 0, res.stderr
    rrd = cwd / "shots" / "servo_pi_default.rrd"
    png = cwd / "shots" / "servo_pi.png"
    res = _toolkit(installed, "view", str(rrd), "--screenshot", str(png), "--size", "800x600")
    assert res.returncode == 0, res.stderr
    assert f"{png}: screenshot of {rrd} (800x600 points)" in res.stdout
    image = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert image.shape[1] >= 800 and image.shape[0] >= 600
    # The viewer drew its panels, not an empty or failed frame, and the speed's curve in them:
    # the first series' red across more than a third of the plot (the legend's dot is small).
    assert image.std() > 10 and len(np.unique(image.reshape(-1, 3), axis=0)) > 100
    red = (image[..., 0] > 180) & (image[..., 1] < 80) & (image[..., 2] < 80)
    columns = np.nonzero(red.any(axis=0))[0]
    assert red.sum() > 300 and columns.max() - columns.min() > 100
