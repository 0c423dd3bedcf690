"""Compiled closed-loop simulation: agreement with SX evaluation, determinism, errors, chunks."""

import os
import re
import signal

import casadi as ca
import numpy as np
import pytest

import toolkit
from toolkit import Model
from toolkit.blocks.library import (Constant, Gain, Inport, Integrator, Outport, Saturation,
                                    Step, Sum, TimeFunction, UnitDelay)
from toolkit.blocks.plant import PlantBlock, PortSpec
from toolkit.diagram import Diagram
from toolkit.errors import FmiError, SimulationError
from toolkit.result import SimResult
from toolkit.simulation import compile_step, simulate, simulate_python, step_count

DT = 1e-3


def cart():
    """Mass on a spring and damper, pushed by a force."""
    m = Model("Cart")
    k = m.parameter("k", 4.0, unit="N/m", description="spring rate")
    c = m.parameter("c", 0.4, unit="N.s/m", description="damping")
    mass = m.parameter("mass", 2.0, unit="kg", min=0.0, description="mass")
    pos = m.state("pos", start=0.0, unit="m")
    vel = m.state("vel", start=0.0, unit="m/s")
    force = m.input("F", unit="N")
    m.der(pos, vel)
    m.der(vel, (force - k * pos - c * vel) / mass)
    m.output("pos_out", pos, unit="m")
    return m.finalize()


def servo() -> Diagram:
    """A sampled, saturated PD position loop around the cart, with a continuous disturbance."""
    d = Diagram("servo", DT)
    d.add(PlantBlock("plant", cart(), inputs={"F": ["F"]},
                     outputs={"pos": ["pos_out"], "q": PortSpec(["pos", "vel"], ("x", "v"))}),
          Step("ref", 0.2, 0.0, 1.0, unit="m"), Sum("err", "+-", unit="m"),
          Gain("kp", 30.0, unit="N"), UnitDelay("prev", 0.0, unit="m"), Sum("change", "+-"),
          Gain("kd", 5.0 / DT, unit="N"), Sum("pd", "++", unit="N"),
          Saturation("sat", -20.0, 20.0, unit="N"),
          TimeFunction("dist", lambda t: 0.5 * ca.sin(7 * t), unit="N", continuous_time=True),
          Sum("force", "++", unit="N", continuous_time=True), Outport("position", unit="m"))
    d.connect("ref.y", "err.u1")
    d.connect("plant.pos", "err.u2", "position.u")
    d.connect("err.y", "kp.u", "prev.u", "change.u1")
    d.connect("prev.y", "change.u2")
    d.connect("change.y", "kd.u")
    d.connect("kp.y", "pd.u1")
    d.connect("kd.y", "pd.u2")
    d.connect("pd.y", "sat.u")
    d.connect("sat.y", "force.u1")
    d.connect("dist.y", "force.u2")
    d.connect("force.y", "plant.F")
    return d


@pytest.fixture(scope="module")
def flat():
    return servo().flatten()


def test_compiled_simulation_equals_sx_evaluation(flat):
    n = 1500
    compiled = simulate(flat, n, progress=False)
    reference = simulate_python(flat, n)
    assert compiled.names == reference.names
    for name in compiled.names:
        np.testing.assert_allclose(compiled[name], reference[name], rtol=0, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(compiled.metadata["x_final"], reference.metadata["x_final"],
                               rtol=0, atol=1e-12)
    pos = compiled.component("plant.q", "x")
    # before the step at 0.2 s only the disturbance moves it; then it settles near
    # kp / (kp + k) = 30 / 34 of the 1 m step (proportional control against the spring)
    assert abs(pos[150]) < 0.01 and 0.85 < pos[-1] < 0.95
    assert np.max(np.abs(compiled["sat.y"])) == 20.0  # the saturation was active


def test_repeat_runs_are_bit_identical_whatever_the_chunking(flat):
    a = simulate(flat, 5000, progress=False)  # chunks grow from 1000
    b = simulate(flat, 5000, progress=False, chunk=7)
    for name in a.names:
        assert np.array_equal(a[name], b[name]), name
    assert a.metadata["x_final"] == b.metadata["x_final"]
    assert np.array_equal(a.time, b.time)


def test_compiled_external_step_equals_the_driver_loop_bitwise(flat):
    ext = compile_step(flat).external
    a = simulate(flat, 300, progress=False)
    b = simulate_python(flat, 300, function=ext)
    for name in a.names:
        assert np.array_equal(a[name], b[name]), name


def test_generated_c_is_byte_identical_and_compilation_cached(flat):
    first = compile_step(flat)
    again = compile_step(servo().flatten())
    assert again.code.digest == first.code.digest
    assert again.driver_c.read_bytes() == first.driver_c.read_bytes()
    assert again.library.cache_hit and again.library.path == first.library.path


def test_result_signals_units_labels_and_metadata(flat):
    res = simulate(flat, 50, progress=False, record={"Z": "plant.q", "F": "force.y",
                                                     "x_only": "plant.q.x", "y": "position"},
                   p={"kp.k": 10.0}, x0={"plant.x.vel": 0.5},
                   metadata={"scenario": {"name": "demo"}})
    assert res.names == ["Z", "F", "x_only", "y"]
    assert res.info["Z"].components == ("x", "v") and res.info["Z"].units == ("m", "m/s")
    assert res.info["F"].units == ("N",)
    assert res["Z"].shape == (50, 2) and res["x_only"].shape == (50, 1)
    np.testing.assert_array_equal(res["x_only"][:, 0], res["Z"][:, 0])
    np.testing.assert_array_equal(res["y"][:, 0], res["Z"][:, 0])
    np.testing.assert_allclose(res.time, np.arange(50) * DT, rtol=0, atol=0)
    md = res.metadata
    assert md["diagram"] == "servo" and md["sample_time"] == DT
    assert md["parameters"]["kp.k"] == 10.0 and md["parameters"]["plant.mass"] == 2.0
    assert md["x0"][flat.states.locate("plant.x.vel")[1]] == 0.5
    assert md["toolkit_version"] == toolkit.__version__
    assert md["scenario"] == {"name": "demo"} and md["interrupted"] is False
    assert md["integrator"] == "rk4" and md["n_steps"] == 50
    assert res["Z"][0].tolist() == [0.0, 0.5]  # the signal at t0 comes from x0


def test_default_record_holds_every_output_and_outport(flat):
    res = simulate(flat, 3, progress=False)
    assert res.names == flat.signals.names() + ["position"]


def test_duration_and_parameters_change_the_run(flat):
    base = simulate(flat, duration=0.5, progress=False, record=["plant.q"])
    assert len(base) == 500
    soft = simulate(flat, duration=0.5, progress=False, record=["plant.q"],
                    p={"plant.k": 40.0})
    assert not np.allclose(base["plant.q"], soft["plant.q"])


def test_external_inputs_per_sample():
    d = Diagram("accumulate", 0.5).add(Inport("rate", unit="m/s"), Integrator("i", unit="m"),
                                       Outport("total", unit="m"))
    d.connect("rate.y", "i.u")
    d.connect("i.y", "total.u")
    flat = d.flatten()
    rates = np.array([1.0, 2.0, -4.0, 0.5])
    res = simulate(flat, 4, u=rates[:, None], progress=False)
    np.testing.assert_array_equal(res["total"][:, 0], [0.0, 0.5, 1.5, -0.5])
    assert res.metadata["x_final"] == [-0.25]
    by_name = simulate(flat, 4, u={"rate": rates}, progress=False)
    np.testing.assert_array_equal(by_name["total"], res["total"])
    const = simulate(flat, 3, u=[2.0], progress=False)
    np.testing.assert_array_equal(const["total"][:, 0], [0.0, 1.0, 2.0])


def test_stateless_diagram_runs():
    d = Diagram("stateless", 0.1).add(Constant("c", [1.0, 2.0]), Gain("g", 3.0, width=2),
                                      Outport("o", 2))
    d.connect("c.y", "g.u")
    d.connect("g.y", "o.u")
    res = simulate(d.flatten(), 5, progress=False)
    assert res["o"].tolist() == [[3.0, 6.0]] * 5


def blow_up() -> Diagram:
    d = Diagram("blow_up", 0.01)
    d.add(TimeFunction("kick", lambda t: ca.if_else(t >= 0.05, ca.inf, 1.0)),
          Integrator("acc", 0.0, labels=("speed",)), UnitDelay("z"))
    d.connect("kick.y", "acc.u", "z.u")
    return d


@pytest.mark.parametrize("runner", [simulate, simulate_python])
def test_non_finite_state_names_step_time_and_state(runner):
    flat = blow_up().flatten()
    kwargs = {"progress": False} if runner is simulate else {}
    with pytest.raises(SimulationError, match=r"diagram blow_up: the state became non-finite in "
                                              r"step 5 \(t = 0.05 s -> 0.06 s\): acc.x.speed = "
                                              r"inf \(1 more non-finite\); check the parameters"
                       ) as err:
        runner(flat, 100, **kwargs)
    assert err.value.step == 5 and err.value.state == "acc.x.speed"
    partial = err.value.partial_result
    assert len(partial) == 6 and partial["acc.y"][-1, 0] == pytest.approx(0.05)


def test_progress_status_line_on_stderr(flat, capsys):
    simulate(flat, 10, progress=True)
    line = capsys.readouterr().err
    assert "servo: 10/10 samples (100.0 %)" in line and "done in" in line


def test_a_new_build_reports_its_stages_on_stderr(capsys):
    first = servo().flatten()
    simulate(first, 10, progress=True)
    err = capsys.readouterr().err
    assert re.search(r"servo: generating C for the step \([\d,]+ instructions\)\.\.\.", err)
    assert re.search(r"servo: compiling [\d,]+ kB of C \(cached by content\)\.\.\.", err)
    assert re.search(r"servo: step (compiled|found in the compile cache), [\d.]+ s", err)
    # a second flattening of the same diagram finds the library; a compiled step says nothing
    again = servo().flatten()
    simulate(again, 10, progress=True)
    assert "servo: step found in the compile cache" in capsys.readouterr().err
    simulate(again, 10, progress=True)
    assert "generating" not in capsys.readouterr().err


def test_progress_and_chunks(flat):
    seen, chunks = [], []
    res = simulate(flat, 2500, chunk=1000, progress=lambda done, total: seen.append((done, total)),
                   on_chunk=chunks.append, record=["plant.q"])
    assert seen == [(1000, 2500), (2000, 2500), (2500, 2500)]
    assert [len(c) for c in chunks] == [1000, 1000, 500]
    joined = type(res).concat(chunks)
    assert np.array_equal(joined["plant.q"], res["plant.q"])
    assert np.array_equal(joined.time, res.time)


def test_ctrl_c_stops_cleanly_between_chunks(flat):
    def interrupt(chunk):
        if chunk.time[0] == 0.0:
            os.kill(os.getpid(), signal.SIGINT)

    res = simulate(flat, 5000, chunk=1000, progress=False, on_chunk=interrupt)
    assert res.metadata["interrupted"] is True
    assert len(res) == 1000 and res.metadata["n_steps_done"] == 1000
    full = simulate(flat, 1000, progress=False)
    assert np.array_equal(res["plant.q"], full["plant.q"])


def test_step_count_of_a_duration_and_of_a_number_of_steps():
    assert step_count(1e-3, duration=0.5) == 500
    assert step_count(0.1, duration=0.3) == 3  # 0.3 / 0.1 = 2.9999999999999996: within 1e-9
    assert step_count(1e-3, np.int64(7)) == 7


@pytest.mark.parametrize("kwargs, message", [
    (dict(n_steps=3, duration=0.3), r"give exactly one of n_steps \(macro steps\) or duration"),
    (dict(), r"give exactly one of n_steps \(macro steps\) or duration"),
    (dict(duration=0.15), r"duration 0.15 s is not a whole number of macro steps of 0.1 s"),
    (dict(duration=float("inf")), r"duration inf s is too long: it would be more than 1e308 "
                                  r"macro steps of 0.1 s"),
    (dict(duration=1e17), r"duration 1e\+17 s is too long: it would be 1e\+18 macro steps of "
                          r"0.1 s, and a run counts at most 9.01e\+15"),
    (dict(duration=float("nan")), r"duration nan s is not a whole number of macro steps"),
    (dict(n_steps=2.0), r"n_steps must be an integer, got 2.0"),
    (dict(n_steps=True), r"n_steps must be an integer, got True"),
    (dict(n_steps=-1), r"a co-simulation needs at least one macro step, got -1"),
])
def test_step_count_errors_speak_of_the_caller_s_steps(kwargs, message):
    with pytest.raises(FmiError, match=message):
        step_count(0.1, **kwargs, error=FmiError, step_name="macro step",
                   run_name="a co-simulation")


def test_run_setting_errors(flat):
    with pytest.raises(SimulationError, match="give exactly one of n_steps"):
        simulate(flat, 10, duration=1.0, progress=False)
    with pytest.raises(SimulationError, match="duration 0.0105 s is not a whole number of samples "
                                              "of 0.001 s"):
        simulate(flat, duration=0.0105, progress=False)
    with pytest.raises(SimulationError, match="no signal 'plant.qq' \\(did you mean "
                                              "'plant.q'\\?\\)"):
        simulate(flat, 10, record=["plant.qq"], progress=False)
    with pytest.raises(SimulationError, match="initial state plant.x.pos = nan is not finite"):
        simulate(flat, 10, x0={"plant.x.pos": float("nan")}, progress=False)
    with pytest.raises(SimulationError, match="u: give 0 value\\(s\\) or an array of shape "
                                              "\\(10, 0\\)"):
        simulate(flat, 10, u=[1.0, 2.0], progress=False)
    with pytest.raises(SimulationError, match="chunk must be a positive number of samples"):
        simulate(flat, 10, chunk=0, progress=False)
    for engine in (simulate, simulate_python):
        with pytest.raises(SimulationError, match=r"t0 must be a finite start time in seconds, "
                                                  r"got nan"):
            engine(flat, 10, t0=float("nan"), **({"progress": False} if engine is simulate
                                                 else {}))
    with pytest.raises(SimulationError, match="at least one sample, got 0"):
        simulate(flat, 0, progress=False)


def test_result_files_that_are_damaged_or_not_results_are_named(tmp_path):
    result = SimResult(np.arange(4.0), {"a": np.ones(4)}, {}, {})
    whole = result.save(tmp_path / "run.npz").read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(SimulationError, match=rf"{re.escape(str(truncated))}: cannot read "
                                              "result file"):
        SimResult.load(truncated)
    other = tmp_path / "notes.npz"
    other.write_text("not a result")
    with pytest.raises(SimulationError, match=rf"{re.escape(str(other))}: not a result file "
                                              r"\(.npz written by SimResult.save\)"):
        SimResult.load(other)


def test_numpy_scalars_in_metadata_are_saved_as_plain_values(tmp_path):
    meta = {"n_steps": np.int64(4), "done": np.bool_(True), "gains": np.array([1.5, 2.0])}
    path = SimResult(np.arange(4.0), {"a": np.ones(4)}, {}, meta).save(tmp_path / "run")
    assert SimResult.load(path).metadata == {"n_steps": 4, "done": True, "gains": [1.5, 2.0]}
    with pytest.raises(SimulationError, match=r"metadata cannot be saved: object .* is not "
                                              "JSON serializable"):
        SimResult(np.arange(4.0), {"a": np.ones(4)}, {}, {"o": object()}).save(tmp_path / "x")
    assert not (tmp_path / "x.npz").exists()
