"""The digest of a Rerun recording: what it holds, not when or with which ids it was written."""

import dataclasses

import numpy as np
import pytest
from small_models import tracking_run

from toolkit.viz.rerun import RerunError, default_layout, log_results, recording_digest


def record(path, runs, layout=None):
    layout = default_layout(list(runs.values())) if layout is None else layout
    return log_results(runs, path, layout=layout, application_id="toolkit_E3",
                       recording_name="E3, two controllers")


@pytest.fixture(scope="module")
def runs():
    return {"PD": tracking_run("pd"), "ENN+fuzzy": tracking_run("enn_fpd", wobble=0.01)}


def test_the_same_runs_recorded_twice_differ_in_bytes_but_not_in_digest(runs, tmp_path):
    a, b = record(tmp_path / "a.rrd", runs), record(tmp_path / "b.rrd", runs)
    # Rerun writes fresh recording, chunk and row ids and the start time into every file.
    assert a.read_bytes() != b.read_bytes()
    assert recording_digest(a) == recording_digest(b)
    assert len(recording_digest(a)) == 64


def test_the_digest_follows_the_data_and_the_blueprint(runs, tmp_path):
    reference = recording_digest(record(tmp_path / "a.rrd", runs))
    moved = dict(runs)
    pd = runs["PD"]
    z = pd["plant.pos"].copy()
    z[500, 0] += 1e-3                                      # one sample 1 mm elsewhere
    moved["PD"] = dataclasses.replace(pd, data={**pd.data, "plant.pos": z})
    assert recording_digest(record(tmp_path / "moved.rrd", moved)) != reference
    # Another title of one panel changes only the blueprint.
    layout = default_layout(list(runs.values()))
    retitled = dataclasses.replace(layout, panels=(dataclasses.replace(
        layout.panels[0], title=layout.panels[0].title + " (renamed)"),) + layout.panels[1:])
    assert recording_digest(record(tmp_path / "retitled.rrd", runs, retitled)) != reference


def test_a_last_bit_difference_between_machines_keeps_the_digest(runs, tmp_path):
    reference = recording_digest(record(tmp_path / "a.rrd", runs))
    pd = runs["PD"]
    z = pd["plant.pos"].copy()
    z[::7] = np.nextafter(z[::7], np.inf)                 # one ulp on every 7th sample
    other = {**runs, "PD": dataclasses.replace(pd, data={**pd.data, "plant.pos": z})}
    assert recording_digest(record(tmp_path / "other.rrd", other)) == reference


def test_a_file_that_is_no_whole_recording_has_no_digest(runs, tmp_path):
    whole = record(tmp_path / "a.rrd", runs).read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(RerunError, match="not a complete recording"):
        recording_digest(cut)
