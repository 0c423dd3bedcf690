"""Sensitivities of a closed-loop run: ∂metric/∂parameter by AD through the whole simulation.

::

    run = Run.of(flat, duration=5.0)                       # one closed-loop run of a diagram
    sens = sensitivity(run, ["ise(plant.y)", "peak(k.y)"], ["k.k", "plant.a"])
    sens.values, sens.gradient, sens.relative(), print(sens.table())

A run is ``x[k+1] = step(t_k, x_k, u_k, p)`` with the block outputs ``s_k`` at ``t_k``; a metric
is a function of the recorded samples of one signal (:class:`Metric`: integrals such as IAE and
ISE, extremes, soft extremes, the final value). Its derivative with respect to the runtime
parameters ``p`` (``"block.param"`` names of the flattened diagram) is computed two ways, both
in generated C loops (compiled once per diagram structure, cached like ``simulate``):

* **adjoint** (many parameters): one forward pass stores the state every ``stride`` samples
  (``stride = 1`` when the trajectory fits :data:`MEMORY_BUDGET`, else about √N: checkpointing,
  one extra forward step per sample), then one backward pass per scalar runs the step's reverse
  derivative ``λ_k = ∂step/∂x ᵀ λ_k+1 + ∂s_k/∂x ᵀ μ_k`` and sums ``∂/∂p``; its cost does not
  depend on the number of parameters;
* **forward** (fewer parameters than metrics): the tangent of the state for blocks of up to
  :data:`FORWARD_BLOCK` parameter directions is carried along the run (the tangent code is
  compiled for the chosen directions only); every metric's gradient comes from the same pass,
  at a cost proportional to the number of parameters.

Per-sample seeds ``μ_k = ∂J/∂s_k`` come from the metric in numpy after the forward pass, so the
compiled code does not depend on the metric. CasADi ``mapaccum`` graphs were not chosen (and not
measured): the run length is part of a ``mapaccum``'s structure, so every duration would be
another compiled graph, and its reverse mode keeps the whole trajectory, with no
checkpointing. The C loops compile once per diagram structure; ``benchmarks/gradient_cost.py``
measures what a gradient costs in runs.

Honesty about smoothness: the step is differentiated as it is. At a kink of a non-smooth block
(Saturation, Switch, min/max of fuzzy rules) CasADi's derivative is that of the active branch, a
one-sided derivative (a subgradient where the function is convex there);
:func:`nonsmooth_operations` names the blocks that have such operations. The metrics say of
themselves whether they are smooth, a subgradient (``peak``, ``max``, ``min``, ``iae`` at zero
error) or a smoothed stand-in for a non-smooth one (``pnorm`` and ``softpeak`` for ``peak``,
``softmax``/``softmin`` for ``max``/``min``, ``iae`` with ``eps``).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import re
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from toolkit.codegen import compile_shared, generate_c
from toolkit.diagram import Diagram, FlatDiagram
from toolkit.errors import SensitivityError, SimulationError
from toolkit.names import did_you_mean
from toolkit.paths import build_dir, write_if_changed
from toolkit.progress import InterruptFlag, Progress
from toolkit.simulate import step_count

#: Most bytes the adjoint stores as trajectory (states); above it, checkpointing every ~√N.
MEMORY_BUDGET = 256 * 2**20
#: Parameter directions carried together by one forward (tangent) pass.
FORWARD_BLOCK = 8
#: Samples per call of a compiled loop (progress and Ctrl-C act between calls).
CHUNK = 4096
MODES = ("auto", "forward", "adjoint")


# ------------------------------------------------------------------------------------ metrics
@dataclass(frozen=True)
class _Kind:
    options: tuple[str, ...]
    smoothness: str            # "smooth", "subgradient" or "smoothed"
    exact: str | None          # the non-smoothed metric a smoothed one stands in for
    description: str


_WINDOW = ("target", "start", "stop")
KINDS: dict[str, _Kind] = {
    "integral": _Kind(_WINDOW, "smooth", None, "∫ s dt (summed over components)"),
    "iae": _Kind(_WINDOW + ("eps",), "subgradient", None,
                 "∫ |s| dt; with eps > 0 the smooth ∫ (√(s² + eps²) − eps) dt"),
    "ise": _Kind(_WINDOW, "smooth", None, "∫ s² dt"),
    "peak": _Kind(_WINDOW, "subgradient", None, "max |s| over samples and components"),
    "pnorm": _Kind(_WINDOW + ("p",), "smoothed", "peak",
                   "(1/T ∫ |s|^p dt)^(1/p), p = 8 by default: smooth, ≤ peak"),
    "softpeak": _Kind(_WINDOW + ("beta",), "smoothed", "peak",
                      "1/β log Σ_k (e^(β s_k) + e^(−β s_k)): smooth, ≥ peak (conservative for "
                      "a limit)"),
    "max": _Kind(_WINDOW, "subgradient", None, "max s over samples and components"),
    "min": _Kind(_WINDOW, "subgradient", None, "min s over samples and components"),
    "softmax": _Kind(_WINDOW + ("beta",), "smoothed", "max",
                     "1/β log Σ_k e^(β s_k): smooth, ≥ max"),
    "softmin": _Kind(_WINDOW + ("beta",), "smoothed", "min",
                     "−1/β log Σ_k e^(−β s_k): smooth, ≤ min (conservative for a margin)"),
    "final": _Kind(("target",), "smooth", None, "s at the last sample (one component)"),
    "final_abs": _Kind(("target",), "subgradient", None, "Σ |s| at the last sample"),
}
_DEFAULTS = {"target": 0.0, "start": -math.inf, "stop": math.inf, "eps": 0.0, "p": 8.0,
             "beta": 50.0}
_METRIC = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*\((.*)\)\s*$")


@dataclass(frozen=True)
class Metric:
    """A scalar metric of one signal of a run: ``kind(signal, option=value, ...)``.

    ``signal`` is a signal reference of the flattened diagram (``"block.port"``, ``[i]``,
    ``.label`` or an Outport); ``target`` is subtracted first (``s = signal − target``);
    ``start``/``stop`` [s] limit the samples used; integrals use the rectangle rule (each sample
    holds for one sample time). See :data:`KINDS` for every kind and its smoothness.
    """

    kind: str
    signal: str
    options: tuple[tuple[str, float], ...] = ()

    @property
    def text(self) -> str:
        """The canonical spelling, e.g. ``"softmin(clearance.y, beta=50)"``."""
        opts = "".join(f", {k}={v:g}" for k, v in self.options)
        return f"{self.kind}({self.signal}{opts})"

    def __str__(self) -> str:
        return self.text

    def option(self, key: str) -> float:
        """The value of an option (its default when not given)."""
        return dict(self.options).get(key, _DEFAULTS[key])

    @property
    def smoothness(self) -> str:
        """``"smooth"``, ``"subgradient"`` or ``"smoothed"`` (a smooth stand-in)."""
        if self.kind == "iae" and self.option("eps") > 0:
            return "smoothed"
        return KINDS[self.kind].smoothness

    def exact(self) -> "Metric | None":
        """The non-smoothed metric this one approximates (None when it is not smoothed)."""
        if self.smoothness != "smoothed":
            return None
        kind = KINDS[self.kind].exact or self.kind
        keep = tuple((k, v) for k, v in self.options if k in KINDS[kind].options and k != "eps")
        return Metric(kind, self.signal, keep)

    def note(self) -> str:
        """What the derivative of this metric is, in words."""
        if self.smoothness == "smooth":
            return "smooth"
        if self.smoothness == "smoothed":
            return f"smoothed stand-in for {self.exact().text}"
        if self.kind in ("iae", "final_abs"):
            return "subgradient (sign(0) = 0 where the signal is exactly zero)"
        return "subgradient: the derivative of the extreme sample"

    def evaluate(self, s: np.ndarray, dt: float, t: np.ndarray) -> tuple[float, np.ndarray]:
        """The metric and its seed ``∂J/∂s`` (same shape as ``s``: samples × components)."""
        s = np.asarray(s, dtype=float) - self.option("target")
        seed = np.zeros_like(s)
        if self.kind in ("final", "final_abs"):
            last = s[-1]
            if self.kind == "final":
                seed[-1] = 1.0
                return float(last.sum()), seed
            seed[-1] = np.sign(last)
            return float(np.abs(last).sum()), seed
        inside = (t >= self.option("start") - 1e-12 * dt) & (t < self.option("stop"))
        if not inside.any():
            raise SensitivityError(f"metric {self.text}: no sample lies in [start, stop) = "
                                   f"[{self.option('start'):g}, {self.option('stop'):g}) s")
        w = np.where(inside, dt, 0.0)[:, None]
        sub, rows = s[inside], np.flatnonzero(inside)
        if self.kind == "integral":
            seed[:] = w
            return float((w * s).sum()), seed
        if self.kind == "ise":
            seed[:] = 2.0 * w * s
            return float((w * s * s).sum()), seed
        if self.kind == "iae":
            eps = self.option("eps")
            if eps > 0:
                root = np.sqrt(s * s + eps * eps)
                seed[:] = w * s / root
                return float((w * (root - eps)).sum()), seed
            seed[:] = w * np.sign(s)
            return float((w * np.abs(s)).sum()), seed
        if self.kind in ("peak", "max", "min"):
            key = {"peak": np.abs(sub), "max": sub, "min": -sub}[self.kind]
            i, j = np.unravel_index(int(np.argmax(key)), key.shape)
            seed[rows[i], j] = np.sign(sub[i, j]) if self.kind == "peak" else 1.0
            return float(sub[i, j] if self.kind != "peak" else abs(sub[i, j])), seed
        if self.kind == "pnorm":
            p = self.option("p")
            a = np.abs(sub)
            scale = float(a.max())
            if scale == 0.0:
                return 0.0, seed
            total = float(w[inside].sum())
            mean = float((w[inside] * (a / scale) ** p).sum()) / total
            value = scale * mean ** (1.0 / p)
            seed[rows] = (w[inside] / total) * (a / value) ** (p - 1.0) * np.sign(sub)
            return value, seed
        beta = self.option("beta")
        if beta <= 0:
            raise SensitivityError(f"metric {self.text}: beta must be > 0 (1/units of the "
                                   "signal)")
        if self.kind == "softpeak":
            z = np.concatenate([beta * sub, -beta * sub], axis=1)
        else:
            z = (beta if self.kind == "softmax" else -beta) * sub
        c = float(z.max())
        e = np.exp(z - c)
        lse = c + math.log(float(e.sum()))
        weights = e / e.sum()
        if self.kind == "softpeak":
            n = sub.shape[1]
            seed[rows] = weights[:, :n] - weights[:, n:]
            return lse / beta, seed
        seed[rows] = weights
        return (lse / beta, seed) if self.kind == "softmax" else (-lse / beta, seed)


def parse_metric(text: str | Metric) -> Metric:
    """``"ise(e.y)"``, ``"softmin(clearance.y, beta=20)"``, ... as a :class:`Metric`; a bad
    spelling raises :class:`SensitivityError` naming it and the known kinds."""
    if isinstance(text, Metric):
        return text
    m = _METRIC.match(str(text))
    if not m:
        raise SensitivityError(f"metric {text!r}: write KIND(SIGNAL[, option=value...]), e.g. "
                               f"ise(error.y); kinds: {', '.join(KINDS)}")
    kind, inner = m.group(1), [part.strip() for part in m.group(2).split(",")]
    if kind not in KINDS:
        raise SensitivityError(f"metric {text!r}: unknown kind {kind!r}"
                               + did_you_mean(kind, KINDS) + f"; kinds: {', '.join(KINDS)}")
    if not inner[0]:
        raise SensitivityError(f"metric {text!r}: name the signal, e.g. {kind}(block.port)")
    options = []
    for item in inner[1:]:
        key, sep, raw = (part.strip() for part in item.partition("="))
        if not sep or key not in KINDS[kind].options:
            raise SensitivityError(
                f"metric {text!r}: {item!r} is not an option of {kind}"
                + (did_you_mean(key, KINDS[kind].options) if sep else "")
                + f"; its options: {', '.join(KINDS[kind].options)} (as name=value)")
        try:
            value = float(raw)
        except ValueError:
            raise SensitivityError(f"metric {text!r}: option {key} = {raw!r} is not a "
                                   "number") from None
        # start and stop may be open (-inf, inf); nothing may be NaN
        if math.isnan(value) or (math.isinf(value) and key not in ("start", "stop")):
            raise SensitivityError(f"metric {text!r}: option {key} = {raw} is not a finite "
                                   "number; give one")
        if key == "beta" and value <= 0:
            raise SensitivityError(f"metric {text!r}: beta must be > 0 (1/units of the signal)")
        options.append((key, value))
    return Metric(kind, inner[0], tuple(options))


# --------------------------------------------------------------------------------- the run
@dataclass(frozen=True, eq=False)
class Run:
    """One closed-loop run: ``n_steps`` samples of ``flat`` from ``x0`` with parameters ``p``
    and external inputs ``u`` (``n_steps`` × nu), starting at ``t0`` [s]."""

    flat: FlatDiagram
    n_steps: int
    x0: np.ndarray
    p: np.ndarray
    u: np.ndarray
    t0: float = 0.0
    name: str = ""

    @classmethod
    def of(cls, flat: FlatDiagram | Diagram, n_steps: int | None = None, *,
           duration: float | None = None, x0=None, p=None, u=None, t0: float = 0.0,
           name: str = "") -> "Run":
        """A run of ``flat`` for ``n_steps`` samples or ``duration`` [s]; ``x0``, ``p``: full
        vectors or ``{name: value}`` overrides; ``u``: a constant vector or (n, nu) rows."""
        if isinstance(flat, Diagram):
            flat = flat.flatten()
        if not isinstance(flat, FlatDiagram):
            raise SensitivityError(f"a run needs a Diagram or FlatDiagram, got "
                                   f"{type(flat).__name__}")
        n = step_count(flat.sample_time, n_steps, duration, error=SensitivityError)
        if u is None:
            rows = np.tile(flat.u0, (n, 1))
        else:
            v = np.asarray(u, dtype=float)
            rows = np.tile(v.ravel(), (n, 1)) if v.size == flat.nu and v.ndim <= 1 else v
            if rows.shape != (n, flat.nu):
                raise SensitivityError(f"u: give {flat.nu} value(s) or ({n}, {flat.nu}) rows, "
                                       f"got shape {v.shape}")
        return cls(flat, n, flat.initial_state(x0), flat.parameter_vector(p),
                   np.ascontiguousarray(rows, dtype=float), float(t0), name or flat.name)

    @property
    def time(self) -> np.ndarray:
        """Sample times t_k = t0 + k·dt [s]."""
        return self.t0 + np.arange(self.n_steps, dtype=float) * self.flat.sample_time

    def with_parameters(self, p: np.ndarray) -> "Run":
        """The same run with the full parameter vector ``p``."""
        return Run(self.flat, self.n_steps, self.x0, np.asarray(p, dtype=float).copy(), self.u,
                   self.t0, self.name)


def package_run(diagram: str, experiment: str | None = None, duration: float | None = None,
                base=None, note=None) -> tuple[str, Run, Diagram | FlatDiagram]:
    """``(label, Run, diagram)`` of a registered diagram (``NAME``, ``PACKAGE:NAME`` or
    ``FILE.py:FACTORY``) for ``experiment`` (one of the package's, or a ``.toml`` file; None:
    the diagram's default), ``duration`` [s] overriding the experiment's. Relative files are
    taken relative to the folder ``base`` when given. A model runs alone in its open-loop
    diagram (:meth:`toolkit.packages.Found.runnable`); ``note(text)`` is then told how that
    diagram names the model's parameters and signals."""
    from pathlib import Path

    from toolkit.experiment import load_experiment
    from toolkit.packages import find_runnable

    head, sep, tail = diagram.rpartition(":")
    if sep and head.endswith(".py") and base is not None and not Path(head).is_absolute():
        diagram = f"{Path(base) / head}:{tail}"
    found = find_runnable(diagram)
    if found.kind == "model" and note is not None:
        note(found.model_note())
    if experiment is None:
        exp = None
    elif experiment.endswith(".toml"):
        file = Path(experiment)
        exp = load_experiment(file if base is None or file.is_absolute() else Path(base) / file)
    else:
        exp = found.package.experiment(experiment)
    built = found.runnable(exp)
    flat = built if isinstance(built, FlatDiagram) else built.flatten()
    duration = duration if duration is not None else getattr(exp, "duration", None)
    if duration is None:
        raise SensitivityError(f"{found.kind} {found.name!r} runs without an experiment: give "
                               "its duration in seconds")
    label = getattr(exp, "name", None) or flat.name
    return label, Run.of(flat, duration=duration, name=label), built


# ----------------------------------------------------------------------- parameter selection
@dataclass(frozen=True)
class Selection:
    """The scalar parameters chosen by name: component names, indices into ``p``, units."""

    names: tuple[str, ...]
    index: np.ndarray
    units: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)


def _blocks_of(flat: FlatDiagram) -> set[str]:
    return {name.split(".", 1)[0] for layout in (flat.states, flat.params, flat.signals)
            for name in layout.names()} | set(flat.inputs.names())


def select_parameters(flat: FlatDiagram, names: Sequence[str]) -> Selection:
    """The runtime parameters ``names`` (``"block.param"``, ``"block.param[i]"``) of ``flat``.

    A name of a block that exists but is not one of its runtime parameters is structural
    (compiled into the step), a state or a signal; each raises a one-line
    :class:`SensitivityError` that says which and what to do.
    """
    if isinstance(names, str):
        names = [names]
    if not names:
        raise SensitivityError("no parameters chosen; give block.param names, e.g. --params k.k")
    comp, units, index = flat.params.component_names(), [], []
    unit_of = [u for slot in flat.params for u in
               (slot.units if len(slot.units) == slot.width
                else (slot.units or ("",)) * slot.width)]
    chosen: list[str] = []
    for name in names:
        name = str(name).strip()
        try:
            _, a, b = flat.params.locate(name)
        except SimulationError:
            raise _not_a_parameter(flat, name) from None
        for i in range(a, b):
            if i in index:
                raise SensitivityError(f"parameter {comp[i]!r} is chosen twice; name it once")
            index.append(i)
            chosen.append(comp[i])
            units.append(unit_of[i])
    return Selection(tuple(chosen), np.asarray(index, dtype=np.intp), tuple(units))


def _not_a_parameter(flat: FlatDiagram, name: str) -> SensitivityError:
    block = name.split(".", 1)[0].split("[", 1)[0]
    own = [n.split(".", 1)[1] for n in flat.params.names() if n.split(".", 1)[0] == block]
    for layout, what in ((flat.states, "a state"), (flat.signals, "a signal")):
        try:
            layout.locate(name)
        except SimulationError:
            continue
        return SensitivityError(
            f"{name!r} is {what} of diagram {flat.name}, not a runtime parameter; the "
            f"parameters of block {block!r}: {', '.join(own) or '(none)'}")
    if block in _blocks_of(flat) and not did_you_mean(name, flat.params.names()):
        return SensitivityError(
            f"{name!r} is not a runtime parameter of diagram {flat.name}: block {block!r} has "
            f"the runtime parameters {', '.join(own) or '(none)'}; anything else of it is "
            "structural (compiled into the step): change it in the diagram and rebuild")
    return SensitivityError(
        f"diagram {flat.name} has no parameter {name!r}" + did_you_mean(name, flat.params.names())
        + f"; its parameters: {', '.join(flat.params.names()) or '(none)'}")


# -------------------------------------------------------------------------------- smoothness
NONSMOOTH_OPS = {
    ca.OP_FMIN: "min/max", ca.OP_FMAX: "min/max", ca.OP_IF_ELSE_ZERO: "switch (if_else)",
    ca.OP_FABS: "abs", ca.OP_SIGN: "sign", ca.OP_FLOOR: "rounding", ca.OP_CEIL: "rounding",
    ca.OP_FMOD: "modulo", ca.OP_REMAINDER: "modulo", ca.OP_COPYSIGN: "sign",
}


def _nonsmooth_in(fn: ca.Function) -> dict[str, int]:
    counts: dict[str, int] = {}
    for k in range(fn.n_instructions()):
        what = NONSMOOTH_OPS.get(fn.instruction_id(k))
        if what:
            counts[what] = counts.get(what, 0) + 1
    return counts


def nonsmooth_operations(diagram: Diagram | FlatDiagram) -> dict[str, dict[str, int]]:
    """Non-smooth operations (min/max, switches, abs, sign, rounding) per block of ``diagram``
    (a FlatDiagram: for the whole step, under its name): where its derivative is one-sided."""
    if isinstance(diagram, FlatDiagram):
        found = _nonsmooth_in(diagram.step)
        return {diagram.name: found} if found else {}
    out = {}
    for name, block in diagram.blocks.items():
        if not hasattr(block, "symbolic"):
            continue
        try:
            e = block.symbolic(diagram.sample_time)
        except Exception:  # noqa: BLE001 - an Inport and the like have nothing to scan
            continue
        exprs = [*e.outputs.values(), *e.updates.values(), *e.derivatives.values()]
        if not exprs:
            continue
        args = [e.t, *e.u.values(), *e.xd.values(), *e.xc.values(), *e.p.values()]
        found = _nonsmooth_in(ca.Function("scan", args, exprs, {"allow_free": True}))
        if found:
            out[name] = found
    return out


# ------------------------------------------------------------------------------ compiled code
_COMMON = """\
/* Sensitivity loops for {name} (generated by toolkit.sensitivity; do not edit). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "{lib}.h"
#define NX {nx}
#define NU {nu}
#define NP {np}
#define NSIG {nsig}
#define ND {nd}
#define AT_LEAST_1(n) ((n) > 1 ? (n) : 1)

typedef struct {{
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
}} work_t;

static void grow(casadi_int* a, casadi_int* r, casadi_int* i, casadi_int* w,
                 casadi_int a2, casadi_int r2, casadi_int i2, casadi_int w2) {{
  if (a2 > *a) *a = a2;
  if (r2 > *r) *r = r2;
  if (i2 > *i) *i = i2;
  if (w2 > *w) *w = w2;
}}

static int work_alloc(work_t* wk) {{
  casadi_int a = 8, r = 4, i = 1, w = 1, a2, r2, i2, w2;
{sizes}
  wk->arg = (const casadi_real**) malloc(sizeof(casadi_real*) * a);
  wk->res = (casadi_real**) malloc(sizeof(casadi_real*) * r);
  wk->iw = (casadi_int*) malloc(sizeof(casadi_int) * i);
  wk->w = (casadi_real*) malloc(sizeof(casadi_real) * w);
  return wk->arg && wk->res && wk->iw && wk->w;
}}

static void work_free(work_t* wk) {{
  free(wk->arg); free(wk->res); free(wk->iw); free(wk->w);
}}

/* x - x is 0 for finite x and NaN otherwise, and NaN survives the sum */
static int all_finite(const double* v, long n) {{
  double acc = 0.0;
  long i;
  for (i = 0; i < n; ++i) acc += v[i] - v[i];
  return acc == 0.0;
}}

static const double zero = 0.0;
#define INPUT_ROW(k) (NU ? u + (size_t) (k) * NU : &zero)
"""

_ADJOINT = """
/* Forward pass: samples k0..k0+n-1; metric columns into g_out (n x m); x_k into ck[k / stride]
   for every k that is a multiple of stride. 0 ok, 1 non-finite state (*bad), 2 failure. */
int {name}_sens_forward(const double* x0, double t0, long k0, double dt, const double* p,
                        const double* u, long n, const long* cols, long m, long stride,
                        double* ck, double* x_last, double* g_out, long* bad) {{
  work_t wk;
  double *x = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *xn = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *sig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG));
  double *swap, t;
  long k, kk, j;
  int status = 0;
  *bad = -1;
  if (!work_alloc(&wk) || !x || !xn || !sig) {{ status = -1; goto done; }}
  memcpy(x, x0, sizeof(double) * NX);
  for (k = 0; k < n; ++k) {{
    kk = k0 + k;
    if (kk % stride == 0) memcpy(ck + (size_t) (kk / stride) * NX, x, sizeof(double) * NX);
    t = t0 + (double) kk * dt;
    wk.arg[0] = &t; wk.arg[1] = x; wk.arg[2] = INPUT_ROW(kk); wk.arg[3] = p;
    wk.res[0] = xn; wk.res[1] = 0; wk.res[2] = sig;
    if ({fwd}(wk.arg, wk.res, wk.iw, wk.w, 0)) {{ status = 2; *bad = k; break; }}
    for (j = 0; j < m; ++j) g_out[(size_t) k * m + j] = sig[cols[j]];
    swap = x; x = xn; xn = swap;
    if (!all_finite(x, NX)) {{ status = 1; *bad = k; break; }}
  }}
  memcpy(x_last, x, sizeof(double) * NX);
done:
  work_free(&wk); free(x); free(xn); free(sig);
  return status;
}}

/* Backward pass over samples k_hi-1 down to k_lo (k_lo a multiple of stride): per segment of
   stride samples, recompute its states from the checkpoint, then lam <- (d step/dx)^T lam +
   (d s_k/dx)^T mu_k and gp += (d step/dp)^T lam + (d s_k/dp)^T mu_k, where mu_k scatters the
   seed row k (m values) into the metric columns. lam and gp are carried in and out. */
int {name}_sens_backward(const double* ck, long stride, double t0, double dt, const double* p,
                         const double* u, long k_lo, long k_hi, const long* cols, long m,
                         const double* seed, double* lam, double* gp, long* bad) {{
  work_t wk;
  double *seg = (double*) malloc(sizeof(double) * AT_LEAST_1(NX) * (size_t) stride);
  double *mu = (double*) calloc(AT_LEAST_1(NSIG), sizeof(double));
  double *sig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG));
  double *lam_new = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *gp_k = (double*) malloc(sizeof(double) * AT_LEAST_1(NP));
  double t;
  long a, b, k, j;
  int status = 0;
  *bad = -1;
  if (!work_alloc(&wk) || !seg || !mu || !sig || !lam_new || !gp_k) {{ status = -1; goto done; }}
  for (a = ((k_hi - 1) / stride) * stride; a >= k_lo; a -= stride) {{
    b = a + stride < k_hi ? a + stride : k_hi;
    memcpy(seg, ck + (size_t) (a / stride) * NX, sizeof(double) * NX);
    for (k = a; k < b - 1; ++k) {{
      t = t0 + (double) k * dt;
      wk.arg[0] = &t; wk.arg[1] = seg + (size_t) (k - a) * NX; wk.arg[2] = INPUT_ROW(k);
      wk.arg[3] = p;
      wk.res[0] = seg + (size_t) (k - a + 1) * NX; wk.res[1] = 0; wk.res[2] = sig;
      if ({fwd}(wk.arg, wk.res, wk.iw, wk.w, 0)) {{ status = 2; *bad = k; goto done; }}
    }}
    for (k = b - 1; k >= a; --k) {{
      for (j = 0; j < m; ++j) mu[cols[j]] = seed[(size_t) k * m + j];
      t = t0 + (double) k * dt;
      wk.arg[0] = &t; wk.arg[1] = seg + (size_t) (k - a) * NX; wk.arg[2] = INPUT_ROW(k);
      wk.arg[3] = p; wk.arg[4] = lam; wk.arg[5] = mu;
      wk.res[0] = lam_new; wk.res[1] = gp_k;
      if ({adj}(wk.arg, wk.res, wk.iw, wk.w, 0)) {{ status = 2; *bad = k; goto done; }}
      for (j = 0; j < m; ++j) mu[cols[j]] = 0.0;
      for (j = 0; j < NP; ++j) gp[j] += gp_k[j];
      memcpy(lam, lam_new, sizeof(double) * NX);
      if (!all_finite(lam, NX) || !all_finite(gp_k, NP)) {{ status = 1; *bad = k; goto done; }}
    }}
  }}
done:
  work_free(&wk); free(seg); free(mu); free(sig); free(lam_new); free(gp_k);
  return status;
}}
"""

_TANGENT = """
/* Tangent pass: samples k0..k0+n-1 carrying dx (NX x ND, column-major) for the parameter
   directions (compiled in; dp holds the seed of each, ND values); metric columns into g_out
   (n x m) and their tangents into dg_out
   (n x m x ND). 0 ok, 1 non-finite state or tangent (*bad), 2 failure. */
int {name}_sens_tangent(const double* x0, const double* dx0, double t0, long k0, double dt,
                        const double* p, const double* u, long n, const double* dp,
                        const long* cols, long m, double* x_last, double* dx_last,
                        double* g_out, double* dg_out, long* bad) {{
  work_t wk;
  double *x = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *xn = (double*) malloc(sizeof(double) * AT_LEAST_1(NX));
  double *dx = (double*) malloc(sizeof(double) * AT_LEAST_1(NX * ND));
  double *dxn = (double*) malloc(sizeof(double) * AT_LEAST_1(NX * ND));
  double *sig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG));
  double *dsig = (double*) malloc(sizeof(double) * AT_LEAST_1(NSIG * ND));
  double *swap, t;
  long k, kk, j, d;
  int status = 0;
  *bad = -1;
  if (!work_alloc(&wk) || !x || !xn || !dx || !dxn || !sig || !dsig) {{ status = -1; goto done; }}
  memcpy(x, x0, sizeof(double) * NX);
  memcpy(dx, dx0, sizeof(double) * NX * ND);
  for (k = 0; k < n; ++k) {{
    kk = k0 + k;
    t = t0 + (double) kk * dt;
    wk.arg[0] = &t; wk.arg[1] = x; wk.arg[2] = INPUT_ROW(kk); wk.arg[3] = p;
    wk.arg[4] = dx; wk.arg[5] = dp;
    wk.res[0] = xn; wk.res[1] = dxn; wk.res[2] = sig; wk.res[3] = dsig;
    if ({tan}(wk.arg, wk.res, wk.iw, wk.w, 0)) {{ status = 2; *bad = k; break; }}
    for (j = 0; j < m; ++j) {{
      g_out[(size_t) k * m + j] = sig[cols[j]];
      for (d = 0; d < ND; ++d)
        dg_out[((size_t) k * m + j) * ND + d] = dsig[(size_t) d * NSIG + cols[j]];
    }}
    swap = x; x = xn; xn = swap;
    swap = dx; dx = dxn; dxn = swap;
    if (!all_finite(x, NX) || !all_finite(dx, NX * ND)) {{ status = 1; *bad = k; break; }}
  }}
  memcpy(x_last, x, sizeof(double) * NX);
  memcpy(dx_last, dx, sizeof(double) * NX * ND);
done:
  work_free(&wk); free(x); free(xn); free(dx); free(dxn); free(sig); free(dsig);
  return status;
}}
"""

_DBL = ctypes.POINTER(ctypes.c_double)
_LONG = ctypes.POINTER(ctypes.c_long)


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_DBL)


def _lptr(a: np.ndarray):
    return a.ctypes.data_as(_LONG)


def _symbols(flat: FlatDiagram):
    t = ca.SX.sym("t")
    x, u, p = (ca.SX.sym(n, size) for n, size in (("x", flat.nx), ("u", flat.nu),
                                                  ("p", flat.n_params)))
    return t, x, u, p


@dataclass
class _Library:
    """One compiled library of sensitivity loops and the SX Functions it was generated from."""

    functions: dict[str, ca.Function]
    lib: ctypes.CDLL
    nd: int = 0

    def instructions(self, role: str) -> int:
        """SX instructions of one Function (``"step"``, ``"adjoint"``, ``"tangent"``)."""
        return self.functions[role].n_instructions()


def _compile(flat: FlatDiagram, kind: str, directions: tuple[int, ...] = ()) -> _Library:
    """The adjoint library, or the tangent library for the parameter ``directions`` (indices
    into p, one per direction: compiled in, so the tangent code holds only their terms)."""
    nd = len(directions)
    key = ("sensitivity", kind, directions)
    if key in flat.cache:
        return flat.cache[key]
    t, x, u, p = _symbols(flat)
    x_next, y, sig = flat.step(t, x, u, p)
    name = flat.name
    lib_name = f"{name}_sens_{kind}" + (str(nd) if nd else "")
    if directions:
        lib_name += "_" + hashlib.sha256(repr(directions).encode()).hexdigest()[:10]
    fns: dict[str, ca.Function] = {}
    if kind == "adjoint":
        lam, mu = ca.SX.sym("lam", flat.nx), ca.SX.sym("mu", flat.n_signals)
        phi = ca.dot(lam, x_next) + ca.dot(mu, sig)
        grad = ca.gradient(phi, ca.vertcat(x, p))
        fns["step"] = ca.Function(f"{name}_sfwd", [t, x, u, p], [x_next, y, sig],
                                  {"cse": True})
        fns["adjoint"] = ca.Function(f"{name}_sadj", [t, x, u, p, lam, mu],
                                     [grad[:flat.nx], grad[flat.nx:]], {"cse": True})
        body = _ADJOINT
    else:
        dx = ca.SX.sym("dx", flat.nx, nd)
        dp = ca.SX.sym("dp", ca.Sparsity.triplet(flat.n_params, nd, list(directions),
                                                 list(range(nd))))
        both = ca.jtimes(ca.vertcat(x_next, sig), ca.vertcat(x, p), ca.vertcat(dx, dp))
        fns["tangent"] = ca.Function(f"{name}_stan", [t, x, u, p, dx, dp],
                                     [x_next, ca.densify(both[:flat.nx, :]), sig,
                                      ca.densify(both[flat.nx:, :])], {"cse": True})
        body = _TANGENT
    out_dir = build_dir() / "codegen" / lib_name
    code = generate_c(list(fns.values()), lib_name, out_dir)
    sizes = "\n".join(f"  {f.name()}_work(&a2, &r2, &i2, &w2); grow(&a, &r, &i, &w, a2, r2, i2, "
                      "w2);" for f in fns.values())
    fmt = dict(name=name, lib=lib_name, nx=flat.nx, nu=flat.nu, np=flat.n_params,
               nsig=flat.n_signals, nd=max(nd, 1), fwd=f"{name}_sfwd", adj=f"{name}_sadj",
               tan=f"{name}_stan")
    driver = out_dir / f"{lib_name}_driver.c"
    write_if_changed(driver, (_COMMON.format(sizes=sizes, **fmt) + body.format(**fmt)).encode())
    shared = compile_shared([code.c_file, driver], lib_name)
    lib = ctypes.CDLL(str(shared.path))
    if kind == "adjoint":
        getattr(lib, f"{name}_sens_forward").argtypes = [
            _DBL, ctypes.c_double, ctypes.c_long, ctypes.c_double, _DBL, _DBL, ctypes.c_long,
            _LONG, ctypes.c_long, ctypes.c_long, _DBL, _DBL, _DBL, _LONG]
        getattr(lib, f"{name}_sens_backward").argtypes = [
            _DBL, ctypes.c_long, ctypes.c_double, ctypes.c_double, _DBL, _DBL, ctypes.c_long,
            ctypes.c_long, _LONG, ctypes.c_long, _DBL, _DBL, _DBL, _LONG]
    else:
        getattr(lib, f"{name}_sens_tangent").argtypes = [
            _DBL, _DBL, ctypes.c_double, ctypes.c_long, ctypes.c_double, _DBL, _DBL,
            ctypes.c_long, _DBL, _LONG, ctypes.c_long, _DBL, _DBL, _DBL, _DBL, _LONG]
    compiled = _Library(fns, lib, nd)
    flat.cache[key] = compiled
    return compiled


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
        lib = _compile(self.flat, "adjoint")
        fn = getattr(lib.lib, f"{self.flat.name}_sens_forward")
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
        lib = _compile(self.flat, "adjoint")
        fn = getattr(lib.lib, f"{self.flat.name}_sens_backward")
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
                    raise _failed(self.run, status, max(bad.value, 0), "adjoint")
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
                lib = _compile(self.flat, "tangent", tuple(int(i) for i in dirs))
                fn = getattr(lib.lib, f"{self.flat.name}_sens_tangent")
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


# ----------------------------------------------------------------------------- the result
@dataclass(frozen=True)
class Sensitivity:
    """Metrics of a run and their gradients with respect to chosen parameters.

    ``values[i]`` is metric ``i``; ``gradient[i, j]`` = ∂metric_i/∂parameter_j (units of the
    metric per unit of the parameter); ``parameter_values[j]`` the parameters' values.
    """

    run: str
    metrics: tuple[Metric, ...]
    parameters: tuple[str, ...]
    units: tuple[str, ...]
    parameter_values: np.ndarray
    values: np.ndarray
    gradient: np.ndarray
    mode: str
    counts: Counts
    nonsmooth: Mapping[str, Mapping[str, int]] = field(default_factory=dict)

    def relative(self) -> np.ndarray:
        """p/J · ∂J/∂p per metric and parameter (NaN where the metric is 0)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = self.gradient * self.parameter_values[None, :] / self.values[:, None]
        return np.where(self.values[:, None] != 0.0, rel, np.nan)

    def table(self, metric: int = 0) -> str:
        """The parameters ranked by |relative sensitivity| of metric ``metric`` (then by
        |gradient|), one aligned row each."""
        rel, grad = self.relative()[metric], self.gradient[metric]
        order = sorted(range(len(self.parameters)),
                       key=lambda j: (-(abs(rel[j]) if np.isfinite(rel[j]) else -1.0),
                                      -abs(grad[j])))
        m = self.metrics[metric]
        rows = [("parameter", "value", f"d {m.text} / dp", "p/J dJ/dp")]
        for j in order:
            unit = f" {self.units[j]}" if self.units[j] else ""
            rows.append((self.parameters[j], f"{self.parameter_values[j]:.6g}{unit}",
                         f"{grad[j]:.6g}", f"{rel[j]:.4g}" if np.isfinite(rel[j]) else "n/a"))
        widths = [max(len(r[c]) for r in rows) for c in range(4)]
        head = (f"{m.text} = {self.values[metric]:.6g} on run {self.run} ({m.note()}; "
                f"{self.mode} mode)")
        lines = [head] + ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in
                                    enumerate(zip(r, widths))) for r in rows]
        return "\n".join(lines)

    def smoothness_text(self) -> str:
        """Where the derivative is one-sided: the non-smooth blocks of the step."""
        if not self.nonsmooth:
            return "the step has no non-smooth operations: its derivative is exact"
        parts = [f"{b} ({', '.join(f'{k} x{v}' for k, v in ops.items())})"
                 for b, ops in self.nonsmooth.items()]
        return ("non-smooth operations in " + "; ".join(parts) + ": at their kinks the "
                "derivative is that of the active branch (one-sided, a subgradient)")


def sensitivity(run: Run, metrics: Sequence[str | Metric] | str, parameters: Sequence[str] | str,
                *, mode: str = "auto", stride: int | None = None,
                progress: bool | Callable = False, diagram: Diagram | None = None
                ) -> Sensitivity:
    """Every metric of ``run`` and its gradient with respect to ``parameters``.

    ``metrics``: texts like ``"ise(error.y)"`` (see :class:`Metric`); ``parameters``:
    ``"block.param"`` names of the flattened diagram; ``mode``: ``forward``, ``adjoint`` or
    ``auto``; ``stride``: adjoint checkpoint spacing in samples (default from
    :data:`MEMORY_BUDGET`). ``diagram`` (the unflattened one), when given, lets the result name
    its non-smooth blocks.
    """
    if isinstance(metrics, (str, Metric)):
        metrics = [metrics]
    engine = RunDerivatives(run, metrics, parameters, stride=stride, progress=progress)
    n = len(engine.metrics)
    functions = [{i: 1.0} for i in range(n)]
    values, _, jac, used = engine.evaluate(functions, mode=mode)
    sel = engine.selection
    return Sensitivity(run.name, tuple(engine.metrics), sel.names, sel.units,
                       run.p[sel.index].copy(), values, jac, used, engine.counts,
                       nonsmooth_operations(diagram if diagram is not None else run.flat))


__all__ = ["Metric", "KINDS", "parse_metric", "Run", "package_run", "Selection",
           "select_parameters",
           "RunDerivatives", "Sensitivity", "sensitivity", "choose_mode", "Counts",
           "nonsmooth_operations", "MEMORY_BUDGET", "FORWARD_BLOCK", "MODES"]
