"""FMUs of models with events: Model Exchange FMUs carry event indicators that fmpy's CVode
locates (the bouncing ball's bounces against the closed form, a relay with hysteresis against
toolkit.solvers, a terminate event that ends the run), and fmpy's validator passes them."""

import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from test_events import bounce_times, bouncing_ball, relay
from toolkit.fmi.export import export_fmu, validate_fmu
from toolkit.solvers import SolverSettings, integrate


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu_events")


@pytest.fixture(scope="module")
def ball_fmus(out):
    ball = bouncing_ball()
    return {v: export_fmu(ball, v, out, stop_time=2.5) for v in (2, 3)}


def event_instants(result, name):
    """The instants fmpy recorded an event at (record_events: two rows at one time), where
    ``name`` jumped."""
    t, x = result["time"], result[name]
    same = np.flatnonzero(np.diff(t) == 0)
    return t[same[x[same + 1] != x[same]]]


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_cvode_locates_the_first_ten_bounces_of_our_me_fmu(ball_fmus, version):
    path = ball_fmus[version]
    md = read_model_description(str(path))
    assert md.numberOfEventIndicators == 1
    assert validate_fmu(path) == []
    res = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=2.5,
                       relative_tolerance=1e-12, output_interval=0.01, record_events=True,
                       output=["h", "v"])
    bounces = event_instants(res, "v")[:10]
    ref = bounce_times(10)
    assert len(bounces) == 10
    # CVode at rtol 1e-12 reaches 2.3e-11 relative (measured); the closed form's 1e-10 holds
    assert np.max(np.abs(bounces - ref) / ref) < 1e-10
    # the reinit takes pre(v): just after the first bounce v = e * sqrt(2 g)
    after = res["v"][np.flatnonzero(res["time"] == bounces[0])[-1]]
    assert after == pytest.approx(0.7 * np.sqrt(2 * 9.81), rel=1e-9)
    assert res["h"].min() > -1e-9


def test_the_event_indicator_is_a_variable_and_in_the_fmi3_model_structure(ball_fmus):
    with zipfile.ZipFile(ball_fmus[3]) as zf:
        xml = zf.read("modelDescription.xml").decode()
    assert 'name="event_indicator.bounce"' in xml
    assert '<EventIndicator valueReference="' in xml
    assert 'needsCompletedIntegratorStep="true"' in xml
    with zipfile.ZipFile(ball_fmus[2]) as zf:
        xml2 = zf.read("modelDescription.xml").decode()
    assert 'numberOfEventIndicators="1"' in xml2
    assert 'completedIntegratorStepNotNeeded="false"' in xml2


@pytest.mark.parametrize("version", [2, 3])
def test_a_relay_with_hysteresis_switches_as_the_compiled_solver_says(out, version):
    model = relay()
    path = export_fmu(model, version, out, stop_time=5.0)
    assert validate_fmu(path) == []
    res = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=5.0,
                       relative_tolerance=1e-12, output_interval=0.05, record_events=True,
                       output=["x", "u"])
    ref = integrate(model, np.linspace(0.0, 5.0, 101),
                    settings=SolverSettings("dopri5", rtol=1e-10, atol=1e-12))
    switches = event_instants(res, "u")
    expected = np.array([e.t for e in ref.events])
    assert len(switches) == len(expected) >= 4
    np.testing.assert_allclose(switches, expected, rtol=1e-8)
    assert set(res["u"]) <= {0.0, 1.0}


@pytest.mark.parametrize("version", [2, 3])
def test_a_terminate_event_ends_fmpys_run_there(out, version):
    path = export_fmu(bouncing_ball(terminate_after=0.75), version, out, stop_time=2.0,
                      model_identifier="ball_stop")
    res = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=2.0,
                       relative_tolerance=1e-10, output_interval=0.01, output=["h"])
    assert res["time"][-1] == pytest.approx(0.75, abs=1e-9)
