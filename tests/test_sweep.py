"""toolkit sweep: sweep files, batched runs into a Parquet table, dask clusters, bad input.

The diagram is tiny (test_batch's x' = k (r - x), x(0) = x0), so every run has a closed form:
x(t) = r + (x0 - r) exp(-k t).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from toolkit.cli import main
from toolkit.result import SimResult
from toolkit.sweep.run import SweepSettings, read_table, run_sweep
from toolkit.sweep.spec import SweepError

METRICS = '''
[metrics.x_final]
reduce = "final"
signal = "x.y"
[metrics.x_peak]
reduce = "max_abs"
signal = "x.y"
'''

RANDOM = '''duration = 0.5
runs = 9
seed = 5
batch_size = 2
[random."k.k"]
distribution = "truncated_normal"
mean = 2.0
std = 1.0
low = 0.5
high = 4.0
[random."x0:x.x"]
distribution = "uniform"
low = -1.0
high = 1.0
''' + METRICS


@pytest.fixture(scope="module")
def diagram() -> str:
    """The first-order loop of test_batch, as FILE.py:FACTORY."""
    return f"{Path(__file__).with_name('test_batch.py')}:first_order"


def sweep_file(folder: Path, text: str, name: str = "sweep.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def settings(diagram, file, out, **kw) -> SweepSettings:
    return SweepSettings(diagram, None, file, out, workers=kw.pop("workers", 0),
                         progress=False, **kw)


def table_rows(out: Path) -> list[dict]:
    """The result table without the wall time (the one column that differs between runs)."""
    rows = pq.read_table(out / "results.parquet").to_pylist()
    for r in rows:
        r.pop("wall_time")
    return rows


def test_grid_sweep_matches_the_closed_form_run_by_run(diagram, tmp_path):
    file = sweep_file(tmp_path, 'duration = 1.0\n[grid]\n"k.k" = [0.5, 1.0, 2.0, 4.0]\n'
                      '"r.value" = { start = 1.0, stop = 2.0, num = 3 }\n' + METRICS)
    outcome = run_sweep(settings(diagram, file, tmp_path / "out"))
    rows = table_rows(tmp_path / "out")
    assert outcome.total == len(rows) == 12 and outcome.failed == 0
    assert [r["run"] for r in rows] == list(range(12))
    t_last = 0.999   # the last of 1000 samples
    for r in rows:
        expected = r["r.value"] * (1 - math.exp(-r["k.k"] * t_last))
        assert r["x_final"] == pytest.approx(expected, rel=1e-10)
        assert r["x_peak"] == pytest.approx(expected, rel=1e-10)
        assert r["status"] == "ok"
    assert sorted({(r["k.k"], r["r.value"]) for r in rows}) == sorted(
        (k, v) for k in (0.5, 1.0, 2.0, 4.0) for v in (1.0, 1.5, 2.0))


def test_a_seed_reproduces_a_random_sweep_exactly(diagram, tmp_path):
    file = sweep_file(tmp_path, RANDOM)
    for out in ("a", "b"):
        run_sweep(settings(diagram, file, tmp_path / out))
    run_sweep(settings(diagram, file, tmp_path / "c", seed=6))
    a, b, c = (table_rows(tmp_path / o) for o in "abc")
    assert a == b
    assert [r["k.k"] for r in a] != [r["k.k"] for r in c]
    for r in a:   # the sampled values are the ones that ran, and lie in their bounds
        assert 0.5 <= r["k.k"] <= 4.0 and -1.0 <= r["x0:x.x"] <= 1.0
        expected = 1 + (r["x0:x.x"] - 1) * math.exp(-r["k.k"] * 0.499)
        assert r["x_final"] == pytest.approx(expected, rel=1e-9)


def test_a_toolkit_metrics_function_gives_what_it_gives_on_a_single_run(diagram, tmp_path):
    file = sweep_file(tmp_path, 'duration = 0.3\n[list]\n"k.k" = [0.5, 3.0]\n'
                      '[metrics.effort]\nfunction = "control_effort"\nsignal = "k.y"\n'
                      '[metrics.peak]\nfunction = "peak_magnitude"\nsignal = "e.y"\n')
    run_sweep(settings(diagram, file, tmp_path / "out"))
    from toolkit.metrics import control_effort, peak_magnitude
    from toolkit.packages import load_file
    from toolkit.simulate import simulate

    flat = load_file(diagram).diagram("first_order")
    for row in table_rows(tmp_path / "out"):
        single = simulate(flat, duration=0.3, p={"k.k": row["k.k"]}, progress=False)
        assert row["effort"] == control_effort(single, "k.y")
        assert row["peak"] == peak_magnitude(single, "e.y")


def test_latin_hypercube_puts_one_draw_in_each_stratum(diagram, tmp_path):
    file = sweep_file(tmp_path, 'duration = 0.01\nruns = 10\nsampling = "latin_hypercube"\n'
                      '[random."k.k"]\ndistribution = "uniform"\nlow = 0.0\nhigh = 10.0\n'
                      + METRICS)
    run_sweep(settings(diagram, file, tmp_path / "out"))
    ks = [r["k.k"] for r in table_rows(tmp_path / "out")]
    assert sorted(int(k) for k in ks) == list(range(10))


def test_a_diverging_run_is_recorded_and_the_rest_complete(diagram, tmp_path):
    file = sweep_file(tmp_path, 'duration = 2.0\nbatch_size = 3\n[list]\n'
                      '"k.k" = [1.0, -30000.0, 2.0]\n"r.value" = [1.0, 1.0, 3.0]\n' + METRICS)
    outcome = run_sweep(settings(diagram, file, tmp_path / "out"))
    ok, bad, ok2 = table_rows(tmp_path / "out")
    assert outcome.failed == 1
    assert bad["status"] == "failed" and bad["fail_signal"] == "x.x"
    assert 0 < bad["fail_step"] < 2000
    assert bad["fail_time"] == pytest.approx(bad["fail_step"] * 1e-3)
    assert bad["x_final"] is None
    assert ok["status"] == ok2["status"] == "ok"
    assert ok2["x_final"] == pytest.approx(3 * (1 - math.exp(-2 * 1.999)), rel=1e-10)


def test_variants_vector_components_and_offsets(diagram, tmp_path):
    file = sweep_file(tmp_path, '''duration = 0.2
runs = 4
[random."x0:x.x"]
distribution = "normal"
mean = 0.0
std = 0.1
around = "offset"
[random."k.k"]
distribution = "uniform"
low = -0.1
high = 0.1
around = "scale"
[[variant]]
name = "slow"
set = { "k.k" = 1.0 }
[[variant]]
name = "fast"
set = { "k.k" = 10.0 }
''' + METRICS)
    run_sweep(settings(diagram, file, tmp_path / "out"))
    rows = table_rows(tmp_path / "out")
    assert [r["variant"] for r in rows] == ["slow"] * 4 + ["fast"] * 4
    for slow, fast in zip(rows[:4], rows[4:]):   # the same draws, around each nominal
        assert fast["k.k"] == pytest.approx(10 * slow["k.k"])
        assert fast["x0:x.x"] == slow["x0:x.x"]
        assert 0.9 <= slow["k.k"] <= 1.1


def test_cli_on_a_package_diagram_keeps_runs_and_writes_pictures(tmp_path, capsys):
    file = sweep_file(tmp_path, '''duration = 0.5
runs = 4
objective = "max_abs_x"
[random."plant.m_pole"]
distribution = "uniform"
low = -0.2
high = 0.2
around = "scale"
[random."state_feedback.k"]       # a vector parameter, by component (the LQR gains)
distribution = "uniform"
low = [-0.1, -0.1, 0.0, 0.0]
high = [0.1, 0.1, 0.0001, 0.0001]
around = "scale"
''')
    out = tmp_path / "out"
    assert main(["sweep", "cart_pole:balance", "initial_tilt", str(file), "--workers", "0",
                 "--out", str(out), "--keep", "worst:1,best:1"]) == 0
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 4 and "max_abs_theta" in table.column_names   # the package hook
    from toolkit.models.cart_pole.control import lqr_gain

    nominal = lqr_gain().ravel()
    for i, bound in enumerate((0.1, 0.1, 1e-4, 1e-4)):
        ratio = np.array(table.column(f"state_feedback.k[{i}]").to_pylist()) / nominal[i] - 1
        assert np.all(np.abs(ratio) <= bound + 1e-12) and np.ptp(ratio) > 0
    worst = max(table.to_pylist(), key=lambda r: r["max_abs_x"])
    kept = SimResult.load(out / "kept" / f"run-{worst['run']:07d}.npz")
    assert np.max(np.abs(kept["plant.state"][:, 0])) == worst["max_abs_x"]   # bit for bit
    assert (out / "kept" / "kept.rrd").stat().st_size > 0
    assert (out / "figures" / "success_rate.png").is_file()
    assert (out / "figures" / "scatter_max_abs_x.png").is_file()
    assert (out / "figures" / "dist_max_abs_x.png").is_file()
    # the start tilt is the peak |θ| whatever the mass: a constant metric gets no figure
    assert not (out / "figures" / "dist_max_abs_theta.png").exists()
    summary = (out / "summary.md").read_text()
    assert "| balance | 4 | 4 (100 %)" in summary


def test_keep_picks_worst_best_failed_runs_and_filters():
    import pyarrow as pa

    from toolkit.sweep.outputs import choose, keep_spec

    table = pa.Table.from_pylist([
        {"run": 0, "status": "ok", "e": 0.3}, {"run": 1, "status": "failed", "e": None},
        {"run": 2, "status": "ok", "e": 0.1}, {"run": 3, "status": "ok", "e": 0.7}])
    assert choose(table, keep_spec("worst:2"), "e", ["e"]) == [1, 3]   # a failure is worst
    assert choose(table, keep_spec("best:2,run:0"), "e", ["e"]) == [2, 0]
    assert choose(table, keep_spec("failed,e>0.2"), "e", ["e"]) == [1, 0, 3]
    assert choose(table, keep_spec("e < 0.2"), None, ["e"]) == [2]
    with pytest.raises(SweepError, match="'wrost:2' is not worst:N"):
        keep_spec("wrost:2")
    with pytest.raises(SweepError, match="no column 'ee' .*did you mean 'e'"):
        choose(table, keep_spec("ee>1"), "e", ["e"])


# ------------------------------------------------------------------------------- bad input
BAD = [
    ('duration = 1.0\n[grid]\n"k.kk" = [1.0]\n', r"sweep.toml:3: 'k.kk' is not a runtime "
     r"parameter .*did you mean 'k.k'"),
    ('duration = 1.0\n[grid]\n"sample_time" = [1.0]\n', r"sweep.toml:3: 'sample_time' is "
     "structural"),
    ('duration = 1.0\nruns = 3\n[random."k.k"]\ndistribution = "uniform"\nlow = 2.0\n'
     'high = 1.0\n', r"sweep.toml:5: \[random.\"k.k\"\]: low 2.0 must be below high 1.0"),
    ('duration = 1.0\nruns = 3\n[random."k.k"]\ndistribution = "normal"\nmean = 1.0\n'
     'std = -1.0\n', r"sweep.toml:6: .*std must not be negative"),
    ('duration = 1.0\nruns = 3\n[random."k.k"]\ndistribution = "gauss"\n',
     r"sweep.toml:4: field 'random.\"k.k\".distribution' = 'gauss' is not one of"),
    ('duration = 1.0\n[grid]\n"k.k" = []\n', r"sweep.toml:3: \[grid\] 'k.k' = \[\] is a grid "
     "of zero points"),
    ('duration = 1.0\n[grid]\n"k.k" = { start = 1, stop = 2, num = 0 }\n',
     r"sweep.toml:3: .*zero points"),
    ('duration = 1.0\n[grid]\n"k.k" = [1.0]\n[metrics.m]\nreduce = "peak"\nsignal = "x.y"\n',
     r"sweep.toml:5: field 'metrics.m.reduce' = 'peak' is not one of"),
    ('duration = 1.0\nrunz = 3\n', r"sweep.toml:2: field 'runz': unknown key .*did you mean "
     r"'runs'"),
]


@pytest.mark.parametrize("text,message", BAD)
def test_bad_sweep_files_are_one_line_errors_and_nothing_is_written(diagram, tmp_path, text,
                                                                    message, capsys):
    file = sweep_file(tmp_path, text)
    out = tmp_path / "out"
    assert main(["sweep", diagram, str(file), "--workers", "0", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    import re

    assert re.search(message, err), err
    assert not out.exists()


def test_an_unwritable_output_folder_is_refused_before_anything_runs(diagram, tmp_path, capsys):
    file = sweep_file(tmp_path, 'duration = 1.0\n[grid]\n"k.k" = [1.0]\n' + METRICS)
    # /proc takes no new folders, whoever asks (root too, unlike a chmod-ed folder)
    assert main(["sweep", diagram, str(file), "--workers", "0", "--out",
                 "/proc/toolkit-sweep-out"]) == 1
    err = capsys.readouterr().err
    assert "output folder /proc/toolkit-sweep-out cannot be written" in err
    assert len(err.strip().splitlines()) == 1


def test_an_unwritable_output_folder_under_a_file_is_refused(diagram, tmp_path, capsys):
    file = sweep_file(tmp_path, 'duration = 1.0\n[grid]\n"k.k" = [1.0]\n' + METRICS)
    (tmp_path / "plain").write_text("")
    assert main(["sweep", diagram, str(file), "--workers", "0", "--out",
                 str(tmp_path / "plain" / "out")]) == 1
    assert "is a file, not a folder" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_a_clear_error_within_seconds(diagram, tmp_path, capsys):
    file = sweep_file(tmp_path, 'duration = 1.0\n[grid]\n"k.k" = [1.0]\n' + METRICS)
    started = time.perf_counter()
    assert main(["sweep", diagram, str(file), "--scheduler", f"tcp://127.0.0.1:{free_port()}",
                 "--out", str(tmp_path / "out")]) == 1
    assert time.perf_counter() - started < 15
    err = capsys.readouterr().err
    assert "no dask scheduler answers there" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_an_existing_sweep_is_not_overwritten_and_resume_checks_it_is_the_same(diagram,
                                                                                tmp_path):
    file = sweep_file(tmp_path, RANDOM)
    run_sweep(settings(diagram, file, tmp_path / "out"))
    with pytest.raises(SweepError, match="already holds a sweep"):
        run_sweep(settings(diagram, file, tmp_path / "out"))
    with pytest.raises(SweepError, match="another sweep .*seed"):
        run_sweep(settings(diagram, file, tmp_path / "out", seed=99, resume=True))


def test_resume_completes_only_the_missing_runs(diagram, tmp_path):
    file = sweep_file(tmp_path, RANDOM)
    run_sweep(settings(diagram, file, tmp_path / "full"))
    run_sweep(settings(diagram, file, tmp_path / "cut"))
    parts = sorted((tmp_path / "cut" / "parts").glob("part-*.parquet"))
    for p in parts[1::2]:   # as if these batches were in flight when the sweep was killed
        p.unlink()
    kept = {p: p.stat().st_mtime_ns for p in parts[::2]}
    run_sweep(settings(diagram, file, tmp_path / "cut", resume=True))
    assert table_rows(tmp_path / "cut") == table_rows(tmp_path / "full")
    assert all(p.stat().st_mtime_ns == m for p, m in kept.items())   # done batches not redone


# ------------------------------------------------------------------------------- clusters
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args, env=None) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("dask")
    return subprocess.Popen([str(exe), *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes (no nanny: a killed worker stays
    dead) on loopback; the workers have their own, empty build folder."""
    from dask.distributed import Client

    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    worker_build = tmp_path_factory.mktemp("worker_build")
    env = dict(os.environ, TOOLKIT_BUILD_DIR=str(worker_build))
    procs = [_dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard")]
    workers = [_dask("worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                     "--host", "127.0.0.1", env=env) for _ in range(2)]
    procs += workers
    try:
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers, worker_build
    finally:
        for p in procs:   # ours, by pid; nothing of theirs needs a clean shutdown
            if p.poll() is None:
                p.kill()
            p.wait(10)


SLOW = '''duration = 300.0
runs = 40
seed = 11
batch_size = 2
[random."k.k"]
distribution = "uniform"
low = 0.5
high = 2.0
''' + METRICS


@pytest.fixture(scope="module")
def slow(diagram, tmp_path_factory) -> tuple[Path, list[dict]]:
    """A sweep of 20 batches of ~50 ms, long enough to kill something in the middle, and its
    table run undisturbed in this process."""
    folder = tmp_path_factory.mktemp("slow")
    file = sweep_file(folder, SLOW)
    run_sweep(settings(diagram, file, folder / "local"))
    return file, table_rows(folder / "local")


def test_a_real_cluster_gives_the_local_table(diagram, tmp_path, cluster):
    address, _, worker_build = cluster
    file = sweep_file(tmp_path, RANDOM)
    run_sweep(settings(diagram, file, tmp_path / "local"))
    run_sweep(settings(diagram, file, tmp_path / "remote", workers=None, scheduler=address))
    assert table_rows(tmp_path / "remote") == table_rows(tmp_path / "local")
    # the workers compiled nothing: the client's library arrived in their own cache
    assert [p.name for p in (worker_build / "cache").glob("*/*.so")] == \
        ["libbatch_first_order_batch.so"]
    assert not (worker_build / "codegen").exists()


def test_a_local_cluster_gives_the_same_table(diagram, tmp_path):
    file = sweep_file(tmp_path, RANDOM)
    run_sweep(settings(diagram, file, tmp_path / "local"))
    run_sweep(settings(diagram, file, tmp_path / "cluster", workers=1))
    assert table_rows(tmp_path / "cluster") == table_rows(tmp_path / "local")


def _when_parts(out: Path, count: int, action, timeout: float = 60.0) -> threading.Thread:
    def watch():
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if len(list((out / "parts").glob("part-*.parquet"))) >= count:
                action()
                return
            time.sleep(0.01)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def test_killing_a_worker_mid_sweep_loses_no_run(diagram, tmp_path, cluster, slow):
    address, workers, _ = cluster
    file, expected = slow
    out = tmp_path / "remote"
    watcher = _when_parts(out, 3, lambda: os.kill(workers[0].pid, signal.SIGKILL))
    run_sweep(settings(diagram, file, out, workers=None, scheduler=address))
    watcher.join()
    assert workers[0].wait(10) == -signal.SIGKILL
    parts = len(list((out / "parts").glob("part-*.parquet")))
    assert parts == 20, "a batch lost or written twice"
    assert table_rows(out) == expected


def test_killing_the_client_mid_sweep_then_resume_gives_the_same_table(diagram, tmp_path,
                                                                        cluster, slow):
    address, _, _ = cluster
    file, expected = slow
    out = tmp_path / "remote"
    cmd = [sys.executable, "-m", "toolkit.cli", "sweep", diagram, str(file), "--scheduler",
           address, "--out", str(out)]
    client = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    watcher = _when_parts(out, 2, lambda: client.send_signal(signal.SIGKILL))
    watcher.join()
    client.wait(30)
    done = read_table(out).num_rows
    assert 0 < done < 40, f"{done} runs done when the client was killed"
    run_sweep(settings(diagram, file, out, workers=None, scheduler=address, resume=True))
    assert table_rows(out) == expected
