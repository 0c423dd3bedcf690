"""The default Rerun layout on a user's diagram (no package layout): a PI loop whose actuator
is handed from open loop (u = 0) to the PI controller by a Switch when a Step selector rises.

Read back with RrdReader: one entity per block and unit, series named by component with
units from the SignalInfo, events at the switch and for a non-finite value; ``rerun rrd
verify`` accepts the file; a headless screenshot shows it where Vulkan exists.
"""

import numpy as np
import pytest

from toolkit.blocks import Constant, Gain, Integrator, Step, Sum, Switch
from toolkit.cli import main as cli_main
from toolkit.diagram import Diagram
from toolkit.result import SignalInfo, SimResult
from toolkit.simulation import simulate
from toolkit.viz import rerun as tvr

from test_rerun import read_recording, single

pytestmark = pytest.mark.filterwarnings("error::rerun.error_utils.RerunWarning")

SWITCH_TIME = 0.5   # [s] the selector steps from 0 (open loop) to 1 (PI control)


def pi_loop() -> Diagram:
    """Plant dy/dt = -y + u [V]; PI on r - y, switched in at SWITCH_TIME; a 2-D cart [m]."""
    d = Diagram("pi_loop", sample_time=1e-3)
    d.add(Constant("r", 1.0, unit="V"), Sum("e", "+-", unit="V"),
          Gain("kp", 2.0, unit="V"), Gain("ki", 5.0, unit="V/s"), Integrator("i", unit="V"),
          Sum("pi", "++", unit="V"), Constant("off", 0.0, unit="V"),
          Step("mode", SWITCH_TIME, 0.0, 1.0), Switch("sw", 0.5, unit="V"),
          Sum("dy", "+-", unit="V/s", continuous_time=True), Integrator("plant", unit="V"),
          Constant("vel", [1.0, -2.0], unit="m/s"),
          Integrator("cart", [0.0, 0.0], unit="m", labels=("x", "y")))
    for a, b in (("r.y", "e.u1"), ("plant.y", "e.u2"), ("e.y", "kp.u"), ("e.y", "ki.u"),
                 ("ki.y", "i.u"), ("kp.y", "pi.u1"), ("i.y", "pi.u2"), ("pi.y", "sw.u1"),
                 ("mode.y", "sw.ctrl"), ("off.y", "sw.u2"), ("sw.y", "dy.u1"),
                 ("plant.y", "dy.u2"), ("dy.y", "plant.u"), ("vel.y", "cart.u")):
        d.connect(a, b)
    return d


@pytest.fixture(scope="module")
def result() -> SimResult:
    return simulate(pi_loop().flatten(), duration=1.0, progress=False)


@pytest.fixture(scope="module")
def recording(result, tmp_path_factory):
    path = tvr.log_results(result, tmp_path_factory.mktemp("generic") / "pi.rrd")
    return path, read_recording(path)


def test_default_layout_has_one_panel_per_block_and_unit(result):
    layout = tvr.default_layout(result)
    paths = [p.path for p in layout.panels]
    assert "plant/V" in paths and "cart/m" in paths and "vel/m_s" in paths
    assert "mode/unitless" in paths and len(paths) == len(set(paths))
    # 13 views of a small diagram share one tab; titles name the block and its ports
    assert layout.groups == ("Signals",) and layout.map is None and layout.switches is None
    assert [p.title for p in layout.panels][:2] == ["r: y", "e: y"]
    cart = next(p for p in layout.panels if p.path == "cart/m")
    assert [(s.label, s.signal, s.component) for s in cart.series] == [
        ("y.x", "cart.y", "x"), ("y.y", "cart.y", "y")]


def test_a_large_diagram_gets_one_tab_per_block():
    t = np.arange(3) * 0.1
    names = [f"b{i}.y" for i in range(tvr.layout.ONE_TAB_PANELS + 1)]
    res = SimResult(t, {n: np.zeros((3, 1)) for n in names},
                    {n: SignalInfo.make(n, 1, "m") for n in names}, {})
    assert tvr.default_layout(res).groups == tuple(n[:-2] for n in names)


def test_log_results_without_a_layout_records_every_component_per_block(result, recording):
    path, rec = recording
    assert path.name == "pi.rrd"
    assert rec["/__properties"]["static"]["RecordingInfo:name"] == ["pi_loop"]
    assert not any(e.startswith("/world") for e in rec)   # no map without a package layout
    cart = rec["/signals/cart/m/run"]
    assert cart["static"]["SeriesLines:names"] == ["run: y.x [m]", "run: y.y [m]"]
    np.testing.assert_array_equal(np.array(cart["rows"]["Scalars:scalars"]), result["cart.y"])
    plant = rec["/signals/plant/V/run"]
    assert plant["static"]["SeriesLines:names"] == ["run: y [V]"]
    np.testing.assert_array_equal(np.array(plant["rows"]["Scalars:scalars"])[:, 0],
                                  result["plant.y"][:, 0])
    assert rec["/signals/mode/unitless/run"]["static"]["SeriesLines:names"] == ["run: y"]
    assert rec["/signals/cart/m/run"]["rows"]["step"] == list(range(len(result)))


def test_a_switch_selector_gives_events_at_its_start_and_change(result, recording):
    events = recording[1]["/events/run"]["rows"]
    texts = single(events, "TextLog:text")
    step = int(np.argmax(result["mode.y"][:, 0] > 0.5))
    assert "run: mode.y = 0 at start" in texts
    assert "run: mode.y: 0 → 1" in texts
    i = texts.index("run: mode.y: 0 → 1")
    assert events["step"][i] == step and events["sim_time"][i] == round(result.time[step] * 1e9)
    # continuous signals (the plant, the PI output, the cart) and constants are no switches
    assert all(t.startswith("run: mode.y") for t in texts)


def test_non_finite_values_are_events_and_live_chunks_find_the_switch_late(result, tmp_path):
    data = {k: v.copy() for k, v in result.data.items()}
    data["plant.y"][700:] = np.nan
    bad = SimResult(result.time, data, result.info, {})
    with tvr.LiveSink(path=tmp_path / "live.rrd", notify=lambda m: None) as sink:
        for a, b in ((0, 300), (300, 600), (600, len(bad))):   # first chunk: mode still 0
            sink.on_chunk(SimResult(bad.time[a:b], {k: v[a:b] for k, v in data.items()},
                                    bad.info, {}), label="user run")
    texts = single(read_recording(sink.path)["/events/user_run"]["rows"], "TextLog:text")
    assert "user run: mode.y = 0 at start" in texts and "user run: mode.y: 0 → 1" in texts
    assert f"user run: signal 'plant.y' is not finite from t = {bad.time[700]:g} s" in texts


def test_the_default_recording_passes_rerun_verify_also_through_toolkit_view(recording, capsys):
    tvr.verify(recording[0])
    assert cli_main(["view", str(recording[0]), "--verify"]) == 0
    assert "rerun rrd verify accepts the file" in capsys.readouterr().out


def test_a_layout_hook_that_returns_no_layout_is_refused(result, tmp_path):
    with pytest.raises(tvr.RerunError, match="expected a RerunLayout or a function"):
        tvr.log_results(result, tmp_path / "x.rrd", layout=lambda: "panels")


@pytest.mark.needs_vulkan
def test_the_default_recording_renders_headless(recording, tmp_path):
    png = tvr.screenshot(recording[0], tmp_path / "pi.png", size=(800, 600))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
