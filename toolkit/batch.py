"""Batched runs: K runs of one compiled diagram advance in one call of a generated C loop.

A sweep changes numbers, not structure: every run of a batch shares the diagram's step
Function and differs only in its start vector, its parameter vector and its (constant) external
inputs. ``compile_batch(flat, columns)`` generates C for the step (the same translation unit
:func:`toolkit.simulation.compile_step` generates) and a driver ``NAME_batch`` that loops over the
runs and, inside each, over the samples, exactly as ``NAME_run`` of :mod:`toolkit.simulation` does
(times ``t0 + k*dt``, not accumulated), so a run of a batch is bit for bit the run
:func:`toolkit.simulation.simulate` makes with the same vectors. Only the signal columns asked for
are kept (``K x n x ncols``), so a batch of long runs of a big diagram stays small.

A run whose state becomes non-finite stops there, alone: its status says so, with the step, and
the other runs of the batch go on. The driver (``toolkit/drivers/batch.c``)::

    void NAME_batch(long K, const double* x0, double t0, double dt, const double* p,
                    const double* u, long n, long ncols, const long* cols, double* x_last,
                    double* rec, int* status, long* bad_step, double* seconds);

``x0`` is ``K x nx``, ``p`` ``K x np``, ``u`` ``K x nu`` (held for the whole run), ``rec``
``K x n x ncols``; per run it writes the last state, the status (0 finished, 1 a state became
non-finite at ``bad_step``, whose state ``x_last`` then holds, 2 the step function failed, -1 out
of memory) and the compute time [s].

A compiled batch is described by a picklable :class:`BatchLibrary` (the library's bytes and
layout sizes): a process that lacks the library in its content-hash cache writes the bytes there
and loads them, so a dask worker never compiles.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from toolkit.codegen import compile_loop, load_loop
from toolkit.diagram import FlatDiagram
from toolkit.drivers import Status, doubles, ints, longs, render
from toolkit.errors import SimulationError
from toolkit.paths import build_dir, current_umask, write_if_changed

STATUS_OK, STATUS_NON_FINITE, STATUS_STEP_FAILED, STATUS_NO_MEMORY = (
    int(Status.OK), int(Status.NON_FINITE), int(Status.STEP_FAILED), int(Status.NO_MEMORY))


def batch_driver_source(flat: FlatDiagram) -> str:
    """C source of the batch loop ``NAME_batch`` for ``flat`` (deterministic text)."""
    name = flat.c_name
    return render("batch", name, f"{name}.h", {"STEP": name}, nx=flat.nx, nu=flat.nu,
                  n_params=flat.n_params, n_signals=flat.n_signals)


@dataclass(frozen=True)
class BatchLibrary:
    """A compiled batch loop, picklable: the library's bytes, its cache digest and the sizes
    of the diagram's vectors (so a process without the diagram can run it)."""

    name: str
    digest: str          # the content-hash cache key of compile_shared
    so_bytes: bytes
    nx: int
    nu: int
    n_params: int
    n_signals: int
    sample_time: float   # [s]

    @property
    def bytes_digest(self) -> str:
        return hashlib.sha256(self.so_bytes).hexdigest()

    def path(self) -> Path:
        """Where this library lives in this process's content-hash cache (written if absent)."""
        target = build_dir() / "cache" / self.digest[:20] / f"lib{self.name}_batch.so"
        if not target.is_file() or hashlib.sha256(target.read_bytes()).hexdigest() \
                != self.bytes_digest:
            write_if_changed(target, self.so_bytes)
            os.chmod(target, 0o777 & ~current_umask())
        return target


def compile_batch(flat: FlatDiagram, *, cc: str | None = None,
                  opt_flags: Sequence[str] | None = None) -> BatchLibrary:
    """Generate and compile (cached by content hash) the step of ``flat`` with its batch loop.

    Same generated step and default flags as :func:`toolkit.simulation.compile_step`, hence the
    same arithmetic.
    """
    key = ("batch", cc, None if opt_flags is None else tuple(opt_flags))
    if key in flat.cache:
        return flat.cache[key]
    name = flat.c_name
    loop = compile_loop("batch", name, {"STEP": flat.step}, prefix=name, nx=flat.nx, nu=flat.nu,
                        n_params=flat.n_params, n_signals=flat.n_signals, cc=cc,
                        opt_flags=opt_flags)
    lib = loop.library
    built = BatchLibrary(name, lib.digest, lib.path.read_bytes(), flat.nx, flat.nu,
                         flat.n_params, flat.n_signals, flat.sample_time)
    flat.cache[key] = built
    return built


@dataclass
class BatchOutcome:
    """What a batch of K runs gave: per run the status, the step at fault (-1 if none), the last
    state (``K x nx``; the non-finite one for a failed run), the compute time [s], and the kept
    signal columns ``K x n x ncols`` (the rows after a failure are NaN)."""

    status: np.ndarray
    bad_step: np.ndarray
    x_last: np.ndarray
    seconds: np.ndarray
    recorded: np.ndarray

    def rows(self, r: int) -> int:
        """Samples run ``r`` recorded (all, or up to and including its failing step)."""
        if self.status[r] == STATUS_OK:
            return self.recorded.shape[1]
        return max(int(self.bad_step[r]) + (self.status[r] == STATUS_NON_FINITE), 0)


def _matrix(values, k: int, width: int, what: str) -> np.ndarray:
    m = np.asarray(values, dtype=float)
    if not width:
        return np.zeros((k, 0))
    if m.size != k * width or (m.ndim == 2 and m.shape != (k, width)):
        raise SimulationError(f"run_batch: {what} must be {k} x {width}, got {m.shape}")
    return np.ascontiguousarray(m.reshape(k, width))


def run_batch(lib: BatchLibrary, x0, p, u, n_steps: int, columns: Sequence[int] | np.ndarray,
              t0: float = 0.0) -> BatchOutcome:
    """Run K = ``len(x0)`` runs of ``n_steps`` samples in one compiled call.

    ``x0``: K x nx start states, ``p``: K x np parameter vectors, ``u``: K x nu external
    inputs (constant over a run), ``columns``: the signal columns to keep, ``t0`` [s]. Returns
    a :class:`BatchOutcome`; failures are per run, never raised.
    """
    x0 = np.asarray(x0, dtype=float)
    k = x0.shape[0] if x0.ndim == 2 else len(np.atleast_2d(p))
    x0, p, u = (_matrix(x0, k, lib.nx, "x0"), _matrix(p, k, lib.n_params, "p"),
                _matrix(u, k, lib.nu, "u"))
    cols = np.ascontiguousarray(np.asarray(columns, dtype=np.int64).ravel())
    if cols.size and (cols.min() < 0 or cols.max() >= lib.n_signals):
        raise SimulationError(f"run_batch: signal columns must lie in 0..{lib.n_signals - 1}")
    n = int(n_steps)
    if n < 1:
        raise SimulationError(f"run_batch needs at least one sample, got {n}")
    rec = np.empty((k, n, cols.size))   # filling it first would cost ~20 % of a small run
    x_last = np.empty((k, max(lib.nx, 1)))
    status = np.empty(k, dtype=np.intc)
    bad = np.empty(k, dtype=np.int64)
    seconds = np.empty(k)
    load_loop(lib.path(), "batch", lib.name)["batch"](
        k, doubles(x0), t0, lib.sample_time, doubles(p), doubles(u), n, cols.size, longs(cols),
        doubles(x_last), doubles(rec), ints(status), longs(bad), doubles(seconds))
    outcome = BatchOutcome(status.astype(int), bad, x_last[:, :lib.nx], seconds, rec)
    for r in np.flatnonzero(outcome.status != STATUS_OK):
        rec[r, outcome.rows(r):] = np.nan   # the samples a failed run never reached
    return outcome


__all__ = ["BatchLibrary", "BatchOutcome", "compile_batch", "run_batch", "batch_driver_source",
           "STATUS_OK", "STATUS_NON_FINITE", "STATUS_STEP_FAILED", "STATUS_NO_MEMORY"]
