"""Start values estimated like parameters, and multiple shooting: a lightly damped oscillator
whose frequency single shooting from a poor start cannot find, and multiple shooting can."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.fit import fit
from toolkit.fit.problem import model_target, start_value_model
from toolkit.model import Model

OMEGA, ZETA, X0 = 5.0, 0.05, 1.0


def _oscillator():
    m = Model("Oscillator")
    w = m.parameter("omega", 2.0, unit="rad/s", min=0.0)
    z = m.parameter("zeta", ZETA, unit="1", min=0.0)
    x = m.state("x", start=X0, unit="m")
    v = m.state("v", start=0.0, unit="m/s")
    m.der(x, v)
    m.der(v, -w * w * x - 2 * z * w * v)
    m.output("energy", 0.5 * (v * v + w * w * x * x), unit="m2/s2")
    return m.finalize()


@pytest.fixture(scope="module")
def oscillator():
    return _oscillator()


def _write(folder, x0=X0, seconds=6.0):
    t = np.arange(0.0, seconds + 1e-9, 0.01)
    wd = OMEGA * np.sqrt(1 - ZETA ** 2)
    env = np.exp(-ZETA * OMEGA * t)
    x = x0 * env * (np.cos(wd * t) + ZETA * OMEGA / wd * np.sin(wd * t))
    v = -x0 * env * OMEGA ** 2 / wd * np.sin(wd * t)
    rng = np.random.default_rng(3)
    x, v = x + rng.normal(0, 0.01, t.size), v + rng.normal(0, 0.01, t.size)
    rows = "\n".join(f"{a:.2f},{b:.6g},{c:.6g}" for a, b, c in zip(t, x, v))
    (folder / "ring.csv").write_text("time,x [m],v [m/s]\n" + rows + "\n")


def _spec(folder, extra: str = "", solver: str = "", zeta: bool = True):
    (folder / "ring.toml").write_text(
        'model = "oscillator"\n[parameters]\n"omega" = { min = 0.5, max = 20.0 }\n'
        + ('"zeta" = { min = 0.0, max = 1.0 }\n' if zeta else "") + extra
        + '[[output]]\nsignal = "x"\nsigma = 0.01\n[[output]]\nsignal = "v"\nsigma = 0.01\n'
        '[[data]]\nfile = "ring.csv"\n[solver]\nmax_iter = 200\n' + solver)
    return folder / "ring.toml"


def test_the_start_value_form_runs_like_the_model(oscillator):
    wrapped = start_value_model(oscillator)
    assert list(wrapped.parameters) == ["omega", "zeta", "start.x", "start.v"]
    assert [v.name for v in wrapped.outputs] == ["x", "v", "energy"]
    x = np.array([0.3, -0.2])
    xdot = oscillator.evaluate_ode(x)
    # deviation 0 at the start values (0.3, -0.2): the same derivative
    shifted = wrapped.with_parameters({"start.x": 0.3, "start.v": -0.2})
    assert np.allclose(shifted.evaluate_ode(np.zeros(2)), xdot)


def test_a_start_value_is_estimated_with_its_interval(tmp_path, oscillator):
    _write(tmp_path, x0=0.8, seconds=2.0)
    spec = _spec(tmp_path, '[start_values]\n"x" = { min = 0.0, max = 2.0 }\n')
    res = fit(spec, target=model_target(oscillator, 0.01, starts=True))
    assert res.names == ("omega", "zeta", "start.x")
    lo, hi = res.intervals()[2]
    assert lo <= 0.8 <= hi and hi - lo < 0.02
    assert abs(res.theta[0] - OMEGA) < 0.02
    # the same start value known instead, in both forms of the model
    text = spec.read_text().replace('"x" = { min = 0.0, max = 2.0 }', "")
    spec.write_text(text.replace('file = "ring.csv"', 'file = "ring.csv"\nstart = { x = 0.8 }'))
    plain, shifted = (fit(spec, target=model_target(oscillator, 0.01, starts=starts))
                      for starts in (False, True))
    assert plain.names == shifted.names == ("omega", "zeta")
    assert np.allclose(plain.theta, shifted.theta, rtol=1e-8)
    assert abs(plain.theta[0] - OMEGA) < 0.02 and abs(plain.theta[1] - ZETA) < 0.002


def test_multiple_shooting_finds_the_frequency_single_shooting_misses(tmp_path, oscillator):
    _write(tmp_path)        # 6 s: 5 periods; the frequency alone, from 2 rad/s
    single = fit(_spec(tmp_path, zeta=False), target=model_target(oscillator, 0.01))
    assert abs(single.theta[0] - OMEGA) > 1.0          # stuck far from 5 rad/s
    shooting = fit(_spec(tmp_path, solver="segments = 12\n", zeta=False),
                   target=model_target(oscillator, 0.01, starts=True))
    assert abs(shooting.theta[0] - OMEGA) < 0.01
    assert shooting.solution.cost < 0.1 * single.solution.cost
    assert 0.8 < shooting.residual_variance < 1.2
    assert shooting.solution.shooting is not None
