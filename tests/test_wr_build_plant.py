"""``toolkit build-plant`` and the CLI frame."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from toolkit import __version__
from toolkit.cli import main
from toolkit.codegen import load_functions
from toolkit.commands.build_plant import build_plant, sha256_of
from toolkit.fmi.export import validate_fmu
from toolkit.models.wheeled_robot.model.plant import wheeled_robot_plant


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_build_plant_writes_sources_library_and_manifest(tmp_path, capsys):
    out_dir = tmp_path / "plant"
    rc, out, err = run_cli(capsys, "build-plant", "--out", str(out_dir))
    assert rc == 0, err
    assert out.startswith("model WheeledRobot: 7 states, 2 inputs, 13 outputs, 11 parameters "
                          "(set: consistent)")
    assert re.search(r"compile cache: (hit|miss \(compiled\)) +\[cc -O1 -fPIC -shared -std=c99\]",
                     out)
    assert re.search(r"timings: model \d+ ms, codegen \d+ ms, compile \d+ ms, fmu \d+ ms, "
                     r"total \d+ ms", out)
    assert sorted(p.name for p in out_dir.iterdir()) == [
        "WheeledRobot.c", "WheeledRobot.h", "WheeledRobot_fmi2.fmu", "WheeledRobot_fmi3.fmu",
        "libWheeledRobot.so", "manifest.json"]
    fmus = [a for a in json.loads((out_dir / "manifest.json").read_text())["artefacts"]
            if a["kind"] == "fmu"]
    assert [(a["path"], a["fmi_version"]) for a in fmus] == [
        ("WheeledRobot_fmi2.fmu", 2), ("WheeledRobot_fmi3.fmu", 3)]
    for a in fmus:
        assert validate_fmu(out_dir / a["path"]) == []

    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["model"]["name"] == "WheeledRobot"
    assert manifest["model"]["variant"] == "derived"
    assert manifest["parameter_set"]["name"] == "consistent"
    assert manifest["parameter_set"]["values"] == wheeled_robot_plant().parameter_values()
    assert manifest["warnings"] == []
    states = manifest["variables"]["states"]
    assert [(s["name"], s["unit"], s["start"]) for s in states][:3] == [
        ("x", "m", 0.0), ("y", "m", 0.0), ("phi", "rad", 0.0)]
    params = {p["name"]: p for p in manifest["variables"]["parameters"]}
    assert params["r"]["unit"] == "m" and params["r"]["min"] == 1e-6 and params["r"]["max"] is None
    ode = next(f for f in manifest["functions"] if f["kind"] == "ode")
    assert ode["name"] == "WheeledRobot_ode"
    assert ode["inputs"] == [{"name": "t", "size": [1, 1]}, {"name": "x", "size": [7, 1]},
                             {"name": "u", "size": [2, 1]}, {"name": "p", "size": [11, 1]}]
    assert ode["outputs"] == [{"name": "xdot", "size": [7, 1]}]
    assert len(manifest["functions"]) == 8
    assert manifest["compiler"]["flags"] == ["-O1", "-fPIC", "-shared", "-std=c99"]
    for entry in manifest["artefacts"]:
        assert entry["sha256"] == sha256_of(out_dir / entry["path"])
    # The written library is the plant: it evaluates like the symbolic model.
    plant = wheeled_robot_plant()
    ode_c = load_functions(out_dir / "libWheeledRobot.so", ["WheeledRobot_ode"])["WheeledRobot_ode"]
    x = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, -0.7])
    np.testing.assert_allclose(np.array(ode_c(0, x, [0.5, 0.2], plant.p)).ravel(),
                               plant.evaluate_ode(x, [0.5, 0.2]), rtol=0, atol=1e-12)

    rc, out, err = run_cli(capsys, "build-plant", "--out", str(out_dir))
    assert rc == 0 and "compile cache: hit" in out
    again = json.loads((out_dir / "manifest.json").read_text())
    lib = [a for a in again["artefacts"] if a["kind"] == "shared_library"][0]
    assert lib["cache_hit"] is True
    assert [a["sha256"] for a in again["artefacts"]] == [a["sha256"] for a in
                                                         manifest["artefacts"]]


def test_default_output_folder_is_build_plant_variant(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("TOOLKIT_BUILD_DIR", str(tmp_path))
    rc, out, err = run_cli(capsys, "build-plant", "--variant", "paper", "--params",
                           "paper_tableI")
    assert rc == 0
    folder = tmp_path / "plant" / "paper"
    assert (folder / "WheeledRobotPaper.c").is_file() and (folder / "manifest.json").is_file()
    assert "WheeledRobotPaper" in out
    # The unphysical set is loaded, with the warning shown once and kept in the manifest.
    assert err.count("unphysical: total mass below platform mass") == 1
    # (build status lines may come first on a slow machine)
    assert re.search(r"^toolkit build-plant: warning: WheeledRobotPaper parameters "
                     r"\(paper_tableI\): unphysical", err, re.M)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["parameter_set"]["values"]["m"] == 0.13
    assert len(manifest["warnings"]) == 1


def test_bad_parameter_file_exits_1_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[parameters]\nr = 0.3\nI_ww = 0.2\n")
    out_dir = tmp_path / "out"
    rc, out, err = run_cli(capsys, "build-plant", "--params", str(bad), "--out", str(out_dir))
    assert rc == 1 and out == ""
    assert err == (f"toolkit build-plant: error: {bad}:3: 'I_ww' is not a parameter of model "
                   "WheeledRobot (did you mean 'I_w'?); known parameters: r, l, d, a, m, m_c, I, "
                   "I_w, f1, f2, u_h\n")
    assert not out_dir.exists()


def test_failed_build_leaves_a_previous_build_untouched(tmp_path, capsys):
    out_dir = tmp_path / "out"
    assert run_cli(capsys, "build-plant", "--out", str(out_dir))[0] == 0
    before = {p.name: p.read_bytes() for p in out_dir.iterdir()}
    rc, _, err = run_cli(capsys, "build-plant", "--out", str(out_dir), "--params",
                         str(tmp_path / "missing.toml"))
    assert rc == 1 and f"{tmp_path / 'missing.toml'}: file not found" in err
    rc, _, err = run_cli(capsys, "build-plant", "--out", str(out_dir), "--cc",
                         "cc --no-such-option")
    assert rc == 1 and "failed (exit" in err and "--no-such-option" in err
    assert {p.name: p.read_bytes() for p in out_dir.iterdir()} == before


def test_compile_failure_in_a_new_folder_leaves_no_folder(tmp_path, capsys):
    out_dir = tmp_path / "fresh"
    rc, _, err = run_cli(capsys, "build-plant", "--out", str(out_dir), "--cc",
                         "cc --no-such-option")
    assert rc == 1 and "WheeledRobot.c" in err
    assert not out_dir.exists()


def test_missing_compiler_exits_1_with_what_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent")
    out_dir = tmp_path / "out"
    rc, _, err = run_cli(capsys, "build-plant", "--out", str(out_dir))
    assert rc == 1
    assert err == ("toolkit build-plant: error: C compiler '/nonexistent' not found (from "
                   "CC='/nonexistent'): install one (Debian/Ubuntu: apt-get install gcc) or set CC "
                   "to a working compiler\n")
    assert not out_dir.exists()


def test_more_artefacts_can_join_the_manifest(tmp_path):
    build = build_plant(out_dir=tmp_path)
    extra = tmp_path / "notes.txt"
    extra.write_text("an artefact a later step adds\n")
    build.add_artefact("notes", extra, note="demo")
    build.write_manifest()
    manifest = json.loads(build.manifest_path.read_text())
    assert [a["kind"] for a in manifest["artefacts"]] == [
            "c_source", "c_header", "shared_library", "fmu", "fmu", "notes"]
    assert manifest["artefacts"][-1] == {"kind": "notes", "path": "notes.txt",
                                         "sha256": sha256_of(extra), "bytes": 30, "note": "demo"}


def test_help_and_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "usage: toolkit" in out and "build-plant" in out
    with pytest.raises(SystemExit) as exc:
        main(["build-plant", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for option in ("--variant {derived,paper}", "--params NAME|FILE.toml", "--out DIR", "--cc CC"):
        assert option in out
    assert main([]) == 2 and "usage: toolkit" in capsys.readouterr().out


def test_console_entry_point_version():
    res = subprocess.run([sys.executable, "-m", "toolkit.cli", "--version"], capture_output=True,
                         text=True, check=True)
    assert res.stdout == f"toolkit {__version__}\n"


def test_unknown_variant_is_an_argument_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["build-plant", "--variant", "papr"])
    assert exc.value.code == 2
    assert re.search(r"argument --variant: invalid choice: 'papr' \(choose from '?derived'?, "
                     r"'?paper'?\)", capsys.readouterr().err)


def test_output_folder_that_cannot_be_created_is_named(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    rc, _, err = run_cli(capsys, "build-plant", "--out", str(blocker / "plant"))
    assert rc == 1
    assert err.startswith(f"toolkit build-plant: error: cannot create output folder "
                          f"{blocker / 'plant'}: ")
    assert err.rstrip().endswith("choose another --out")
    assert blocker.read_text() == "not a folder\n"
