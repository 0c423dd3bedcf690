"""Diagram wiring, its errors, the connection table, the SVG picture, and flatten() semantics."""

import re

import casadi as ca
import numpy as np
import pytest

from toolkit.blocks.base import Block
from toolkit.blocks.library import (Constant, Gain, Inport, Integrator, Mux, Outport, Step,
                                    Sum, UnitDelay)
from toolkit.diagram import Diagram
from toolkit.errors import DiagramError, SimulationError


def chain(dt=0.1) -> Diagram:
    """constant -> gain -> integrator -> outport."""
    d = Diagram("chain", dt)
    d.add(Constant("c", 1.5, unit="m/s"), Gain("g", 2.0, unit="m/s", input_unit="m/s"),
          Integrator("i", 0.25, unit="m"), Outport("pos", unit="m"))
    d.connect("c.y", "g.u")
    d.connect("g.y", "i.u")
    d.connect("i.y", "pos.u")
    return d


def delay_loop() -> Diagram:
    """A discrete loop y = c - z^-1 y (through a UnitDelay: legal)."""
    d = Diagram("delay_loop", 1.0)
    d.add(Constant("c", 3.0), Sum("s", "+-"), UnitDelay("z", 1.0))
    d.connect("c.y", "s.u1")
    d.connect("z.y", "s.u2")
    d.connect("s.y", "z.u")
    return d


# ------------------------------------------------------------------------------ wiring errors
def test_unknown_block_suggests_the_close_name():
    d = chain()
    with pytest.raises(DiagramError, match="connect\\('gg.y', 'i.u'\\): unknown block 'gg' "
                                           "\\(did you mean 'g'\\?\\); the diagram's blocks are "
                                           "c, g, i, pos"):
        d.connect("gg.y", "i.u")


def test_unknown_port_suggests_the_close_name():
    d = chain()
    with pytest.raises(DiagramError, match="block 'g' \\(Gain\\) has no output 'yy' \\(did you "
                                           "mean 'y'\\?\\); its outputs are y"):
        d.connect("g.yy", "i.u")


def test_connecting_from_an_input_explains_the_direction():
    d = chain()
    with pytest.raises(DiagramError, match="has no output 'u'; 'u' is an input: a connection goes "
                                           "from an output to an input"):
        d.connect("g.u", "i.u")


def test_bad_endpoint_syntax_and_slices():
    d = chain()
    with pytest.raises(DiagramError, match="'g' is not an endpoint; write 'block.port'"):
        d.connect("g", "i.u")
    with pytest.raises(DiagramError, match="slice \\[0:3\\] is out of range for c.y, which is 1 "
                                           "wide"):
        d.connect("c.y[0:3]", "i.u")


def test_width_mismatch():
    d = Diagram("w", 0.1).add(Constant("c", [1.0, 2.0, 3.0]), Gain("g", 1.0, width=2))
    with pytest.raises(DiagramError, match="width mismatch: c.y is 3 wide, g.u is 2 wide; connect "
                                           "a slice"):
        d.connect("c.y", "g.u")
    d.connect("c.y[1:3]", "g.u")  # a slice of the right width is fine
    assert str(d.connections[0]) == "c.y[1:3] -> g.u"


def test_input_driven_twice():
    d = chain()
    d.add(Constant("other", 1.0))
    with pytest.raises(DiagramError, match="input i.u is driven twice: i.u is already driven by "
                                           "g.y; an input takes exactly one source"):
        d.connect("other.y", "i.u")


def test_a_piece_overlapping_several_names_the_one_connected_first():
    d = Diagram("pieces", 0.1).add(Constant("a", [1.0, 2.0]), Constant("b", [3.0, 4.0]),
                                   Constant("c", [5.0, 6.0]), Outport("o", 4))
    d.connect("a.y", "o.u[2:4]")
    d.connect("b.y", "o.u[0:2]")
    with pytest.raises(DiagramError, match=re.escape(
            "input o.u[1:3] is driven twice: o.u[2:4] is already driven by a.y")):
        d.connect("c.y", "o.u[1:3]")
    assert [str(c) for c in d.drivers("o", "u")] == ["b.y -> o.u[0:2]", "a.y -> o.u[2:4]"]
    d.check()  # the refused wire left nothing behind


class _CountedPasses(list):
    """A list of connections that counts the passes made over it."""

    passes = 0

    def __iter__(self):
        self.passes += 1
        return super().__iter__()


def test_wiring_checking_and_flattening_make_a_fixed_number_of_passes_over_the_wires(tmp_path):
    """No per-connection or per-input scan of the connections (it made wiring quadratic)."""
    d = Diagram("many", 1e-3)
    copies = 40
    for k in range(copies):
        d.add(Constant(f"r{k}", 1.0), Sum(f"e{k}", "+-"), Gain(f"g{k}", 2.0), Integrator(f"x{k}"))
    d.connections = _CountedPasses(d.connections)
    for k in range(copies):
        d.connect(f"r{k}.y", f"e{k}.u1")
        d.connect(f"e{k}.y", f"g{k}.u")
        d.connect(f"g{k}.y", f"x{k}.u")
        d.connect(f"x{k}.y", f"e{k}.u2")
    assert len(d.connections) == 4 * copies
    assert d.connections.passes == 0  # connect() looks up the input's wires, scans none
    for what in (d.check, d.connection_table, lambda: d.render_svg(tmp_path / "many.svg"),
                 d.flatten):
        d.connections.passes = 0
        what()
        assert d.connections.passes <= 8, what  # a scan per wire or input: 120 or more


def test_graph_walks_strong_components_longest_paths_and_the_cycle_of_a_back_edge():
    from toolkit.graph import depth_first, longest_paths, on_path, strong_components

    graph = {"a": ["b"], "b": ["c"], "c": ["a", "d"], "d": ["e"], "e": ["d"], "f": []}
    comp = strong_components(graph)
    assert comp["a"] == comp["b"] == comp["c"] != comp["d"] == comp["e"] != comp["f"]
    assert longest_paths({"a": ["b", "c"], "b": ["c"], "c": [], "d": ["c"]}) == {
        "a": 0, "b": 1, "c": 2, "d": 0}
    cycles = [path[on_path(path, dst):] for kind, _, dst, path in depth_first(graph, graph)
              if kind == "back"]
    assert cycles == [["a", "b", "c"], ["d", "e"]]


def test_duplicate_block_name():
    d = chain()
    with pytest.raises(DiagramError, match="duplicate block name 'g' \\(a Gain is already called "
                                           "that\\)"):
        d.add(Gain("g", 3.0))


def test_unconnected_inputs_are_all_listed():
    d = Diagram("open", 0.1).add(Sum("s", "++"), Mux("m", [2, 1]), Constant("c", [1.0, 2.0]))
    d.connect("c.y", "m.u1")
    d.connect("c.y[0]", "s.u1")
    with pytest.raises(DiagramError) as err:
        d.check()
    msg = str(err.value)
    assert msg.startswith("diagram 'open' has 2 problems:")
    assert "input s.u2 is not connected; connect an output to it, e.g. d.connect(" in msg
    assert "input m.u2 is not connected" in msg


def test_partially_connected_input_names_the_components():
    d = Diagram("part", 0.1).add(Constant("c", 1.0), Gain("g", 1.0, width=3),
                                 Outport("o", 3))
    d.connect("c.y", "g.u[1]")
    d.connect("g.y", "o.u")
    with pytest.raises(DiagramError, match="input g.u: component\\(s\\) 0, 2 are not connected"):
        d.check()


def test_algebraic_loop_through_two_gains_is_reported_with_its_path():
    d = Diagram("loop", 0.1).add(Gain("a", 0.5), Gain("b", 0.5))
    d.connect("a.y", "b.u")
    d.connect("b.y", "a.u")
    with pytest.raises(DiagramError, match=re.escape(
            "diagram 'loop': algebraic loop a.y -> b.u -> b.y -> a.u -> a.y: every output on it "
            "depends directly on the input before it; break it with a UnitDelay")):
        d.check()


def test_loop_through_unit_delay_is_not_algebraic():
    d = delay_loop()
    d.check()
    assert d.algebraic_loops() == []


class _TwoOutputs(Block):
    """One output with feedthrough, one without: a loop through the second is legal."""

    kind = "TwoOutputs"

    def __init__(self, name):
        super().__init__(name)
        self.add_input("u")
        self.add_discrete_state("x", 0.0)
        self.add_output("direct", depends_on=["u"])
        self.add_output("held", depends_on=[])

    def output(self, ctx):
        return {"direct": 2 * ctx.u["u"], "held": ctx.xd["x"]}

    def update(self, ctx):
        return {"x": ctx.u["u"] + 1}


def test_loop_detection_is_per_port_not_per_block():
    d = Diagram("ports", 1.0).add(_TwoOutputs("b"), Gain("g", 3.0), Outport("o"))
    d.connect("b.held", "g.u")
    d.connect("g.y", "b.u")
    d.connect("b.direct", "o.u")
    d.check()  # per block this would look like a loop b -> g -> b
    flat = d.flatten()
    x1, y, sig = flat.evaluate(0.0, [5.0])
    # held = 5, g = 15, direct = 30, x_next = 16
    assert x1.tolist() == [16.0] and y.tolist() == [30.0]
    d2 = Diagram("ports2", 1.0).add(_TwoOutputs("b"), Gain("g", 3.0))
    d2.connect("b.direct", "g.u")
    d2.connect("g.y", "b.u")
    with pytest.raises(DiagramError, match="algebraic loop b.direct -> g.u -> g.y -> b.u"):
        d2.check()


def test_diagram_settings_are_checked():
    with pytest.raises(DiagramError, match="sample_time must be a positive number of seconds, "
                                           "got 0"):
        Diagram("d", 0)
    with pytest.raises(DiagramError, match="unknown integrator 'rk5'; choose one of rk4, euler "
                                           "\\(did you mean 'rk4'\\?\\)"):
        Diagram("d", 0.1, integrator="rk5")
    with pytest.raises(DiagramError, match="diagram name 'my diagram' is not a legal identifier"):
        Diagram("my diagram", 0.1)
    with pytest.raises(DiagramError, match="diagram name 'loop__a' has a double or trailing "
                                           "underscore"):
        Diagram("loop__a", 0.1)
    with pytest.raises(DiagramError, match="diagram name 'sin' clashes with a C library or CasADi "
                                           "name in the generated code; choose another"):
        Diagram("sin", 0.1)
    with pytest.raises(DiagramError, match="diagram name 'jac' clashes with a C library or CasADi "
                                           "name"):
        Diagram("jac", 0.1)
    with pytest.raises(DiagramError, match="substeps must be a positive integer, got 0"):
        Diagram("d", 0.1, substeps=0)


# ------------------------------------------------------------------------------------ display
def test_connection_table_lists_blocks_connections_units_and_unused_outputs():
    d = chain()
    d.add(Step("spare", 1.0, unit="m"))
    table = d.connection_table()
    lines = table.splitlines()
    assert lines[0] == ("diagram chain (sample time 0.1 s, rk4 x 1): 5 blocks, 3 connections")
    assert re.search(r"^g\s+Gain\s+function\s+u\[1\]\s+y\[1\]$", table, re.M)
    assert re.search(r"^i\s+Integrator\s+continuous\s+u\[1\]\s+y\[1\]$", table, re.M)
    assert re.search(r"^c\.y\s+g\.u\s+1\s+m/s -> m/s$", table, re.M)
    assert re.search(r"^i\.y\s+pos\.u\s+1\s+m -> m$", table, re.M)
    assert lines[-1] == "unconnected outputs (recorded, not wired): spare.y"


def test_connection_table_wraps_long_port_lists():
    d = Diagram("wide", 0.1).add(Sum("many", "+" * 12))
    rows = [line for line in d.connection_table().splitlines() if "u1[1]" in line or
            "u12[1]" in line]
    assert rows[0].startswith("many") and rows[1].lstrip().startswith("u")
    assert all(len(line) < 90 for line in d.connection_table().splitlines())


def test_connection_table_flags_unit_mismatch():
    d = Diagram("u", 0.1).add(Constant("c", 1.0, unit="N"), Outport("o", unit="m"))
    d.connect("c.y", "o.u")
    assert "N -> m  (units differ)" in d.connection_table()


def test_svg_shows_every_block_and_connection(tmp_path):
    d = delay_loop()
    d.add(Outport("out"))
    d.connect("s.y", "out.u")
    path = d.render_svg(tmp_path / "loop.svg")
    svg = path.read_text()
    assert svg.startswith("<svg xmlns=\"http://www.w3.org/2000/svg\"")
    for name, blk in d.blocks.items():
        assert f'data-name="{name}" data-kind="{blk.kind}"' in svg
        assert f">{name}</text>" in svg
    for c in d.connections:
        assert f"<title>{c.src} -&gt; {c.dst}</title>" in svg
    assert svg.count('class="wire feedback"') == 1  # z.y -> s.u2 closes the loop
    assert d.render_svg(tmp_path / "again.svg").read_text() == svg  # deterministic


# ------------------------------------------------------------------------------------ flatten
def test_flatten_layouts_are_named():
    flat = chain().flatten()
    assert flat.step.name() == "chain"
    assert flat.step.name_in() == ["t", "x", "u", "p"]
    assert flat.step.name_out() == ["x_next", "y", "signals"]
    assert flat.states.names() == ["i.x"] and flat.x0.tolist() == [0.25]
    assert flat.params.names() == ["c.value", "g.k"] and flat.p0.tolist() == [1.5, 2.0]
    assert flat.signals.names() == ["c.y", "g.y", "i.y"]
    assert flat.outputs.names() == ["pos"] and flat.nu == 0
    assert flat.signals["i.y"].units == ("m",)


def test_flatten_chain_equals_hand_composed_step():
    flat = chain(dt=0.1).flatten()
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, t = rng.normal(size=1), rng.uniform(0, 10)
        c, k = rng.normal(size=2)
        x_next, y, sig = flat.evaluate(t, x, p=[c, k])
        # a held constant input integrates exactly: x + dt * k * c
        np.testing.assert_allclose(x_next, x + 0.1 * k * c, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(y, x)  # y_k comes from x_k
        np.testing.assert_allclose(sig, [c, k * c, x[0]], rtol=0, atol=1e-15)


def test_flatten_delay_loop_equals_hand_composed_step():
    flat = delay_loop().flatten()
    x = flat.x0.copy()
    for _ in range(4):
        x_next, _, sig = flat.evaluate(0.0, x)
        assert sig.tolist() == [3.0, 3.0 - x[0], x[0]]
        assert x_next.tolist() == [3.0 - x[0]]
        x = x_next


def test_flatten_rejects_a_block_that_lies_about_feedthrough():
    class Liar(Block):
        def __init__(self, name):
            super().__init__(name)
            self.add_input("u")
            self.add_output("y", depends_on=[])

        def output(self, ctx):
            return {"y": ctx.u["u"] * 2}

    d = Diagram("lie", 0.1).add(Constant("c", 1.0), Liar("liar"), Outport("o"))
    d.connect("c.y", "liar.u")
    d.connect("liar.y", "o.u")
    d.check()  # the wiring itself is fine
    with pytest.raises(DiagramError, match="'liar': output 'y' depends directly on input\\(s\\) u "
                                           "but declares depends_on=\\[\\]"):
        d.flatten()


def test_flatten_inports_are_external_inputs():
    d = Diagram("io", 0.5).add(Inport("force", 2, default=[1.0, 0.0], unit="N"),
                              Integrator("v", 0.0, width=2, unit="m/s"),
                              Outport("vel", 2, unit="m/s"))
    d.connect("force.y", "v.u")
    d.connect("v.y", "vel.u")
    flat = d.flatten()
    assert flat.inputs.names() == ["force"] and flat.u0.tolist() == [1.0, 0.0]
    x_next, y, sig = flat.evaluate(0.0, [0.0, 1.0], u=[2.0, -4.0])
    assert x_next.tolist() == [1.0, -1.0] and y.tolist() == [0.0, 1.0]
    assert sig.tolist() == [2.0, -4.0, 0.0, 1.0]  # force.y then v.y


def test_layout_overrides_by_name_component_and_index():
    d = Diagram("ov", 0.1).add(Integrator("i", [0.0, 0.0], labels=("a", "b")),
                               UnitDelay("z", [0.0, 0.0]), Constant("c", [0.0, 0.0]))
    d.connect("c.y", "i.u", "z.u")
    flat = d.flatten()
    assert flat.states.component_names() == ["i.x.a", "i.x.b", "z.x[0]", "z.x[1]"]
    x0 = flat.initial_state({"i.x.b": 2.0, "z.x[1]": 3.0})
    assert x0[flat.states.locate("i.x.b")[1]] == 2.0
    assert x0[flat.states.locate("z.x[1]")[1]] == 3.0
    assert flat.parameter_vector({"c.value": [1.0, 2.0]}).tolist() == [1.0, 2.0]
    with pytest.raises(SimulationError, match="no parameter 'c.valeu' \\(did you mean 'c.value'"
                                              "\\?\\)"):
        flat.parameter_vector({"c.valeu": 1.0})
    with pytest.raises(SimulationError, match="state 'i.x' has no component 'c'"):
        flat.initial_state({"i.x.c": 1.0})
    with pytest.raises(SimulationError, match="parameter 'c.value' is 2 wide, got 1 value"):
        flat.parameter_vector({"c.value": 1.0})


# ---------------------------------------------------------------------- continuous semantics
def oscillator(dt, integrator="rk4", substeps=1, continuous_gain=True) -> Diagram:
    """x'' = -w^2 x from two integrators and a gain (w = 2 rad/s), x(0) = 1."""
    d = Diagram("osc", dt, integrator=integrator, substeps=substeps)
    d.add(Integrator("vel", 0.0, unit="m/s"), Integrator("pos", 1.0, unit="m"),
          Gain("spring", -4.0, continuous_time=continuous_gain))
    d.connect("vel.y", "pos.u")
    d.connect("pos.y", "spring.u")
    d.connect("spring.y", "vel.u")
    return d


def _final_position(d: Diagram, duration: float) -> float:
    flat = d.flatten()
    x = flat.x0.copy()
    for k in range(int(round(duration / flat.sample_time))):
        x = flat.evaluate(k * flat.sample_time, x)[0]
    return float(x[flat.states.locate("pos.x")[1]])


def test_rk4_integrator_chain_matches_analytic_with_fourth_order_convergence():
    exact = np.cos(2.0 * 2.0)
    err = [abs(_final_position(oscillator(h), 2.0) - exact) for h in (0.02, 0.01)]
    assert err[1] < 2e-8
    assert 13 < err[0] / err[1] < 19  # halving the step divides the error by ~2^4


def test_euler_converges_first_order_and_substeps_equal_smaller_samples():
    exact = np.cos(2.0 * 2.0)
    err = [abs(_final_position(oscillator(h, "euler"), 2.0) - exact) for h in (0.002, 0.001)]
    assert 1.8 < err[0] / err[1] < 2.2
    fine = _final_position(oscillator(0.005), 1.0)
    sub = _final_position(oscillator(0.01, substeps=2), 1.0)
    assert abs(fine - sub) < 1e-13


def test_integrator_chain_without_gain_is_exact():
    d = Diagram("poly", 0.1).add(Constant("one", 1.0), Integrator("a"), Integrator("b"),
                                 Integrator("c"))
    d.connect("one.y", "a.u")
    d.connect("a.y", "b.u")
    d.connect("b.y", "c.u")
    flat = d.flatten()
    x = flat.x0.copy()
    for k in range(10):
        x = flat.evaluate(0.1 * k, x)[0]
    np.testing.assert_allclose(x, [1.0, 0.5, 1.0 / 6.0], rtol=1e-14)  # t, t^2/2, t^3/6


def test_sampled_block_between_continuous_blocks_is_held():
    flat = oscillator(0.1, continuous_gain=False).flatten()
    vel, pos = 0.3, 0.7
    x = np.zeros(2)
    x[flat.states.locate("vel.x")[1]] = vel
    x[flat.states.locate("pos.x")[1]] = pos
    x_next = flat.evaluate(0.0, x)[0]
    # vel' = -4 pos_k (held); pos' = vel(t), integrated exactly by RK4
    vel1 = vel - 4 * pos * 0.1
    pos1 = pos + vel * 0.1 - 4 * pos * 0.1 ** 2 / 2
    np.testing.assert_allclose([x_next[flat.states.locate("vel.x")[1]],
                                x_next[flat.states.locate("pos.x")[1]]], [vel1, pos1],
                               rtol=0, atol=1e-15)


def test_continuous_time_block_with_discrete_state_is_rejected():
    z = UnitDelay("z")
    z.continuous_time = True
    d = Diagram("mixed", 0.1).add(Constant("c", 1.0), z)
    d.connect("c.y", "z.u")
    with pytest.raises(DiagramError, match="block 'z' is marked continuous_time but has discrete "
                                           "states x"):
        d.check()


def test_flatten_has_no_free_symbols_and_deterministic_expressions():
    a, b = oscillator(0.01).flatten(), oscillator(0.01).flatten()
    assert not a.step.has_free()
    assert a.step.n_instructions() == b.step.n_instructions()
    x = np.array([0.1, 0.9])
    assert np.array_equal(a.evaluate(0.3, x)[0], b.evaluate(0.3, x)[0])


def test_free_symbol_in_block_is_named():
    stray = ca.SX.sym("stray")

    class Leaky(Block):
        def __init__(self, name):
            super().__init__(name)
            self.add_output("y")

        def output(self, ctx):
            return {"y": stray}

    d = Diagram("leak", 0.1).add(Leaky("leaky"))
    with pytest.raises(DiagramError, match="'leaky': output\\(\\) uses symbol\\(s\\) stray"):
        d.flatten()
