"""Rerun recordings: bulk and live logging read back with RrdReader, streaming, blueprint, CLI.

The runs are synthetic but follow the Fig. 1 signal contract: the task point travels around one
obstacle, dips into its influence zone (so S switches to force control and back) and leaves.
"""

import argparse
import functools
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rerun.chunk import RrdReader
from test_rerun import chunks_of, read_recording, scalars, single

from toolkit.cli import main as cli_main
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.reproduction import rerun_layout as robot_rerun
from toolkit.result import SimResult
from toolkit.viz import rerun as tvr
from toolkit.viz.rerun import RerunError

# These runs are the robot's: every recording here is made with the robot package's layout.
LiveSink = functools.partial(tvr.LiveSink, layout=robot_rerun.LAYOUT)
log_results = functools.partial(tvr.log_results, layout=robot_rerun.LAYOUT)

# Any API misuse rerun reports as a warning fails the test.
pytestmark = pytest.mark.filterwarnings("error::rerun.error_utils.RerunWarning")

OBSTACLE = (1.0, 1.05, 0.2)
RHO0 = 0.3
D = 0.2


def arc_run(controller: str, duration: float = 2.0, dt: float = 1e-3, wobble: float = 0.0,
            name: str = "E3") -> SimResult:
    """Task point circling OBSTACLE at a clearance that dips from 0.45 m to 0.25 m and back."""
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    s = t / duration
    ox, oy, rad = OBSTACLE
    theta = -np.pi / 2 + np.pi * s
    dist = rad + 0.45 - 0.2 * np.sin(np.pi * s) + wobble * np.sin(40 * t)
    zx, zy = ox + dist * np.cos(theta), oy + dist * np.sin(theta)
    phi = np.unwrap(np.arctan2(np.gradient(zy), np.gradient(zx)))
    x, y = zx - D * np.cos(phi), zy - D * np.sin(phi)
    rho = dist - rad
    delta = np.maximum(0.0, RHO0 - rho)
    u = np.column_stack([np.cos(theta), np.sin(theta)])   # robot -> obstacle is -u
    fxy = -100.0 * delta[:, None] * u
    z = np.column_stack([zx, zy, phi])
    signals = {
        "Z": z, "Z_d": z + [0.01, -0.02, 0.03], "Zdot": np.gradient(z, dt, axis=0),
        "Zdot_d": np.gradient(z, dt, axis=0),
        "F": np.column_stack([fxy, phi]), "F_d": np.column_stack([1.1 * fxy, phi + 0.01]),
        "tau": np.column_stack([np.sin(3 * t), np.cos(3 * t)]), "S": (delta == 0.0)[:, None],
        "Phi_P": 0.01 * np.column_stack([np.sin(t), np.cos(t), t]),
        "Phi_F": 0.02 * np.column_stack([np.cos(t), np.sin(t), -t]),
        "Kp_P": np.tile([3000.0, 2000.0, 1000.0], (n, 1)) * (1 + 0.1 * np.sin(t))[:, None],
        "Kd_P": np.tile([80.0, 60.0, 15.0], (n, 1)),
        "Kp_F": np.tile([3000.0, 2000.0, 1000.0], (n, 1)),
        "Kd_F": np.tile([80.0, 60.0, 15.0], (n, 1)) * (1 - 0.1 * np.cos(t))[:, None],
        "q": np.column_stack([x, y, phi, 11.0 * t, 9.0 * t]),
        "wheel_rates": np.tile([11.0, 9.0], (n, 1)), "clearance": rho[:, None],
    }
    info = fig1.build_diagram("E3").recorded_info()   # E3 has one obstacle, as here
    metadata = {
        "scenario": {"name": name, "obstacles": [list(OBSTACLE)], "influence_width": RHO0,
                     "desired_clearance": 0.27172, "goal": [2.0, 2.0, 0.785]},
        "controller": controller, "robot": {"r": 0.3, "l": 0.5, "d": D}, "sample_time": dt,
        "path": [[float(a), float(b)] for a, b in zip(zx[::100], zy[::100])],
    }
    return SimResult(t, signals, info, metadata)


@pytest.fixture(scope="module")
def runs():
    return {"PD": arc_run("pd"), "ENN+fuzzy": arc_run("enn_fpd", wobble=0.01)}


@pytest.fixture(scope="module")
def bulk(runs, tmp_path_factory):
    path = log_results(runs, tmp_path_factory.mktemp("rrd") / "e3.rrd")
    return path, read_recording(path)


# ------------------------------------------------------------------------------- bulk logging


def test_bulk_recording_holds_every_signal_of_every_run(runs, bulk):
    path, rec = bulk
    assert path.name == "e3.rrd" and path.is_file()
    for label, slug in (("PD", "PD"), ("ENN+fuzzy", "ENN_fuzzy")):
        res = runs[label]
        n = len(res)
        expected = {
            "position/x": [res.component("Z", "x"), res.component("Z_d", "x")],
            "position/phi": [res.component("Z", "phi"), res.component("Z_d", "phi")],
            "force_error/y": [res.component("F_d", "y") - res.component("F", "y")],
            "force_error/phi": [res.component("F_d", "phi") - res.component("F", "phi")],
            "wheel_angles/theta_L": [res.component("q", "theta_L")],
            "wheel_angles/theta_R": [res.component("q", "theta_R")],
            "torque": [res.component("tau", "R"), res.component("tau", "L")],
            "switch": [res.component("S", 0)],
            "clearance": [res.component("clearance", "o0")],
            "fuzzy_gains/position_kp": list(res["Kp_P"].T),
            "fuzzy_gains/force_kd": list(res["Kd_F"].T),
            "enn/position": list(res["Phi_P"].T),
            "enn/force": list(res["Phi_F"].T),
        }
        for panel, columns in expected.items():
            entity = rec[f"/signals/{panel}/{slug}"]
            assert entity["rows"]["step"] == list(range(n))
            assert entity["rows"]["sim_time"] == list(np.rint(res.time * 1e9).astype(int))
            np.testing.assert_array_equal(scalars(entity), np.column_stack(columns))
    assert len([e for e in rec if e.startswith("/signals/")]) == 2 * len(robot_rerun.FIG1_PANELS)


def test_bulk_series_are_named_with_run_and_unit(bulk):
    _, rec = bulk
    lines = rec["/signals/position/x/PD"]["static"]
    assert lines["SeriesLines:names"] == ["PD: x [m]", "PD: x_d [m]"]
    assert rec["/signals/force_error/x/ENN_fuzzy"]["static"]["SeriesLines:names"] == \
        ["ENN+fuzzy: F_x_d − F_x [N]"]
    assert rec["/signals/fuzzy_gains/position_kp/PD"]["static"]["SeriesLines:names"] == \
        ["PD: K_P x [1/s2]", "PD: K_P y [1/s2]", "PD: K_P phi [1/s2]"]
    assert rec["/signals/clearance/PD"]["static"]["SeriesLines:names"] == ["PD: ρ o0 [m]"]


def test_bulk_map_draws_robot_task_point_trajectory_and_force(runs, bulk):
    _, rec = bulk
    res = runs["PD"]
    f32 = np.float32
    robot = rec["/world/PD/robot"]["rows"]
    np.testing.assert_array_equal(np.array(robot["Transform3D:translation"])[:, 0, :2],
                                  res["q"][:, :2].astype(f32))
    quat = np.array(robot["Transform3D:quaternion"])[:, 0]
    np.testing.assert_allclose(2 * np.arctan2(quat[:, 2], quat[:, 3]), res.component("q", "phi"),
                               atol=1e-6)
    task = np.array(rec["/world/PD/task_point"]["rows"]["Points2D:positions"])[:, 0]
    np.testing.assert_array_equal(task, res["Z"][:, :2].astype(f32))
    segments = np.array(rec["/world/PD/trajectory"]["rows"]["LineStrips2D:strips"])[:, 0]
    np.testing.assert_array_equal(segments[1:, 0], segments[:-1, 1])  # a continuous line
    np.testing.assert_array_equal(segments[:, 1], res["Z"][:, :2].astype(f32))
    arrows = rec["/world/PD/force"]["rows"]
    np.testing.assert_allclose(np.array(arrows["Arrows2D:vectors"])[:, 0],
                               res["F"][:, :2] * DEFAULT_SCALE, atol=1e-6)
    np.testing.assert_array_equal(np.array(arrows["Arrows2D:origins"])[:, 0], task)
    reference = np.array(rec["/world/PD/reference"]["rows"]["Points2D:positions"])[:, 0]
    np.testing.assert_array_equal(reference, res["Z_d"][:, :2].astype(f32))
    body = rec["/world/PD/robot/body"]["static"]
    assert body["Boxes2D:half_sizes"] == [[pytest.approx(0.225), pytest.approx(0.175)]]
    wheels = rec["/world/PD/robot/wheels"]["static"]["Boxes2D:centers"]
    assert wheels == [[0.0, 0.25], [0.0, -0.25]]


DEFAULT_SCALE = robot_rerun.LAYOUT.map.arrow_scale


def test_bulk_scene_has_obstacles_zones_path_and_a_y_up_map(runs, bulk):
    _, rec = bulk
    obstacles = rec["/world/scene/obstacles"]["static"]
    assert obstacles["Points2D:positions"] == [[pytest.approx(1.0), pytest.approx(1.05)]]
    assert obstacles["Points2D:radii"] == [pytest.approx(0.2)]
    for entity, width in (("influence_zones", RHO0), ("desired_clearance", 0.27172)):
        circle = np.array(rec[f"/world/scene/{entity}"]["static"]["LineStrips2D:strips"][0])
        np.testing.assert_allclose(np.hypot(circle[:, 0] - 1.0, circle[:, 1] - 1.05),
                                   0.2 + width, rtol=1e-6)
    path = np.array(rec["/world/scene/path"]["static"]["LineStrips2D:strips"][0])
    np.testing.assert_allclose(path, runs["PD"].metadata["path"], rtol=1e-6)
    assert rec["/world"]["static"]["Transform3D:scale"] == [[1.0, -1.0, 1.0]]


def test_bulk_events_log_each_switch_of_s_at_its_time(runs, bulk):
    _, rec = bulk
    res = runs["PD"]
    s = res.component("S", 0)
    switches = np.flatnonzero(np.diff(s)) + 1
    assert len(switches) == 2  # into the influence zone and out again
    events = rec["/events/PD"]["rows"]
    assert events["step"] == [0, *switches]
    assert single(events, "TextLog:text") == ["PD: S = 1 at start (position control)",
                                      "PD: S: 1 → 0 (force control)",
                                      "PD: S: 0 → 1 (position control)"]
    assert single(events, "TextLog:level") == ["INFO"] * 3


def test_bulk_file_passes_rerun_verify_and_carries_a_blueprint(bulk):
    path, _ = bulk
    tvr.verify(path)
    reader = RrdReader(path)
    assert [r.application_id for r in reader.recordings()] == ["toolkit_E3"]
    assert [b.application_id for b in reader.blueprints()] == ["toolkit_E3"]
    views = {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        for col in batch.schema.names:
            if col.endswith("display_name"):
                views[chunk.entity_path] = batch.column(col).to_pylist()[-1][0]
    titles = set(views.values())
    assert {"Fig. 2: x [m]", "Fig. 5: F_x error [N]", "Fig. 9: θ_R [rad]",
            "Map (x right, y up) [m]"} <= titles


def test_bulk_map_bounds_cover_zones_path_goal_and_robot_with_a_margin(runs, bulk):
    reader = RrdReader(bulk[0])
    bounds = [chunk.to_record_batch().column("VisualBounds2D:range").to_pylist()[-1][0]
              for chunk in reader.stream(store=reader.blueprints()[0])
              if chunk.entity_path.endswith("/VisualBounds2D")]
    ox, oy, rad = OBSTACLE
    reach = rad + max(RHO0, runs["PD"].metadata["scenario"]["desired_clearance"])
    points = [[ox - reach, oy - reach], [ox + reach, oy + reach], [2.0, 2.0]]   # zones, goal
    points += runs["PD"].metadata["path"]
    for res in runs.values():
        points += res["Z"][:, :2].tolist()
        # the robot drawing reaches hypot(r, l/2 + r/10) from its axle midpoint
        body = np.hypot(0.3, 0.25 + 0.03)
        q = res["q"][:, :2]
        points += (q - body).tolist() + (q + body).tolist()
    low, high = np.min(points, axis=0), np.max(points, axis=0)
    pad = max(0.08 * float(np.max(high - low)), 0.1)
    # the view draws /world through its y flip: its y range is mirrored
    assert len(bounds) == 1
    np.testing.assert_allclose(bounds[0]["x_range"], [low[0] - pad, high[0] + pad], rtol=1e-12)
    np.testing.assert_allclose(bounds[0]["y_range"], [-high[1] - pad, -low[1] + pad], rtol=1e-12)


# -------------------------------------------------------------------------------- live streaming


def test_live_chunks_give_the_same_rows_as_bulk(runs, bulk, tmp_path):
    _, whole = bulk
    notices = []
    with LiveSink("save", path=tmp_path / "live.rrd", notify=notices.append) as sink:
        for part in chunks_of(runs["PD"], [1, 299, 700, 250]):
            sink.on_chunk(part, label="PD")
        for part in chunks_of(runs["ENN+fuzzy"], [1000]):
            sink.for_run("ENN+fuzzy")(part)
    assert notices == []
    live = read_recording(sink.path)
    assert set(live) == set(whole)
    for entity, data in whole.items():
        assert live[entity]["rows"].keys() == data["rows"].keys(), entity
        for column, values in data["rows"].items():
            assert live[entity]["rows"][column] == values, (entity, column)
    tvr.verify(sink.path)


def test_live_run_without_label_is_named_after_its_controller(runs, tmp_path):
    """The robot's layout declares the entry naming a run (``label_key``); the toolkit's default
    layout declares none, and an unlabelled run is ``run``."""
    path = log_results(runs["PD"], tmp_path / "one")   # the robot's layout (see above)
    assert path.name == "one.rrd"
    assert "/signals/position/x/pd" in read_recording(path)
    plain = read_recording(tvr.log_results(runs["PD"], tmp_path / "two"))
    assert any(e.endswith("/run") for e in plain) and not any(e.endswith("/pd") for e in plain)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_streaming_to_a_listening_server_delivers_every_row(runs, tmp_path):
    port = _free_port()
    received = tmp_path / "received.rrd"
    server = subprocess.Popen([str(tvr.rerun_executable()), "--save", str(received),
                               "--port", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while not tvr.viewer_listening(str(port)):
            assert time.monotonic() < deadline, "the rerun gRPC server did not start"
            time.sleep(0.05)
        notices = []
        with LiveSink("connect", url=str(port), path=tmp_path / "local.rrd",
                      notify=notices.append) as sink:
            assert sink.viewer_url == f"rerun+http://127.0.0.1:{port}/proxy"
            for part in chunks_of(runs["PD"], [400] * 5):
                sink.on_chunk(part, label="PD")
        assert notices == []
        n = len(runs["PD"])
        while True:
            try:
                got = read_recording(received, footer=False)
            except Exception:  # the server may be mid-write
                got = {}
            rows = got.get("/signals/position/x/PD", {}).get("rows", {})
            if len(rows.get("step", [])) == n or time.monotonic() > deadline:
                break
            time.sleep(0.2)
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
    local = read_recording(sink.path)
    for entity in ("/signals/position/x/PD", "/signals/enn/force/PD", "/world/PD/robot",
                   "/world/PD/trajectory", "/events/PD"):
        assert got[entity]["rows"] == local[entity]["rows"], entity
    assert got["/signals/position/x/PD"]["rows"]["step"] == list(range(n))


def _no_grpc_sink(monkeypatch):
    """Make any gRPC sink fail the test: with nobody listening one blocks for seconds (what
    that costs: benchmarks/rerun_logging.py)."""
    def refuse(*args, **kwargs):
        raise AssertionError("a gRPC sink was opened")

    monkeypatch.setattr(tvr.rr, "GrpcSink", refuse)


def test_streaming_with_no_viewer_says_so_once_does_not_stall_and_keeps_the_file(runs, tmp_path,
                                                                                monkeypatch):
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    _no_grpc_sink(monkeypatch)   # the probe found nobody: the sink must not try to connect
    notices = []
    with LiveSink("connect", url=url, path=tmp_path / "alone.rrd", notify=notices.append) as sink:
        for part in chunks_of(runs["PD"], [200] * 10):
            sink.on_chunk(part, label="PD")
    assert sink.viewer_url is None
    assert len(notices) == 1 and url in notices[0] and "file only" in notices[0]
    rows = read_recording(sink.path)["/signals/position/x/PD"]["rows"]
    assert rows["step"] == list(range(len(runs["PD"])))


def test_a_viewer_that_vanishes_mid_run_costs_neither_time_nor_the_file(runs, tmp_path):
    port = _free_port()
    server = subprocess.Popen([str(tvr.rerun_executable()), "--save", str(tmp_path / "r.rrd"),
                               "--port", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while not tvr.viewer_listening(str(port)):
        assert time.monotonic() < deadline, "the rerun gRPC server did not start"
        time.sleep(0.05)
    notices = []
    with LiveSink("connect", url=str(port), path=tmp_path / "kept.rrd",
                  notify=notices.append) as sink:
        assert sink.viewer_url is not None
        for i, part in enumerate(chunks_of(runs["PD"], [200] * 10)):
            if i == 3:
                server.kill()
                server.wait()
            sink.on_chunk(part, label="PD")
    assert len(notices) == 1 and "the file has it" in notices[0]
    rows = read_recording(sink.path)["/signals/position/x/PD"]["rows"]
    assert rows["step"] == list(range(len(runs["PD"])))


def test_spawn_without_a_display_says_so_once_and_keeps_the_file(runs, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    _no_grpc_sink(monkeypatch)

    def no_spawn(*args, **kwargs):
        raise AssertionError("a viewer was spawned without a display")

    monkeypatch.setattr(tvr.rr, "spawn", no_spawn)
    notices = []
    sink = LiveSink("spawn", url=str(_free_port()), path=tmp_path / "spawned.rrd",
                    notify=notices.append)
    sink.on_chunk(runs["PD"], label="PD")
    path = sink.close()
    assert sink.viewer_url is None
    assert len(notices) == 1 and "no display" in notices[0]
    assert len(read_recording(path)["/world/PD/robot"]["rows"]["step"]) == len(runs["PD"])


def test_a_failed_run_keeps_what_was_streamed_as_a_partial_recording(runs, tmp_path):
    notices = []
    with pytest.raises(RuntimeError, match="diverged"):
        with LiveSink(path=tmp_path / "e3.rrd", notify=notices.append) as sink:
            sink.on_chunk(chunks_of(runs["PD"], [500])[0], label="PD")
            raise RuntimeError("diverged")
    assert not (tmp_path / "e3.rrd").exists()
    partial = tmp_path / "e3.partial.rrd"
    assert sink.path == partial
    assert notices == [f"run failed; what was recorded so far is kept in {partial}"]
    assert read_recording(partial)["/signals/position/x/PD"]["rows"]["step"] == list(range(500))
    assert [p.name for p in tmp_path.iterdir()] == ["e3.partial.rrd"]


def test_a_run_that_fails_before_its_first_chunk_leaves_no_recording(tmp_path):
    notices = []
    with pytest.raises(RuntimeError, match="no compiler"):
        with LiveSink(path=tmp_path / "e3.rrd", notify=notices.append):
            raise RuntimeError("no compiler")
    assert notices == [] and list(tmp_path.iterdir()) == []


def test_ctrl_c_with_rerun_save_tells_one_story(runs, tmp_path, monkeypatch, capsys):
    from toolkit.commands import simulate as simulate_command

    def interrupted_run(scenario, controller, *, on_chunk=None, **options):
        # What fig1.run returns after a Ctrl-C: the samples computed so far, marked.
        part = chunks_of(runs["PD"], [300])[0]
        on_chunk(part)
        part.metadata["interrupted"] = True
        return part

    monkeypatch.setattr(simulate_command.fig1, "run", interrupted_run)
    code = cli_main(["simulate", "E3", "--controller", "pd", "--rerun", "save",
                     "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    partial = tmp_path / "E3_pd.partial.rrd"
    assert code == 130
    assert f"interrupted; what was recorded so far is kept in {partial}" in err
    assert "toolkit simulate: interrupted; stopped at t = 0.299 s; no result files (.npz, " \
        ".csv) were written" in err
    assert "nothing half written" not in err and "run failed" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["E3_pd.partial.rrd"]
    assert read_recording(partial)["/signals/position/x/pd"]["rows"]["step"] == list(range(300))


# ------------------------------------------------------------------------------- command line


def test_sink_from_args_writes_the_commands_file(runs, tmp_path):
    parser = argparse.ArgumentParser()
    tvr.add_rerun_arguments(parser)
    sink = tvr.sink_from_args(parser.parse_args(["--rerun", "save"]), tmp_path / "run.rrd")
    sink.on_chunk(runs["PD"])
    assert sink.close() == tmp_path / "run.rrd" and (tmp_path / "run.rrd").is_file()


@pytest.mark.needs_vulkan
def test_view_takes_a_headless_screenshot_of_the_real_viewer(runs, tmp_path, capsys):
    rrd = log_results(runs, tmp_path / "shot.rrd")
    png = tmp_path / "shot.png"
    assert cli_main(["view", str(rrd), "--screenshot", str(png), "--size", "1200x700"]) == 0
    assert str(png) in capsys.readouterr().out
    image = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert image.shape[1] >= 1200 and image.shape[0] >= 700
    assert image.std() > 10 and len(np.unique(image.reshape(-1, 3), axis=0)) > 200
    # The PD run's colour is on screen: its curves and robot were drawn, not just the frame.
    pd_red = np.abs(image - np.array(tvr.RUN_COLOURS[0])).sum(axis=2) < 40
    assert pd_red.sum() > 500


@pytest.mark.needs_vulkan
def test_a_screenshot_like_the_previous_one_keeps_its_bytes(bulk, tmp_path):
    first = tvr.screenshot(bulk[0], tmp_path / "first.png", size=(800, 600))
    # The previous picture, as another machine's renderer might have drawn it: a few pixels off.
    image = Image.open(first).convert("RGB")
    pixels = np.asarray(image).copy()
    pixels[10:14, 10:14] = 255 - pixels[10:14, 10:14]
    other_machine = tmp_path / "previous.png"
    Image.fromarray(pixels).save(other_machine)
    kept = tvr.screenshot(bulk[0], tmp_path / "kept.png", size=(800, 600), like=other_machine)
    assert kept.read_bytes() == other_machine.read_bytes()
    # A picture that shows something else is replaced.
    pixels[:300] = 0
    Image.fromarray(pixels).save(other_machine)
    new = tvr.screenshot(bulk[0], tmp_path / "new.png", size=(800, 600), like=other_machine)
    assert new.read_bytes() != other_machine.read_bytes()
    assert tvr.same_picture(new.read_bytes(), first.read_bytes())


def test_screenshot_without_vulkan_names_the_driver_to_install(bulk, tmp_path, monkeypatch,
                                                                  capsys):
    monkeypatch.setenv("VK_ICD_FILENAMES", "/nonexistent")   # the loader finds no driver
    monkeypatch.setattr(tvr.viewer, "_free_port", _viewer_must_not_start)
    png = tmp_path / "shot.png"
    assert cli_main(["view", str(bulk[0]), "--screenshot", str(png)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "no Vulkan driver for the headless viewer" in err
    assert "install one, e.g. `apt-get install mesa-vulkan-drivers`" in err
    assert "disk space" not in err and not png.exists()


def _viewer_must_not_start(*args, **kwargs):
    raise AssertionError("the viewer must not start")


@pytest.mark.parametrize("damage", ["truncated", "foreign"])
def test_screenshot_of_an_incomplete_recording_says_so_before_the_viewer_starts(
        bulk, tmp_path, monkeypatch, capsys, damage):
    bad = tmp_path / "bad.rrd"
    whole = bulk[0].read_bytes()
    bad.write_bytes(whole[:len(whole) // 2] if damage == "truncated"
                    else Path(sys.executable).read_bytes()[:100_000])
    monkeypatch.setattr(tvr.viewer, "_free_port", _viewer_must_not_start)
    assert cli_main(["view", str(bad), "--screenshot", str(tmp_path / "shot.png")]) == 1
    err = capsys.readouterr().err
    assert f"{bad}: not a complete recording" in err
    assert "Vulkan" not in err and "disk space" not in err


def test_a_viewer_that_dies_is_reported_as_the_viewers_failure(bulk, tmp_path, monkeypatch,
                                                                 capsys):
    # A stand-in viewer: it listens, panics as rerun does without a usable renderer, and exits.
    fake = tmp_path / "rerun"
    fake.write_text(f"""#!{sys.executable}
import socket, sys, time
port = int(sys.argv[sys.argv.index("--port") + 1])
server = socket.create_server(("127.0.0.1", port))
print("thread 'main' panicked at 'Failed to get render context'", flush=True)
time.sleep(0.5)
sys.exit(101)
""")
    fake.chmod(0o755)
    monkeypatch.setattr(tvr.viewer, "rerun_executable", lambda: fake)
    monkeypatch.setattr(tvr.viewer, "renderer_problem", lambda: None)
    assert cli_main(["view", str(bulk[0]), "--screenshot", str(tmp_path / "shot.png")]) == 1
    err = capsys.readouterr().err
    assert "no screenshot: the headless viewer stopped (exit code 101)" in err
    assert "the viewer says: thread 'main' panicked at 'Failed to get render context'" in err
    assert "disk space" not in err and not (tmp_path / "shot.png").exists()


def test_view_verify_accepts_a_recording(bulk, capsys):
    assert cli_main(["view", str(bulk[0]), "--verify"]) == 0
    assert "accepts the file" in capsys.readouterr().out


def test_view_without_a_display_says_how_to_look_instead(bulk, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli_main(["view", str(bulk[0])]) == 1
    assert "no display" in capsys.readouterr().err


def test_view_screenshot_into_an_unusable_folder_fails_before_the_viewer_starts(bulk, tmp_path,
                                                                               capsys,
                                                                               monkeypatch):
    def no_viewer(*args, **kwargs):
        raise AssertionError("the viewer must not start")

    monkeypatch.setattr(tvr.viewer, "_free_port", no_viewer)   # the first step of starting a viewer
    blocker = tmp_path / "taken"
    blocker.write_text("a file, not a folder")
    assert cli_main(["view", str(bulk[0]), "--screenshot", str(blocker / "shot.png")]) == 1
    err = capsys.readouterr().err
    assert f"cannot write into the output folder {blocker}: it is a file" in err
    assert "--screenshot" in err


# ------------------------------------------------------------------------------------- errors


def test_log_results_needs_at_least_one_run():
    with pytest.raises(RerunError, match="no results to log"):
        log_results({})


def test_log_results_refuses_spawn_and_connect_together(runs):
    with pytest.raises(RerunError, match="spawn=True or connect=URL, not both"):
        log_results(runs, spawn=True, connect="9876")


def test_labels_that_collide_as_entity_paths_are_refused(runs, tmp_path):
    with pytest.raises(RerunError, match="map to the same entity path /world/PD"):
        log_results({"PD": runs["PD"], "PD!": runs["PD"]}, tmp_path / "x.rrd")


def test_a_result_without_any_drawn_signal_names_the_layout(tmp_path):
    res = SimResult(np.arange(3.0), {"voltage": np.ones(3)}, {})
    with pytest.raises(RerunError, match="none of the signals the Rerun layout draws.*voltage"):
        log_results({"motor": res}, tmp_path / "x.rrd")


def test_malformed_obstacles_name_the_metadata_field(runs, tmp_path):
    res = runs["PD"].select(["Z"])
    res.metadata["scenario"] = {"obstacles": [[1.0, 2.0]]}
    with pytest.raises(RerunError,
                       match=r"metadata\['scenario'\]\['obstacles'\]\[0\].*\[x, y, R\]"):
        log_results({"PD": res}, tmp_path / "x.rrd")


def test_malformed_robot_dimensions_name_the_metadata_field(runs, tmp_path):
    res = runs["PD"].select(["q"])
    res.metadata["robot"] = {"r": 0.3}
    with pytest.raises(RerunError, match=r"metadata\['robot'\].*wheel radius 'r' and wheel "
                       "distance 'l'"):
        log_results({"PD": res}, tmp_path / "x.rrd")


def test_missing_robot_dimensions_are_a_warning_in_the_event_log(runs, tmp_path):
    res = runs["PD"].select(["q", "Z"])
    del res.metadata["robot"]
    rec = read_recording(log_results({"PD": res}, tmp_path / "x.rrd"))
    assert "no robot dimensions" in single(rec["/events/PD"]["rows"], "TextLog:text")[0]
    assert "/world/PD/robot/body" not in rec and "/world/PD/robot/heading" in rec


def test_warnings_and_non_finite_values_go_to_the_event_log(runs, tmp_path):
    res = runs["PD"].select(["Z", "tau"])
    res.data["tau"] = res["tau"].copy()
    res.data["tau"][1500:, 0] = np.nan
    res.metadata["warnings"] = ["parameter set paper_tableI is unphysical",
                                {"time": 0.25, "text": "clearance below rho_d"}]
    events = read_recording(log_results({"PD": res}, tmp_path / "x.rrd"))["/events/PD"]["rows"]
    assert single(events, "TextLog:level") == ["WARN"] * 3
    assert events["step"] == [0, 250, 1500]
    assert single(events, "TextLog:text") == ["PD: parameter set paper_tableI is unphysical",
                                      "PD: clearance below rho_d",
                                      "PD: signal 'tau' is not finite from t = 1.5 s"]


def test_a_chunk_with_other_signals_than_the_first_is_refused(runs, tmp_path):
    first, second = chunks_of(runs["PD"], [100, 100])[:2]
    with LiveSink(path=tmp_path / "x.rrd", notify=lambda m: None) as sink:
        sink.on_chunk(first, label="PD")
        with pytest.raises(RerunError, match="every chunk of a run must hold the same signals"):
            sink.on_chunk(second.select(["Z", "Z_d"]), label="PD")


def test_a_closed_sink_refuses_more_chunks(runs, tmp_path):
    sink = LiveSink(path=tmp_path / "x.rrd")
    sink.on_chunk(runs["PD"])
    sink.close()
    with pytest.raises(RerunError, match="sink is closed"):
        sink.on_chunk(runs["PD"])


def test_a_malformed_planned_path_names_the_point(runs, tmp_path):
    res = runs["PD"].select(["Z"])
    res.metadata["path"] = [[0.0, 0.0], [1.0, "far"], [2.0, 2.0]]
    with pytest.raises(RerunError, match=r"metadata\['path'\]\[1\]\[1\] = 'far' is not a finite"):
        log_results({"PD": res}, tmp_path / "x.rrd")
