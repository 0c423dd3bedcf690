"""Code that grows with the structure: blocks called as Functions from an MX step.

A block whose ``called()`` is True is evaluated once on MX (its ``mtimes`` become loops in C) and
called from the step; the rest of the diagram stays SX. Checked here: the called shape gives the
same results as the inlined one to round-off, its C grows about linearly with the network (the
inlined SX grows with the n² weights), and bad called blocks are refused with clear messages.
Sizes stay small (n <= 32): ``benchmarks/enn_scaling.py`` builds the large ones.
"""

import re

import casadi as ca
import numpy as np
import pytest

from toolkit.blocks import Constant, Gain
from toolkit.blocks.base import Block
from toolkit.codegen import DEFAULT_OPT_FLAGS, LOOP_OPT_FLAGS, default_opt_flags, generate_c
from toolkit.diagram import Diagram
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


# --------------------------------------------------------------------------- generic blocks
class Accumulator(Block):
    """y = k·(s + u) with s ← s + learn·u: a called block with a non-feedthrough input."""

    kind = "accumulator"

    def __init__(self, name, width=3, shape=True):
        super().__init__(name)
        self.shape = shape
        self.add_input("u", width)
        self.add_input("learn", 1)
        self.add_discrete_state("s", np.zeros(width))
        self.add_param("k", 2.0)
        self.add_output("y", width, depends_on=["u"])

    def called(self):
        return self.shape

    def output(self, ctx):
        return {"y": ctx.p["k"] * (ctx.xd["s"] + ctx.u["u"])}

    def update(self, ctx):
        return {"s": ctx.xd["s"] + ctx.u["learn"] * ctx.u["u"]}


def _loop_diagram(shape):
    """The learn input of the accumulator depends on its own output (through a gain): a block
    that must be called twice per sample (outputs first, next state after)."""
    d = Diagram("acc_loop", sample_time=0.1)
    d.add(Constant("src", [1.0, 2.0, 3.0]), Accumulator("acc", shape=shape),
          Gain("fb", np.array([[0.1, 0.0, 0.0]])))
    d.connect("src.y", "acc.u")
    d.connect("acc.y", "fb.u")
    d.connect("fb.y", "acc.learn")
    return d


@pytest.mark.parametrize("maker", [_loop_diagram])
def test_generic_called_block_equals_its_inlined_self(maker):
    inline, called = maker(False).flatten(), maker(True).flatten()
    assert called.step.is_a("MXFunction") and inline.step.is_a("SXFunction")
    assert default_opt_flags([called.step]) == LOOP_OPT_FLAGS
    a = simulate(inline, 20, progress=False)
    b = simulate(called, 20, progress=False)
    for name in a.names:
        np.testing.assert_allclose(b[name], a[name], rtol=1e-15, atol=0, err_msg=name)
    assert a["acc.y"][-1, 0] > a["acc.y"][0, 0]     # it did accumulate


class SxKernelAccumulator(Accumulator):
    """The same block giving its own Function (SX here; it could be an external C kernel)."""

    def function(self, dt, name):
        e = self.symbolic(dt)
        syms = {"t": e.t, **e.u, **e.xd, **e.p}
        return ca.Function(name, list(syms.values()), [*e.outputs.values(), *e.updates.values()],
                           list(syms), [*e.outputs, *e.updates], {"allow_duplicate_io_names": True})


def test_a_block_function_that_is_not_mx_is_generated_once_and_called(tmp_path):
    """The loop diagram calls the accumulator twice per sample (outputs, then next state): an SX
    Function is not expanded, so its C appears once and is called from two places."""
    d = _loop_diagram(True)
    d.blocks["acc"].__class__ = SxKernelAccumulator
    flat = d.flatten()
    reference = simulate(_loop_diagram(False).flatten(), 20, progress=False)
    result = simulate(flat, 20, progress=False)
    np.testing.assert_allclose(result["acc.y"], reference["acc.y"], rtol=1e-15, atol=0)
    source = generate_c([flat.step], "acc_loop", tmp_path).c_file.read_text()
    kernel = re.findall(r"^/\* acc_loop_1_SxKernelAccumulator:.*\n(?:static )?int (\w+)\(",
                        source, re.M)
    assert len(kernel) == 1                            # generated once ...
    assert source.count(f"if ({kernel[0]}(") == 2      # ... and called twice


def test_block_function_with_other_inputs_is_refused():
    class Misnamed(Accumulator):
        def function(self, dt, name):
            x = ca.MX.sym("x")
            return ca.Function(name, [x], [x])

    d = _loop_diagram(True)
    d.blocks["acc"].__class__ = Misnamed
    with pytest.raises(DiagramError, match=r"block 'acc': function\(\) must map \[\('t', 1\), "
                                           r"\('u', 3\), \('learn', 1\), \('s', 3\), \('k', 1\)\]"):
        d.flatten()


def test_block_function_that_hides_a_dependence_is_refused():
    class Leaky(SxKernelAccumulator):
        def function(self, dt, name):
            f = super().function(dt, name)
            args = [ca.SX.sym(n, f.numel_in(i)) for i, n in enumerate(f.name_in())]
            y, s = f(*args)
            return ca.Function(name, args, [y + args[2], s], f.name_in(), f.name_out(),
                               {"allow_duplicate_io_names": True})

    d = _loop_diagram(True)
    d.blocks["acc"].__class__ = Leaky
    with pytest.raises(DiagramError, match=r"output 'y' of function\(\) depends directly on "
                                           r"input\(s\) learn but declares depends_on=\['u'\]"):
        d.flatten()


def test_called_block_that_hides_a_dependence_is_refused():
    class Liar(Accumulator):
        def output(self, ctx):
            return {"y": ctx.u["u"] + ctx.u["learn"]}

    d = Diagram("liar", sample_time=0.1)
    d.add(Constant("src", [1.0, 2.0, 3.0]), Constant("l", 1.0), Liar("acc"))
    d.connect("src.y", "acc.u")
    d.connect("l.y", "acc.learn")
    with pytest.raises(DiagramError, match=r"block 'acc': output 'y' depends directly on "
                                           r"input\(s\) learn but declares depends_on=\['u'\]"):
        d.flatten()


def test_called_block_with_wrong_width_or_continuous_time_is_refused():
    class Wide(Accumulator):
        def update(self, ctx):
            return {"s": ca.vertcat(ctx.xd["s"], 0)}

    with pytest.raises(DiagramError, match=r"block 'acc': update\(\) gives discrete state 's' "
                                           r"shape \(4, 1\), declared width 3"):
        Wide("acc").function(0.1, "f")

    class Timed(Accumulator):
        continuous_time = True

    with pytest.raises(DiagramError, match="a continuous-time block cannot be called"):
        Timed("acc").function(0.1, "f")


def test_called_block_returning_sx_on_mx_is_refused():
    class SxOnly(Accumulator):
        def update(self, ctx):
            return {"s": ca.SX.zeros(3)}

    with pytest.raises(DiagramError, match=r"block 'acc': update\(\) value of discrete state 's' "
                                           r"on MX is not an MX expression or a number: SX"):
        SxOnly("acc").function(0.1, "f")
