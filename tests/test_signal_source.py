"""One source of truth for recorded signals: names from ``Diagram.record``, components, units and
descriptions from the declaration of the port they record. The SimResult, the CSV header and the
FMU outputs all follow a change there, with no other edit.
"""

import numpy as np
import pytest

from toolkit.blocks import Constant, Gain
from toolkit.diagram import Diagram
from toolkit.fmi.description import system_from_diagram
from toolkit.result import SignalInfo
from toolkit.simulation import simulate_python


def _csv_docs(result, path) -> dict[str, str]:
    """``{column: its '#' documentation line}`` of the CSV file ``result`` writes."""
    lines = result.to_csv(path).read_text().splitlines()
    docs = [line for line in lines if line.startswith("# ") and ": " in line]
    return {line[2:].split(": ", 1)[0]: line for line in docs}


def _fmu_outputs(flat) -> dict[str, tuple[str, str]]:
    """``{FMU output name: (unit, description)}`` of the diagram's FMU."""
    return {v.name: (v.unit, v.description) for v in system_from_diagram(flat).outputs}


def _source(unit: str) -> Diagram:
    d = Diagram("source", 0.1)
    d.add(Constant("c", [1.0, 2.0], unit=unit, labels=("x", "y"), description="a position"),
          Gain("g", 3.0, width=2, unit=unit))
    d.connect("c.y", "g.u")
    d.record("pos", "c.y").record("pos_y", "c.y[1]").record("tripled", "g.y")
    return d


@pytest.mark.parametrize("unit", ["m", "mm"])
def test_a_port_unit_reaches_result_csv_and_fmu_with_no_other_edit(unit, tmp_path):
    d = _source(unit)
    flat = d.flatten()
    result = simulate_python(flat, 2, record=flat.recorded)
    assert result.info == d.recorded_info()   # the diagram and its flattened step agree
    assert result.info["pos"] == SignalInfo("pos", ("x", "y"), (unit, unit), "a position")
    assert result.info["pos_y"] == SignalInfo("pos_y", ("y",), (unit,), "a position")
    docs = _csv_docs(result, tmp_path / "run.csv")
    assert docs["pos.x"] == f"# pos.x: a position [{unit}]"
    assert docs["pos_y.y"] == f"# pos_y.y: a position [{unit}]"
    assert docs["tripled.0"].endswith(f"[{unit}]")
    outputs = _fmu_outputs(flat)
    assert outputs["pos.x"] == (unit, "a position") and outputs["pos_y.y"] == (unit, "a position")
    assert outputs["tripled[0]"][0] == unit


def test_a_signal_recorded_later_is_in_the_run_csv_and_fmu_and_changes_nothing_else(tmp_path):
    plain_flat = _source("m").flatten()
    plain = simulate_python(plain_flat, 2, record=plain_flat.recorded)
    d = _source("m")
    d.record("tripled_y", "g.y[1]")                    # nothing else names it
    flat = d.flatten()
    result = simulate_python(flat, 2, record=flat.recorded)
    assert result.names[-1] == "tripled_y" and result.names[:-1] == plain.names
    assert result.info["tripled_y"] == d.recorded_info()["tripled_y"]
    assert result.info["tripled_y"].units == ("m",)
    np.testing.assert_array_equal(result["tripled_y"], np.full((len(result), 1), 6.0))
    assert _csv_docs(result, tmp_path / "run.csv")["tripled_y"] == "# tripled_y: [m]"
    assert "tripled_y" not in _fmu_outputs(plain_flat)
    assert _fmu_outputs(flat)["tripled_y"] == ("m", "recorded g.y[1]")
