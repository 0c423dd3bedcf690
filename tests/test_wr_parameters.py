"""The wheeled robot's parameter sets: Table I of the paper, the consistent set, the shipped
files."""

import importlib.resources
import re
import warnings

import pytest
from test_parameters import write

from toolkit.errors import ModelError, ToolkitWarning
from toolkit.models.wheeled_robot.model import plant as wr
from toolkit.parameters import read_toml


#: Table I of the paper (spec §1.7), and the h load of §1.6.
TABLE_I = {"r": 0.3, "l": 0.5, "d": 0.2, "a": 0.0, "m": 0.13, "m_c": 0.5, "I": 3.0, "I_w": 0.2,
           "f1": 9.2, "f2": 8.7, "u_h": 2.0}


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


def test_default_set_missing_a_parameter_is_named(tmp_path, monkeypatch):
    partial = write(tmp_path, "[parameters]\nr = 0.3\nl = 0.5\n", name="partial.toml")
    monkeypatch.setitem(wr.PARAMETER_SETS, wr.DEFAULT_PARAMETER_SET, partial)
    with pytest.raises(ModelError, match=re.escape(
            f"{partial}: the default parameter set must give every plant parameter; missing: "
            "d, a, m, m_c, I, I_w, f1, f2, u_h")):
        wr.build_model("derived")
