"""Rerun recordings with no package layout: reading a recording back, the --rerun argument, the
viewer's command line and the checks of a recording file. The robot's recordings are in
test_wr_rerun.py."""

import argparse
import io
import warnings

import numpy as np
import pyarrow as pa
import pytest
from PIL import Image
from rerun.chunk import RrdReader
from small_models import tracking_run

from toolkit.cli import main as cli_main
from toolkit.result import SimResult
from toolkit.viz import rerun as tvr
from toolkit.viz.rerun import RerunError

# Any API misuse rerun reports as a warning fails the test.
pytestmark = pytest.mark.filterwarnings("error::rerun.error_utils.RerunWarning")


def chunks_of(result: SimResult, sizes) -> list[SimResult]:
    """Split a result into consecutive chunks of the given sizes (the last takes the rest)."""
    edges = np.cumsum([0, *sizes])
    edges = [int(e) for e in edges if e < len(result)] + [len(result)]
    return [SimResult(result.time[a:b], {k: result[k][a:b] for k in result.names},
                      dict(result.info), dict(result.metadata))
            for a, b in zip(edges[:-1], edges[1:])]


def read_recording(path, footer: bool = True) -> dict:
    """{entity path: {"static": {column: value}, "rows": {column: list}}}, temporal rows by step.

    ``footer=False`` reads a stream a gRPC server wrote without a closing manifest.
    """
    entities: dict = {}
    with warnings.catch_warnings():
        if not footer:
            warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = RrdReader(path)
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        entry = entities.setdefault(chunk.entity_path, {"static": {}, "rows": {}})
        columns = {}
        for name in batch.schema.names:
            if name == "rerun.controls.RowId":
                continue
            column = batch.column(name)
            if pa.types.is_duration(column.type):
                column = column.cast(pa.int64())  # nanoseconds, exactly
            columns[name] = column.to_pylist()
        if chunk.is_static:
            entry["static"].update({k: v[-1] for k, v in columns.items()})
        else:
            for k, v in columns.items():
                entry["rows"].setdefault(k, []).extend(v)
    for entry in entities.values():
        rows = entry["rows"]
        if "step" in rows:
            order = np.argsort(rows["step"], kind="stable")
            entry["rows"] = {k: [v[i] for i in order] for k, v in rows.items()}
    return entities


def single(rows: dict, column: str) -> list:
    """The one value each row holds of a component column."""
    return [v[0] for v in rows[column]]


def scalars(entity) -> np.ndarray:
    return np.array(entity["rows"]["Scalars:scalars"], dtype=float)


def test_rerun_argument_parses_every_target():
    parser = argparse.ArgumentParser()
    tvr.add_rerun_arguments(parser)
    assert parser.parse_args([]).rerun is None
    assert parser.parse_args(["--rerun", "save"]).rerun == tvr.RerunTarget("save")
    assert parser.parse_args(["--rerun", "spawn"]).rerun == tvr.RerunTarget("spawn")
    assert parser.parse_args(["--rerun", "connect"]).rerun == \
        tvr.RerunTarget("connect", tvr.DEFAULT_URL)
    assert parser.parse_args(["--rerun", "connect=9999"]).rerun.url == \
        "rerun+http://127.0.0.1:9999/proxy"
    assert parser.parse_args(["--rerun", "connect=rerun+http://host:1234/proxy"]).rerun.url == \
        "rerun+http://host:1234/proxy"
    assert tvr.sink_from_args(parser.parse_args([]), "x.rrd") is None


def test_rerun_argument_rejects_an_unknown_target(capsys):
    parser = argparse.ArgumentParser(prog="toolkit simulate")
    tvr.add_rerun_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(["--rerun", "stream"])
    assert "choose one of save, spawn, connect, connect=URL" in capsys.readouterr().err


def _png(pixels: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(pixels.astype(np.uint8)).save(out, format="PNG")
    return out.getvalue()


def test_same_picture_tolerates_renderer_noise_only():
    rng = np.random.default_rng(1)
    picture = rng.integers(0, 256, size=(300, 400, 3))
    noisy = picture.copy()
    noisy[rng.integers(0, 300, 60), rng.integers(0, 400, 60)] = 0    # 60 stray pixels: 0.05 %
    assert tvr.same_picture(_png(picture), _png(noisy))
    moved = picture.copy()
    moved[100:140, :] = picture[110:150, :]                           # a band changed: 13 %
    assert not tvr.same_picture(_png(picture), _png(moved))
    assert not tvr.same_picture(_png(picture), _png(np.clip(picture + 40, 0, 255)))
    assert not tvr.same_picture(_png(picture), _png(picture[:, :399]))  # another size
    assert not tvr.same_picture(_png(picture), b"not a picture")


def test_view_names_a_missing_recording(tmp_path, capsys):
    assert cli_main(["view", str(tmp_path / "nope.rrd")]) == 1
    assert "nope.rrd: no such recording" in capsys.readouterr().err


@pytest.mark.parametrize("url, message", [
    ("http://127.0.0.1:9876/proxy", "expected rerun\\+http://HOST:PORT/proxy"),
    ("rerun+http://127.0.0.1:9876/other", "the path must be /proxy"),
    ("127.0.0.1:port", "the port is not a number"),
])
def test_bad_viewer_urls_are_refused_with_the_expected_form(url, message):
    with pytest.raises(RerunError, match=message):
        tvr.normalise_url(url)


@pytest.mark.parametrize("text, message", [
    ("stream", "choose one of save, spawn, connect"),
    ("save=1234", "only connect takes a URL"),
])
def test_bad_targets_are_refused(text, message):
    with pytest.raises(RerunError, match=message):
        tvr.parse_target(text)


def test_verify_rejects_a_file_that_is_not_a_recording(tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(RerunError, match="bad.rrd: not a complete recording"):
        tvr.verify(bad)


def test_screenshot_needs_a_recording_file(tmp_path):
    (tmp_path / "run.npz").write_bytes(b"")
    with pytest.raises(RerunError, match=r"run.npz: not a Rerun recording \(expected a .rrd"):
        tvr.screenshot(tmp_path / "run.npz", tmp_path / "x.png")


# ------------------------------------------------------- bulk and live, on the default layout
@pytest.fixture(scope="module")
def tracking():
    return {"PD": tracking_run("pd"), "ENN+fuzzy": tracking_run("enn_fpd", wobble=0.01)}


def test_live_chunks_of_a_diagrams_runs_give_the_same_rows_as_bulk(tracking, tmp_path):
    whole = read_recording(tvr.log_results(tracking, tmp_path / "bulk.rrd"))
    notices = []
    with tvr.LiveSink("save", path=tmp_path / "live.rrd", notify=notices.append) as sink:
        for part in chunks_of(tracking["PD"], [1, 299, 700, 250]):
            sink.on_chunk(part, label="PD")
        for part in chunks_of(tracking["ENN+fuzzy"], [1000]):
            sink.for_run("ENN+fuzzy")(part)
    assert notices == []
    live = read_recording(sink.path)
    assert set(live) == set(whole) and len(whole) > 2
    for entity, data in whole.items():
        assert live[entity]["rows"] == data["rows"], entity
    tvr.verify(sink.path)


def test_a_failed_live_run_keeps_what_was_streamed_as_a_partial_recording(tracking, tmp_path):
    notices = []
    with pytest.raises(RuntimeError, match="diverged"):
        with tvr.LiveSink(path=tmp_path / "run.rrd", notify=notices.append) as sink:
            sink.on_chunk(chunks_of(tracking["PD"], [500])[0], label="PD")
            raise RuntimeError("diverged")
    partial = tmp_path / "run.partial.rrd"
    assert sink.path == partial and not (tmp_path / "run.rrd").exists()
    assert notices == [f"run failed; what was recorded so far is kept in {partial}"]
    # the default layout: one entity per block and unit
    assert read_recording(partial)["/signals/plant/m/PD"]["rows"]["step"] == list(range(500))
    assert [p.name for p in tmp_path.iterdir()] == ["run.partial.rrd"]


def test_a_live_sink_refuses_a_changed_chunk_and_chunks_after_closing(tracking, tmp_path):
    first, second = chunks_of(tracking["PD"], [100, 100])[:2]
    with tvr.LiveSink(path=tmp_path / "x.rrd", notify=lambda m: None) as sink:
        sink.on_chunk(first, label="PD")
        with pytest.raises(RerunError, match="every chunk of a run must hold the same signals"):
            sink.on_chunk(second.select(["plant.pos"]), label="PD")
    with pytest.raises(RerunError, match="sink is closed"):
        sink.on_chunk(second, label="PD")
    with pytest.raises(RerunError, match="no results to log"):
        tvr.log_results({})
    with pytest.raises(RerunError, match="spawn=True or connect=URL, not both"):
        tvr.log_results(tracking, spawn=True, connect="9876")
