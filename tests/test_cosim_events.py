"""The co-simulation master with events: the Reference FMUs' BouncingBall (a state event) and
Stair (time events) as Model Exchange FMUs against fmpy's own Model Exchange loop, and the
Co-Simulation Stair's request to terminate at 9 s (FMI 2.0 and 3.0)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from reference_fmus import REFERENCE, needs_reference_fmus
from toolkit.cli import main
from toolkit.errors import FmiError
from toolkit.fmi.cosim import CosimSettings, SampledSource, cosimulate
from toolkit.fmi.foreign import MAX_EVENT_ITERATIONS, MAX_EVENTS_PER_STEP, open_fmu

pytestmark = needs_reference_fmus
VERSIONS = [2, 3]


def fmu(version: int, model: str) -> Path:
    return REFERENCE / f"fmi{version}" / f"{model}.fmu"


def bounce_times(h0=1.0, g=9.81, e=0.7, v_min=0.1) -> list[float]:
    """Closed form of the Reference BouncingBall's bounces (it stops once |v| < v_min)."""
    t, v, times = math.sqrt(2 * h0 / g), math.sqrt(2 * g * h0), []
    while True:
        times.append(t)
        v *= e
        if v < v_min:
            return times
        t += 2 * v / g


def fmpy_rows(path: Path, fmi_type: str, stop: float, interval: float, names, **kwargs):
    """fmpy's result; at an event time it holds the values before and after the event."""
    from fmpy import simulate_fmu

    return simulate_fmu(str(path), fmi_type=fmi_type, stop_time=stop, output_interval=interval,
                        output=list(names), **kwargs)


def at_grid(rows, times: np.ndarray, name: str) -> np.ndarray:
    """fmpy's last value at each of ``times`` (after any event there)."""
    t = rows["time"]
    out = []
    for s in times:
        hits = np.flatnonzero(np.abs(t - s) <= 1e-9)
        assert hits.size, f"fmpy has no row at t = {s}"
        out.append(rows[name][hits[-1]])
    return np.asarray(out, dtype=float)


@pytest.mark.parametrize("version", VERSIONS)
def test_bouncing_ball_model_exchange_locates_the_bounces_and_matches_fmpy(version):
    ball = open_fmu("ball", fmu(version, "BouncingBall"), interface="ME")
    res = cosimulate([ball], step_size=0.01, duration=3.0, progress=False,
                     record={"h": ("ball", "h"), "v": ("ball", "v")})
    events = res.metadata["cosimulation"]["events"]["ball"]
    times = np.array([t for t, kind in events])
    exact = np.array(bounce_times())
    assert res.metadata["cosimulation"]["event_counts"] == {"ball": len(exact)}
    assert [kind for _, kind in events] == ["state"] * len(exact)
    rel = np.max(np.abs(times - exact) / exact)
    print(f"FMI {version}: {len(times)} bounces, max relative error {rel:.2g} against the "
          "closed form")
    assert rel < 1e-12
    assert np.all(res["h"] > -1e-12)          # located, not stepped through
    assert res["v"][-1, 0] == 0.0 and res["h"][-1, 0] < 1e-300   # at rest, as the FMU says

    rows = fmpy_rows(fmu(version, "BouncingBall"), "ModelExchange", 3.0, 0.01, ["h", "v"],
                     relative_tolerance=1e-10)
    t = rows["time"]
    fmpy_events = t[:-1][t[1:] == t[:-1]]    # fmpy records before and after every event
    assert len(fmpy_events) == len(times)
    dt = np.max(np.abs(fmpy_events - times))
    dh = np.max(np.abs(at_grid(rows, res.time, "h") - res["h"][:, 0]))
    dv = np.max(np.abs(at_grid(rows, res.time, "v") - res["v"][:, 0]))
    print(f"FMI {version} against fmpy (CVode, rtol 1e-10): event times {dt:.2g} s, "
          f"h {dh:.2g} m, v {dv:.2g} m/s")
    assert dt < 1e-7 and dh < 1e-7 and dv < 1e-6


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("step", [0.2, 0.3])
def test_stair_model_exchange_time_events_match_fmpy_and_end_at_its_request(version, step):
    """A time event every second; at 9 s the counter reaches 10 and the FMU asks to stop.
    With H = 0.3 s the events fall inside macro steps and are hit exactly there."""
    stair = open_fmu("stair", fmu(version, "Stair"), interface="ME")
    res = cosimulate([stair], step_size=step, duration=9.9 if step == 0.3 else 10.0,
                     progress=False, record={"counter": ("stair", "counter")})
    events = res.metadata["cosimulation"]["events"]["stair"]
    assert [kind for _, kind in events] == ["time"] * 9
    np.testing.assert_allclose([t for t, _ in events], np.arange(1.0, 10.0), rtol=0, atol=1e-12)
    stop = res.metadata["terminated"]
    assert stop["participant"] == "stair" and stop["time"] == pytest.approx(9.0, abs=1e-12)
    assert res.time[-1] == pytest.approx(9.0) and len(res) == round(9.0 / step) + 1
    assert res["counter"][-1, 0] == 10.0                 # the values after the last event

    rows = fmpy_rows(fmu(version, "Stair"), "ModelExchange", 10.0, step, ["counter"])
    before = res.time < 9.0 - 1e-9
    np.testing.assert_array_equal(res["counter"][before, 0],
                                  at_grid(rows, res.time[before], "counter"))
    # fmpy's ME loop stops on the request before it samples the values after the event at 9 s
    # (its CS loop samples them: 10, as the master does for both interfaces).
    assert rows["time"][-1] == pytest.approx(9.0) and rows["counter"][-1] == 9


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("step", [0.2, 0.5])
def test_stair_co_simulation_request_to_terminate_ends_the_run_cleanly(version, step):
    """Today: ``fmi2DoStep failed with status 2 (discard)``. Now the run ends at 9 s with the
    results so far, equal to fmpy's Co-Simulation run, and says who stopped it."""
    stair = open_fmu("stair", fmu(version, "Stair"), interface="CS")
    res = cosimulate([stair], step_size=step, duration=10.0, progress=False,
                     record={"counter": ("stair", "counter")})
    stop = res.metadata["terminated"]
    assert stop["participant"] == "stair" and stop["time"] == pytest.approx(9.0)
    assert ("fmi2Terminated" if version == 2 else "terminateSimulation") in stop["reason"]
    assert stop["line"].startswith("stopped: participant 'stair' asked to terminate the run at "
                                   "t = 9 s") and "\n" not in stop["line"]
    assert res.time[-1] == pytest.approx(9.0) and not res.metadata["interrupted"]
    rows = fmpy_rows(fmu(version, "Stair"), "CoSimulation", 10.0, step, ["counter"])
    assert rows["time"][-1] == pytest.approx(9.0)
    np.testing.assert_array_equal(res["counter"][:, 0], at_grid(rows, res.time, "counter"))


def test_a_request_inside_a_macro_step_ends_the_results_before_it():
    """Terminating at 9 s inside the step 8.8 -> 9.6 s: the other participants finish the step,
    the results end at 8.8 s (no sample of a time the terminating FMU never reached)."""
    stair = open_fmu("stair", fmu(3, "Stair"), interface="ME")
    table = SampledSource("table", np.arange(20.0), ["k"])
    res = cosimulate([stair, table], step_size=0.8, duration=16.0, progress=False,
                     record={"counter": ("stair", "counter"), "k": ("table", "k")})
    assert res.metadata["terminated"]["time"] == pytest.approx(9.0)
    assert res.time[-1] == pytest.approx(8.8) and res["k"][-1, 0] == 11.0
    assert "the results end at t = 8.8 s (12 samples)" in res.metadata["terminated"]["line"]


@pytest.mark.parametrize("version", VERSIONS)
def test_the_cli_says_who_stopped_the_run_and_exits_zero(version, tmp_path, capsys):
    code = main(["cosim", str(fmu(version, "Stair")), "--out", str(tmp_path), "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0, out
    lines = [line for line in out.splitlines() if line.startswith("stopped:")]
    assert len(lines) == 1 and "participant 'Stair' asked to terminate the run at t = 9 s" in \
        lines[0] and "the results end at t = 9 s" in lines[0]
    assert "fmucontainer: not run: participant 'Stair' ended the run at t = 9 s" in out
    assert (tmp_path / "Stair_cosim.npz").is_file()


def test_the_cli_runs_the_bouncing_ball_as_model_exchange(tmp_path, capsys):
    setup = tmp_path / "ball.toml"
    setup.write_text(f'step_size = 0.01\nstop_time = 1.0\n[[participant]]\nname = "ball"\n'
                     f'fmu = "{fmu(3, "BouncingBall").as_posix()}"\ninterface = "ME"\n',
                     encoding="utf-8")
    assert main(["cosim", str(setup), "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "ball (fmu-me)" in out and "is a Model Exchange FMU" in out
    from toolkit.result import SimResult

    res = SimResult.load(tmp_path / "ball_cosim.npz")
    assert [round(t, 12) for t, _ in res.metadata["cosimulation"]["events"]["ball"]] == \
        [round(t, 12) for t in bounce_times() if t < 1.0]


def run_with_events(participant, update, step: float, t_end: float):
    """Open ``participant``, let ``update(real)`` stand in for its discrete-state update (``real``:
    the FMU's own) and step it to ``t_end``."""
    participant.open(0.0, t_end)
    try:
        v2 = participant.model_description.fmiMajorVersion == 2
        name = "newDiscreteStates" if v2 else "updateDiscreteStates"
        real = getattr(participant._fmu, name)
        setattr(participant._fmu, name, lambda: update(real))
        for k in range(round(t_end / step)):
            participant.step(k * step, step)
    finally:
        participant.close()


def test_discrete_states_that_never_settle_are_reported_not_a_hang():
    ball = open_fmu("ball", fmu(2, "BouncingBall"), interface="ME")
    with pytest.raises(FmiError, match=rf"did not settle in {MAX_EVENT_ITERATIONS} event "
                                       r"iterations at t = 0\.45\d* s \(state event\).*"
                                       r"\(chattering\)"):
        run_with_events(ball, lambda real: (True,) + tuple(real())[1:], 0.01, 1.0)


@pytest.mark.parametrize("version", VERSIONS)
def test_events_without_end_within_a_step_are_reported_not_a_hang(version):
    """An FMU that schedules its next time event at the current time, over and over (Zeno)."""
    stair = open_fmu("stair", fmu(version, "Stair"), interface="ME")

    def now_again(real):
        again, _, nominals, values, _, _ = real()
        return again, False, nominals, values, True, stair._t
    with pytest.raises(FmiError, match=rf"more than {MAX_EVENTS_PER_STEP} events between "
                                       r"t = 1 s and 1.2 s \(chattering or Zeno"):
        run_with_events(stair, now_again, 0.2, 2.0)


def test_settings_object_and_keywords_run_the_same():
    def run(**how):
        table = SampledSource("table", np.arange(6.0), ["k"])
        return cosimulate([table], **how)
    a = run(step_size=0.5, n_steps=4, progress=False)
    b = run(settings=CosimSettings(step_size=0.5, n_steps=4, progress=False))
    assert np.array_equal(a.time, b.time) and np.array_equal(a["table.k"], b["table.k"])
    assert a.metadata == b.metadata
    with pytest.raises(FmiError, match="give a CosimSettings or keywords, not both"):
        run(settings=CosimSettings(step_size=0.5, n_steps=4), progress=False)
    with pytest.raises(FmiError, match="unknown setting 'stepsize'.*did you mean 'step_size'"):
        run(stepsize=0.5, n_steps=4)
    with pytest.raises(FmiError, match="give step_size"):
        run(n_steps=4)


@pytest.mark.parametrize("version", VERSIONS)
def test_bouncing_ball_co_simulation_handles_its_events_itself_as_under_fmpy(version):
    """A Co-Simulation FMU locates its events inside doStep: the master's run is fmpy's."""
    from toolkit.fmi.cosim import simulate_with_fmpy

    ball = open_fmu("ball", fmu(version, "BouncingBall"), interface="CS")
    res = cosimulate([ball], step_size=0.01, duration=3.0, progress=False,
                     record={"h": ("ball", "h"), "v": ("ball", "v")})
    ref = simulate_with_fmpy(fmu(version, "BouncingBall"), step_size=0.01, duration=3.0,
                             outputs=["h", "v"])
    assert "terminated" not in res.metadata and "events" not in res.metadata["cosimulation"]
    for name in ("h", "v"):
        np.testing.assert_array_equal(res[name][:, 0], ref[name][:len(res), 0])
    assert res["v"][:, 0].max() > 2.0 > res["v"][-1, 0]    # it bounced and came to rest


def test_a_discard_without_a_request_to_terminate_is_still_a_failure():
    """fmi2Discard alone (fmi2Terminated false) is a failed step, with the results before it."""
    stair = open_fmu("stair", fmu(2, "Stair"), interface="CS")
    open_instance = stair.open

    def open_refusing_the_status(t0, t_end):
        open_instance(t0, t_end)
        stair._fmu.getBooleanStatus = lambda kind: False
    stair.open = open_refusing_the_status
    with pytest.raises(FmiError, match=r"macro step 44 \(t = 8\.8 s\).*fmi2DoStep failed with "
                                       r"status 2 \(discard\)") as caught:
        cosimulate([stair], step_size=0.2, duration=10.0, progress=False,
                   record={"counter": ("stair", "counter")})
    assert len(caught.value.partial_result) == 44
