"""Sensitivities of a run (toolkit.sensitivity): AD through the compiled loop against finite
differences of plain simulations, forward against adjoint, checkpointing, cost counts, errors."""

import numpy as np
import pytest

from toolkit import Model
from toolkit.blocks import Constant, Gain, Integrator, PlantBlock, Product, Saturation, Sum
from toolkit.diagram import Diagram
from toolkit.errors import SensitivityError
from toolkit.sensitivity import (Run, RunDerivatives, nonsmooth_operations, parse_metric,
                                 select_parameters, sensitivity)
from toolkit.simulation import simulate

SMOOTH_METRICS = ["ise(e.y[0])", "iae(e.y[0], eps=0.05)", "final(plant.pos)",
                  "softmin(e.y[0], beta=5)", "pnorm(K.y, p=6)", "integral(K.y, start=0.5)",
                  "softpeak(plant.vel, beta=4)"]
PARAMETERS = ["K.k", "plant.m", "plant.c", "plant.s", "r.value[0]"]


def mass_spring_damper():
    m = Model("MassSpringDamper")
    mass, c, s = m.parameter("m", 1.0), m.parameter("c", 0.4), m.parameter("s", 2.0)
    x, v = m.state("x", start=0.2), m.state("v")
    f = m.input("f")
    m.der(x, v)
    m.der(v, (f - c * v - s * x) / mass)
    return m.finalize()


def servo(limit=None):
    """PD position control of a mass–spring–damper: e = r − (x, v), f = K e (optionally limited)."""
    d = Diagram("msd_servo", 0.01)
    plant = PlantBlock("plant", mass_spring_damper(), inputs={"f": ["f"]},
                       outputs={"pos": ["x"], "vel": ["v"], "state": ["x", "v"]})
    d.add(plant, Constant("r", [1.0, 0.0]), Sum("e", "+-", width=2),
          Gain("K", [[6.0, 2.5]]))
    d.connect("r.y", "e.u1")
    d.connect("plant.state", "e.u2")
    d.connect("e.y", "K.u")
    if limit is None:
        d.connect("K.y", "plant.f")
    else:
        d.add(Saturation("limit", -limit, limit))
        d.connect("K.y", "limit.u")
        d.connect("limit.y", "plant.f")
    return d


@pytest.fixture(scope="module")
def run():
    return Run.of(servo().flatten(), duration=3.0)


def plain_values(run, metrics, p):
    """The metrics from a plain simulation (toolkit.simulate), independent of the AD loops."""
    parsed = [parse_metric(m) for m in metrics]
    res = simulate(run.flat, run.n_steps, x0=run.x0, p=p, progress=False,
                   record={m.signal: m.signal for m in parsed})
    return np.array([m.evaluate(res[m.signal], run.flat.sample_time, res.time)[0]
                     for m in parsed])


def test_gradients_match_central_differences(run):
    sel = select_parameters(run.flat, PARAMETERS)
    fwd = sensitivity(run, SMOOTH_METRICS, PARAMETERS, mode="forward")
    adj = sensitivity(run, SMOOTH_METRICS, PARAMETERS, mode="adjoint")
    assert np.allclose(fwd.values, plain_values(run, SMOOTH_METRICS, run.p), rtol=1e-12)
    fd = np.zeros_like(fwd.gradient)
    for j, i in enumerate(sel.index):
        h = 1e-5 * max(1.0, abs(run.p[i]))
        up, down = run.p.copy(), run.p.copy()
        up[i] += h
        down[i] -= h
        fd[:, j] = (plain_values(run, SMOOTH_METRICS, up)
                    - plain_values(run, SMOOTH_METRICS, down)) / (2 * h)
    scale = np.maximum(np.abs(fd), 1e-3 * np.abs(fd).max(axis=1, keepdims=True))
    for result in (fwd, adj):
        assert np.max(np.abs(result.gradient - fd) / scale) <= 1e-5
    assert np.max(np.abs(fwd.gradient - adj.gradient)
                  / np.maximum(np.abs(adj.gradient), 1e-12)) <= 1e-10


def test_checkpointing_gives_the_same_gradient_and_recomputes_the_segments(run):
    full = RunDerivatives(run, ["ise(e.y[0])"], ["K.k"], stride=1)
    ck = RunDerivatives(run, ["ise(e.y[0])"], ["K.k"], stride=17)
    _, _, g1, _ = full.evaluate([{0: 1.0}], mode="adjoint")
    _, _, g2, _ = ck.evaluate([{0: 1.0}], mode="adjoint")
    assert np.allclose(g1, g2, rtol=1e-13, atol=0)
    n = run.n_steps
    assert (full.counts.step, full.counts.adjoint) == (n, n)
    segments = -(-n // 17)
    assert (ck.counts.step, ck.counts.adjoint) == (2 * n - segments, n)


def decay_with_many_rates(n):
    """dx/dt = −(Σ_i k_i c_i) x: n runtime parameters (the 1 × n gain K.k) on one state."""
    d = Diagram(f"decay_{n}_rates", 0.01, integrator="euler")
    d.add(Integrator("x", 1.0), Constant("c", np.ones(n)),
          Gain("K", np.linspace(1.0, 2.0, n)[None, :] / n, continuous_time=True),
          Product("kx", "**", continuous_time=True), Gain("neg", -1.0, continuous_time=True))
    d.connect("c.y", "K.u")
    d.connect("K.y", "kx.u1")
    d.connect("x.y", "kx.u2")
    d.connect("kx.y", "neg.u")
    d.connect("neg.y", "x.u")
    return d


def test_adjoint_cost_is_a_small_multiple_of_a_run_whatever_the_parameter_count():
    run = Run.of(decay_with_many_rates(100).flatten(), duration=1.0)
    n = run.n_steps
    costs = {}
    for count in (1, 100):
        names = [f"K.k[{i}]" for i in range(count)]
        eng = RunDerivatives(run, ["ise(x.y)"], names)
        _, _, grad, mode = eng.evaluate([{0: 1.0}], mode="adjoint")
        assert mode == "adjoint" and grad.shape == (1, count)
        lib = run.flat.cache[("sensitivity", "adjoint", ())]
        step, adjoint = lib.instructions("step"), lib.instructions("adjoint")
        # operations executed by the gradient / by one plain run of the same steps
        costs[count] = (eng.counts.step * step + eng.counts.adjoint * adjoint) / (n * step)
        assert eng.counts.step == n and eng.counts.adjoint == n and eng.counts.tangent == 0
    assert costs[1] == costs[100]
    assert costs[100] <= 6.0
    # the forward mode pays per parameter: one tangent step per sample and block of directions
    names = [f"K.k[{i}]" for i in range(16)]
    eng = RunDerivatives(run, ["ise(x.y)"], names)
    _, _, grad_fwd, _ = eng.evaluate([{0: 1.0}], mode="forward")
    assert eng.counts.tangent == n * 2  # two blocks of 8 directions
    adj = RunDerivatives(run, ["ise(x.y)"], names).evaluate([{0: 1.0}], mode="adjoint")[2]
    assert np.allclose(grad_fwd, adj, rtol=1e-10, atol=0)


def test_subgradient_of_the_peak_is_the_derivative_at_the_peak_sample(run):
    peak = sensitivity(run, "peak(K.y)", ["K.k"], mode="adjoint")
    res = simulate(run.flat, run.n_steps, p=run.p, record=["K.y", "e.y"], progress=False)
    k_star = int(np.argmax(np.abs(res["K.y"][:, 0])))
    assert k_star == 0  # the step command peaks at once: dF/dK = e at the first sample
    assert np.allclose(peak.gradient[0], np.sign(res["K.y"][0, 0]) * res["e.y"][0], rtol=1e-12)
    assert "subgradient" in peak.metrics[0].note()


def test_nonsmooth_blocks_are_named():
    found = nonsmooth_operations(servo(limit=3.0))
    assert list(found) == ["limit"] and found["limit"] == {"min/max": 2}
    assert nonsmooth_operations(servo()) == {}
    run = Run.of(servo(limit=3.0).flatten(), duration=1.0)
    text = sensitivity(run, "ise(e.y[0])", ["K.k"], diagram=servo(limit=3.0)).smoothness_text()
    assert "limit (min/max x2)" in text and "subgradient" in text


def test_table_ranks_by_relative_sensitivity(run):
    sens = sensitivity(run, "ise(e.y[0])", PARAMETERS)
    rel = np.abs(sens.relative()[0])
    lines = sens.table().splitlines()
    ranked = [line.split()[0] for line in lines[2:]]
    assert ranked == [sens.parameters[j] for j in np.argsort(-rel, kind="stable")]
    assert lines[0].startswith("ise(e.y[0]) = ")


@pytest.mark.parametrize("names, message", [
    (["K.kk"], r"no parameter 'K.kk' \(did you mean 'K.k'\?\)"),
    (["nothing.k"], r"no parameter 'nothing.k'"),
    (["e.signs"], r"'e.signs' is not a runtime parameter .* structural \(compiled into the step"),
    (["plant.state"], r"'plant.state' is a signal of diagram msd_servo, not a runtime parameter"),
    (["plant.x"], r"'plant.x' is a state of diagram msd_servo"),
    ([], r"no parameters chosen"),
    (["K.k", "K.k[0]"], r"'K.k\[0\]' is chosen twice"),
])
def test_bad_parameters_are_one_line_errors(run, names, message):
    with pytest.raises(SensitivityError, match=message) as info:
        select_parameters(run.flat, names)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("metric, message", [
    ("isee(e.y)", r"unknown kind 'isee' \(did you mean 'ise'\?\)"),
    ("ise(e.why)", r"metric ise\(e.why\): .*no signal"),
    ("softmin(e.y, bta=3)", r"'bta=3' is not an option of softmin \(did you mean 'beta'\?\)"),
    ("ise e.y", r"write KIND\(SIGNAL"),
    ("final(e.y)", r"final needs one component"),
    ("peak(K.y, start=9)", r"no sample lies in \[start, stop\)"),
])
def test_bad_metrics_are_one_line_errors(run, metric, message):
    with pytest.raises(SensitivityError, match=message) as info:
        sensitivity(run, metric, ["K.k"])
    assert "\n" not in str(info.value)


def test_cli_prints_the_ranked_table_and_writes_the_chart(tmp_path, capsys):
    from toolkit.cli import main

    here = f"{__file__}:servo"
    args = ["sensitivity", here, "--duration", "3", "--metric", "ise(e.y[0])", "--metric",
            "softmin(e.y[0], beta=5)", "--wrt", "K.k,plant.m", "--no-progress"]
    assert main(args + ["--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ise(e.y[0]) = ") and "p/J dJ/dp" in out and "K.k[1]" in out
    assert (tmp_path / "msd_servo_ise_e_y_0.png").stat().st_size > 0
    assert (tmp_path / "msd_servo_softmin_e_y_0___beta_5.png").stat().st_size > 0
    assert main(args[:-3] + ["--wrt", "K.kk"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("toolkit sensitivity: error: ") and err.count("\n") == 1
