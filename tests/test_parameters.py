"""TOML parameter files and the wheeled robot's parameter sets."""

import importlib.resources
import re
import warnings

import pytest

from toolkit.errors import ModelError, ParameterError, ToolkitWarning
from toolkit.models.wheeled_robot import plant as wr
from toolkit.parameters import key_line, read_toml

#: Table I of the paper (spec §1.7), and the h load of §1.6.
TABLE_I = {"r": 0.3, "l": 0.5, "d": 0.2, "a": 0.0, "m": 0.13, "m_c": 0.5, "I": 3.0, "I_w": 0.2,
           "f1": 9.2, "f2": 8.7, "u_h": 2.0}


@pytest.fixture(scope="module")
def plant():
    return wr.wheeled_robot_plant()


def write(tmp_path, text, name="set.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


#: Bad parameter files and the message each gives; ``{path}`` is the file. Every message
#: names the file and, where there is one, the line at fault.
BAD_FILES = {
    "unknown parameter": (
        "description = 'x'\n[parameters]\nr = 0.3\nm_cc = 0.5\n",
        "{path}:4: 'm_cc' is not a parameter of model WheeledRobot (did you mean 'm_c'?); "
        "known parameters: r, l, d, a, m, m_c, I, I_w, f1, f2, u_h"),
    "outside bounds": (
        "[parameters]\nl = 0.5\nr = -0.1\n",
        "{path}:3: parameter 'r' = -0.1 m is outside its bounds [1e-06, inf] (wheel radius); "
        "use a value within the bounds"),
    "malformed": (
        "[parameters]\nr = 0.3\nl = = 0.5\n",
        "{path}: malformed TOML: Invalid value (at line 3, column 5); fix the syntax at that line"),
    "string value": ('[parameters]\nd = "big"\n',
                     "{path}:2: field 'parameters.d' must be a number, got 'big'"),
    "bool value": ("[parameters]\nd = true\n",
                   "{path}:2: field 'parameters.d' must be a number, got True"),
    "list value": ("[parameters]\nd = [1, 2]\n",
                   "{path}:2: field 'parameters.d' must be a number, got [1, 2]"),
    "not finite": ("[parameters]\nI = nan\n", "{path}:2: field 'parameters.I' must be a finite number, got nan"),
    "bare key": ("r = 0.3\n", "{path}:1: field 'r': unknown key in a parameter file; known keys: "
                 "description, model, parameters"),
    "no table": ("description = 'only words'\n",
                 "{path}: field 'parameters' is missing: a parameter file needs a table "
                 "[parameters]"),
    "misspelt table": ("[paramters]\nr = 0.3\n",
                       "{path}:1: field 'paramters': unknown key in a parameter file (did you "
                       "mean 'parameters'?); known keys: description, model, parameters"),
    "other model": ("model = 'Pendulum'\n[parameters]\nr = 0.3\n",
                    "{path}:1: parameter file is for model 'Pendulum', not 'WheeledRobot'"),
}


@pytest.mark.parametrize("case", BAD_FILES)
def test_bad_parameter_file_names_file_line_and_fix(plant, tmp_path, case):
    text, message = BAD_FILES[case]
    path = write(tmp_path, text)
    with pytest.raises(ParameterError) as err:
        plant.with_parameters(path)
    assert str(err.value) == message.format(path=path)


def test_negative_mass_in_a_mapping_is_rejected(plant):
    with pytest.raises(ParameterError, match=r"overrides: parameter 'm_c' = -1 kg is outside "
                                             r"its bounds \[0, inf\]"):
        plant.with_parameters({"m_c": -1.0})


def test_missing_file_and_unknown_set_name(plant, tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ParameterError, match=re.escape(f"{missing}: file not found")):
        plant.with_parameters(missing)
    with pytest.raises(ParameterError, match=r"unknown parameter set 'consistant'; known sets: "
                                             r"consistent, paper_tableI.*"
                                             r"did you mean 'consistent'"):
        plant.with_parameters("consistant")


def test_partial_file_overrides_only_what_it_names(plant, tmp_path):
    path = write(tmp_path, "[parameters]\nd = 0.25\n", name="longer_arm.toml")
    longer = plant.with_parameters(path)
    assert longer.parameter_set_name == "longer_arm"
    expected = dict(plant.parameter_values(), d=0.25)
    assert longer.parameter_values() == expected
    assert plant.parameter_values()["d"] == 0.2  # the original is untouched


def test_paper_table_I_is_verbatim_and_warns():
    with pytest.warns(ToolkitWarning, match=re.escape(
            "WheeledRobot parameters (paper_tableI): unphysical: total mass below platform mass, "
            "implied wheel mass negative; loaded verbatim as requested (m = 0.13 kg < m_c = 0.5 kg)"
    )):
        tab = wr.wheeled_robot_plant("derived", "paper_tableI")
    assert tab.parameter_values() == TABLE_I
    assert tab.parameter_set_name == "paper_tableI"


def test_consistent_set_is_table_I_with_consistent_mass_and_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        values = wr.wheeled_robot_plant("paper", "consistent").parameter_values()
    assert {k: v for k, v in values.items() if k != "m"} == {
        k: v for k, v in TABLE_I.items() if k != "m"}
    # m = m_c + 2 m_w with uniform-disc wheels m_w = 2 I_w / r² (= 169/18 kg).
    assert values["m"] == pytest.approx(values["m_c"] + 2 * (2 * values["I_w"] / values["r"] ** 2),
                                        rel=1e-15)
    assert values["m"] == pytest.approx(169 / 18, rel=1e-15)


def test_default_values_are_the_consistent_set():
    model = wr.build_model("derived").finalize()
    assert model.parameter_values() == wr.wheeled_robot_plant().parameter_values()


def test_parameter_sets_ship_as_package_data():
    params = importlib.resources.files("toolkit.models.wheeled_robot") / "params"
    for name, path in wr.PARAMETER_SETS.items():
        resource = params / f"{name}.toml"
        assert resource.is_file()
        assert resource.read_bytes() == path.read_bytes()
        data, _ = read_toml(path)
        assert set(data["parameters"]) == set(wr.PARAMETER_NAMES)


def test_key_line_finds_keys_inside_their_table():
    text = "description = 'r = 1'\n[other]\nr = 2\n[parameters]\n# r = 3\n r = 4\n"
    assert key_line(text, "r", "parameters") == 6
    assert key_line(text, "r", "other") == 3
    assert key_line(text, "other") == 2  # a table header is a top-level key
    assert key_line(text, "q", "parameters") is None


def test_default_set_missing_a_parameter_is_named(tmp_path, monkeypatch):
    partial = write(tmp_path, "[parameters]\nr = 0.3\nl = 0.5\n", name="partial.toml")
    monkeypatch.setitem(wr.PARAMETER_SETS, wr.DEFAULT_PARAMETER_SET, partial)
    with pytest.raises(ModelError, match=re.escape(
            f"{partial}: the default parameter set must give every plant parameter; missing: "
            "d, a, m, m_c, I, I_w, f1, f2, u_h")):
        wr.build_model("derived")


def test_a_file_that_is_not_utf8_names_the_line(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[parameters]\nr = 0.3  # Radius, "Größe"\n'.encode("latin-1"))
    with pytest.raises(ParameterError, match=rf"{re.escape(str(path))}:2: not UTF-8 text "
                                             r"\(byte 0xf6\); save the file as UTF-8"):
        read_toml(path)
