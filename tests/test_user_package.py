"""A user's own model package, pip-installed, gets the toolkit's commands like the shipped ones.

The test writes a throw-away package (a servo plant, a PI loop around it, two experiments) into
a temporary folder, builds its wheel and installs it into a folder of its own (``pip install
--target``; the project's venv is not touched), then runs ``toolkit list`` and ``toolkit build``
in a subprocess that sees that folder on PYTHONPATH, from an unrelated working directory.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest
from fmpy.validation import validate_fmu

PACKAGE = {
    "pyproject.toml": """\
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "rig-models"
        version = "0.1.0"

        [project.entry-points."toolkit.model_packages"]
        rig = "rig_models.package:package"

        [tool.setuptools]
        packages = ["rig_models"]

        [tool.setuptools.package-data]
        rig_models = ["experiments/*.toml"]
        """,
    "rig_models/__init__.py": '"""Servo models of the test rig."""\n',
    "rig_models/package.py": """\
        from pathlib import Path

        from toolkit import Diagram, Model
        from toolkit.blocks import Gain, Integrator, PlantBlock, Step, Sum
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


        def servo_pi(experiment=None):
            \"\"\"The servo's speed under PI control, stepped to 10 rad/s.\"\"\"
            d = Diagram("rig_servo_pi", 1e-3)
            d.add(PlantBlock("plant", servo(), outputs={"w": ["w"]}),
                  Step("ref", 0.1, 0.0, 10.0), Sum("e", "+-"), Gain("kp", 2.0),
                  Gain("ki", 20.0), Integrator("int"), Sum("i", "++"))
            d.connect("ref.y", "e.u1"); d.connect("plant.w", "e.u2")
            d.connect("e.y", "kp.u", "ki.u"); d.connect("ki.y", "int.u")
            d.connect("kp.y", "i.u1"); d.connect("int.y", "i.u2"); d.connect("i.y", "plant.u")
            return d


        def package():
            return ModelPackage("rig", "servo models of the test rig",
                                models={"servo": servo}, diagrams={"servo_pi": servo_pi},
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
    # Built in pip's usual isolated environment (the venv's old setuptools cannot make wheels).
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w",
                    str(tmp / "dist"), str(src)], check=True, capture_output=True, text=True)
    wheel = next((tmp / "dist").glob("rig_models-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target",
                    str(tmp / "site"), str(wheel)], check=True, capture_output=True, text=True)
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return tmp / "site", elsewhere


def _toolkit(installed, *args):
    site, cwd = installed
    env = dict(os.environ, PYTHONPATH=str(site), TOOLKIT_BUILD_DIR=str(cwd / "build"))
    return subprocess.run(
        [sys.executable, "-c", "import sys; from toolkit.cli import main; sys.exit(main())",
         *args], cwd=cwd, env=env, capture_output=True, text=True)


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
    assert res.stderr.strip() == (
        "toolkit build: error: 'rig:servo_pi': model package 'rig' has no model 'servo_pi' "
        "(did you mean 'servo'?); it offers: servo")
