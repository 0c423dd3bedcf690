"""simulate() takes one settings object (toolkit.simulation.SimulationSettings); the keyword
call and the number of samples as second argument keep working, and give the same run."""

import dataclasses

import numpy as np
import pytest

from toolkit.blocks import Constant, Gain, Integrator, Sum
from toolkit.diagram import Diagram
from toolkit.simulation import SimulationSettings, simulate, simulate_python


def loop():
    d = Diagram("settings_loop", 0.05)
    d.add(Constant("r", 1.0), Sum("e", "+-"), Gain("k", 2.0), Integrator("x"))
    d.connect("r.y", "e.u1")
    d.connect("x.y", "e.u2")
    d.connect("e.y", "k.u")
    d.connect("k.y", "x.u")
    return d


@pytest.fixture(scope="module")
def flat():
    return loop().flatten()


def test_settings_object_keywords_and_sample_count_give_the_same_run(flat):
    settings = SimulationSettings(duration=2.0, p={"k.k": 3.0}, x0={"x.x": 0.5},
                                  record=["x.y"], progress=False, metadata={"case": "a"})
    by_settings = simulate(flat, settings)
    by_keywords = simulate(flat, duration=2.0, p={"k.k": 3.0}, x0={"x.x": 0.5},
                           record=["x.y"], progress=False, metadata={"case": "a"})
    by_count = simulate(flat, 40, p={"k.k": 3.0}, x0={"x.x": 0.5}, record=["x.y"],
                        progress=False, metadata={"case": "a"})
    assert by_settings.names == ["x.y"] and by_settings.metadata["case"] == "a"
    assert by_settings.metadata["parameters"]["k.k"] == 3.0
    for other in (by_keywords, by_count):
        assert np.array_equal(by_settings["x.y"], other["x.y"])
        assert by_settings.metadata["x_final"] == other.metadata["x_final"]
    # keywords replace fields of the settings; the settings object itself stays as it was
    shorter = simulate(flat, settings, duration=1.0)
    assert shorter.metadata["n_steps"] == 20 and settings.duration == 2.0
    assert np.array_equal(shorter["x.y"], by_settings["x.y"][:20])
    python = simulate_python(flat, settings)
    assert np.allclose(python["x.y"], by_settings["x.y"], rtol=1e-12, atol=1e-15)


def test_settings_are_frozen_and_unknown_options_are_named(flat):
    settings = SimulationSettings(n_steps=5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.n_steps = 6
    with pytest.raises(TypeError, match=r"simulate\(\) got an unknown option 'durations' "
                                        r"\(did you mean 'duration'\?\)"):
        simulate(flat, durations=1.0)
    with pytest.raises(TypeError, match="simulate_python.*unknown option 'chunk'"):
        simulate_python(flat, 5, chunk=2)
    with pytest.raises(TypeError, match="n_steps twice"):
        simulate(flat, 5, n_steps=6)
