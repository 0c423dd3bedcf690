"""Numbers are data (issue 11): diagrams that differ only in numbers share one compiled step.

Another gain or start value changes the parameter vector p and the initial state x0 of a run,
never the generated C: the second diagram is a compile-cache hit (the compiler is not called)
and still reproduces its own closed form. The robot's experiments are checked in
test_wr_runtime_parameters.py.
"""

import subprocess

import numpy as np
from small_models import ramp_diagram

import toolkit.codegen
from toolkit.simulation import compile_step, simulate, simulate_python

STEPS = 50


def forbid_the_compiler(monkeypatch) -> None:
    """From here on, calling the C compiler (other than asking its version) fails the test."""
    real_run = subprocess.run

    def no_compiler(argv, *args, **kwargs):
        if "--version" not in argv:
            raise AssertionError(f"the compiler was called: {argv}")
        return real_run(argv, *args, **kwargs)

    monkeypatch.setattr(toolkit.codegen.subprocess, "run", no_compiler)


def test_diagrams_differing_in_numbers_share_one_compiled_library(monkeypatch):
    a, b = ramp_diagram(2.0, 0.0).flatten(), ramp_diagram(-3.5, 1.25).flatten()
    assert b is not a and b.c_name == a.c_name
    changed = {s.name for s in b.params if not np.array_equal(a.p0[s.start:s.stop],
                                                              b.p0[s.start:s.stop])}
    assert changed == {"slope.k"}
    assert not np.array_equal(a.x0, b.x0)
    compiled_a = compile_step(a)

    forbid_the_compiler(monkeypatch)
    compiled_b = compile_step(b)
    assert compiled_b.code.digest == compiled_a.code.digest
    assert compiled_b.library.cache_hit and compiled_b.library.path == compiled_a.library.path

    for flat, slope, start in ((a, 2.0, 0.0), (b, -3.5, 1.25)):
        compiled = simulate(flat, STEPS, progress=False)
        symbolic = simulate_python(flat, STEPS)
        assert max(np.abs(compiled[n] - symbolic[n]).max() for n in compiled.names) <= 1e-12
        np.testing.assert_allclose(compiled["x.y"][:, 0], start + slope * compiled.time,
                                   rtol=0, atol=1e-12)
