"""Derivatives of a run's metrics: forward, adjoint and tangent passes through the compiled
loops, and the choice between forward and adjoint mode."""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from toolkit.diagram import FlatDiagram
from toolkit.errors import SensitivityError, SimulationError
from toolkit.names import did_you_mean
from toolkit.progress import InterruptFlag, Progress
from toolkit.sensitivity.driver import _compile, _lptr, _ptr
from toolkit.sensitivity.metrics import Metric, parse_metric
from toolkit.sensitivity.run import Run, Selection, select_parameters

#: Most bytes the adjoint stores as trajectory (states); above it, checkpointing every ~√N.
MEMORY_BUDGET = 256 * 2**20
#: Parameter directions carried together by one forward (tangent) pass.
FORWARD_BLOCK = 8
#: Samples per call of a compiled loop (progress and Ctrl-C act between calls).
CHUNK = 4096
MODES = ("auto", "forward", "adjoint")


def _failed(run: Run, status: int, k: int, what: str) -> SensitivityError:
    t = run.t0 + k * run.flat.sample_time
    if status == 1:
        return SensitivityError(
            f"diagram {run.flat.name}: the {what} became non-finite in step {k} (t = {t:.9g} s); "
            "the run or its derivative does not exist there (check the parameters; a derivative "
            "of sqrt(0) or a division by zero is infinite)")
    return SensitivityError(f"diagram {run.flat.name}: the compiled {what} failed (status "
                            f"{status}) at step {k}" + ("; out of memory" if status == -1 else ""))


# ----------------------------------------------------------------------------- the engine
@dataclass
class Counts:
    """Evaluations of the compiled Functions since the engine was made: ``step`` (a forward
    step), ``adjoint`` (a reverse step) and ``tangent`` (a step with ``FORWARD_BLOCK``-or-fewer
    directions, counted once per direction block), and ``passes`` over the run."""

    step: int = 0
    adjoint: int = 0
    tangent: int = 0
    passes: int = 0


@dataclass
class _Forward:
    """What a forward pass leaves: metric columns G (N × m), checkpoints, the final state."""

    p: np.ndarray
    g: np.ndarray
    checkpoints: np.ndarray
    stride: int


class RunDerivatives:
    """Metrics of one run and their derivatives with respect to chosen parameters.

    ``metrics`` name signals of the run; ``selection`` the parameters. :meth:`values` runs the
    forward pass; :meth:`gradients` the adjoint or tangent passes for scalar functions given as
    weighted sums of the metrics. ``counts`` tallies the compiled evaluations.
    """

    def __init__(self, run: Run, metrics: Sequence[str | Metric],
                 selection: Selection | Sequence[str],
                 *, stride: int | None = None, progress: bool | Callable = False):
        self.run = run
        self.metrics = [parse_metric(m) for m in metrics]
        self.selection = selection if isinstance(selection, Selection) else \
            select_parameters(run.flat, selection)
        cols, self._slices = [], []
        for metric in self.metrics:
            try:
                c, _ = run.flat.signal_columns(metric.signal)
            except SimulationError as exc:
                raise SensitivityError(f"metric {metric.text}: {exc}") from None
            if metric.kind == "final" and c.size != 1:
                raise SensitivityError(f"metric {metric.text}: final needs one component, "
                                       f"{metric.signal} has {c.size}; pick one with [i]")
            idx = []
            for col in c:
                if col not in cols:
                    cols.append(int(col))
                idx.append(cols.index(int(col)))
            self._slices.append(np.asarray(idx, dtype=np.intp))
        self.cols = np.asarray(cols, dtype=np.int64)
        n, nx = run.n_steps, run.flat.nx
        if stride is None:
            stride = 1 if n * max(nx, 1) * 8 <= MEMORY_BUDGET else max(1, math.isqrt(n))
        if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
            raise SensitivityError(f"stride must be a positive number of samples, got {stride!r}")
        self.stride = stride
        self.progress = progress
        self.counts = Counts()
        self._last: _Forward | None = None

    @property
    def flat(self) -> FlatDiagram:
        return self.run.flat

    def full_parameters(self, theta: np.ndarray) -> np.ndarray:
        """The run's parameter vector with the chosen ones set to ``theta``."""
        p = self.run.p.copy()
        p[self.selection.index] = np.asarray(theta, dtype=float).ravel()
        return p

    # ------------------------------------------------------------------ passes
    def _chunks(self, total: int, what: str):
        report = Progress(self.progress, f"{self.flat.name} {what}", total)
        return report

    def forward(self, theta: np.ndarray | None = None) -> _Forward:
        """The forward pass at ``theta`` (default: the run's values), cached for the next
        backward passes."""
        p = self.run.p if theta is None else self.full_parameters(theta)
        if self._last is not None and np.array_equal(self._last.p, p):
            return self._last
        fn = _compile(self.flat, "adjoint").loop["sens_forward"]
        n, m, nx, s = self.run.n_steps, self.cols.size, self.flat.nx, self.stride
        g = np.zeros((n, max(m, 1)))
        ck = np.zeros(((n + s - 1) // s, max(nx, 1)))
        x = np.ascontiguousarray(self.run.x0, dtype=float).copy() if nx else np.zeros(1)
        x_last, bad = np.zeros(max(nx, 1)), ctypes.c_long(-1)
        report, done = self._chunks(n, "forward pass"), 0
        p = np.ascontiguousarray(p, dtype=float)
        pp = p if p.size else np.zeros(1)
        u = self.run.u if self.run.u.size else np.zeros(1)
        with InterruptFlag() as stop:
            while done < n:
                k = min(CHUNK, n - done)
                out = np.zeros((k, max(m, 1)))
                status = fn(_ptr(x), self.run.t0, done, self.flat.sample_time, _ptr(pp), _ptr(u),
                            k, _lptr(self.cols) if m else _lptr(np.zeros(1, np.int64)), m, s,
                            _ptr(ck), _ptr(x_last), _ptr(out), ctypes.byref(bad))
                if status:
                    raise _failed(self.run, status, done + max(bad.value, 0), "state")
                g[done:done + k] = out
                x, done = x_last.copy(), done + k
                report(done, final=done == n)
                if stop.set and done < n:
                    raise KeyboardInterrupt
        self.counts.step += n
        self.counts.passes += 1
        self._last = _Forward(p.copy(), g[:, :m], ck, s)
        return self._last

    def _values_seeds(self, g: np.ndarray) -> list[tuple[float, np.ndarray]]:
        dt, t = self.flat.sample_time, self.run.time
        return [metric.evaluate(g[:, sl], dt, t) for metric, sl in zip(self.metrics,
                                                                      self._slices)]

    def values(self, theta: np.ndarray | None = None) -> np.ndarray:
        """Every metric of the run at ``theta`` (forward pass only)."""
        fwd = self.forward(theta)
        return np.array([v for v, _ in self._values_seeds(fwd.g)])

    def _seed(self, seeds, weights: Mapping[int, float] | Sequence[float]) -> np.ndarray:
        total = np.zeros((self.run.n_steps, self.cols.size))
        items = weights.items() if isinstance(weights, Mapping) else enumerate(weights)
        for i, w in items:
            if w:
                total[:, self._slices[i]] += w * seeds[i][1]
        return total

    def backward(self, fwd: _Forward, seed: np.ndarray) -> np.ndarray:
        """∂(Σ_k seed_k · s_k)/∂p (full parameter vector) by one backward pass."""
        fn = _compile(self.flat, "adjoint").loop["sens_backward"]
        n, m, nx, s = self.run.n_steps, self.cols.size, self.flat.nx, fwd.stride
        lam = np.zeros(max(nx, 1))
        gp = np.zeros(max(self.flat.n_params, 1))
        seed = np.ascontiguousarray(seed if m else np.zeros((n, 1)), dtype=float)
        cols = self.cols if m else np.zeros(1, np.int64)
        pp = fwd.p if fwd.p.size else np.zeros(1)
        u = self.run.u if self.run.u.size else np.zeros(1)
        bad = ctypes.c_long(-1)
        block = max(s, (CHUNK // s) * s)
        report, hi = self._chunks(n, "adjoint pass"), n
        with InterruptFlag() as stop:
            while hi > 0:
                lo = ((hi - 1) // block) * block
                status = fn(_ptr(fwd.checkpoints), s, self.run.t0, self.flat.sample_time,
                            _ptr(pp), _ptr(u), lo, hi, _lptr(cols), m, _ptr(seed), _ptr(lam),
                            _ptr(gp), ctypes.byref(bad))
                if status:
                    raise _failed(self.run, status, lo + max(bad.value, 0), "adjoint")
                hi = lo
                report(n - hi, final=hi == 0)
                if stop.set and hi > 0:
                    raise KeyboardInterrupt
        segments = (n + s - 1) // s
        self.counts.step += n - segments  # the states recomputed inside each segment
        self.counts.adjoint += n
        self.counts.passes += 1
        return gp[:self.flat.n_params]

    def tangent(self, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Metric columns G (N × m) and their derivatives dG (N × m × n_selected) by forward
        passes over blocks of :data:`FORWARD_BLOCK` parameter directions."""
        p = np.ascontiguousarray(self.run.p if theta is None else self.full_parameters(theta))
        n, m, nx, nsel = self.run.n_steps, self.cols.size, self.flat.nx, len(self.selection)
        nd = min(nsel, FORWARD_BLOCK)
        g = np.zeros((n, m))
        dg = np.zeros((n, m, nsel))
        pp = p if p.size else np.zeros(1)
        u = self.run.u if self.run.u.size else np.zeros(1)
        cols = self.cols if m else np.zeros(1, np.int64)
        bad = ctypes.c_long(-1)
        report = self._chunks(n * ((nsel + nd - 1) // nd), "forward-mode pass")
        progress_done = 0
        with InterruptFlag() as stop:
            for first in range(0, nsel, nd):
                dirs = self.selection.index[first:first + nd]
                fn = _compile(self.flat, "tangent", tuple(int(i) for i in dirs)).loop[
                    "sens_tangent"]
                dp = np.ones(dirs.size)
                x = np.ascontiguousarray(self.run.x0, dtype=float).copy() if nx else np.zeros(1)
                dx = np.zeros((dirs.size, max(nx, 1)))
                x_last, dx_last = np.zeros_like(x), np.zeros_like(dx)
                done = 0
                while done < n:
                    k = min(CHUNK, n - done)
                    out = np.zeros((k, max(m, 1)))
                    dout = np.zeros((k, max(m, 1), dirs.size))
                    status = fn(_ptr(x), _ptr(dx), self.run.t0, done, self.flat.sample_time,
                                _ptr(pp), _ptr(u), k, _ptr(dp), _lptr(cols), m, _ptr(x_last),
                                _ptr(dx_last), _ptr(out), _ptr(dout), ctypes.byref(bad))
                    if status:
                        raise _failed(self.run, status, done + max(bad.value, 0),
                                      "state or its tangent")
                    g[done:done + k] = out[:, :m]
                    dg[done:done + k, :, first:first + dirs.size] = dout[:, :m]
                    x, dx, done = x_last.copy(), dx_last.copy(), done + k
                    progress_done += k
                    report(progress_done, final=progress_done == report.total)
                    if stop.set and progress_done < report.total:
                        raise KeyboardInterrupt
                self.counts.tangent += n
                self.counts.passes += 1
        return g, dg

    # ------------------------------------------------------------------ scalars
    def evaluate(self, functions: Sequence[Mapping[int, float] | Sequence[float]],
                 theta: np.ndarray | None = None, *, mode: str = "auto"
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """Scalar functions ``F_r = Σ_i w_ri · metric_i`` and their gradients at ``theta``.

        ``functions``: per scalar, weights by metric index. Returns ``(metric values (M,),
        F (R,), ∂F/∂θ (R × n_selected), mode used)``.
        """
        mode = choose_mode(mode, len(self.selection), len(functions))
        if mode == "forward":
            g, dg = self.tangent(theta)
            seeds = self._values_seeds(g)
            jac = np.array([np.einsum("km,kmd->d", self._seed(seeds, w), dg)
                            for w in functions]).reshape(len(functions), len(self.selection))
        else:
            fwd = self.forward(theta)
            seeds = self._values_seeds(fwd.g)
            jac = np.array([self.backward(fwd, self._seed(seeds, w))[self.selection.index]
                            for w in functions]).reshape(len(functions), len(self.selection))
        values = np.array([v for v, _ in seeds])
        scalars = np.array([sum(w * values[i] for i, w in (
            fw.items() if isinstance(fw, Mapping) else enumerate(fw))) for fw in functions])
        return values, scalars, jac, mode


def choose_mode(mode: str, n_parameters: int, n_scalars: int) -> str:
    """``forward`` or ``adjoint`` for ``mode``. ``auto``: forward only when there are fewer
    parameters than scalar functions. ``benchmarks/gradient_cost.py`` measures one tangent
    direction at about the cost of one backward pass (each 2–3 runs), so forward mode pays
    once per parameter and the adjoint once per scalar."""
    if mode not in MODES:
        raise SensitivityError(f"mode {mode!r}: choose one of {', '.join(MODES)}"
                               + did_you_mean(str(mode), MODES))
    if mode != "auto":
        return mode
    return "forward" if n_parameters < n_scalars else "adjoint"
