"""Running a sweep: batches as dask.distributed tasks, one Parquet part per finished batch.

The only module of the toolkit that imports dask. ``run_sweep(settings)`` checks everything
first (the sweep file against every variant's compiled diagram, the output folder, the
scheduler), then submits one task per batch. A worker gets each variant's compiled library once
(:class:`toolkit.batch.BatchLibrary`, scattered as bytes into its content-hash cache), so it
never compiles. The client writes each finished batch as ``parts/part-RUN.parquet`` atomically;
a killed sweep loses only the batches in flight and ``resume`` runs only the missing runs. With
``workers=0`` the batches run in this process, without dask.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from toolkit.batch import STATUS_NON_FINITE, STATUS_OK, BatchLibrary, run_batch
from toolkit.experiment import ExperimentProtocol
from toolkit.result import SimResult

if TYPE_CHECKING:
    from toolkit.packages import Found
from toolkit.sweep.plan import (Target, build_target, design, design_count, run_vectors,
                                sweep_memory, value_columns)
from toolkit.sweep.spec import (FIXED_COLUMNS, MetricSpec, SweepError, SweepSpec, check_columns,
                                keep_spec, load_sweep, named_columns)

#: Seconds to wait for a scheduler before saying it is unreachable.
CONNECT_TIMEOUT = 5.0
#: Largest kept-signal buffer of one batch [bytes].
BATCH_BYTES = 256 * 2 ** 20


@dataclass
class SweepSettings:
    """What ``toolkit sweep`` was asked (see :func:`run_sweep`): objects, not names. The
    ``diagram`` (or model, run alone) is a :class:`toolkit.packages.Found` (the command's
    :func:`toolkit.packages.resolve` of the name, ``prefer``-ring a diagram), the
    ``experiment`` one of its package's experiments (:func:`toolkit.packages.resolve_experiment`)
    or None."""

    diagram: Found
    experiment: ExperimentProtocol | None
    sweep_file: Path
    out: Path
    runs: int | None = None
    seed: int | None = None
    workers: int | None = None      # None: as many as cores; 0: this process, no dask
    scheduler: str | None = None
    resume: bool = False
    keep: str | None = None
    progress: bool = True


@dataclass
class BatchTask:
    """One batch, picklable: the runs' ids and vectors and how to measure them."""

    variant: str
    runs: np.ndarray
    x0: np.ndarray
    p: np.ndarray
    u: np.ndarray
    used: dict[str, np.ndarray]
    n_steps: int
    t0: float
    columns: np.ndarray
    record: dict
    metrics: tuple
    state_names: list[str]
    param_names: list[str]       # component names of p, for the hook's run metadata
    package_metrics: object      # the package's hook ``result -> {name: value}``, or None
    seed: int


# ------------------------------------------------------------------------------- measuring
def _reduce(how: str, x: np.ndarray, dt: float) -> float:
    a = x.ravel() if x.shape[1] == 1 else np.linalg.norm(x, axis=1)
    return float({"max": np.max, "min": np.min, "max_abs": lambda v: np.max(np.abs(v)),
                  "final": lambda v: v[-1], "mean": np.mean,
                  "rms": lambda v: np.sqrt(np.mean(v * v)),
                  "iae": lambda v: np.sum(np.abs(v)) * dt}[how](a))


def measure(task: BatchTask, kept: np.ndarray, rows: int, dt: float,
            p: np.ndarray | None = None) -> dict[str, float]:
    """Every metric of one run from its kept signal rows; ``p`` (the run's parameter vector)
    goes to the package's hook as ``result.metadata["parameters"]`` ({component name: value}),
    since a metric may depend on a swept parameter (an obstacle's sampled position)."""
    out: dict[str, float] = {}
    time_s = task.t0 + np.arange(rows) * dt
    metadata = {"sample_time": dt}
    if p is not None:
        metadata["parameters"] = dict(zip(task.param_names, map(float, p)))
    result = SimResult(time_s, {n: kept[:rows, cols] for n, (cols, _) in task.record.items()},
                       {n: info for n, (_, info) in task.record.items()}, metadata)
    for spec, cols in task.metrics:
        spec: MetricSpec
        if spec.reduce:
            out[spec.name] = _reduce(spec.reduce, kept[:rows, cols], dt)
            continue
        from toolkit import metrics as library

        value = getattr(library, spec.function)(result, spec.signal, **spec.args)
        if isinstance(value, dict):
            out.update({f"{spec.name}.{k}": float(v) for k, v in value.items()})
        else:
            out[spec.name] = float(value)
    if task.package_metrics is not None:
        for k, v in task.package_metrics(result).items():
            if isinstance(v, (int, float, np.number)) and not isinstance(v, bool):
                out[k] = float(v)
    return out


def execute_batch(lib: BatchLibrary, task: BatchTask) -> list[dict]:
    """Run one batch and measure it: one row per run (a failure is a row, never raised)."""
    outcome = run_batch(lib, task.x0, task.p, task.u, task.n_steps, task.columns, task.t0)
    rows = []
    for i, run in enumerate(task.runs):
        started = time.perf_counter()
        row = {"run": int(run), "variant": task.variant, "seed": task.seed, "status": "ok",
               "fail_step": -1, "fail_time": None, "fail_signal": "", "message": ""}
        row.update({k: float(v[i]) for k, v in task.used.items()})
        status = int(outcome.status[i])
        if status == STATUS_OK:
            try:
                row.update(measure(task, outcome.recorded[i], task.n_steps, lib.sample_time,
                                   task.p[i]))
            except Exception as exc:  # a metric failing on one run must not stop the sweep
                row.update(status="error", message=f"{type(exc).__name__}: {exc}")
        else:
            step = int(outcome.bad_step[i])
            bad = np.flatnonzero(~np.isfinite(outcome.x_last[i]))
            signal = task.state_names[bad[0]] if status == STATUS_NON_FINITE and bad.size \
                else ""
            row.update(status="failed", fail_step=step,
                       fail_time=task.t0 + step * lib.sample_time, fail_signal=signal,
                       message="non-finite state" if status == STATUS_NON_FINITE else
                       f"the compiled step failed (status {status})")
        row["wall_time"] = float(outcome.seconds[i]) + time.perf_counter() - started
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------- the table
def write_failure(path: Path, exc: OSError, then: str = "complete the sweep with --resume"
                  ) -> SweepError:
    """A failed write of ``path`` in words: a full disk called one (ENOSPC), with the path,
    and what to do: free space, then ``then``."""
    import errno

    full = exc.errno == errno.ENOSPC or os.strerror(errno.ENOSPC) in str(exc)
    reason = f"the disk is full (OSError ENOSPC, {os.strerror(errno.ENOSPC)})" if full \
        else (exc.strerror or str(exc))
    return SweepError(f"cannot write {path}: {reason}; free space there (or choose another "
                      f"--out), then {then}")


def _write_table(table, target: Path) -> Path:
    """Write ``table`` as Parquet to ``target`` atomically (a temporary file, then a rename)."""
    import pyarrow.parquet as pq

    tmp = target.parent / f".{target.name}.{os.getpid()}.tmp"
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise write_failure(target, exc) from None
    return target


def _write_part(folder: Path, rows: list[dict]) -> Path:
    import pyarrow as pa

    folder.mkdir(parents=True, exist_ok=True)
    return _write_table(pa.Table.from_pylist(rows), folder / f"part-{rows[0]['run']:07d}.parquet")


def read_table(out: Path):
    """The sweep's rows so far (every part), sorted by run, as a pyarrow Table (or None)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = sorted((out / "parts").glob("part-*.parquet"))
    if not parts:
        return None
    table = pa.concat_tables([pq.read_table(p) for p in parts], promote_options="default")
    return table.sort_by("run")


# ------------------------------------------------------------------------------- checking
def _check_writable(out: Path) -> None:
    """Raise unless ``out`` can be created and written; probes with a temporary folder in
    the nearest existing ancestor (removed again), so nothing is left behind."""
    import tempfile

    probe = out
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise SweepError(f"output folder {out}: {probe} is a file, not a folder; choose another "
                         "--out")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".sweep-probe-", dir=probe))
    except OSError as exc:
        raise SweepError(f"output folder {out} cannot be written ({probe}: "
                         f"{exc.strerror or exc}); choose another --out or fix its permissions"
                         ) from None


def _probe(address: str) -> None:
    """Fail at once when nothing listens at a ``tcp://HOST:PORT`` address (a refused
    connection is immediate; dask itself would retry until its timeout)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme != "tcp" or not parts.hostname or not parts.port:
        return   # other protocols: leave it to dask's own connect and timeout
    try:
        socket.create_connection((parts.hostname, parts.port), timeout=CONNECT_TIMEOUT).close()
    except OSError as exc:
        raise SweepError(f"--scheduler {address}: no dask scheduler answers there "
                         f"({exc.strerror or exc}); start one (dask scheduler) or check the "
                         "address") from None


def _connect(settings: SweepSettings):
    """A dask Client: to ``scheduler`` (probed, failing within seconds), or a LocalCluster."""
    if settings.scheduler:
        _probe(settings.scheduler)   # before importing dask: a refused address fails at once
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise SweepError(f"toolkit sweep on dask needs dask.distributed ({exc}); install the "
                         "sweep extra (pip install 'toolkit[sweep]'), or run in this process "
                         "with --workers 0") from None

    if settings.scheduler:
        try:
            return Client(settings.scheduler, timeout=CONNECT_TIMEOUT), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"--scheduler {settings.scheduler}: no dask scheduler answers there "
                             f"within {CONNECT_TIMEOUT:g} s ({type(exc).__name__}: {exc}); start "
                             "one (dask scheduler) or check the address") from None
    n = settings.workers or os.cpu_count() or 1
    # one thread per worker: a batch is one C call, and processes keep the cores' work apart;
    # the HTTP server on a free port, so that several clusters on one machine do not collide
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=40)
    return Client(cluster), cluster


# ------------------------------------------------------------------------------- running
@dataclass
class SweepOutcome:
    """A finished sweep: the table path, run counts, the targets, what was written."""

    out: Path
    table_path: Path
    total: int
    failed: int
    seconds: float
    targets: dict[str, Target]
    spec: SweepSpec
    values: dict = field(default_factory=dict)    # design draws, key -> n_design x width
    around: dict = field(default_factory=dict)
    n_design: int = 0
    rerun_layout: object = None   # the package's, if it has one


class _Progress:
    def __init__(self, total: int, done: int, show: bool):
        self.total, self.done, self.failed, self.show = total, done, 0, show
        self.start = self.last = time.perf_counter()
        self.first = done

    def add(self, rows: list[dict]) -> None:
        self.done += len(rows)
        self.failed += sum(r["status"] != "ok" for r in rows)
        now = time.perf_counter()
        final = self.done >= self.total
        if not self.show or (not final and now - self.last < (0.2 if sys.stderr.isatty()
                                                               else 5.0)):
            return
        self.last = now
        rate = (self.done - self.first) / max(now - self.start, 1e-9)
        end = "\n" if final or not sys.stderr.isatty() else ""
        eta = "" if final else f", ETA {(self.total - self.done) / max(rate, 1e-9):.1f} s"
        sys.stderr.write(f"\rsweep: {self.done}/{self.total} runs, {self.failed} failed, "
                         f"{rate:,.1f} runs/s{eta}   {end}")
        sys.stderr.flush()


def _batches(targets, n_design, values, around, todo: np.ndarray, spec, hook, seed,
             n_workers: int) -> list[BatchTask]:
    tasks = []
    names = list(targets)
    per_variant = {name: todo[(todo // n_design) == i] for i, name in enumerate(names)}
    for i, name in enumerate(names):
        t = targets[name]
        runs = per_variant[name]
        if not runs.size:
            continue
        # about 16 batches per worker: the last batches finish close together (the tail a
        # worker waits idle is one small batch), and a killed sweep loses little
        size = spec.batch_size or max(1, min(64, math.ceil(todo.size / (16 * max(n_workers, 1)))))
        limit = max(1, BATCH_BYTES // max(1, 8 * t.n_steps * max(t.columns.size, 1)))
        size = min(size, limit)
        for a in range(0, runs.size, size):
            chunk = runs[a:a + size]
            tasks.append(_task(t, chunk, chunk - i * n_design, values, around, hook, seed))
    return tasks


def _task(t: Target, runs: np.ndarray, rows: np.ndarray, values, around, hook, seed
          ) -> BatchTask:
    """The batch of ``runs`` (design ``rows``) of ``t``."""
    x0, p, u, used = run_vectors(t, values, around, rows)
    return BatchTask(t.variant, runs, x0, p, u, used, t.n_steps, t.t0, t.columns, t.record,
                     t.metrics, t.flat.states.component_names(), t.flat.params.component_names(),
                     hook if t.package_hook else None, seed)


def run_sweep(settings: SweepSettings) -> SweepOutcome:
    """Run (or ``resume``) the sweep ``settings`` describes; returns where the table is."""
    from toolkit.simulation import check_memory, format_bytes

    if isinstance(settings.diagram, str):
        raise SweepError(f"SweepSettings.diagram is the name {settings.diagram!r}, not what "
                         "toolkit.packages.resolve returns: resolve it first (resolve(name, "
                         "('diagram', 'model'), prefer=True))")
    try:
        import pyarrow  # noqa: F401
    except ImportError as exc:
        raise SweepError(f"toolkit sweep writes Parquet and needs pyarrow ({exc}); install the "
                         "sweep extra (pip install 'toolkit[sweep]')") from None
    spec = load_sweep(settings.sweep_file)
    seed = spec.seed if settings.seed is None else settings.seed
    if settings.runs is not None and settings.runs < 1:
        raise SweepError(f"--runs must be positive, got {settings.runs}")
    out = Path(settings.out)
    manifest_path = out / "sweep.json"
    if settings.resume and not manifest_path.is_file():
        raise SweepError(f"--resume: {out} holds no sweep (no {manifest_path.name}); start one "
                         "by running the same command without --resume")
    _check_writable(out)
    if settings.scheduler:
        _probe(settings.scheduler)   # before compiling anything
    found = settings.diagram
    if found.kind == "model" and settings.progress:
        print(found.model_note(), file=sys.stderr)
    experiment = settings.experiment
    # the package's hook measures its diagrams (as toolkit simulate's), not a model alone
    hook = found.package.metrics is not None and spec.package_metrics and found.kind == "diagram"
    named = named_columns(spec, keep_spec(settings.keep) if settings.keep else [], hook)
    variants = spec.variants or (None,)
    targets: dict[str, Target] = {}
    flats: dict = {}   # variants differing only in runtime values share one flattened diagram
    for v in variants:
        t = build_target(found, experiment, v, spec, hook, found.name, flats)
        targets[t.variant] = t
    first = next(iter(targets.values()))
    widths = {a.key: first.slices[a.key].width for a in spec.axes}
    for t in targets.values():
        for a in spec.axes:
            if t.slices[a.key].width != widths[a.key]:
                raise SweepError(f"{spec.where(a.key, a.kind)}: {a.key!r} is "
                                 f"{t.slices[a.key].width} wide in variant {t.variant} but "
                                 f"{widths[a.key]} in {first.variant}")
    n_design = design_count(spec, settings.runs)
    need = sweep_memory(n_design, widths, targets, len(spec.metrics))
    check_memory(need, f"a sweep of {n_design * len(targets):,} runs (their draws, vectors and "
                 f"table rows, {format_bytes(need / (n_design * len(targets)))} a run)",
                 "sweep fewer runs (--runs, runs =, a coarser grid) or split the sweep",
                 SweepError)
    n_design, values, around = design(spec, widths, settings.runs, seed)
    if named:
        _check_named(targets, values, around, spec, named, found.package.metrics, seed)
    total = n_design * len(targets)
    manifest = {"sweep_file": str(settings.sweep_file), "sweep_sha256": spec.digest(),
                "diagram": found.ref or f"{found.package.name}:{found.name}",
                "experiment": experiment.name if experiment is not None else None, "seed": seed,
                "runs": total, "variants": list(targets)}
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if not settings.resume:
            raise SweepError(f"{out} already holds a sweep ({manifest_path}); pass --resume to "
                             "complete it, or choose another --out")
        # the same sweep is the same text, options and seed, wherever the file now lies
        diff = sorted(k for k in manifest if k != "sweep_file" and old.get(k) != manifest[k])
        if diff:
            raise SweepError(f"--resume: {manifest_path} is another sweep (differs in "
                             f"{', '.join(diff)}); use the same sweep file, options and seed")
    client = cluster = None
    if settings.workers != 0:
        client, cluster = _connect(settings)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not manifest_path.exists():
            tmp = manifest_path.with_suffix(".tmp")
            try:
                tmp.write_text(json.dumps(manifest, indent=1))
                os.replace(tmp, manifest_path)
            except OSError as exc:
                tmp.unlink(missing_ok=True)
                raise write_failure(manifest_path, exc, "run the sweep again") from None
        table = read_table(out)
        done = set(table.column("run").to_pylist()) if table is not None else set()
        todo = np.array([r for r in range(total) if r not in done], dtype=np.int64)
        n_workers = len(client.scheduler_info()["workers"]) if client else 1
        tasks = _batches(targets, n_design, values, around, todo, spec,
                         found.package.metrics, seed, n_workers)
        progress = _Progress(total, len(done), settings.progress)
        started = time.perf_counter()
        if client is None:
            for task in tasks:
                rows = execute_batch(targets[task.variant].library, task)
                _write_part(out / "parts", rows)
                progress.add(rows)
        else:
            _run_on_dask(client, targets, tasks, out, progress)
        seconds = time.perf_counter() - started
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    table = read_table(out)
    table_path = _write_table(table, out / "results.parquet")
    failed = sum(s != "ok" for s in table.column("status").to_pylist())
    return SweepOutcome(out, table_path, total, failed, seconds, targets, spec, values, around,
                        n_design, found.package.rerun_layout)


def _check_named(targets, values, around, spec: SweepSpec, named, hook, seed) -> None:
    """Refuse, before the sweep runs, an objective or ``--keep`` column the table will not
    have. Columns the file declares are known; a function's dict or the package's hook gives
    its names only when it runs: then the first run of the first variant runs here first."""
    first = next(iter(targets.values()))
    columns = list(FIXED_COLUMNS) + [c for a in spec.axes
                                     for c in value_columns(a.key, first.slices[a.key].width)]
    columns += [m.name for m in spec.metrics]
    if all(name in columns for name, _ in named):
        return
    if first.package_hook or any(m.function for m in spec.metrics):
        run = np.zeros(1, dtype=np.int64)
        row = execute_batch(first.library, _task(first, run, run, values, around, hook, seed))[0]
        if row["status"] != "ok":
            return   # nothing to learn from a failed run: the kept runs are chosen at the end
        columns += [c for c in row if c not in columns]
    check_columns(named, columns)


def _warm_up() -> None:
    """Import what a batch needs, once per worker, before the batches are timed."""
    import toolkit.batch  # noqa: F401
    import toolkit.sweep.run  # noqa: F401


def _run_on_dask(client, targets, tasks, out: Path, progress: _Progress) -> None:
    from dask.distributed import as_completed

    libs = {name: client.scatter(t.library, broadcast=True, hash=False)
            for name, t in targets.items()}
    client.run(_warm_up)
    tag = uuid.uuid4().hex[:8]
    futures = [client.submit(execute_batch, libs[t.variant], t, retries=3, pure=False,
                             key=f"sweep-batch-{t.runs[0]}-{tag}") for t in tasks]
    for future in as_completed(futures):
        rows = future.result()
        _write_part(out / "parts", rows)
        progress.add(rows)
        future.release()


__all__ = ["SweepSettings", "SweepOutcome", "BatchTask", "run_sweep", "execute_batch",
           "write_failure",
           "read_table", "measure", "CONNECT_TIMEOUT"]
