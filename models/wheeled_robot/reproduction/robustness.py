"""The robustness of the paper's claims: a Monte Carlo of E3 and E4, PD against ENN+fuzzy.

Each scenario's sweep file ``sweeps/robustness_<scenario>.toml`` (shipped in the package, run
with the same ``toolkit sweep`` machinery a user gets) draws, per sample:

* plant mass m, yaw inertia I and wheel radius r: uniform ±20 % around the nominal set (the
  controller keeps its nominal model D̂, so this is model mismatch);
* each obstacle centre's x and y: uniform ±5 cm around the scenario's. These are the *real*
  obstacles the virtual force field senses (``force_field.obstacles``) and that the clearances
  are measured to; the planned path and the desired force keep the nominal map, so a sample is
  "the obstacle is not where the map says";
* the start pose (x, y, φ of ``plant.x``): truncated normal, σ = 1 cm (±3σ) on x and y,
  σ = 2° (±6°) on φ; the reference still starts at the nominal pose.

Both controllers (the ``[[variant]]`` axis) run on every sample, so claims compare the two in
the same sampled world: run ``i`` of PD pairs with run ``i`` of ENN+fuzzy. Per run the
package's metrics hook :func:`run_metrics` measures the task-point clearance, the body
clearance (wheel contact points, footprint circle), tracking and force errors, peak torque and
speed. :func:`claim_counts` counts in how many pairs each per-run Tier B claim holds (a failed
run — diverged, or a metric error — is counted as failed, never dropped);
:func:`write_section` writes the report section with a percentile table and a figure.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from toolkit.result import SimResult

from ..control.blocks import DESIRED_NORMAL_FORCE
from ..model.body import DEFAULT_BODY_RADIUS, clearances, wheel_contact_points

SWEEP_DIR = Path(__file__).parents[1] / "sweeps"
SCENARIOS = ("E3", "E4")
BASELINE, METHOD = "pd", "enn_fpd"
LABELS = {BASELINE: "PD", METHOD: "ENN+fuzzy"}
#: Runs per controller and scenario of the report (``toolkit report --mc-runs``), and in quick.
DEFAULT_RUNS, QUICK_RUNS = 1000, 20
#: Fewer runs per controller than this run in the report's process, without a LocalCluster.
CLUSTER_RUNS = 100
#: B11's bound on the relative difference of the peak speeds.
V_MAX_SPREAD = 0.05

#: The distributions (for the report's text; the sweep files are the truth).
DISTRIBUTIONS = (
    ("plant mass m, yaw inertia I, wheel radius r", "uniform, ×(1 ± 0.2) of the nominal; the "
     "controller's model D̂ keeps the nominal values"),
    ("obstacle centres (x, y of each)", "uniform, ± 0.05 m around the scenario's; the real "
     "obstacles the force field senses and the clearances are measured to (the planned path and "
     "the desired force keep the nominal map)"),
    ("start pose x, y", "truncated normal, σ = 0.01 m, within ± 0.03 m; the reference starts "
     "at the nominal pose"),
    ("start heading φ", "truncated normal, σ = 2°, within ± 6°"),
)


# ----------------------------------------------------------------------------- per run
def _obstacles(parameters: Mapping[str, float], block: str = "force_field"
               ) -> list[tuple[float, float, float]]:
    """(x, y, R) [m] of the run's obstacles, from its parameter components ``block.obstacles[i]``."""
    values, i = [], 0
    while f"{block}.obstacles[{i}]" in parameters:
        values.append(parameters[f"{block}.obstacles[{i}]"])
        i += 1
    return [tuple(values[k:k + 3]) for k in range(0, len(values) - 2, 3)]


def run_metrics(result: SimResult) -> dict[str, float]:
    """Per-run metrics of a Fig. 1 sweep run (the package's metrics hook; diagram signal names).

    ``rho_min_task``, ``rho_min_wheel``, ``rho_min_body`` [m]: smallest clearance over the run
    of the task point, the nearer wheel contact point and the footprint circle (radius
    :data:`~.body.DEFAULT_BODY_RADIUS`) to the run's real obstacles (its sampled
    ``force_field.obstacles``, from ``result.metadata["parameters"]``); ``collision_task``,
    ``collision_body`` (1.0 / 0.0); ``rho_err_task`` [m] = abs(ρ_min − ρ_d) of the task point
    (the sweep files' objective, at the spec's desired normal force); ``IAE_xy`` [m·s] and ``e_rms_xy`` [m] of the task point's
    planar tracking error Z_d − Z; ``IAE_F`` [N·s] (x + y of F_d − F); ``tau_max`` [N·m];
    ``v_max`` [m/s] (planar speed of the task point). Runs of a diagram without obstacles or
    without the parameters get only the tracking and torque metrics.
    """
    dt = float(result.metadata.get("sample_time", 0.0))
    out: dict[str, float] = {}
    names = set(result.names)
    if {"plant.Z", "reference.Z_d"} <= names:
        e = result["reference.Z_d"][:, :2] - result["plant.Z"][:, :2]
        out["IAE_xy"] = float(np.abs(e).sum() * dt)
        out["e_rms_xy"] = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    if {"force_field.F", "force_reference.F_d"} <= names:
        ef = result["force_reference.F_d"][:, :2] - result["force_field.F"][:, :2]
        out["IAE_F"] = float(np.abs(ef).sum() * dt)
    if "law.tau" in names:
        out["tau_max"] = float(np.abs(result["law.tau"]).max())
    if "errors.Zdot" in names:
        out["v_max"] = float(np.hypot(*result["errors.Zdot"][:, :2].T).max())
    parameters = result.metadata.get("parameters") or {}
    obstacles = _obstacles(parameters)
    if obstacles and "force_field.clearance" in names and "plant.q" in names:
        q = result["plant.q"]
        right, left = wheel_contact_points(q, parameters["plant.l"])
        out["rho_min_task"] = float(result["force_field.clearance"].min())
        out["rho_min_wheel"] = float(min(clearances(right, obstacles).min(),
                                         clearances(left, obstacles).min()))
        out["rho_min_body"] = float(clearances(q[:, :2], obstacles, DEFAULT_BODY_RADIUS).min())
        out["collision_task"] = float(out["rho_min_task"] <= 0.0)
        if "force_field.k_e" in parameters and "force_field.rho0" in parameters:
            # the sweep files' objective: |rho_min - rho_d| with rho_d = rho0 - f_nd / k_e, at
            # the spec's f_nd = 2*sqrt(2) N (every shipped scenario's; not a runtime parameter)
            rho_d = parameters["force_field.rho0"] - DESIRED_NORMAL_FORCE / parameters[
                "force_field.k_e"]
            out["rho_err_task"] = abs(out["rho_min_task"] - rho_d)
        out["collision_body"] = float(min(out["rho_min_wheel"], out["rho_min_body"]) <= 0.0)
    return out


# ------------------------------------------------------------------------------ the sweep
def sweep_file(scenario: str) -> Path:
    """The shipped sweep file of ``scenario`` (E3 or E4)."""
    return SWEEP_DIR / f"robustness_{scenario}.toml"


@dataclass
class MonteCarlo:
    """One scenario's Monte Carlo: the table's rows (dicts), the run count per controller, the
    desired clearance ρ_d [m] and the wall time [s]."""

    scenario: str
    rows: list[dict]
    runs: int
    desired_clearance: float
    seconds: float
    seed: int

    def of(self, controller: str) -> list[dict]:
        """The rows of ``controller``, in sample order."""
        return sorted((r for r in self.rows if r["variant"] == controller),
                      key=lambda r: r["run"])


def run_monte_carlo(scenario: str, runs: int, out: Path, *, seed: int | None = None,
                    workers: int | None = 0, progress: bool = False) -> MonteCarlo:
    """Run the shipped sweep of ``scenario`` with ``runs`` samples per controller into ``out``
    (a fresh folder) through :func:`toolkit.sweep.run.run_sweep`; ``workers`` 0 runs in this
    process, None on a LocalCluster with one worker per core."""
    from toolkit.packages import resolve_run
    from toolkit.sweep.run import SweepSettings, read_table, run_sweep

    from ..model.scenario import load_scenario

    started = time.perf_counter()
    outcome = run_sweep(SweepSettings(*resolve_run("wheeled_robot:fig1", scenario),
                                      sweep_file(scenario),
                                      Path(out), runs=runs, seed=seed, workers=workers,
                                      progress=progress))
    rows = read_table(outcome.out).to_pylist()
    return MonteCarlo(scenario, rows, runs, float(load_scenario(scenario).desired_clearance),
                      time.perf_counter() - started,
                      outcome.spec.seed if seed is None else seed)


# ------------------------------------------------------------------------------- claims
def _ok(row: Mapping) -> bool:
    return row.get("status") == "ok"


def _value(row: Mapping, key: str) -> float:
    v = row.get(key)
    return math.nan if v is None else float(v)


def _clearance_error(row: Mapping, rho_d: float) -> float:
    return abs(_value(row, "rho_min_task") - rho_d)


@dataclass(frozen=True)
class PairClaim:
    """A claim tested on one sample: ``holds(pd_row, enn_row, rho_d)`` -> bool."""

    id: str
    text: str
    holds: Callable[[Mapping, Mapping, float], bool]
    tier_b: bool = True


def _spread(pd: Mapping, enn: Mapping) -> float:
    a, b = _value(enn, "v_max"), _value(pd, "v_max")
    return abs(a - b) / b if b > 0 else math.nan


CLAIMS: tuple[PairClaim, ...] = (
    PairClaim("B10 IAE_xy", "IAE_xy(ENN+fuzzy) ≤ IAE_xy(PD)",
              lambda p, e, _: _value(e, "IAE_xy") <= _value(p, "IAE_xy")),
    PairClaim("B10 IAE_F", "IAE_F(ENN+fuzzy) ≤ IAE_F(PD)",
              lambda p, e, _: _value(e, "IAE_F") <= _value(p, "IAE_F")),
    PairClaim("B10", "both of the above",
              lambda p, e, d: all(c.holds(p, e, d) for c in CLAIMS[:2])),
    PairClaim("B11 avoid", "neither controller's task point touches an obstacle",
              lambda p, e, _: _value(p, "collision_task") == 0.0
              and _value(e, "collision_task") == 0.0),
    PairClaim("B11 v_max", f"v_max differs by ≤ {100 * V_MAX_SPREAD:g} %",
              lambda p, e, _: _spread(p, e) <= V_MAX_SPREAD),
    PairClaim("B11", "both of the above",
              lambda p, e, d: all(c.holds(p, e, d) for c in CLAIMS[3:5])),
    PairClaim("clearance", "|ρ_min − ρ_d|(ENN+fuzzy) ≤ |ρ_min − ρ_d|(PD) (task point)",
              lambda p, e, d: _clearance_error(e, d) <= _clearance_error(p, d), False),
    PairClaim("body", "neither controller's body (wheels, footprint) touches an obstacle",
              lambda p, e, _: _value(p, "collision_body") == 0.0
              and _value(e, "collision_body") == 0.0, False),
    PairClaim("torque", "τ_max(ENN+fuzzy) ≤ τ_max(PD)",
              lambda p, e, _: _value(e, "tau_max") <= _value(p, "tau_max"), False),
)


def pairs(rows: Sequence[Mapping]) -> list[tuple[Mapping, Mapping]]:
    """(PD row, ENN+fuzzy row) of every sample: the k-th run of each controller, in run order
    (the sweep runs every variant on the same draws). Raises ValueError when the two
    controllers have different run counts or the paired rows' sampled values differ."""
    pd = sorted((r for r in rows if r["variant"] == BASELINE), key=lambda r: r["run"])
    enn = sorted((r for r in rows if r["variant"] == METHOD), key=lambda r: r["run"])
    if len(pd) != len(enn):
        raise ValueError(f"{len(pd)} PD runs but {len(enn)} ENN+fuzzy runs: not paired")
    sampled = [k for k in (pd[0] if pd else {}) if k.startswith(("plant.", "force_field.",
                                                                 "x0:"))]
    for a, b in zip(pd, enn):
        if any(a[k] != b.get(k) for k in sampled):
            raise ValueError(f"runs {a['run']} and {b['run']} are paired but were drawn "
                             "differently")
    return list(zip(pd, enn))


@dataclass(frozen=True)
class ClaimCount:
    """How often a claim held: ``holds`` of ``total`` samples, ``failed`` of them with a failed
    run (counted as not holding)."""

    claim: PairClaim
    holds: int
    total: int
    failed: int


def claim_counts(rows: Sequence[Mapping], desired_clearance: float) -> list[ClaimCount]:
    """Every claim of :data:`CLAIMS` counted over the samples of ``rows`` (a sweep table's
    rows); a sample with a failed run of either controller does not hold."""
    paired = pairs(rows)
    counts = []
    for claim in CLAIMS:
        holds = failed = 0
        for p, e in paired:
            if not (_ok(p) and _ok(e)):
                failed += 1
            elif claim.holds(p, e, desired_clearance):
                holds += 1
        counts.append(ClaimCount(claim, holds, len(paired), failed))
    return counts


#: Distribution metrics: key (``rho_err_task`` is derived), label, unit.
DISTRIBUTION_METRICS = (
    ("rho_min_task", "ρ_min task point", "m"), ("rho_err_task", "|ρ_min − ρ_d| task point", "m"),
    ("rho_min_wheel", "ρ_min wheels", "m"), ("rho_min_body", "ρ_min footprint", "m"),
    ("e_rms_xy", "RMS ‖e_xy‖", "m"), ("IAE_xy", "IAE_xy", "m·s"),
    ("tau_max", "τ_max", "N·m"),
)
PERCENTILES = (5, 25, 50, 75, 95)


def metric_values(rows: Sequence[Mapping], key: str, desired_clearance: float) -> np.ndarray:
    """The finite values of ``key`` over the good runs of ``rows``."""
    good = [r for r in rows if _ok(r)]
    if key == "rho_err_task":
        v = np.array([_clearance_error(r, desired_clearance) for r in good])
    else:
        v = np.array([_value(r, key) for r in good])
    return v[np.isfinite(v)]


def percentiles(rows: Sequence[Mapping], key: str, desired_clearance: float) -> list[float]:
    """:data:`PERCENTILES` of ``key`` over the good runs (NaN when there are none)."""
    v = metric_values(rows, key, desired_clearance)
    return [float(np.percentile(v, q)) if v.size else math.nan for q in PERCENTILES]


# ------------------------------------------------------------------------------ section
def _n(value: float, digits: int = 4) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}g}"


def figure(results: Sequence[MonteCarlo], path: Path) -> Path:
    """Box plots of the distribution metrics, per scenario and controller, into ``path``."""
    from toolkit.viz.plots import BoxPanel, HLine, box_panels

    panels = []
    for key, label, unit in (m for m in DISTRIBUTION_METRICS if m[0] != "IAE_xy"):
        groups = {f"{mc.scenario}\n{LABELS[c]}": metric_values(mc.of(c), key, mc.desired_clearance)
                  for mc in results for c in (BASELINE, METHOD)}
        lines = []
        if key.startswith("rho_min"):
            lines.append(HLine(0.0, "obstacle surface", {"color": "r", "lw": 0.8}))
        if key == "rho_min_task" and results:
            lines.append(HLine(results[0].desired_clearance, "desired clearance",
                               {"color": "g", "lw": 0.8, "ls": "--"}))
        # heavy tails: runs that leave the path reach metres, kN·m
        panels.append(BoxPanel(f"{label} [{unit}]", groups, tuple(lines),
                               log=key in ("e_rms_xy", "tau_max")))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return box_panels(panels, path=path).paths[0]


def section(doc, results: Sequence[MonteCarlo], figure_file: Path | None) -> None:
    """Write the section "Robustness of the paper's claims" of ``results`` into ``doc`` (a
    :class:`toolkit.report.Document`)."""
    doc.heading("Robustness of the paper's claims")
    n = ", ".join(f"{mc.scenario}: {mc.runs} samples (seed {mc.seed})" for mc in results)
    doc.paragraph(
        "A Monte Carlo per obstacle scenario, both controllers run on every sample (so each "
        "claim compares them in the same sampled world), through `toolkit sweep` with the "
        "sweep files shipped in the package (`models/wheeled_robot/sweeps/robustness_E3.toml`, "
        f"`robustness_E4.toml`). {n}. What is drawn per sample:")
    doc.table(("quantity", "distribution"), DISTRIBUTIONS)
    doc.paragraph("In how many samples each per-run claim holds. A sample in which either "
                  "controller's run failed (diverged, or a metric could not be computed) counts "
                  "as not holding and is listed under \"failed\". Claims marked Tier B are the "
                  "per-run forms of B10 and B11 (see above); the others are further comparisons.")
    rows = []
    for mc in results:
        for c in claim_counts(mc.rows, mc.desired_clearance):
            share = 100.0 * c.holds / c.total if c.total else math.nan
            rows.append((mc.scenario, c.claim.id, c.claim.text, "yes" if c.claim.tier_b else "",
                         f"{c.holds} / {c.total}", _n(share, 3) + " %", c.failed))
    doc.table(("scenario", "claim", "holds when", "Tier B", "holds in", "share", "failed"),
              rows)
    doc.bullets(failure_lines(results))
    doc.paragraph(f"Distributions over the samples (good runs only): percentiles "
                  f"{', '.join(f'P{q}' for q in PERCENTILES)}. ρ_min is the smallest clearance "
                  "to the real (sampled) obstacles over the run; ρ_d is the desired clearance; "
                  f"the footprint is a circle of radius {DEFAULT_BODY_RADIUS:g} m about the "
                  "axle midpoint.")
    rows = []
    for mc in results:
        for c in (BASELINE, METHOD):
            runs = mc.of(c)
            bad = sum(not _ok(r) for r in runs)
            for key, label, unit in DISTRIBUTION_METRICS:
                rows.append((mc.scenario, LABELS[c], f"{label} [{unit}]",
                             *[_n(v) for v in percentiles(runs, key, mc.desired_clearance)],
                             f"{len(runs) - bad} / {len(runs)}"))
    doc.table(("scenario", "controller", "metric", *[f"P{q}" for q in PERCENTILES], "good runs"),
              rows)
    if figure_file is not None:
        doc.figure(figure_file, "Monte Carlo distributions per scenario and controller (boxes: "
                   "quartiles, whiskers: P5–P95; red: contact, green dashed: ρ_d).")


def failure_lines(results: Sequence[MonteCarlo]) -> list[str]:
    """One line per scenario and controller: how many runs failed, and how (the first three)."""
    lines = []
    for mc in results:
        for c in (BASELINE, METHOD):
            bad = [r for r in mc.of(c) if not _ok(r)]
            text = f"{mc.scenario}, {LABELS[c]}: {len(bad)} of {len(mc.of(c))} runs failed"
            shown = []
            for r in bad[:3]:
                at = (f" at t = {r['fail_time']:.3f} s" if r.get("fail_time") is not None
                      else "")
                signal = f" ({r['fail_signal']})" if r.get("fail_signal") else ""
                shown.append(f"run {r['run']}: {r['status']}{at}{signal}"
                             + (f", {r['message']}" if r.get("message") else ""))
            lines.append(text + (": " + "; ".join(shown) if shown else "")
                         + (" ..." if len(bad) > 3 else ""))
    return lines


def mc_runs(rep, runs: int | None) -> int:
    """Runs per controller and scenario: ``runs``, or the default (:data:`QUICK_RUNS` for a
    quick report, whose durations are scaled)."""
    if runs is not None:
        return int(runs)
    return QUICK_RUNS if getattr(rep, "duration_scale", 1.0) < 1.0 else DEFAULT_RUNS


def write_section(doc, rep, figures_dir: Path, *, runs: int | None = None,
                  notify: Callable[[str], None] | None = None,
                  workers: int | None = None) -> list[MonteCarlo]:
    """Run the Monte Carlo of E3 and E4 (``runs`` per controller, see :func:`mc_runs`) on a
    LocalCluster (``workers`` None: one per core; in this process below :data:`CLUSTER_RUNS`
    runs or with ``workers`` 0) and write its section (tables and ``figures/robustness.png``) into ``doc``.
    The sweep tables stay under ``build/robustness/``."""
    from toolkit.paths import build_dir

    say = notify or (lambda text: None)
    n = mc_runs(rep, runs)
    if workers is None and n < CLUSTER_RUNS:
        workers = 0   # starting a LocalCluster costs more than a few dozen runs
    results = []
    for scenario in SCENARIOS:
        out = build_dir() / "robustness" / f"{scenario}-{n}-{time.strftime('%Y%m%dT%H%M%S')}"
        say(f"robustness Monte Carlo {scenario}: {n} samples × 2 controllers ...")
        mc = run_monte_carlo(scenario, n, out, workers=workers, progress=True)
        failed = sum(not _ok(r) for r in mc.rows)
        say(f"robustness {scenario}: {len(mc.rows)} runs in {mc.seconds:.1f} s, {failed} failed")
        results.append(mc)
    section(doc, results, figure(results, Path(figures_dir) / "robustness.png"))
    return results


__all__ = ["run_metrics", "sweep_file", "MonteCarlo", "run_monte_carlo", "PairClaim", "CLAIMS",
           "pairs", "ClaimCount", "claim_counts", "percentiles", "metric_values", "figure",
           "section", "failure_lines", "write_section", "mc_runs", "SCENARIOS", "DEFAULT_RUNS", "QUICK_RUNS"]
