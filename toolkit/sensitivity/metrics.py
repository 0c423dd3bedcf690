"""Metrics of a run: ``kind(signal, option=value)``, their values and their seeds ∂J/∂s."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from toolkit.errors import SensitivityError
from toolkit.names import did_you_mean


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
