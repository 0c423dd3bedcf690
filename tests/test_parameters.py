"""TOML parameter files and registered parameter sets, on the cart-pole (the robot's own sets
are checked in test_wr_parameters.py)."""

import re
import warnings

import pytest

from small_models import cart_pole_with_sets

from toolkit.errors import ParameterError, ToolkitWarning
from toolkit.parameters import key_line, read_toml

@pytest.fixture(scope="module")
def plant():
    return cart_pole_with_sets()


def write(tmp_path, text, name="set.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


#: Bad parameter files and the message each gives; ``{path}`` is the file. Every message
#: names the file and, where there is one, the line at fault.
BAD_FILES = {
    "unknown parameter": (
        "description = 'x'\n[parameters]\nl = 0.3\nm_cartt = 0.5\n",
        "{path}:4: 'm_cartt' is not a parameter of model CartPole (did you mean 'm_cart'?); "
        "known parameters: m_cart, m_pole, l, g, b_cart"),
    "outside bounds": (
        "[parameters]\ng = 9.8\nl = -0.1\n",
        "{path}:3: parameter 'l' = -0.1 m is outside its bounds [1e-06, inf] (distance from the "
        "hinge to the pole's mass); use a value within the bounds"),
    "malformed": (
        "[parameters]\ng = 9.8\nl = = 0.5\n",
        "{path}: malformed TOML: Invalid value (at line 3, column 5); fix the syntax at that line"),
    "string value": ('[parameters]\nl = "big"\n',
                     "{path}:2: field 'parameters.l' must be a number, got 'big'"),
    "bool value": ("[parameters]\nl = true\n",
                   "{path}:2: field 'parameters.l' must be a number, got True"),
    "list value": ("[parameters]\nl = [1, 2]\n",
                   "{path}:2: field 'parameters.l' must be a number, got [1, 2]"),
    "not finite": ("[parameters]\ng = nan\n", "{path}:2: field 'parameters.g' must be a finite number, got nan"),
    "bare key": ("l = 0.3\n", "{path}:1: field 'l': unknown key in a parameter file; known keys: "
                 "description, model, parameters"),
    "no table": ("description = 'only words'\n",
                 "{path}: field 'parameters' is missing: a parameter file needs a table "
                 "[parameters]"),
    "misspelt table": ("[paramters]\nl = 0.3\n",
                       "{path}:1: field 'paramters': unknown key in a parameter file (did you "
                       "mean 'parameters'?); known keys: description, model, parameters"),
    "other model": ("model = 'Pendulum'\n[parameters]\nl = 0.3\n",
                    "{path}:1: parameter file is for model 'Pendulum', not 'CartPole'"),
}


@pytest.mark.parametrize("case", BAD_FILES)
def test_bad_parameter_file_names_file_line_and_fix(plant, tmp_path, case):
    text, message = BAD_FILES[case]
    path = write(tmp_path, text)
    with pytest.raises(ParameterError) as err:
        plant.with_parameters(path)
    assert str(err.value) == message.format(path=path)


def test_negative_mass_in_a_mapping_is_rejected(plant):
    with pytest.raises(ParameterError, match=r"overrides: parameter 'm_cart' = -1 kg is outside "
                                             r"its bounds \[1e-06, inf\]"):
        plant.with_parameters({"m_cart": -1.0})


def test_missing_file_and_unknown_set_name(plant, tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ParameterError, match=re.escape(f"{missing}: file not found")):
        plant.with_parameters(missing)
    with pytest.raises(ParameterError, match=r"unknown parameter set 'heavy_pol'; known sets: "
                                             r"heavy_pole, long_pole.*"
                                             r"did you mean 'heavy_pole'"):
        plant.with_parameters("heavy_pol")


def test_partial_file_overrides_only_what_it_names(plant, tmp_path):
    path = write(tmp_path, "[parameters]\nl = 0.75\n", name="longer_pole.toml")
    longer = plant.with_parameters(path)
    assert longer.parameter_set_name == "longer_pole"
    expected = dict(plant.parameter_values(), l=0.75)
    assert longer.parameter_values() == expected
    assert plant.parameter_values()["l"] == 0.5  # the original is untouched


def test_a_registered_set_applies_its_values_and_a_validator_warns_on_implausible_ones(plant):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        long_pole = plant.with_parameters("long_pole")
    assert long_pole.parameter_set_name == "long_pole"
    assert long_pole.parameter_values() == dict(plant.parameter_values(), l=1.0)
    with pytest.warns(ToolkitWarning, match=re.escape(
            "CartPole parameters (heavy_pole): pole heavier than the cart (m_pole = 0.5 kg > "
            "m_cart = 0.4 kg)")):
        heavy = plant.with_parameters({"m_cart": 0.4}).with_parameters("heavy_pole")
    assert heavy.parameter_values()["m_pole"] == 0.5 and heavy.parameter_values()["m_cart"] == 0.4


def test_key_line_finds_keys_inside_their_table():
    text = "description = 'r = 1'\n[other]\nr = 2\n[parameters]\n# r = 3\n r = 4\n"
    assert key_line(text, "r", "parameters") == 6
    assert key_line(text, "r", "other") == 3
    assert key_line(text, "other") == 2  # a table header is a top-level key
    assert key_line(text, "q", "parameters") is None


def test_a_file_that_is_not_utf8_names_the_line(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[parameters]\nr = 0.3  # Radius, "Größe"\n'.encode("latin-1"))
    with pytest.raises(ParameterError, match=rf"{re.escape(str(path))}:2: not UTF-8 text "
                                             r"\(byte 0xf6\); save the file as UTF-8"):
        read_toml(path)
