"""Code that grows with the structure: blocks called as Functions from an MX step.

A block whose ``called()`` is True is evaluated once on MX (its ``mtimes`` become loops in C) and
called from the step; the rest of the diagram stays SX. Checked here: the called shape gives the
same results as the inlined one to round-off, its C grows about linearly with the network (the
inlined SX grows with the n² weights), and bad called blocks are refused with clear messages.
The robot's Elman networks as called blocks are tested in test_wr_code_shape.py (sizes n <= 32;
``benchmarks/enn_scaling.py`` builds the large ones).
"""

import re

import casadi as ca
import numpy as np
import pytest

from toolkit.blocks import Constant, Gain
from toolkit.blocks.base import Block
from toolkit.codegen import LOOP_OPT_FLAGS, default_opt_flags, generate_c
from toolkit.diagram import Diagram
from toolkit.errors import DiagramError
from toolkit.simulation import simulate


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


class RecurrentLayer(Block):
    """h ← tanh(W h + u), y = h: n² weights in one parameter, the shape of a network layer."""

    kind = "recurrent_layer"

    def __init__(self, name, n, shape):
        super().__init__(name)
        self.n, self.shape = n, shape
        self.add_input("u", n)
        self.add_discrete_state("h", np.zeros(n))
        self.add_param("W", np.full(n * n, 0.01))
        self.add_output("y", n, depends_on=[])

    def called(self):
        return self.shape

    def output(self, ctx):
        return {"y": ctx.xd["h"]}

    def update(self, ctx):
        weights = ca.reshape(ctx.p["W"], self.n, self.n)
        return {"h": ca.tanh(ca.mtimes(weights, ctx.xd["h"]) + ctx.u["u"])}


def _layer_diagram(n, shape):
    d = Diagram(f"layer{n}_{'called' if shape else 'inline'}", sample_time=0.1)
    d.add(Constant("src", np.linspace(-1.0, 1.0, n)), RecurrentLayer("layer", n, shape))
    d.connect("src.y", "layer.u")
    return d


def test_called_step_c_grows_with_the_structure_not_the_weights(tmp_path):
    """From 8 to 32 neurons the weights grow 16x. The called layer's C grows 1.5x (measured:
    8.8 to 13.2 kB, sizes in declarations), the inlined SX layer's C 7.7x (10.0 to 77.0 kB);
    both steps compute the same next state."""
    sizes = {}
    for shape in (True, False):
        for n in (8, 32):
            flat = _layer_diagram(n, shape).flatten()
            assert flat.step.is_a("SXFunction") == (not shape)
            sizes[shape, n] = generate_c([flat.step], f"layer{n}_{shape}",
                                         tmp_path).c_file.stat().st_size
    assert sizes[True, 32] / sizes[True, 8] < 2.0
    assert sizes[False, 32] / sizes[False, 8] > 5.0
    called, inline = (_layer_diagram(8, shape).flatten() for shape in (True, False))
    x = np.linspace(0.1, 0.8, 8)
    np.testing.assert_allclose(np.array(called.evaluate(0.0, x)[0]),
                               np.array(inline.evaluate(0.0, x)[0]), rtol=0, atol=1e-15)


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
