"""The robot's Elman networks as called blocks (moved from test_code_shape.py, issue 19).

The ElmanCompensator is the robot's block: a network above ``INLINE_MAX_HIDDEN`` neurons is
evaluated once on MX and called from the Fig. 1 step. Checked here: the called shape equals the
inlined one in the closed loop, its C grows about linearly with the network, and the MX step
evaluates in Python too. The generic called-block machinery is tested in test_code_shape.py.
"""

import casadi as ca
import numpy as np
import pytest

from toolkit.codegen import DEFAULT_OPT_FLAGS, default_opt_flags, generate_c
from toolkit.errors import DiagramError
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.control.blocks import ElmanCompensator, ElmanSettings
from toolkit.simulation import simulate, simulate_python


def _fig1(monkeypatch, n_hidden, shape):
    monkeypatch.setattr(ElmanCompensator, "INLINE_MAX_HIDDEN",
                        10**9 if shape == "inline" else 0)
    build = fig1.assemble("E4", "enn_fpd", {"enn_hidden": n_hidden})
    return build, build.diagram.flatten()


def test_auto_shape_inlines_small_networks_and_calls_larger_ones():
    assert ElmanCompensator("enn").code_shape == "inline"          # the spec's 8 neurons
    assert ElmanCompensator("enn", ElmanSettings(n_hidden=9)).code_shape == "called"
    big = ElmanSettings(n_hidden=400, code_shape="inline")
    assert ElmanCompensator("enn", big).code_shape == "inline"
    with pytest.raises(DiagramError, match="code_shape = 'loops' is not one of"):
        ElmanCompensator("enn", ElmanSettings(code_shape="loops"))


def test_default_fig1_step_is_still_one_sx_function():
    build = fig1.assemble("E4", "enn_fpd")
    flat = build.diagram.flatten()
    assert flat.step.is_a("SXFunction")
    assert default_opt_flags([flat.step]) == DEFAULT_OPT_FLAGS


def test_called_networks_match_the_inlined_ones_in_the_closed_loop(monkeypatch, tmp_path):
    """E4 ENN+fuzzy, 0.4 s: every recorded signal of the called shape equals the SX one to
    round-off (measured over the whole 8 s of E4 at n = 8: |Δτ| ≤ 7.1e-15 N.m, |ΔK_P| ≤ 4.6e-13
    of 3000, |Δq| ≤ 1.8e-15)."""
    runs = {}
    for shape in ("inline", "called"):
        build, flat = _fig1(monkeypatch, 8, shape)
        assert flat.step.is_a("SXFunction") == (shape == "inline")
        x0, p = fig1.run_vectors(build, flat)
        runs[shape] = simulate(flat, 400, x0=x0, p=p, progress=False)
    inline, called = runs["inline"], runs["called"]
    assert inline.names == called.names
    for name in inline.names:
        scale = max(1.0, float(np.max(np.abs(inline[name]))))
        np.testing.assert_allclose(called[name], inline[name], rtol=0, atol=1e-12 * scale,
                                   err_msg=name)
    # and the networks really learned in this window (else equality would prove little)
    assert np.max(np.abs(inline["enn_position.Phi"])) > 1e-6
    np.testing.assert_allclose(called.metadata["x_final"], inline.metadata["x_final"],
                               rtol=0, atol=1e-12)


def test_called_step_c_grows_linearly_not_quadratically(monkeypatch, tmp_path):
    """From 8 to 32 neurons the weights grow 9x. The called step's C barely changes (only
    numbers in declarations), the inlined network's C grows with the weights."""
    sizes = {}
    for n in (8, 32):
        _, flat = _fig1(monkeypatch, n, "called")
        sizes[n] = generate_c([flat.step], f"called{n}", tmp_path).c_file.stat().st_size
    weights = {n: ElmanCompensator("e", ElmanSettings(n_hidden=n)).layout.n_weights
               for n in (8, 32)}
    assert weights[32] / weights[8] > 9
    assert sizes[32] / sizes[8] < 1.1
    # the inlined SX network alone, one block at 8 and at 16 neurons
    inlined = {}
    for n in (8, 16):
        block = ElmanCompensator("e", ElmanSettings(n_hidden=n, code_shape="inline"))
        e = block.symbolic(1e-3)
        f = ca.Function("enn", e.local_symbols(), [*e.outputs.values(), *e.updates.values()])
        inlined[n] = generate_c([f], f"inline{n}", tmp_path).c_file.stat().st_size
    assert inlined[16] / inlined[8] > 2.5


def test_called_fig1_step_loads_into_python_evaluation(monkeypatch):
    """The MX step evaluates symbolically too (simulate_python), equal to the compiled run."""
    build, flat = _fig1(monkeypatch, 12, "called")
    x0, p = fig1.run_vectors(build, flat)
    slow = simulate_python(flat, 30, x0=x0, p=p)
    fast = simulate(flat, 30, x0=x0, p=p, progress=False)
    for name in slow.names:
        np.testing.assert_allclose(fast[name], slow[name], rtol=1e-13, atol=1e-13, err_msg=name)


