"""The report's runs: every scenario under every controller, the sweep and the repeat run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolkit.report import Check, ReportError
from toolkit.result import SimResult

from ..control import fig1
from ..model.body import BodyClearance
from ..model.scenario import Scenario, load_scenario


#: The four controller configurations of the Fig. 1 diagram, and their display labels.
CONTROLLERS = fig1.CONTROLLERS
CONTROLLER_LABELS = {"pd": "PD", "fpd": "FPD", "enn_pd": "ENN+PD", "enn_fpd": "ENN+fuzzy"}
#: The paper's comparison: Table III PD against its method, ENN+fuzzy.
BASELINE, METHOD = "pd", "enn_fpd"

#: Scenarios of the report, in the order of the metrics tables (spec §7.1).
SCENARIOS = ("E1", "E2", "E3", "E4", "E3rc", "E4rc", "E3lit")
#: Scenarios whose runs make up Tier A's A8 (and Tier B's B10, B11).
OBSTACLE_SCENARIOS = ("E3", "E4")
#: Scenario run twice for A7 (the most stateful run: path, switch, both ENNs learning).
REPEAT_SCENARIO = "E4"

#: Duration scale of ``toolkit report --quick`` [-].
QUICK_SCALE = 0.2


@dataclass(frozen=True)
class Sweep:
    """A one-parameter sweep of a scenario option for one controller on some scenarios."""

    option: str
    values: tuple[float, ...]
    scenarios: tuple[str, ...]
    controller: str
    label: str


#: The ENN learning-rate sweep (spec §4: "sweep η and report it rather than hard-wiring one").
LEARNING_RATE_SWEEP = Sweep("enn_learning_rate", (0.0005, 0.001, 0.002, 0.005, 0.01),
                            ("E1", "E3"), METHOD, "ENN learning rate η [-]")


# ---------------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunSpec:
    """One simulation: a scenario, a controller and scenario-option overrides."""

    scenario: str
    controller: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        """Stable name of the run: ``E3/enn_fpd`` or ``E1/enn_fpd/enn_learning_rate=0.005``."""
        return "/".join([self.scenario, self.controller]
                        + [f"{k}={v!r}" for k, v in self.overrides])

    @property
    def label(self) -> str:
        """``E3 ENN+fuzzy`` (with the overrides, if any)."""
        extra = "".join(f", {k} = {v:g}" if isinstance(v, float) else f", {k} = {v}"
                        for k, v in self.overrides)
        return f"{self.scenario} {CONTROLLER_LABELS[self.controller]}{extra}"


def run_plan(sweep: Sweep = LEARNING_RATE_SWEEP) -> list[RunSpec]:
    """Every run of the report: each scenario with each controller, then the sweep's extra runs
    (a sweep value equal to the scenario's own setting reuses the plain run)."""
    plan = [RunSpec(s, c) for s in SCENARIOS for c in CONTROLLERS]
    for name in sweep.scenarios:
        own = load_scenario(name).options[sweep.option]
        plan += [RunSpec(name, sweep.controller, ((sweep.option, value),))
                 for value in sweep.values if value != own]
    return plan


#: The option override of the body-clear variants, and the runs that show it (MODEL.md §3.1).
BODY_CLEAR = (("keep_body_clear", True),)


def body_clear_plan() -> list[RunSpec]:
    """E3 and E4 with PD and ENN+fuzzy, obstacles grown by the footprint for the avoidance.

    Kept apart from :func:`run_plan` (the paper's runs and the sweep): they answer a question
    the paper does not ask, whether the robot's body, not just its task point, stays clear."""
    return [RunSpec(s, c, BODY_CLEAR) for s in OBSTACLE_SCENARIOS for c in (BASELINE, METHOD)]


def sweep_key(sweep: Sweep, scenario: Scenario, value: float) -> str:
    """Key of the run of ``sweep`` at ``value`` on ``scenario``."""
    overrides = () if value == scenario.options[sweep.option] else ((sweep.option, value),)
    return RunSpec(scenario.name, sweep.controller, overrides).key


@dataclass
class Reproduction:
    """Everything a report shows: runs, their metrics, the checks. Built by :func:`reproduce`."""

    duration_scale: float
    scenarios: dict[str, Scenario]
    specs: dict[str, RunSpec]
    summaries: dict[str, dict[str, float]]
    units: dict[str, str]
    results: dict[str, SimResult]            # plain runs only (sweep runs are not kept)
    repeat: dict[str, Any]
    sweep: Sweep
    tier_a: list[Check] = field(default_factory=list)
    tier_b: list[Check] = field(default_factory=list)
    #: the body-clear variants (:func:`body_clear_plan`): specs, metrics and results by key
    variants: dict[str, RunSpec] = field(default_factory=dict)
    variant_summaries: dict[str, dict[str, float]] = field(default_factory=dict)
    variant_results: dict[str, SimResult] = field(default_factory=dict)
    #: per-obstacle body clearance of every kept run with obstacles (plain and variants)
    body: dict[str, BodyClearance] = field(default_factory=dict)

    def metric(self, scenario: str, controller: str, key: str) -> float:
        """One metric of a plain run (see :func:`.metrics.summarize` for the keys)."""
        return self.summaries[RunSpec(scenario, controller).key][key]

    def result(self, scenario: str, controller: str) -> SimResult:
        """The SimResult of a plain run."""
        return self.results[RunSpec(scenario, controller).key]

    def variant(self, scenario: str, controller: str) -> SimResult:
        """The SimResult of the body-clear variant of a run."""
        return self.variant_results[RunSpec(scenario, controller, BODY_CLEAR).key]

    def variant_metric(self, scenario: str, controller: str, key: str) -> float:
        """One metric of the body-clear variant of a run."""
        return self.variant_summaries[RunSpec(scenario, controller, BODY_CLEAR).key][key]

    def pair(self, scenario: str) -> dict[str, SimResult]:
        """PD and ENN+fuzzy runs of a scenario, labelled for figures."""
        return {CONTROLLER_LABELS[c]: self.result(scenario, c) for c in (BASELINE, METHOD)}


def scaled_duration(scenario: Scenario, scale: float) -> float:
    """The run duration [s] of ``scenario`` at duration ``scale``, a whole number of samples."""
    if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
        raise ReportError(f"duration scale {scale!r} must lie in (0, 1]; 1 runs the spec's "
                          "durations, 0.2 is --quick")
    steps = max(2, int(round(scenario.duration * scale / scenario.sample_time)))
    return steps * scenario.sample_time


def _identical(first: SimResult, second: SimResult) -> tuple[bool, int, float]:
    """(bit-identical?, number of signals compared, max |difference|)."""
    same = first.names == second.names and np.array_equal(first.time, second.time)
    worst = 0.0
    for name in first.names:
        a, b = first[name], second[name] if name in second else None
        if b is None or a.shape != b.shape:
            return False, len(first.names), math.inf
        same = same and np.array_equal(a, b, equal_nan=True)
        finite = np.isfinite(a) & np.isfinite(b)
        if finite.any():
            worst = max(worst, float(np.max(np.abs(a[finite] - b[finite]))))
    return same, len(first.names), worst
