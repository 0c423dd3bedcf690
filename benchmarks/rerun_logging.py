"""Bulk Rerun logging of a finished E4 run (send_columns) against per-sample ``log``, one run;
and live streaming with no viewer listening, against writing the file only.

Prints the time of each path and their ratio, measured side by side in this process. The run is
an E4-shaped result (8 s at 1 ms, two obstacles, every Fig. 1 signal) synthesised from the
scenario geometry, or a saved run given with ``--result build/runs/e4_enn_fpd.npz``. The
streaming part sends the run in chunks of 200 samples to ``--rerun connect`` at a port where
nobody listens: as the toolkit does it (the probe finds no viewer: file only), and as an
unprobed gRPC sink would (it blocks for seconds before it drops the data).

    .venv/bin/python benchmarks/rerun_logging.py [--result FILE.npz] [--repeat 5]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.reproduction.rerun_layout import LAYOUT
from toolkit.result import SimResult
from toolkit.viz.rerun import LiveSink, log_results

#: E4 of the spec (§3): obstacles (x, y, R) [m], influence width rho0 and desired clearance [m].
E4_OBSTACLES = ((0.6, 0.65, 0.2), (1.4, 1.35, 0.2))
RHO0, RHO_D, D = 0.30, 0.27172, 0.2


def e4_like_run(duration: float = 8.0, dt: float = 1e-3) -> SimResult:
    """A slalom of the task point from (0, 0) to (2, 2) between the two E4 obstacles."""
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    s = np.clip(t / 5.0, 0.0, 1.0)
    s = s**3 * (10 - 15 * s + 6 * s**2)   # min-jerk progress, ramp time 5 s
    zx = 2.0 * s + 0.25 * np.sin(2 * np.pi * s)
    zy = 2.0 * s - 0.25 * np.sin(2 * np.pi * s)
    phi = np.unwrap(np.arctan2(np.gradient(zy) + 1e-12, np.gradient(zx) + 1e-12))
    obstacles = np.array(E4_OBSTACLES)
    to_obstacle = obstacles[None, :, :2] - np.column_stack([zx, zy])[:, None, :]
    dist = np.linalg.norm(to_obstacle, axis=2)
    rho = dist - obstacles[None, :, 2]
    delta = np.maximum(0.0, RHO0 - rho)
    fxy = (100.0 * delta[:, :, None] * to_obstacle / dist[:, :, None]).sum(axis=1)
    z = np.column_stack([zx, zy, phi])
    signals = {
        "Z": z, "Z_d": z + 0.01, "Zdot": np.gradient(z, dt, axis=0),
        "Zdot_d": np.gradient(z, dt, axis=0), "F": np.column_stack([fxy, phi]),
        "F_d": np.column_stack([1.05 * fxy, phi]), "tau": np.column_stack([np.sin(t), np.cos(t)]),
        "S": (delta.max(axis=1) == 0.0)[:, None].astype(float),
        "Phi_P": 0.01 * np.column_stack([np.sin(t)] * 3),
        "Phi_F": 0.01 * np.column_stack([np.cos(t)] * 3),
        "Kp_P": np.tile([3000.0, 2000.0, 1000.0], (n, 1)),
        "Kd_P": np.tile([80.0, 60.0, 15.0], (n, 1)),
        "Kp_F": np.tile([3000.0, 2000.0, 1000.0], (n, 1)),
        "Kd_F": np.tile([80.0, 60.0, 15.0], (n, 1)),
        "q": np.column_stack([zx - D * np.cos(phi), zy - D * np.sin(phi), phi, 10 * t, 9 * t]),
        "wheel_rates": np.tile([10.0, 9.0], (n, 1)), "clearance": rho,
    }
    info = fig1.build_diagram("E4").recorded_info()   # the E4_OBSTACLES of the shipped E4
    metadata = {"scenario": {"name": "E4", "obstacles": [list(o) for o in E4_OBSTACLES],
                             "influence_width": RHO0, "desired_clearance": RHO_D,
                             "goal": [2.0, 2.0, 0.785]},
                "controller": "enn_fpd", "robot": {"r": 0.3, "l": 0.5, "d": D},
                "sample_time": dt}
    return SimResult(t, signals, info, metadata)


def log_per_sample(result: SimResult, path: Path) -> None:
    """The alternative a user would write first: one ``log`` per entity and sample."""
    rec = rr.RecordingStream("toolkit_benchmark_per_sample")
    rec.save(str(path))
    panels = [(p.path, [(s.signal, s.component) for s in p.series if s.signal in result])
              for p in LAYOUT.panels]
    columns = {}
    for path_, series in panels:
        cols = []
        for signal, comp in series:
            info = result.info[signal]
            idx = range(info.width) if comp is None else [info.components.index(comp)]
            cols += [result[signal][:, i] for i in idx]
        if cols:
            columns[path_] = np.column_stack(cols)
    q, z, f = result["q"], result["Z"], result["F"]
    for k in range(len(result)):
        rec.set_time("sim_time", duration=float(result.time[k]))
        rec.set_time("step", sequence=k)
        for path_, values in columns.items():
            rec.log(f"/signals/{path_}/run", rr.Scalars(values[k]))
        rec.log("/world/run/robot", rr.Transform3D(
            translation=[q[k, 0], q[k, 1], 0.0],
            rotation=rr.RotationAxisAngle(axis=[0, 0, 1], radians=q[k, 2])))
        rec.log("/world/run/task_point", rr.Points2D([z[k, :2]]))
        rec.log("/world/run/trajectory", rr.LineStrips2D([[z[max(k - 1, 0), :2], z[k, :2]]]))
        rec.log("/world/run/force", rr.Arrows2D(origins=[z[k, :2]], vectors=[0.05 * f[k, :2]]))
    rec.flush()
    rec.disconnect()


def chunks(result: SimResult, size: int = 200) -> list[SimResult]:
    """The run as consecutive chunks of ``size`` samples, as a live simulation delivers it."""
    return [SimResult(result.time[a:a + size], {k: result[k][a:a + size] for k in result.names},
                      dict(result.info), dict(result.metadata))
            for a in range(0, len(result), size)]


def stream(parts: list[SimResult], path: Path, url: str | None, probe: bool = True) -> float:
    """Seconds to stream ``parts`` into a LiveSink (file, plus ``url`` if given) and close it.

    ``probe=False`` skips the toolkit's check that a viewer listens, so the gRPC sink is opened
    as a plain ``rr.GrpcSink`` would be (the cost the probe avoids).
    """
    start = time.perf_counter()
    sink = LiveSink("connect" if url and probe else "save", path=path,
                    url=url if probe else None, notify=lambda text: None, layout=LAYOUT)
    if url and not probe:
        sink.viewer_url = url   # as if the probe had answered: the sink opens a GrpcSink
    with sink:
        for part in parts:
            sink.on_chunk(part, label="ENN+fuzzy")
    return time.perf_counter() - start


def dead_url() -> str:
    """A viewer URL on a local port where nobody listens."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"rerun+http://127.0.0.1:{s.getsockname()[1]}/proxy"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--result", type=Path, default=None, help="a saved E4 run (.npz)")
    parser.add_argument("--repeat", type=int, default=5, help="bulk repetitions (median taken)")
    args = parser.parse_args()
    result = SimResult.load(args.result) if args.result else e4_like_run()
    n_values = sum(a.size for a in result.data.values())
    print(f"run: {len(result)} samples, {len(result.data)} signals, {n_values} values "
          f"({'file ' + str(args.result) if args.result else 'E4-shaped synthetic run'})")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # imports, first-call setup
        log_results({"ENN+fuzzy": result}, tmp / "warmup.rrd", layout=LAYOUT)
        bulk = []
        for i in range(args.repeat):
            start = time.perf_counter()
            log_results({"ENN+fuzzy": result}, tmp / f"bulk{i}.rrd", layout=LAYOUT)
            bulk.append(time.perf_counter() - start)
        start = time.perf_counter()
        log_per_sample(result, tmp / "per_sample.rrd")
        per_sample = time.perf_counter() - start
        size = (tmp / "bulk0.rrd").stat().st_size
        parts, url = chunks(result), dead_url()
        t_file = stream(parts, tmp / "file.rrd", None)
        t_probed = stream(parts, tmp / "probed.rrd", url)
        t_unprobed = stream(parts, tmp / "unprobed.rrd", url, probe=False)
    t_bulk = statistics.median(bulk)
    print(f"bulk (send_columns, file written and closed): {1e3 * t_bulk:8.1f} ms  "
          f"(median of {args.repeat}; min {1e3 * min(bulk):.1f} ms; {size / 1e6:.1f} MB)")
    print(f"per-sample log (same entities):               {1e3 * per_sample:8.1f} ms")
    print(f"ratio per-sample / bulk:                      {per_sample / t_bulk:8.1f}x")
    print(f"target bulk <= 50 ms: {'met' if t_bulk <= 0.050 else 'NOT met'}")
    print(f"live, {len(parts)} chunks, no viewer listening:")
    print(f"  file only (--rerun save):                   {1e3 * t_file:8.1f} ms")
    print(f"  --rerun connect (probed: file only):        {1e3 * t_probed:8.1f} ms  "
          f"({t_probed / t_file:.2f}x file only)")
    print(f"  unprobed gRPC sink:                         {1e3 * t_unprobed:8.1f} ms  "
          f"({t_unprobed / t_probed:.0f}x the probed one)")


if __name__ == "__main__":
    main()
