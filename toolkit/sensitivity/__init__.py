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

The package, one job per module: :mod:`~toolkit.sensitivity.metrics` (what a metric is and its
seed), :mod:`~toolkit.sensitivity.run` (the run of a diagram object and the chosen parameters;
names are resolved by the command, :mod:`toolkit.commands.sensitivity`),
:mod:`~toolkit.sensitivity.driver` (the generated C loops and their binding),
:mod:`~toolkit.sensitivity.engine` (the passes and the mode), :mod:`~toolkit.sensitivity.result`
(the result and :func:`sensitivity`), :mod:`~toolkit.sensitivity.smoothness` (where the
derivative is one-sided).
"""

from toolkit.sensitivity.engine import (CHUNK, FORWARD_BLOCK, MEMORY_BUDGET, MODES, Counts,
                                        RunDerivatives, choose_mode)
from toolkit.sensitivity.metrics import KINDS, Metric, parse_metric
from toolkit.sensitivity.result import Sensitivity, sensitivity
from toolkit.sensitivity.run import Run, Selection, experiment_run, select_parameters
from toolkit.sensitivity.smoothness import NONSMOOTH_OPS, nonsmooth_operations

__all__ = ["Metric", "KINDS", "parse_metric", "Run", "experiment_run", "Selection",
           "select_parameters",
           "RunDerivatives", "Sensitivity", "sensitivity", "choose_mode", "Counts",
           "nonsmooth_operations", "MEMORY_BUDGET", "FORWARD_BLOCK", "MODES"]
