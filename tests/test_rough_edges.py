"""Rough edges of issue 9 section 3: each test failed before its fix.

Units the FMU exporter declares, option checks of ``toolkit export-fmu``, scenario geometry,
the memory estimate of a run, status lines of slow builds, and the FMU outputs of a closed
diagram.
"""

from __future__ import annotations

import warnings

import pytest

from toolkit import ToolkitWarning
from toolkit.fmi.description import unit_definition


# ----------------------------------------------------------------------------------- units
@pytest.mark.parametrize("unit, base", [
    ("H", (("kg", 1), ("m", 2), ("s", -2), ("A", -2))),
    ("Wb", (("kg", 1), ("m", 2), ("s", -2), ("A", -1))),
    ("T", (("kg", 1), ("s", -2), ("A", -1))),
    ("F", (("kg", -1), ("m", -2), ("s", 4), ("A", 2))),
    ("S", (("kg", -1), ("m", -2), ("s", 3), ("A", 2))),
    ("degC", (("K", 1),)),
    ("mH", (("kg", 1), ("m", 2), ("s", -2), ("A", -2))),
    ("uF", (("kg", -1), ("m", -2), ("s", 4), ("A", 2))),
])
def test_si_units_are_understood(unit, base):
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)
        assert unit_definition(unit).base == base


def test_unit_factors_and_offsets():
    assert unit_definition("mH").factor == pytest.approx(1e-3)
    assert unit_definition("uF").factor == pytest.approx(1e-6)
    # an absolute temperature: K = degC + 273.15; a rate in degC/s has no offset
    assert (unit_definition("degC").factor, unit_definition("degC").offset) == (1.0, 273.15)
    assert unit_definition("degC/s").offset == 0.0


def test_a_real_non_unit_still_warns():
    with pytest.warns(ToolkitWarning, match="unit 'Tesla' of output 'b' is not a Modelica/SI"):
        assert unit_definition("Tesla", "output 'b'").base == ()


def test_fmu_with_electrical_and_temperature_units_validates(tmp_path):
    """An RL circuit heating a resistor: every unit declared with its base units, no warning."""
    from toolkit import Model
    from toolkit.fmi.export import build_fmu, validate_fmu

    m = Model("HeatedCoil")
    inductance = m.parameter("L", 0.1, unit="H", min=0.0)
    conductance = m.parameter("G", 2.0, unit="S", min=0.0)
    capacity = m.parameter("C_th", 5.0, unit="J/K", min=0.0)
    current = m.state("i", unit="A")
    temperature = m.state("T_coil", start=20.0, unit="degC")
    voltage = m.input("v", start=1.0, unit="V")
    m.der(current, (voltage - current / conductance) / inductance)
    m.der(temperature, current ** 2 / conductance / capacity)
    m.output("flux", inductance * current, unit="Wb")
    m.output("B", 0.01 * current, unit="T")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ToolkitWarning)
        build = build_fmu(m.finalize(), 3, tmp_path)
    assert validate_fmu(build.path) == []
    assert '<Unit name="degC">' in build.xml and 'offset="273.15"' in build.xml
