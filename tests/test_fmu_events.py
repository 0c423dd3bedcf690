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
    from fmpy.validation import validate_fmu as fmpy_validate

    assert fmpy_validate(str(path)) == []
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


@pytest.mark.parametrize("version", [2, 3])
def test_past_the_zeno_point_the_ball_does_not_fall_through_the_floor(ball_fmus, version):
    """Near the Zeno point (2.5586 s) the flights are shorter than CVode's tolerance resolves:
    its states wobble around h = 0, roots it reports while the ball rises do not fire, and a
    crossing that moves back keeps its side, so the next landing still fires."""
    res = simulate_fmu(str(ball_fmus[version]), fmi_type="ModelExchange", stop_time=4.0,
                       relative_tolerance=1e-10, output_interval=0.01, output=["h", "v"])
    late = res["time"] > 2.6
    assert res["time"][-1] == 4.0
    assert np.all(np.abs(res["h"][late]) < 0.05)   # free fall would reach h = -10 m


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


# ------------------------------------------------------------------------ Co-Simulation
@pytest.mark.parametrize("version,solver", [(2, "dopri5"), (3, "rodas4")])
def test_co_simulation_handles_the_bounces_inside_its_steps_as_toolkit_solvers(out, version,
                                                                                solver):
    ball = bouncing_ball()
    path = export_fmu(ball, version, out, stop_time=2.5, solver=solver, rtol=1e-10,
                      atol=1e-12, model_identifier=f"ball_cs_{solver}")
    assert validate_fmu(path) == []
    grid = np.linspace(0.0, 2.5, 251)
    res = simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=2.5, output_interval=0.01,
                       output=["h", "v"])
    ref = integrate(ball, grid, settings=SolverSettings(solver, rtol=1e-10, atol=1e-12))
    np.testing.assert_allclose(res["time"], grid, atol=1e-12)
    # each doStep is a run of its own (the steps restart at the grid): agreement to the
    # tolerance, 5e-12 measured
    assert np.max(np.abs(res["h"] - ref["h"])) < 1e-9
    assert np.max(np.abs(res["v"] - ref["v"])) < 1e-8
    # the velocity flips sign in the grid interval of each of the first 10 bounces
    flips = np.flatnonzero((res["v"][:-1] < 0) & (res["v"][1:] > 0))[:10]
    assert np.all((grid[flips] < bounce_times(10)) & (bounce_times(10) <= grid[flips + 1]))


@pytest.mark.parametrize("version", [2, 3])
def test_co_simulation_of_the_relay_matches_toolkit_solvers(out, version):
    model = relay()
    path = export_fmu(model, version, out, stop_time=5.0, rtol=1e-10, atol=1e-12,
                      model_identifier="relay_cs")
    res = simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=5.0, output_interval=0.05,
                       output=["x", "u"])
    ref = integrate(model, np.linspace(0.0, 5.0, 101),
                    settings=SolverSettings("dopri5", rtol=1e-10, atol=1e-12))
    np.testing.assert_allclose(res["x"], ref["x"], atol=1e-9)
    np.testing.assert_array_equal(res["u"], ref["u"])


@pytest.mark.parametrize("version", [2, 3])
def test_a_terminate_event_ends_a_co_simulation_at_its_instant(out, version):
    path = export_fmu(bouncing_ball(terminate_after=0.75), version, out, stop_time=2.0,
                      model_identifier="ball_stop_cs")
    res = simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=2.0, output_interval=0.1,
                       output=["h"])
    # FMI 2: fmi2Discard, fmi2Terminated true and lastSuccessfulTime 0.75 (fmpy records it);
    # FMI 3: terminateSimulation (fmpy, without early return, records the step's end)
    assert res["time"][-1] == pytest.approx(0.75 if version == 2 else 0.8, abs=1e-9)
    ref = integrate(bouncing_ball(), [0.0, 0.75])
    assert res["h"][-1] == pytest.approx(ref["h"][-1], abs=1e-5) if version == 2 else True


def test_bad_solver_settings_are_refused_in_one_line(out):
    from toolkit.errors import FmiError

    with pytest.raises(FmiError, match="solver method 'rk45' is unknown; the methods: "
                                       "dopri5, rodas4"):
        export_fmu(relay(), 3, out, solver="rk45")
    with pytest.raises(FmiError, match="rtol=2.0 is out of range"):
        export_fmu(relay(), 3, out, rtol=2.0)


# ------------------------------------------------------------- sanitizers, fuzzer, probes
def _fuzz_harness(folder, version):
    """The fuzz harness of tests/fmu_fuzz.c compiled against the bouncing ball's sources with
    AddressSanitizer and UndefinedBehaviorSanitizer (as benchmarks/fmu_fuzz.py does for the
    mass-spring-damper)."""
    import importlib.util
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("fmu_fuzz", root / "benchmarks" / "fmu_fuzz.py")
    fuzz = sys.modules.get("fmu_fuzz") or importlib.util.module_from_spec(spec)
    if "fmu_fuzz" not in sys.modules:
        sys.modules["fmu_fuzz"] = fuzz
        spec.loader.exec_module(fuzz)
    fmu = export_fmu(bouncing_ball(), version, folder, stop_time=2.5)
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder / f"fmi{version}")
    sources = folder / f"fmi{version}" / "sources"
    binary, wrapped = folder / f"fuzz{version}", folder / f"fuzz{version}_failstep"
    base = ["gcc", f"-DFMI_VERSION={version}", *fuzz.SANITIZE, "-I", str(sources),
            str(fuzz.HARNESS), *sorted(str(p) for p in sources.glob("*.c")), "-lm", "-pthread"]
    subprocess.run(base + ["-o", str(binary)], check=True)
    # the failing-step probe: here the solver's right-hand side fails inside a doStep
    ode = "ball_fmu_ode"
    subprocess.run(base + [f"-Wl,--wrap={ode}", f"-DRK4_REAL=__real_{ode}",
                           f"-DRK4_WRAP=__wrap_{ode}", "-o", str(wrapped)], check=True)
    return fuzz, binary, wrapped


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_the_event_fmu_under_the_sanitizers_and_the_fuzzer(tmp_path, version):
    fuzz, binary, wrapped = _fuzz_harness(tmp_path, version)
    failstep = fuzz.run(wrapped, "failstep")
    assert failstep.sanitizer_reports == 0 and not failstep.crashed, failstep.stderr[-3000:]
    assert "status 3, 0 failures" in failstep.stdout, failstep.stdout
    for kind in ("ME", "CS"):
        stale = fuzz.run(binary, "stale", kind)
        assert stale.sanitizer_reports == 0 and not stale.crashed, stale.stderr[-3000:]
        assert "stale probe: 0 failures" in stale.stdout, stale.stdout
    result = fuzz.run(binary, "fuzz", "7", "300", timeout=300)
    assert result.sanitizer_reports == 0 and not result.crashed, result.stderr[-3000:]
    counts = result.counts()
    assert counts["sequences"] == 300 and counts["violations"] == 0, result.stderr[-3000:]
    assert counts["steps"] > 100


# ---------------------------------------------------------------------------------- CLI
BALL_FILE = '''
from toolkit import Model

def ball():
    m = Model("ball", "a bouncing ball")
    h, v = m.state("h", start=1.0), m.state("v")
    m.der(h, v)
    m.der(v, -9.81)
    m.when(h, direction="falling", reinit={v: -0.7 * v}, name="bounce")
    return m.finalize()

def smooth():
    m = Model("smooth")
    x = m.state("x", start=1.0)
    m.der(x, -x)
    return m.finalize()
'''


def test_cli_exports_a_model_with_events_with_its_co_simulation_solver(tmp_path, capsys):
    from toolkit.cli import main

    models = tmp_path / "models.py"
    models.write_text(BALL_FILE)
    assert main(["export-fmu", f"{models}:ball", "--fmi", "3", "--solver", "rodas4",
                 "--rtol", "1e-8", "--out", str(tmp_path / "fmu")]) == 0
    out = capsys.readouterr().out
    assert "ModelExchange + CoSimulation, 2 states" in out
    assert "1 event indicators (Co-Simulation: rodas4, rtol 1e-08, atol 1e-09)" in out
    with zipfile.ZipFile(tmp_path / "fmu" / "ball_fmi3.fmu") as zf:
        header = zf.read("sources/fmu_model.h").decode()
    assert "#define FMU_SOLVER_METHOD 1" in header and "#define FMU_SOLVER_RTOL 1e-08" in header
    # a model without events has no Co-Simulation solver to set
    assert main(["export-fmu", f"{models}:smooth", "--solver", "rodas4"]) == 1
    err = capsys.readouterr().err
    assert "--solver does not apply to" in err and "a model with events" in err
    assert "Traceback" not in err


def ramp_with_a_counter():
    """x' = 1 once t > 0.5 (a relation: an indicator of its own), and a discrete counter c
    that a rising event at x = 0.25 increments (at t = 0.75)."""
    import casadi as ca

    from toolkit import Model

    m = Model("ramp")
    x = m.state("x")
    c = m.discrete("c")
    m.der(x, ca.if_else(m.time > 0.5, 1.0, 0.0))
    m.when(x - 0.25, direction="rising", reinit={c: c + 1}, name="quarter")
    return m.finalize()


@pytest.mark.parametrize("version", [2, 3])
def test_a_relation_switches_at_its_instant_in_model_exchange_and_co_simulation(out, version):
    model = ramp_with_a_counter()
    path = export_fmu(model, version, out, stop_time=1.0)
    assert read_model_description(str(path)).numberOfEventIndicators == 2
    grid = np.linspace(0.0, 1.0, 11)
    ref = integrate(model, grid)
    assert [e.name for e in ref.events] == ["relation1", "quarter"]
    me = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=1.0, output_interval=0.1,
                      relative_tolerance=1e-10, record_events=False, output=["x", "c"])
    # the CS step that ends on the switch (t = 0.5) hands the next one the mode it switched to
    cs = simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=1.0, output_interval=0.1,
                      output=["x", "c"])
    for res in (me, cs):
        np.testing.assert_allclose(res["x"], ref["x"], atol=1e-9)
        np.testing.assert_array_equal(res["c"], ref["c"])
    assert cs["c"][-1] == 1.0


@pytest.mark.parametrize("version", [2, 3])
def test_prefixed_sources_of_an_event_fmu_prefix_the_solver_too(tmp_path, version):
    from test_fmu_prefix import _compile_sources, _globals
    from toolkit.fmi.export import build_fmu

    build = build_fmu(bouncing_ball(), version, tmp_path, model_identifier="BallA")
    names = _globals(_compile_sources(build, tmp_path, prefix=True))
    assert "BallA_ball_fmu_solver_ode" in names
    assert [n for n in names if not n.startswith("BallA_")] == []
    plain = set(_globals(_compile_sources(build, tmp_path / "plain", prefix=False)))
    assert {"ball_fmu_solver_ode", "ball_fmu_events", "ball_fmu_reset"} <= plain


@pytest.mark.parametrize("version", [2, 3])
def test_the_runtime_of_an_event_fmu_compiles_without_warnings_and_exports_only_fmi(tmp_path,
                                                                                    version):
    import subprocess

    from toolkit.fmi.export import build_fmu

    build = build_fmu(ramp_with_a_counter(), version, tmp_path)
    for name in ("fmu_core.c", f"fmi{version}_functions.c"):
        res = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow",
                              "-Wconversion", "-Werror", "-fPIC", "-c",
                              str(build.sources / name), f"-I{build.sources}", "-o",
                              str(tmp_path / "x.o")], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
    res = subprocess.run(["nm", "-D", "--defined-only", str(build.library)],
                         capture_output=True, text=True, check=True)
    exported = [line.split()[-1] for line in res.stdout.splitlines() if line.strip()]
    assert exported and all(n.startswith(f"fmi{version}") for n in exported)
