"""FMU packaging: archive layout, exported symbols, warning-free runtime, determinism, rebuild
from sources/ by fmpy, errors, and the ``toolkit export-fmu`` command."""

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import simulate_fmu

from fmu_cases import built, source
from toolkit import ToolkitWarning
from toolkit.cli import main
from toolkit.errors import CodegenError, FmiError
from toolkit.fmi.export import build_fmu, export_fmu, fmi_headers_dir, unpack_fmu, validate_fmu
from toolkit.fmi.glassbox import FOLDER

PLATFORM = {2: fmpy.platform, 3: fmpy.platform_tuple}


def _header_functions(version: int) -> set[str]:
    text = (fmi_headers_dir() / f"fmi{version}Functions.h").read_text()
    return set(re.findall(rf"FMI{version}_Export\s+fmi{version}\w+TYPE\s+(fmi{version}\w+);",
                          text))


@pytest.mark.parametrize("case", ["pendulum", "servo", "cart_pole"])
@pytest.mark.parametrize("version", [2, 3])
def test_archive_layout(case, version):
    b = built(case, version)
    ident = b.description.model_identifier
    with zipfile.ZipFile(b.path) as zf:
        names = set(zf.namelist())
        assert zf.read("modelDescription.xml").decode() == b.xml
        binary = zf.read(f"binaries/{PLATFORM[version]}/{ident}.so")
        assert binary == b.library.read_bytes()
        assert all(info.date_time == (1980, 1, 1, 0, 0, 0) for info in zf.infolist())
    sources = {n.split("/", 1)[1] for n in names if n.startswith("sources/")}
    expected = {"fmu_core.c", "fmu_core.h", "fmu_prefix.h", f"fmi{version}_functions.c",
                "fmu_model.h",
                f"{ident}_functions.c", f"{ident}_functions.h",
                f"{ident}_derivatives.c", f"{ident}_derivatives.h",
                f"fmi{version}Functions.h", f"fmi{version}FunctionTypes.h",
                "fmi2TypesPlatform.h" if version == 2 else "fmi3PlatformTypes.h"}
    if version == 3:
        expected.add("buildDescription.xml")
    assert sources == expected
    functions = ("dynamics", "diagram_step") if b.description.sampled else (
        "dynamics", "output")
    glassbox = {f"{FOLDER[version]}/{name}"
                for name in ("manifest.json", *(f"{f}.casadi" for f in functions))}
    assert names == {"modelDescription.xml", f"binaries/{PLATFORM[version]}/{ident}.so"} | {
        f"sources/{s}" for s in expected} | glassbox


@pytest.mark.parametrize("version", [2, 3])
def test_binary_exports_exactly_the_fmi_api(version):
    b = built("cart_pole", version)
    res = subprocess.run(["nm", "-D", "--defined-only", str(b.library)], capture_output=True,
                         text=True, check=True)
    exported = {line.split()[-1] for line in res.stdout.splitlines() if line.strip()}
    assert exported == _header_functions(version)
    assert len(exported) == (44 if version == 2 else 75)


@pytest.mark.parametrize("case", ["pendulum", "servo"])
@pytest.mark.parametrize("version", [2, 3])
def test_runtime_compiles_without_warnings(case, version, tmp_path):
    sources = built(case, version).sources
    for name in ("fmu_core.c", f"fmi{version}_functions.c"):
        res = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow",
                              "-Wconversion", "-Werror", "-fPIC", "-c", str(sources / name),
                              f"-I{sources}", "-o", str(tmp_path / "x.o")],
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr


def test_archive_is_deterministic(tmp_path):
    first = built("pendulum", 3).path.read_bytes()
    again = export_fmu(source("pendulum"), 3, tmp_path)
    assert again.read_bytes() == first
    umask = os.umask(0)
    os.umask(umask)
    # readable like any file the user writes, not private to its owner (mkstemp's 0600)
    assert again.stat().st_mode & 0o777 == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == [again.name]   # no temporary file left


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_rebuilds_the_binary_from_sources(version, tmp_path, monkeypatch):
    """Another tool (fmpy's CMake build) rebuilds the binary from sources/ alone."""
    from fmpy.build import build_platform_binary

    b = built("pendulum", version)
    unzipped = unpack_fmu(b.path, tmp_path / "fmu")
    binary = unzipped / "binaries" / PLATFORM[version] / f"{b.description.model_identifier}.so"
    binary.unlink()
    # fmpy runs "cmake"; it is installed with fmpy into the interpreter's bin folder.
    monkeypatch.setenv("PATH", str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"])
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzipped, tmp_path / "cmake")
    assert binary.is_file()
    kwargs = dict(stop_time=0.5, output_interval=1e-3, output=["theta", "omega", "energy"])
    rebuilt = simulate_fmu(str(unzipped), **kwargs)
    original = simulate_fmu(str(b.path), **kwargs)
    for name in ("theta", "omega", "energy"):
        assert np.max(np.abs(rebuilt[name] - original[name])) <= 1e-14


@pytest.mark.parametrize("version, message", [(4, "FMI version must be 2 or 3, got 4"),
                                              ("1", "FMI version must be 2 or 3, got '1'")])
def test_bad_fmi_version(version, message, tmp_path):
    with pytest.raises(FmiError, match=re.escape(message)):
        export_fmu(source("pendulum"), version, tmp_path)


@pytest.mark.parametrize("version", [2, 3])
def test_identifier_that_would_overwrite_a_runtime_file(version, tmp_path):
    with pytest.raises(FmiError, match=rf"model identifier 'fmi{version}' would name the "
                                       rf"generated code fmi{version}_functions.c, a file of "
                                       "the FMU runtime; choose another identifier"):
        export_fmu(source("pendulum"), version, tmp_path, model_identifier=f"fmi{version}")
    assert not any(tmp_path.iterdir())


def test_output_folder_that_cannot_be_created(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(FmiError, match=r"cannot create the output folder .*file/out: "):
        export_fmu(source("pendulum"), 3, blocker / "out")


def test_failed_build_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(CodegenError, match="failed"):
        build_fmu(source("pendulum"), 2, out, cc="false", model_identifier="Broken")
    assert list(out.iterdir()) == []


def test_model_identifier_names_binary_and_archive(tmp_path):
    b = build_fmu(source("pendulum"), 2, tmp_path, model_identifier="Swing")
    assert b.path.name == "Swing_fmi2.fmu"
    with zipfile.ZipFile(b.path) as zf:
        assert f"binaries/{PLATFORM[2]}/Swing.so" in zf.namelist()
    assert 'modelIdentifier="Swing"' in b.xml and 'modelName="ForcedPendulum"' in b.xml


def test_unpack_refuses_non_archives(tmp_path):
    fake = tmp_path / "fake.fmu"
    fake.write_text("no zip")
    with pytest.raises(FmiError, match="is not an FMU"):
        unpack_fmu(fake, tmp_path / "x")


# ------------------------------------------------------------------------------ the command
def test_cli_exports_the_plant(tmp_path, capsys):
    assert main(["export-fmu", "wheeled_robot", "--fmi", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "WheeledRobot_fmi2.fmu").is_file()
    assert not (tmp_path / "WheeledRobot_fmi3.fmu").exists()
    assert "FMI 2.0, ModelExchange + CoSimulation, 7 states, 2 inputs, 13 outputs, " \
           "11 parameters" in out and "fmpy validation: no problems" in out


def test_cli_exports_the_fig1_controller(tmp_path, capsys):
    """The Fig. 1 controller alone: plant measurements in, wheel torques out."""
    assert main(["export-fmu", "fig1_controller", "--experiment", "E4", "--controller", "enn_fpd",
                 "--fmi", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    fmu = tmp_path / "fig1_E4_controller_fmi2.fmu"
    assert fmu.is_file() and validate_fmu(fmu) == []
    assert "FMI 2.0, CoSimulation, " in out and "fmpy validation: no problems" in out
    md = fmpy.read_model_description(str(fmu))
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert inputs == ["Z.x", "Z.y", "Z.phi", "wheel_rates.R", "wheel_rates.L"]
    assert outputs[:2] == ["tau.R", "tau.L"]


def test_cli_exports_a_diagram_from_a_file(tmp_path, capsys):
    models = tmp_path / "my_models.py"
    models.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from fmu_cases import servo_diagram\n"
        "def servo():\n"
        "    return servo_diagram()\n")
    assert main(["export-fmu", f"{models}:servo", "--out", str(tmp_path / "fmu")]) == 0
    out = capsys.readouterr().out
    assert out.count("CoSimulation, 3 states, 1 inputs, 1 outputs, 3 parameters") == 2
    assert "ModelExchange" not in out
    assert {p.name for p in (tmp_path / "fmu").iterdir()} == {"servo_fmi2.fmu", "servo_fmi3.fmu"}


@pytest.mark.parametrize("model, message", [
    ("wheeled_robo", r"MODEL 'wheeled_robo' is neither a known model \(wheeled_robot, fig1, "
                     r"fig1_controller\) nor "
                     r"FILE.py:FACTORY \(did you mean 'wheeled_robot'\?\)"),
    ("missing.py:make", r"MODEL 'missing.py:make': file missing.py does not exist"),
])
def test_cli_model_errors(model, message, capsys):
    assert main(["export-fmu", model]) == 1
    assert re.search(message, capsys.readouterr().err)


def test_cli_factory_errors(tmp_path, capsys):
    models = tmp_path / "bad_models.py"
    models.write_text("def pendulum():\n    raise ValueError('no pendulum today')\n"
                      "def not_a_model():\n    return 42\n")
    assert main(["export-fmu", f"{models}:pendulm"]) == 1
    assert "has no function 'pendulm' (did you mean 'pendulum'?)" in capsys.readouterr().err
    assert main(["export-fmu", f"{models}:pendulum"]) == 1
    assert re.search(r"pendulum\(\) failed at .*bad_models.py:2: ValueError: no pendulum today",
                     capsys.readouterr().err)
    assert main(["export-fmu", f"{models}:not_a_model"]) == 1
    assert "cannot build an FMU from a int" in capsys.readouterr().err
    broken = tmp_path / "broken.py"
    broken.write_text("def (:\n")
    assert main(["export-fmu", f"{broken}:anything"]) == 1
    err = capsys.readouterr().err
    assert f"importing {broken} failed at {broken}:1: SyntaxError" in err


def test_cli_plant_variant_and_parameters(tmp_path, capsys):
    with pytest.warns(ToolkitWarning, match="unphysical"):
        assert main(["export-fmu", "wheeled_robot", "--variant", "paper", "--params",
                     "paper_tableI", "--fmi", "3", "--out", str(tmp_path)]) == 0
    b = tmp_path / "WheeledRobotPaper_fmi3.fmu"
    with zipfile.ZipFile(b) as zf:
        xml = zf.read("modelDescription.xml").decode()
    assert 'name="m" valueReference' in xml and 'start="0.13"' in xml
