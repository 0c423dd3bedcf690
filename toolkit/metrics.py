"""Generic performance metrics of one simulation run, computed on a :class:`SimResult`.

Every metric takes a result and the names of the signals it reads, picked by the caller; nothing
here knows a particular model (a model package builds its own summary from these, e.g. the
robot's :mod:`toolkit.models.wheeled_robot.reproduction.metrics`)::

    iae(res, "pos", "pos_ref")        # {"x": ..., "y": ...}  [m.s, m.s], e = pos_ref - pos
    iae(res, "err")                   # no reference: the signal itself is the error
    settling_time(res, "pos", "pos_ref")["x"]   # [s], inf: never settles, nan: no step
    control_effort(res, "u")          # ∫‖u‖² dt
    total_variation(res, "angle", ("left", "right"))
    print(metrics_table({"A": summary_a, "B": summary_b}))

Conventions shared by all metrics:

* the error is ``e = reference - signal``; a component whose unit is ``rad`` is an angle and its
  error is wrapped to (-pi, pi] through ``atan2(sin e, cos e)``;
* integrals use the rectangle rule with the sample time T_s: each sample holds for one T_s
  (zero-order hold, as the discrete controller applies it);
* "the last 10 % of the run" is the last ``round(0.1 n)`` of its ``n`` samples;
* times are measured from the first sample of the run;
* overshoot and settling time are those of a step, measured against the initial error e(0):
  a component without one (e(0) = 0, e.g. a run along a path that starts where the robot
  stands) has no step to overshoot or settle from, and both are ``nan`` (:data:`NO_STEP`
  says why; :func:`format_metric` prints "n/a").
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from toolkit.errors import SimulationError
from toolkit.result import SimResult

#: Settling band: |e| must stay within this fraction of |e(0)| [-].
SETTLING_BAND = 0.02
#: Fraction of the run, at its end, over which the steady-state error is averaged [-].
STEADY_STATE_FRACTION = 0.1
#: Why :func:`overshoot` and :func:`settling_time` are ``nan`` for a component (the one rule
#: for both): they are measured against the initial error, and it is zero.
NO_STEP = "no initial error (e(0) = 0): no step to overshoot or settle from"


# ----------------------------------------------------------------------------------- basics
def check_run(result: SimResult) -> None:
    """Refuse a result the metrics cannot integrate: fewer than 2 samples or no sample time."""
    if len(result) < 2:
        raise SimulationError(
            f"the result has {len(result)} sample(s); metrics need a run of at least 2 samples")
    if not result.dt > 0.0:
        raise SimulationError(
            f"the result's sample time is {result.dt!r} s; record a positive 'sample_time' in its "
            "metadata or a strictly increasing time vector")


def sample_time(result: SimResult) -> float:
    """The sample time T_s [s] the rectangle rule uses (metadata ``sample_time`` or Δt)."""
    check_run(result)
    return result.dt


def run_duration(result: SimResult, experiment_key: str | None = None) -> float:
    """Duration T of the run [s]: the ``duration`` of the metadata table ``experiment_key``
    when the caller names the entry its package records its experiment in (e.g. the wheeled
    robot's ``scenario``) and the run holds it, else n·T_s."""
    experiment = result.metadata.get(experiment_key) if experiment_key else None
    if isinstance(experiment, Mapping) and "duration" in experiment:
        return float(experiment["duration"])
    return len(result) * sample_time(result)


def _elapsed(result: SimResult) -> np.ndarray:
    return result.time - result.time[0]


def _is_angle(unit: str) -> bool:
    return unit == "rad"


def tracking_error(result: SimResult, signal: str, reference: str | None = None,
                   wrap_angles: bool = True) -> np.ndarray:
    """The error ``reference - signal`` as an ``(n, width)`` array, in the signal's units.

    With ``reference=None`` the signal itself is taken as the error. Components in ``rad`` are
    wrapped to (-pi, pi] unless ``wrap_angles`` is false (e.g. multi-turn wheel angles).
    """
    values = result[signal]
    if reference is None:
        return values.copy()
    reference_values = result[reference]
    info, ref_info = result.info[signal], result.info[reference]
    if ref_info.components != info.components:
        raise SimulationError(
            f"reference {reference!r} has components {ref_info.components} but signal {signal!r} "
            f"has {info.components}: compare signals with the same components")
    err = reference_values - values
    if wrap_angles:
        for k, unit in enumerate(info.units):
            if _is_angle(unit):
                err[:, k] = np.arctan2(np.sin(err[:, k]), np.cos(err[:, k]))
    return err


def _by_component(result: SimResult, signal: str, values: Sequence[float]) -> dict[str, float]:
    return {c: float(v) for c, v in zip(result.info[signal].components, values)}


# ----------------------------------------------------------------------------- error metrics
def iae(result: SimResult, signal: str, reference: str | None = None) -> dict[str, float]:
    """Integral of the absolute error ∫|e_i| dt per component [signal unit · s]."""
    err = tracking_error(result, signal, reference)
    return _by_component(result, signal, np.abs(err).sum(axis=0) * sample_time(result))


def ise(result: SimResult, signal: str, reference: str | None = None) -> dict[str, float]:
    """Integral of the squared error ∫e_i² dt per component [signal unit² · s]."""
    err = tracking_error(result, signal, reference)
    return _by_component(result, signal, (err * err).sum(axis=0) * sample_time(result))


def steady_state_error(result: SimResult, signal: str, reference: str | None = None,
                       fraction: float = STEADY_STATE_FRACTION) -> dict[str, float]:
    """Mean |e_i| over the last ``fraction`` of the run, per component [signal unit]."""
    if not 0.0 < fraction <= 1.0:
        raise SimulationError(f"steady-state fraction {fraction!r} must lie in (0, 1]")
    check_run(result)
    err = tracking_error(result, signal, reference)
    tail = max(1, int(round(fraction * len(result))))
    return _by_component(result, signal, np.abs(err[-tail:]).mean(axis=0))


def steady_state_error_norm(result: SimResult, signal: str, reference: str | None = None,
                            fraction: float = STEADY_STATE_FRACTION) -> float:
    """|e_ss| = ‖e_ss‖₂ of the per-component steady-state errors (spec §7.3) [signal units]."""
    return math.hypot(*steady_state_error(result, signal, reference, fraction).values())


def overshoot(result: SimResult, signal: str, reference: str | None = None
              ) -> dict[str, float]:
    """Overshoot of a step response per component [%].

    100·max(0, max_t −sign(e(0))·e(t)) / |e(0)|: how far the error crosses zero, in per cent of
    the initial error. For a constant set-point z_d this is exactly 100·max(0, max_t z − z_d) /
    |z_d − z(0)| for a rising step and its mirror image for a falling one. A component whose
    initial error is zero has no step, and its overshoot is ``nan`` (:data:`NO_STEP`), as its
    :func:`settling_time` is.
    """
    check_run(result)
    err = tracking_error(result, signal, reference)
    e0 = err[0]
    values = []
    for k in range(err.shape[1]):
        if e0[k] == 0.0:
            values.append(math.nan)
            continue
        crossing = np.max(-np.sign(e0[k]) * err[:, k])
        values.append(100.0 * max(0.0, crossing) / abs(e0[k]))
    return _by_component(result, signal, values)


def settling_time(result: SimResult, signal: str, reference: str | None = None,
                  band: float = SETTLING_BAND) -> dict[str, float]:
    """Time after which |e_i| ≤ band·|e_i(0)| for the rest of the run, per component [s].

    ``math.inf`` when the last sample is still outside the band (report it as "> T", see
    :func:`format_metric`); 0 when the error never leaves the band. A component whose initial
    error is zero has no step and no band (it would shrink to 0): its settling time is ``nan``
    (:data:`NO_STEP`), as its :func:`overshoot` is.
    """
    check_run(result)
    err = np.abs(tracking_error(result, signal, reference))
    elapsed = _elapsed(result)
    values = []
    for k in range(err.shape[1]):
        outside = np.flatnonzero(err[:, k] > band * err[0, k])
        if err[0, k] == 0.0:
            values.append(math.nan)
        elif outside.size == 0:
            values.append(0.0)
        elif outside[-1] == len(result) - 1:
            values.append(math.inf)
        else:
            values.append(float(elapsed[outside[-1] + 1]))
    return _by_component(result, signal, values)


def heading_oscillation(result: SimResult, signal: str, component: str,
                        window: float = 0.5, start: float = 1.0, end_margin: float = 0.5,
                        experiment_key: str | None = None) -> float:
    """RMS of φ minus its centred ``window``-long moving average over t ∈ [start, T − end_margin] [rad].

    Defaults follow spec §7.3: 0.5 s window, evaluated on [1 s, T − 0.5 s], which keeps the
    transient out and every window inside the run. T is :func:`run_duration` (with
    ``experiment_key``).
    """
    dt = sample_time(result)
    phi = np.unwrap(result.component(signal, component))
    half = int(round(window / (2.0 * dt)))
    elapsed = _elapsed(result)
    index = np.arange(len(result))
    duration = run_duration(result, experiment_key)
    inside = ((elapsed >= start - 0.5 * dt) & (elapsed <= duration - end_margin + 0.5 * dt)
              & (index >= half) & (index < len(result) - half))
    if not inside.any():
        raise SimulationError(
            f"the run lasts {duration:g} s: heading oscillation needs samples in "
            f"[{start:g} s, T - {end_margin:g} s] with a full {window:g} s window; use a longer run")
    cumulative = np.concatenate(([0.0], np.cumsum(phi)))
    k = index[inside]
    moving_average = (cumulative[k + half + 1] - cumulative[k - half]) / (2 * half + 1)
    return float(np.sqrt(np.mean((phi[k] - moving_average) ** 2)))


def total_variation(result: SimResult, signal: str, components: Sequence[str]) -> dict[str, float]:
    """Total variation TV_j = Σ|Δs_j| / |s_j(T) − s_j(0)| per named component [-].

    1 means monotone motion; larger values mean back-and-forth undulation. A component that moves
    but ends where it started has TV = ``inf``; one that never moves has ``nan``.
    """
    check_run(result)
    values = {}
    for comp in components:
        values_of = result.component(signal, comp)
        travelled = float(np.abs(np.diff(values_of)).sum())
        net = abs(float(values_of[-1] - values_of[0]))
        if net > 0.0:
            values[comp] = travelled / net
        else:
            values[comp] = math.inf if travelled > 0.0 else math.nan
    return values


# ------------------------------------------------------------------------------ effort, motion
def control_effort(result: SimResult, signal: str) -> float:
    """∫‖u‖² dt over all components of the input signal u [unit² · s, N²·m²·s for torques]."""
    tau = result[signal]
    return float((tau * tau).sum() * sample_time(result))


def peak_magnitude(result: SimResult, signal: str) -> float:
    """max_t max_j |u_j(t)| [signal unit, N·m for torques]."""
    return float(np.abs(result[signal]).max())


def _planar(result: SimResult, signal: str, components: Sequence[str]) -> np.ndarray:
    return np.column_stack([result.component(signal, c) for c in components])


def path_length(result: SimResult, signal: str, components: Sequence[str] = ("x", "y")
                ) -> float:
    """Length Σ‖Δp‖ of the polyline through the sampled positions [m]."""
    check_run(result)
    return float(np.linalg.norm(np.diff(_planar(result, signal, components), axis=0), axis=1).sum())


def peak_speed(result: SimResult, signal: str, components: Sequence[str] = ("x", "y")
               ) -> float:
    """v_max = max_t ‖v(t)‖ of a recorded velocity signal [m/s]."""
    return float(np.linalg.norm(_planar(result, signal, components), axis=1).max())


def final_position_error(result: SimResult, signal: str, reference: str,
                         components: Sequence[str] = ("x", "y")) -> float:
    """‖p_d(T) − p(T)‖ at the last sample [m]."""
    error = _planar(result, reference, components)[-1] - _planar(result, signal, components)[-1]
    return float(np.linalg.norm(error))


# -------------------------------------------------------------------------- summary helpers
def has_signals(result: SimResult, *names: str | None) -> bool:
    """True if every name is given (not None) and recorded in ``result``."""
    return all(n is not None and n in result for n in names)


def component_unit(result: SimResult, signal: str, component: str) -> str:
    """The unit of one component of a recorded signal."""
    info = result.info[signal]
    return info.units[info.components.index(component)]


def integral_unit(unit: str) -> str:
    """The unit of a time integral of ``unit``: ``m`` -> ``m·s``, unitless -> ``s``."""
    return f"{unit}·s" if unit else "s"


def squared_unit(unit: str) -> str:
    """The unit of a square of ``unit``: ``m`` -> ``m²``, ``N·m`` -> ``(N·m)²``."""
    if not unit:
        return ""
    return f"({unit})²" if any(ch in unit for ch in "./·") else f"{unit}²"


def error_entries(result: SimResult, signal: str | None, reference: str | None, prefix: str,
                  components: Sequence[str]) -> list[tuple[str, float, str]]:
    """IAE, ISE, e_ss, overshoot and settling time of one error, as (key, value, unit).

    Keys are ``<metric>_<prefix><component>`` and ``ess_<prefix>norm``; with ``signal`` or
    ``reference`` missing from the result every value is ``nan`` (``components`` name them).
    """
    available = has_signals(result, signal, reference)
    if available:
        units = {c: component_unit(result, signal, c) for c in result.info[signal].components}
        components = result.info[signal].components
        per_metric = {
            "IAE": (iae(result, signal, reference),
                    {c: integral_unit(u) for c, u in units.items()}),
            "ISE": (ise(result, signal, reference),
                    {c: integral_unit(squared_unit(u)) for c, u in units.items()}),
            "ess": (steady_state_error(result, signal, reference), units),
            "overshoot": (overshoot(result, signal, reference), dict.fromkeys(units, "%")),
            "t_settle": (settling_time(result, signal, reference), dict.fromkeys(units, "s")),
        }
    entries = []
    for metric in ("IAE", "ISE", "ess", "overshoot", "t_settle"):
        for c in components:
            key = f"{metric}_{prefix}{c}"
            if available:
                values, units_of = per_metric[metric]
                entries.append((key, values[c], units_of[c]))
            else:
                entries.append((key, math.nan, ""))
        if metric == "ess":
            norm = math.hypot(*per_metric["ess"][0].values()) if available else math.nan
            norm_unit = ", ".join(dict.fromkeys(units.values())) if available else ""
            entries.append((f"ess_{prefix}norm", norm, norm_unit))
    return entries


# ----------------------------------------------------------------------------------- tables
def format_metric(key: str, value: float, duration: float | None = None, digits: int = 4) -> str:
    """One metric as table text: 4 significant digits, "yes"/"no" for flags, "n/a" for nan
    (undefined: e.g. the overshoot and settling time of a component without an initial error).

    An infinite settling time (key ``t_settle_*``) reads "> T" with the run ``duration`` T [s].
    """
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return "n/a"
    if math.isinf(value):
        if key.startswith("t_settle") and duration is not None and value > 0:
            return f"> {duration:g}"
        return "∞" if value > 0 else "-∞"
    return f"{value:.{digits}g}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def metrics_table(summaries: Mapping[str, Mapping[str, float]], keys: Sequence[str] | None = None,
                  units: Mapping[str, str] | None = None, digits: int = 4) -> str:
    """A markdown table: one row per metric, one column per run (``{label: summary}``).

    ``keys`` selects and orders the rows (default: every key of the first summary); ``units``
    (e.g. from :func:`summary_units`) adds a unit column. A metric missing from a run reads "–".
    """
    if not summaries:
        raise SimulationError("metrics_table got no runs: pass {label: summarize(result), ...}")
    labels = list(summaries)
    rows = list(keys) if keys is not None else list(summaries[labels[0]])
    header = ["metric"] + (["unit"] if units is not None else []) + labels
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |",
             "|" + "|".join([" --- "] + [" --- "] * (len(header) - 1)) + "|"]
    for key in rows:
        cells = [key] + ([units.get(key, "")] if units is not None else [])
        for label in labels:
            summary = summaries[label]
            if key not in summary:
                cells.append("–")
                continue
            cells.append(format_metric(key, summary[key], summary.get("duration"), digits))
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"
