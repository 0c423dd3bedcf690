"""The robot's metrics (spec §7.3): the Fig. 1 run's summary, clearance and switch metrics.

The generic metrics (IAE, ISE, overshoot, settling, effort, total variation) are
:mod:`toolkit.metrics`'s, computed here on the robot's signal names (task pose ``Z``/``Z_d``,
force ``F``/``F_d``, torques ``tau``, wheel angles ``q``, ``clearance`` to the obstacles, the
selection ``S``)::

    summary = summarize(res)          # every metric of the run, JSON-serialisable
    min_clearance(res)                # ρ_min [m]
    metrics_table({"PD": summarize(pd), "ENN+fuzzy": summarize(enn)})   # toolkit.metrics
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from toolkit.errors import SimulationError
from toolkit.metrics import (check_run, component_unit, control_effort, error_entries,
                             final_position_error, has_signals, heading_oscillation,
                             integral_unit, path_length, peak_magnitude, peak_speed,
                             run_duration, sample_time, squared_unit, total_variation)
from toolkit.models.wheeled_robot.reproduction.rerun_layout import SCENARIO_KEY   # its runs' scenario entry
from toolkit.result import SimResult

#: Threshold that splits a selection signal into its two states (1 position, 0 force) [-].
SWITCH_THRESHOLD = 0.5


def wheel_undulation(result: SimResult, signal: str = "q",
                     components: Sequence[str] = ("theta_R", "theta_L")) -> dict[str, float]:
    """Total variation TV_j = Σ|Δθ_j| / |θ_j(T) − θ_j(0)| per wheel angle [-].

    1 means monotone rotation; larger values mean back-and-forth undulation. A wheel that moves
    but ends where it started has TV = ``inf``; one that never moves has ``nan``.
    """
    return total_variation(result, signal, components)


# ---------------------------------------------------------------------------- obstacle metrics
def _scenario_value(result: SimResult, key: str, given: float | None, argument: str) -> float:
    if given is not None:
        return float(given)
    scenario = result.metadata.get("scenario")
    if isinstance(scenario, Mapping) and scenario.get(key) is not None:
        return float(scenario[key])
    raise SimulationError(
        f"the result's metadata has no scenario.{key}: pass {argument}= explicitly or record the "
        "scenario metadata with the run")


def min_clearance(result: SimResult, signal: str = "clearance") -> float:
    """ρ_min = min_t min_i ρ_i(t) over all obstacles [m]; ``inf`` when there are none."""
    clearance = result[signal]
    return float(clearance.min()) if clearance.size else math.inf


def collided(result: SimResult, signal: str = "clearance") -> bool:
    """True if the task point touched or entered an obstacle (ρ_min ≤ 0)."""
    return min_clearance(result, signal) <= 0.0


def clearance_error(result: SimResult, desired_clearance: float | None = None,
                    signal: str = "clearance") -> float:
    """|ρ_min − ρ_d| [m]; ρ_d defaults to the metadata's ``scenario.desired_clearance``."""
    rho_d = _scenario_value(result, "desired_clearance", desired_clearance, "desired_clearance")
    return abs(min_clearance(result, signal) - rho_d)


def time_in_zones(result: SimResult, influence_width: float | None = None,
                  signal: str = "clearance") -> float:
    """Time with the task point inside any influence zone (min_i ρ_i < ρ0) [s].

    ρ0 defaults to the metadata's ``scenario.influence_width``.
    """
    rho0 = _scenario_value(result, "influence_width", influence_width, "influence_width")
    clearance = result[signal]
    if clearance.shape[1] == 0:
        return 0.0
    return float(np.count_nonzero(clearance.min(axis=1) < rho0) * sample_time(result))


def switch_count(result: SimResult, signal: str = "S") -> int:
    """Number of changes of the selection signal between its two states.

    The signal is split at :data:`SWITCH_THRESHOLD`, so a smoothed switch counts like a hard one.
    """
    state = result[signal][:, 0] >= SWITCH_THRESHOLD
    return int(np.count_nonzero(state[1:] != state[:-1]))


# ------------------------------------------------------------------------------------ summary
@dataclass(frozen=True)
class SignalNames:
    """Which recorded signals :func:`summarize` reads (defaults: the Fig. 1 run contract).

    A name set to ``None`` skips that group; an optional signal missing from the result makes its
    metrics ``nan`` (a run without obstacles has no ``clearance``, for instance).
    """

    position: str = "Z"
    position_reference: str = "Z_d"
    velocity: str | None = "Zdot"
    force: str | None = "F"
    force_reference: str | None = "F_d"
    torque: str | None = "tau"
    wheels: str | None = "q"
    wheel_components: tuple[str, ...] = ("theta_R", "theta_L")
    clearance: str | None = "clearance"
    switch: str | None = "S"
    planar_components: tuple[str, ...] = ("x", "y")
    heading_component: str = "phi"


def _summary_entries(result: SimResult, names: SignalNames, desired_clearance: float | None,
                     influence_width: float | None) -> list[tuple[str, float, str]]:
    check_run(result)
    n = names
    pose_components = result.info[n.position].components
    entries: list[tuple[str, float, str]] = [("duration", run_duration(result, SCENARIO_KEY),
                                              "s")]
    entries += error_entries(result, n.position, n.position_reference, "", pose_components)
    force_components = result.info[n.force].components if has_signals(result, n.force) else (
        pose_components)
    entries += error_entries(result, n.force, n.force_reference, "F_", force_components)

    oscillation, heading_unit = math.nan, ""
    if n.heading_component in pose_components:
        heading_unit = component_unit(result, n.position, n.heading_component)
        try:
            oscillation = heading_oscillation(result, n.position, n.heading_component,
                                              experiment_key=SCENARIO_KEY)
        except SimulationError:
            pass  # the run is too short for the spec's evaluation window: undefined, nan
    entries.append(("heading_osc", oscillation, heading_unit))

    wheels = (wheel_undulation(result, n.wheels, n.wheel_components)
              if has_signals(result, n.wheels) else dict.fromkeys(n.wheel_components, math.nan))
    entries += [(f"TV_{c}", v, "1") for c, v in wheels.items()]

    has_torque = has_signals(result, n.torque)
    torque_unit = result.info[n.torque].units[0] if has_torque else ""
    entries.append(("effort", control_effort(result, n.torque) if has_torque else math.nan,
                    integral_unit(squared_unit(torque_unit))))
    entries.append(("tau_max", peak_magnitude(result, n.torque) if has_torque else math.nan,
                    torque_unit))

    if has_signals(result, n.clearance):
        rho_min = min_clearance(result, n.clearance)
        has_obstacles = result[n.clearance].shape[1] > 0
        rho_d = _optional_scenario_value(result, "desired_clearance", desired_clearance)
        rho0 = _optional_scenario_value(result, "influence_width", influence_width)
        rho_err = abs(rho_min - rho_d) if has_obstacles else math.nan
        zone_time = time_in_zones(result, rho0, n.clearance) if not math.isnan(rho0) else math.nan
        entries += [("rho_min", rho_min, "m"), ("rho_err", rho_err, "m"),
                    ("collision", rho_min <= 0.0, ""), ("t_zone", zone_time, "s")]
    else:
        entries += [("rho_min", math.nan, "m"), ("rho_err", math.nan, "m"),
                    ("collision", math.nan, ""), ("t_zone", math.nan, "s")]
    entries.append(("switches", switch_count(result, n.switch) if has_signals(result, n.switch)
                    else math.nan, ""))

    planar = n.planar_components
    entries.append(("path_length", path_length(result, n.position, planar), "m"))
    entries.append(("v_max", peak_speed(result, n.velocity, planar)
                    if has_signals(result, n.velocity) else math.nan, "m/s"))
    entries.append(("e_final_xy", final_position_error(result, n.position, n.position_reference,
                                                       planar), "m"))
    return entries


def _optional_scenario_value(result: SimResult, key: str, given: float | None) -> float:
    try:
        return _scenario_value(result, key, given, key)
    except SimulationError:
        return math.nan


def summarize(result: SimResult, names: SignalNames = SignalNames(),
              desired_clearance: float | None = None, influence_width: float | None = None
              ) -> dict[str, float]:
    """Every §7.3 metric of one run, keyed by stable names (JSON-serialisable).

    Keys (``<c>`` runs over the position components, e.g. ``x``, ``y``, ``phi``; force metrics
    carry ``F_``): ``duration``; ``IAE_<c>``, ``ISE_<c>``, ``ess_<c>``, ``ess_norm``,
    ``overshoot_<c>``, ``t_settle_<c>`` and the same with ``F_`` (``IAE_F_x``, ``ess_F_norm``,
    ...); ``heading_osc``; ``TV_<wheel>``; ``effort``, ``tau_max``; ``rho_min``, ``rho_err``,
    ``collision`` (bool), ``t_zone``, ``switches`` (int); ``path_length``, ``v_max``,
    ``e_final_xy``. Units: :func:`summary_units`. Undefined values are ``nan`` (missing signal,
    run too short, and the overshoot and settling time alike of a component without an initial
    error, :data:`toolkit.metrics.NO_STEP`: every component of a path run, which starts on its
    reference), a settling time that never happens is ``inf``; :mod:`json` writes them as
    ``NaN`` and ``Infinity`` and reads them back. A table prints ``nan`` as "n/a" and ``inf``
    settling as "> T" (:func:`toolkit.metrics.format_metric`).

    ``desired_clearance`` ρ_d and ``influence_width`` ρ0 [m] default to the run's scenario
    metadata.
    """
    return {key: value for key, value, _ in
            _summary_entries(result, names, desired_clearance, influence_width)}


def summary_units(result: SimResult, names: SignalNames = SignalNames()) -> dict[str, str]:
    """The unit of every key :func:`summarize` returns for this result (``""`` if unitless)."""
    return {key: unit for key, _, unit in _summary_entries(result, names, None, None)}
