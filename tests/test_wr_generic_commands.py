"""The robot's spellings of the generic commands, which its package declares (moved from
test_generic_commands.py, issue 19): ``simulate fig1 E3`` and ``simulate E3`` are one run."""

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.result import SimResult


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_robot_spellings_are_its_package_hooks(tmp_path, capsys):
    code, out, err = _run(capsys, "simulate", "fig1", "E3", "--controller", "pd", "--duration",
                          "0.01", "--out", tmp_path / "a", "--no-progress")
    assert code == 0, err
    assert out.startswith("E3, pd: ")
    code, out, err = _run(capsys, "simulate", "E3", "--controller", "pd", "--duration",
                          "0.01", "--out", tmp_path / "b", "--no-progress")
    assert code == 0, err
    a, b = (SimResult.load(tmp_path / d / "E3_pd.npz") for d in "ab")
    assert a.names == b.names and np.array_equal(a["Z"], b["Z"])
    code, out, err = _run(capsys, "simulate", "E3", "E4", "--out", tmp_path / "c")
    assert code == 1 and "toolkit simulate fig1 E4" in err
    # The helpers code imported from the toolkit's command modules are the package's.
    from toolkit.commands import build_plant, simulate
    from toolkit.models.wheeled_robot import commands

    assert simulate.metrics_text is commands.metrics_text
    assert build_plant.build_plant is commands.build_plant
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        simulate.no_such_name
