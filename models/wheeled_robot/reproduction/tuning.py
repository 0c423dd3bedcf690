"""What the paper could have had: ENN+fuzzy and PD both tuned by gradient, then Tier B again.

The paper compares its method against PD with PD's gains fixed at Table III. A fair comparison
tunes both the same way: the specs ``tuning/enn_fpd.toml`` (the fuzzy PD's ranges and the ENN
learning rates) and ``tuning/pd.toml`` (PD's gains K_P0, K_D0) share the experiments (E1, E3,
E4), the objective (ISE of the position error, plus a little ISE of the force error around the
obstacles), the clearance constraint and the solver budget (starts, iterations). Both run
through :func:`toolkit.tune.tune` (IPOPT with the exact adjoint gradient of the whole closed
run, checked afterwards by plain simulation). Each configuration is a set of runtime parameters
of the same compiled Fig. 1 step, so the two specs differ only in what is free and what is held
(``fuzzy_gain = 0``, ``enable = 0`` make it PD).

The tunings are cached in ``build/wr_tuning`` by the content of the specs, the scenarios and
parameter sets, and the sources that build, compile, run and tune the Fig. 1 step (not the
report's own modules), so a report run with nothing changed reads them back (about 2 s for the
section instead of 3–6 min). :func:`evaluate` then runs E1–E4 with the tuned parameters of
both and re-evaluates the Tier B checks
(:func:`~toolkit.models.wheeled_robot.reproduction.reproduce.tier_b_checks`);
:func:`write_tuning_section` is the report's hook (full-duration reports only, see
:data:`IN_REPORT`). Where the gradient is only a subgradient (the fuzzy min/max, the
switches and saturations of the reference, force field and selection) the section lists it
from :func:`toolkit.sensitivity.nonsmooth_operations`, and every objective it shows comes from
plain simulation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from toolkit.paths import build_dir, write_if_changed
from toolkit.report import FAIL, Check, Document
from toolkit.tune import TuneSpec, load_spec, tune

from ..control import fig1
from ..model.body import SUMMARY_UNITS as BODY_SUMMARY_UNITS
from ..model.body import summary as body_summary
from ..model.scenario import SCENARIO_DIR, load_scenario
from .checks import tier_b_checks
from .metrics import summarize, summary_units
from .runs import (BASELINE, CONTROLLER_LABELS, LEARNING_RATE_SWEEP, METHOD, Reproduction, RunSpec,
                   scaled_duration)

#: The tuning specs, one per configuration of the comparison.
SPEC_DIR = Path(__file__).parents[1] / "tuning"
SPECS = {METHOD: SPEC_DIR / "enn_fpd.toml", BASELINE: SPEC_DIR / "pd.toml"}
#: Scenarios the Tier B checks read (E2 is evaluated with the tuned values, not tuned on).
EVALUATED = ("E1", "E2", "E3", "E4")
CACHE_FORMAT = "toolkit.WheeledRobotTuning/1"
#: Sources whose change invalidates the cached tunings: what builds, compiles, runs and tunes
#: the Fig. 1 step (not the report's own modules, so editing the report's text keeps the
#: cache; bump :data:`CACHE_FORMAT` when :func:`run_tuning` changes what it stores).
_MODEL_SOURCES = ("control/blocks.py", "model/body.py", "control/elman.py", "control/fig1.py",
                  "model/force_field.py", "control/fuzzy.py", "model/kinematics.py",
                  "reproduction/metrics.py", "model/path.py", "model/plant.py",
                  "model/scenario.py", "model/signals.py")
_TOOLKIT_SOURCES = ("system.py", "tune.py", "simulation.py", "codegen.py", "diagram.py",
                    "diagram_calls.py", "layout.py", "metrics.py", "model.py", "parameters.py")


@dataclass(frozen=True)
class Tuned:
    """One configuration's tuning: parameter components, paper (start) and tuned values, the
    objective before and after (plain simulation), and how the solver got there."""

    controller: str
    spec: str                              # the spec file's name
    names: tuple[str, ...]
    paper: tuple[float, ...]
    tuned: tuple[float, ...]
    objective_before: float
    objective_after: float
    violation: float
    statuses: tuple[str, ...]              # IPOPT's return status per start
    iterations: int                        # summed over the starts
    seconds: float                         # wall time of the tuning (compiles included)
    checks: Mapping[str, Mapping[str, tuple[float, float]]]   # run -> metric -> (before, after)
    notes: tuple[str, ...]
    held: tuple[str, ...] = ()             # components fixed by min = max (the configuration)
    budget: str = ""                       # "2 starts × at most 15 IPOPT iterations"

    def free(self) -> list[tuple[str, float, float]]:
        """``(name, paper value, tuned value)`` of the parameters the solver could move."""
        return [(n, a, b) for n, a, b in zip(self.names, self.paper, self.tuned)
                if n not in self.held]

    @classmethod
    def from_json(cls, data: dict) -> "Tuned":
        data = dict(data)
        for key in ("names", "paper", "tuned", "statuses", "notes", "held"):
            data[key] = tuple(data[key])
        data["checks"] = {r: {m: tuple(v) for m, v in c.items()} for r, c in
                          data["checks"].items()}
        return cls(**data)


@dataclass
class TuningResult:
    """Both tunings and the Tier B checks with the paper's and with the tuned parameters."""

    tuned: dict[str, Tuned]
    paper_checks: list[Check]
    tuned_checks: list[Check]
    duration_scale: float
    cached: bool
    seconds: float


def load_specs(duration: float | None = None) -> dict[str, TuneSpec]:
    """The comparison's specs by controller; ``duration`` [s] shortens every experiment."""
    specs = {c: load_spec(p) for c, p in SPECS.items()}
    if duration is not None:
        specs = {c: dataclasses.replace(s, duration=float(duration)) for c, s in specs.items()}
    return specs


def cache_key(spec: TuneSpec) -> str:
    """Digest of everything a tuning depends on (spec, scenarios, sources)."""
    import toolkit

    h = hashlib.sha256(CACHE_FORMAT.encode())
    h.update(spec.text.encode())
    h.update(repr((spec.duration, spec.experiments)).encode())
    package = Path(__file__).parents[1]
    files = [package / name for name in _MODEL_SOURCES] + sorted(SCENARIO_DIR.glob("*.toml"))
    files += sorted((package / "params").glob("*.toml"))
    base = Path(toolkit.__file__).parent
    files += [base / name for name in _TOOLKIT_SOURCES] + sorted((base / "blocks").glob("*.py"))
    files += sorted((base / "drivers").glob("*.[ch]")) + [base / "drivers" / "__init__.py"]
    files += sorted((base / "sensitivity").glob("*.py"))
    for file in files:
        h.update(file.name.encode())
        h.update(file.read_bytes())
    return h.hexdigest()[:16]


def _cache_file(controller: str, key: str) -> Path:
    return build_dir() / "wr_tuning" / f"{controller}-{key}.json"


def run_tuning(controller: str, spec: TuneSpec, *, report: Callable[[str], None] = print,
               use_cache: bool = True) -> tuple[Tuned, bool]:
    """Tune ``spec`` (cached by :func:`cache_key`); returns the result and whether it was read
    from the cache."""
    file = _cache_file(controller, cache_key(spec))
    if use_cache and file.exists():
        data = json.loads(file.read_text())
        if data.get("format") == CACHE_FORMAT:
            return dataclasses.replace(Tuned.from_json(data["tuned"]), budget=_budget(spec)), True
    started = time.perf_counter()
    result = tune(spec, report=report)
    checks = {c.run: {m: (float(c.before[m]), float(c.after[m])) for m in c.before}
              for c in result.checks}
    before = after = 0.0
    for c in result.checks:
        for term in spec.objective:
            if term.applies(c.run):
                before += term.weight * c.before[term.metric.text]
                after += term.weight * c.after[term.metric.text]
    tuned = Tuned(controller, spec.path.name if spec.path else "", tuple(result.names),
                  tuple(map(float, result.start)), tuple(map(float, result.theta)),
                  float(before), float(after), float(result.violation),
                  tuple(s.status for s in result.starts),
                  int(sum(s.iterations for s in result.starts)),
                  time.perf_counter() - started, checks, tuple(result.notes),
                  tuple(n for n in result.names if _held(spec, n)), _budget(spec))
    file.parent.mkdir(parents=True, exist_ok=True)
    write_if_changed(file, json.dumps({"format": CACHE_FORMAT,
                                       "tuned": dataclasses.asdict(tuned)}, indent=1).encode())
    return tuned, False


def _budget(spec: TuneSpec) -> str:
    return (f"{spec.solver['starts']} starts × at most {spec.solver['max_iter']} IPOPT "
            "iterations each")


def _held(spec: TuneSpec, component: str) -> bool:
    entry = spec.parameters.get(component.partition("[")[0])
    return entry is not None and entry["min"] == entry["max"]


def _tuned_build(scenario: str, controller: str, values: Mapping[str, float]):
    """The Fig. 1 build of ``scenario`` and ``controller`` with parameter components
    (``"block.param[i]"`` or scalar ``"block.param"``) set to ``values``."""
    build = fig1.assemble(scenario, controller)
    by_param: dict[tuple[str, str], dict[int, float]] = {}
    for name, value in values.items():
        head, _, index = name.partition("[")
        block, _, param = head.partition(".")
        by_param.setdefault((block, param), {})[int(index.rstrip("]")) if index else 0] = value
    for (block, param), comps in by_param.items():
        decl = build.diagram.blocks[block].params[param]
        new = np.array(decl.value, dtype=float, copy=True).reshape(-1)
        for i, v in comps.items():
            new[i] = v
        build.diagram.blocks[block].params[param] = dataclasses.replace(
            decl, value=new.reshape(np.shape(decl.value)))
    return build


def tuned_reproduction(tuned: Mapping[str, Tuned], duration_scale: float = 1.0, *,
                       notify: Callable[[str], None] | None = None) -> Reproduction:
    """The runs Tier B reads (E1–E4, PD and ENN+fuzzy) with each controller's tuned
    parameters, as a :class:`Reproduction` for :func:`tier_b_checks`."""
    say = notify or (lambda text: None)
    scenarios = {name: load_scenario(name) for name in EVALUATED}
    specs, summaries, results = {}, {}, {}
    for name in EVALUATED:
        for controller in (BASELINE, METHOD):
            spec = RunSpec(name, controller)
            duration = scaled_duration(scenarios[name], duration_scale)
            say(f"tuned {spec.label}: {duration:g} s")
            build = _tuned_build(name, controller, dict(zip(tuned[controller].names,
                                                            tuned[controller].tuned)))
            result = fig1.run(build, controller, duration=duration, progress=False)
            specs[spec.key], results[spec.key] = spec, result
            summaries[spec.key] = {**summarize(result), **body_summary(result)}
    units = {**summary_units(results[RunSpec("E1", BASELINE).key]), **BODY_SUMMARY_UNITS}
    rep = Reproduction(duration_scale, scenarios, specs, summaries, units, results, {},
                       LEARNING_RATE_SWEEP)
    rep.tier_b = tier_b_checks(rep)
    return rep


def evaluate(paper: Reproduction | None = None, *, duration: float | None = None,
             duration_scale: float | None = None, notify: Callable[[str], None] | None = None,
             use_cache: bool = True) -> TuningResult:
    """Tune both configurations (or read them from the cache), then evaluate Tier B with the
    tuned parameters at ``duration_scale`` (default: that of ``paper``, else 1).

    ``paper`` is the report's reproduction with the paper's parameters (its Tier B is the
    "paper gains" column; without it the paper runs are simulated here). ``duration`` [s]
    shortens the tuning horizon of every experiment (None: the scenarios' own durations).
    """
    say = notify or (lambda text: None)
    started = time.perf_counter()
    scale = duration_scale if duration_scale is not None else (
        paper.duration_scale if paper is not None else 1.0)
    tuned, cached = {}, True
    for controller, spec in load_specs(duration).items():
        say(f"tuning {CONTROLLER_LABELS[controller]} ({spec.path.name}) ...")
        tuned[controller], hit = run_tuning(controller, spec, report=say, use_cache=use_cache)
        cached = cached and hit
    if paper is None or paper.duration_scale != scale:
        start = {c: dataclasses.replace(t, tuned=t.paper) for c, t in tuned.items()}
        paper_checks = tuned_reproduction(start, scale, notify=say).tier_b
    else:
        paper_checks = paper.tier_b
    tuned_checks = tuned_reproduction(tuned, scale, notify=say).tier_b
    return TuningResult(tuned, list(paper_checks), tuned_checks, scale, cached,
                        time.perf_counter() - started)


# ---------------------------------------------------------------------------------- report
def _g(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else str(value)


def section_markdown(result: TuningResult, doc: Document) -> None:
    """Write the section "What the paper could have had" of ``result`` into ``doc``."""
    doc.heading("What the paper could have had: both controllers tuned")
    t_enn, t_pd = result.tuned[METHOD], result.tuned[BASELINE]
    doc.paragraph(
        "The paper compares ENN+fuzzy against PD with PD's gains fixed at Table III. Here both "
        f"are tuned the same way, by `toolkit tune` with exact adjoint gradients: ENN+fuzzy "
        f"(`{t_enn.spec}`) may move the fuzzy PD's ranges and the ENN learning rates, PD "
        f"(`{t_pd.spec}`) its gains K_P0, K_D0; both on E1, E3 and E4 with the same "
        "objective (ISE of the position error, plus 0.01 × ISE of the force error on E3/E4), "
        "the same clearance constraint (soft minimum of the clearance ≥ 0 on E3/E4) and the "
        f"same budget ({t_enn.budget}). The tuned values are then run on E1–E4 by plain "
        "simulation and Tier B is evaluated again"
        + (f" (runs at {result.duration_scale:g} of the spec's durations)"
           if result.duration_scale < 1 else "") + ".")
    paper = {c.id: c for c in result.paper_checks}
    rows = []
    for check in result.tuned_checks:
        before = paper.get(check.id)
        rows.append([check.id, check.claim, before.status if before else "—", check.status])
    doc.table(["check", "claim", "paper gains", "both tuned"], rows, ["l", "l", "l", "l"])
    changed = [c for c in result.tuned_checks if paper.get(c.id) and
               paper[c.id].status != c.status]
    doc.paragraph(("Changed by tuning both: " + "; ".join(
        f"{c.id} {paper[c.id].status} → {c.status} ({c.detail})" for c in changed) + ".")
        if changed else "No Tier B verdict changes when both controllers are tuned.")
    failing = [c for c in result.tuned_checks if c.status == FAIL]
    if failing:
        doc.paragraph("Still failing with the best values found: " + "; ".join(
            f"{c.id}: {c.detail}" for c in failing) + ".")
    doc.paragraph("The objective of each controller at its paper values and at its tuned values, "
                  "by plain simulation (no AD, the exact forms of smoothed metrics):")
    doc.table(["controller", "objective, paper values", "objective, tuned", "change",
               "IPOPT per start", "iterations"],
              [[CONTROLLER_LABELS[c], _g(t.objective_before), _g(t.objective_after),
                f"{100 * (t.objective_after / t.objective_before - 1):+.1f} %"
                if t.objective_before else "—", ", ".join(t.statuses), str(t.iterations)]
               for c, t in result.tuned.items()],
              ["l", "r", "r", "r", "l", "r"])
    rows = []
    for c, t in result.tuned.items():
        rows += [[CONTROLLER_LABELS[c], f"`{n}`", _g(a), _g(b)] for n, a, b in t.free()]
    doc.table(["controller", "parameter", "paper value", "tuned value"], rows,
              ["l", "l", "r", "r"])
    held = [c for c, t in result.tuned.items() if t.held]
    if held:
        doc.paragraph("Held by the configuration (bounds min = max): " + "; ".join(
            f"{CONTROLLER_LABELS[c]} " + ", ".join(
                f"`{n}` = {_g(v)}" for n, v in zip(t.names, t.tuned) if n in t.held)
            for c, t in result.tuned.items() if c in held) + ".")
    notes = sorted({n for t in result.tuned.values() for n in t.notes})
    if notes:
        doc.paragraph("Smoothness of the gradients: " + " ".join(
            n if n.endswith(".") else n + "." for n in notes) + " The optimum is checked by "
            "plain simulation without smoothing (the objective columns above).")
    # Whether the cache answered, and how long it took, depend on the machine, not on the
    # inputs: `toolkit report` prints them and writes them to build/report/timings.json.
    doc.paragraph("The tuned values are cached in `build/wr_tuning`, keyed by the tuning "
                  "specs, the scenarios and the sources they depend on.")


#: Whether ``toolkit report`` includes the tuned comparison (only for full-duration runs: it
#: compiles three adjoint loops and runs two optimisations, minutes without the cache; a
#: shortened report, ``--quick`` or ``--duration-scale``, says how to get it instead).
IN_REPORT = True


def write_tuning_section(doc: Document, rep: Reproduction, *,
                         notify: Callable[[str], None] | None = None) -> TuningResult | None:
    """The report's hook: tune both controllers (cached) and write the section into ``doc``;
    returns the result (None: with a shortened reproduction, ``--quick``, only a line saying
    how to get it)."""
    if rep.duration_scale < 1.0 or not IN_REPORT:
        doc.heading("What the paper could have had: both controllers tuned")
        doc.paragraph("Not computed for this report (shortened runs, `--quick`): run "
                      "`toolkit report` for the comparison with both controllers tuned "
                      "(cached in `build/wr_tuning`).")
        return None
    result = evaluate(rep, notify=notify)
    if notify is not None:
        notify(f"tuning both controllers: {'read from the cache' if result.cached else 'computed'}"
               f" in {result.seconds:.0f} s (" + ", ".join(
                   f"{CONTROLLER_LABELS[c]} tuned in {t.seconds:.0f} s"
                   for c, t in result.tuned.items()) + ")")
    section_markdown(result, doc)
    return result


__all__ = ["SPECS", "Tuned", "TuningResult", "load_specs", "cache_key", "run_tuning",
           "tuned_reproduction", "evaluate", "section_markdown", "write_tuning_section"]
