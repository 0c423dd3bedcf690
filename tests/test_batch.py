"""Batched runs (toolkit.batch): K runs in one compiled call equal K single runs bit for bit;
a diverging run is recorded where it failed and the others complete."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.batch import STATUS_NON_FINITE, STATUS_OK, compile_batch, run_batch
from toolkit.blocks import Constant, Gain, Integrator, Sum
from toolkit.diagram import Diagram
from toolkit.errors import SimulationError
from toolkit.simulation import simulate


def first_order(name: str = "batch_first_order"):
    """x' = k (r - x): x(t) = r + (x0 - r) exp(-k t)."""
    d = Diagram(name, sample_time=1e-3)
    d.add(Constant("r", 1.0), Sum("e", "+-", continuous_time=True),
          Gain("k", 2.0, continuous_time=True), Integrator("x"))
    d.connect("r.y", "e.u1")
    d.connect("e.y", "k.u")
    d.connect("k.y", "x.u")
    d.connect("x.y", "e.u2")
    return d.flatten()


@pytest.fixture(scope="module")
def flat():
    return first_order()


def test_batch_of_k_equals_k_single_runs_bit_for_bit(flat):
    lib = compile_batch(flat)
    rng = np.random.default_rng(3)
    k, n = 7, 400
    gains = rng.uniform(0.5, 5.0, k)
    refs = rng.normal(1.0, 0.3, k)
    x0 = np.array([flat.initial_state({"x.x": v}) for v in rng.normal(0.0, 1.0, k)])
    p = np.array([flat.parameter_vector({"k.k": g, "r.value": r}) for g, r in zip(gains, refs)])
    cols = np.arange(flat.n_signals)
    out = run_batch(lib, x0, p, np.zeros((k, 0)), n, cols)
    assert (out.status == STATUS_OK).all()
    for i in range(k):
        single = simulate(flat, n, x0=x0[i], p=p[i], progress=False, chunk=97)
        rec = np.concatenate([single[name] for name in single.names], axis=1)
        assert np.array_equal(out.recorded[i], rec), f"run {i} differs"
        assert np.array_equal(out.x_last[i], np.asarray(single.metadata["x_final"]))
    assert (out.seconds >= 0).all()


def test_a_diverging_run_is_recorded_and_the_others_complete(flat):
    lib = compile_batch(flat)
    gains = np.array([1.0, -3e4, 2.0])
    p = np.array([flat.parameter_vector({"k.k": g}) for g in gains])
    x0 = np.tile(flat.x0, (3, 1))
    col, _ = flat.signal_columns("x.y")
    out = run_batch(lib, x0, p, np.zeros((3, 0)), 2000, col)
    assert out.status.tolist() == [STATUS_OK, STATUS_NON_FINITE, STATUS_OK]
    bad = int(out.bad_step[1])
    assert 0 < bad < 2000
    assert not np.isfinite(out.x_last[1]).all()
    with pytest.raises(SimulationError) as err:
        simulate(flat, 2000, p=p[1], progress=False)
    assert err.value.step == bad          # the same step as a single run reports
    assert out.rows(1) == bad + 1
    assert np.isnan(out.recorded[1, bad + 1:]).all() and np.isfinite(out.recorded[1, :bad]).all()
    for i in (0, 2):   # the survivors match the formula x(t) = 1 - exp(-k t)
        t = np.arange(2000) * flat.sample_time
        assert np.allclose(out.recorded[i, :, 0], 1 - np.exp(-gains[i] * t), atol=1e-10)


def test_bad_shapes_are_named(flat):
    lib = compile_batch(flat)
    with pytest.raises(SimulationError, match="p must be 2 x"):
        run_batch(lib, np.zeros((2, flat.nx)), np.zeros((3, flat.n_params)), np.zeros((2, 0)),
                  10, [0])
    with pytest.raises(SimulationError, match="signal columns"):
        run_batch(lib, np.zeros((1, flat.nx)), flat.p0[None], np.zeros((1, 0)), 10, [999])
