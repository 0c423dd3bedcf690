"""Connection files: every bad input is one error naming the file, the line and the name."""

from __future__ import annotations

import pytest

from foreign_fmus import controller_file, line_of, loop_file, pythonfmu_plant
from toolkit.cli import main
from toolkit.errors import FmiError
from toolkit.fmi.connections import load_connections, open_setup
from toolkit.packages import build_diagram


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("connections")
    pythonfmu_plant(path)
    controller_file(path)
    return path


def wiring(*pairs: tuple[str, str]) -> str:
    return "".join(f'[[connection]]\nfrom = "{a}"\nto = "{b}"\n\n' for a, b in pairs)


GOOD = (("plant:x", "ctrl:x"), ("plant:v", "ctrl:v"), ("ctrl:F", "plant:F"))


def check(path, pattern: str):
    """The setup at ``path`` fails with one line matching ``pattern``, also in the CLI."""
    with pytest.raises(FmiError, match=pattern) as info:
        open_setup(load_connections(path), build_diagram)
    assert "\n" not in str(info.value)
    return str(info.value)


def test_a_good_file_opens_with_every_input_wired(folder):
    opened = open_setup(load_connections(loop_file(folder, folder / "MsdPlant.fmu",
                                                   connections=wiring(*GOOD))), build_diagram)
    assert opened.connections == [("plant.x", "ctrl.x"), ("plant.v", "ctrl.v"),
                                  ("ctrl.F", "plant.F")]
    # An endpoint may name an FMU participant by its file, as "MsdPlant.fmu:x".
    alias = loop_file(folder, folder / "MsdPlant.fmu", name="alias.toml")
    opened = open_setup(load_connections(alias), build_diagram)
    assert opened.connections[0] == ("plant.x", "ctrl.x")


@pytest.mark.parametrize("index, bad, pattern", [
    # an unknown FMU variable, with a did-you-mean
    (2, ("ctrl:F", "plant:Fx"), r"participant 'plant' has no input 'Fx' \(did you mean 'F'\?\)"),
    # an unknown diagram port, with a did-you-mean
    (0, ("plant:x", "ctrl:xx"), r"participant 'ctrl' has no input 'xx' \(did you mean 'x'\?\)"),
    # a type mismatch: the pythonfmu plant's Integer output
    (0, ("plant:steps", "ctrl:x"), r"type mismatch: output 'plant.steps' is Integer but input "
                                   r"'ctrl.x' is Real; the master converts neither Real to "
                                   r"Integer or Boolean nor back"),
], ids=["unknown-fmu-variable", "unknown-diagram-port", "type-mismatch"])
def test_a_bad_endpoint_names_file_line_and_name(folder, index, bad, pattern):
    pairs = [bad if i == index else pair for i, pair in enumerate(GOOD)]
    path = loop_file(folder, folder / "MsdPlant.fmu", name=f"bad{index}_{len(pattern)}.toml",
                     connections=wiring(*pairs))
    end = "to" if "input" in pattern else "from"
    line = line_of(path, f'{end} = "{bad[1] if end == "to" else bad[0]}"')
    check(path, rf"^{path}:{line}: {pattern}")


def test_width_mismatch_names_both_ends(folder, tmp_path):
    path = loop_file(folder, folder / "MsdPlant.fmu", name="width.toml",
                     connections=wiring(("plant:x", "ctrl:xv"), ("ctrl:F", "plant:F")))
    path.write_text(path.read_text().replace("pi.py:pi_controller", "pi.py:pi_vector_input"))
    line = line_of(path, 'to = "ctrl:xv"')
    check(path, rf"^{path}:{line}: width mismatch: from 'plant:x' has 1 component\(s\) \(x\), "
                r"to 'ctrl:xv' has 2 \(xv.x, xv.v\)")


def test_missing_participant_is_named_with_a_suggestion(folder):
    path = loop_file(folder, folder / "MsdPlant.fmu", name="missing.toml",
                     connections=wiring(("plant:x", "ctrl:x"), ("plnt:v", "ctrl:v"),
                                        ("ctrl:F", "plant:F")))
    line = line_of(path, 'from = "plnt:v"')
    with pytest.raises(FmiError, match=rf"^{path}:{line}: from = 'plnt:v' names the participant "
                                       r"'plnt', which is not declared \(did you mean 'plant'\?\)"):
        load_connections(path)


def test_input_left_unconnected(folder):
    path = loop_file(folder, folder / "MsdPlant.fmu", name="open.toml",
                     connections=wiring(("plant:x", "ctrl:x"), ("plant:v", "ctrl:v")))
    line = line_of(path, "[[participant]]")
    check(path, rf"^{path}:{line}: input 'F' of participant 'plant' is not connected; add a "
                r"\[\[connection\]\] with to = \"plant:F\"")
    # Given a value instead, it is held at it.
    path.write_text(path.read_text().replace("feedthrough = false\n",
                                             "feedthrough = false\n[participant.start]\nF = 1.0\n"))
    assert len(open_setup(load_connections(path), build_diagram).connections) == 2


def test_input_driven_twice_and_output_used_as_input(folder):
    path = loop_file(folder, folder / "MsdPlant.fmu", name="twice.toml",
                     connections=wiring(*GOOD, ("plant:v", "ctrl:x")))
    first, line = line_of(path, 'to = "ctrl:x"'), line_of(path, 'to = "ctrl:x"', nth=2)
    check(path, rf"^{path}:{line}: input 'ctrl:x' is already driven by the connection at line "
                rf"{first}")
    path = loop_file(folder, folder / "MsdPlant.fmu", name="reversed.toml",
                     connections=wiring(("ctrl:x", "plant:F"), ("plant:x", "ctrl:v")))
    check(path, r"participant 'ctrl' has no output 'x'.*'x' is an input of 'ctrl'")


def test_file_shape_errors_name_file_and_line(folder, tmp_path):
    path = loop_file(folder, folder / "MsdPlant.fmu", name="shape.toml")
    text = path.read_text()
    path.write_text(text.replace("stop_time", "stop_tme"))
    with pytest.raises(FmiError, match=rf"^{path}:3: field 'stop_tme': unknown key in a "
                                       r"connection file \(did you mean 'stop_time'\?\)"):
        load_connections(path)
    path.write_text(text.replace('fmu = "MsdPlant.fmu"', 'fmu = "Nope.fmu"'))
    with pytest.raises(FmiError, match=rf"^{path}:{line_of(path, 'Nope.fmu')}: FMU 'Nope.fmu' "
                                       "does not exist"):
        load_connections(path)
    path.write_text(text.replace('diagram = "pi.py:pi_controller"',
                                 'diagram = "pi.py:pi_controler"'))
    with pytest.raises(FmiError, match=rf"^{path}:\d+: participant 'ctrl': .*pi_controler.*did "
                                       "you mean 'pi_controller'"):
        open_setup(load_connections(path), build_diagram)
    path.write_text(text.replace("step_size = 0.001", "step_size = 0.002"))
    with pytest.raises(FmiError, match=rf"^{path}:\d+: participant 'ctrl': the macro step 0.002 s "
                                       "differs from the sample time 0.001 s"):
        open_setup(load_connections(path), build_diagram)


def test_cli_prints_one_line_and_exits_1(folder, tmp_path, capsys):
    path = loop_file(folder, folder / "MsdPlant.fmu", name="cli_bad.toml",
                     connections=wiring(("plant:x", "ctrl:x"), ("plant:v", "ctrl:v"),
                                        ("ctrl:F", "plant:Fx")))
    assert main(["cosim", str(path), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"toolkit cosim: error: {path}:") and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    # Scenario options do not apply to a connection file.
    good = loop_file(folder, folder / "MsdPlant.fmu", name="cli_good.toml")
    assert main(["cosim", str(good), "--controller", "pd", "--out", str(tmp_path)]) == 1
    assert (f"--controller does not apply to {good} (a connection file): it selects the "
            "controller of a wheeled-robot scenario; remove it") in capsys.readouterr().err


def test_package_diagram_with_experiment_and_bad_values(folder):
    """A participant may be a package's diagram set up by one of its experiments."""
    path = folder / "package.toml"
    text = ('step_size = 0.001\nstop_time = 0.01\n\n[[participant]]\nname = "loop"\n'
            'diagram = "cart_pole:balance"\nexperiment = "initial_tilt"\n')
    path.write_text(text)
    opened = open_setup(load_connections(path), build_diagram)
    loop = opened.participants[0]
    assert loop.kind == "compiled" and loop.flat.name == "CartPoleBalance"
    assert loop.x0[list(loop.flat.states.component_names()).index("plant.x.theta")] == 0.1
    path.write_text(text.replace("initial_tilt", "initial_tlt"))
    with pytest.raises(FmiError, match=rf"^{path}:4: participant 'loop': .*no experiment "
                                       r"'initial_tlt' \(did you mean 'initial_tilt'\?\)"):
        open_setup(load_connections(path), build_diagram)
    path.write_text(text + '[participant.parameters]\n"plant.m_pole" = "heavy"\n')
    with pytest.raises(FmiError, match=rf"^{path}:9: field 'participant\[0\]\.parameters\."
                                       r"\"plant\.m_pole\"' must be a number, got 'heavy'"):
        load_connections(path)
