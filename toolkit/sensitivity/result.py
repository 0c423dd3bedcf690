"""The result of a sensitivity request: metrics, gradients, ranked tables."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from toolkit.diagram import Diagram
from toolkit.sensitivity.engine import Counts, RunDerivatives
from toolkit.sensitivity.metrics import Metric
from toolkit.sensitivity.run import Run
from toolkit.sensitivity.smoothness import nonsmooth_operations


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
