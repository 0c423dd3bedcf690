"""What a finished sweep leaves for people: kept runs' signals, figures, a one-page summary.

Kept runs are re-run through the same compiled batch library with every signal (bit for bit
the runs of the table) and written as ``kept/run-NNNNNNN.npz`` plus one Rerun recording
``kept/kept.rrd`` overlaying them.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from toolkit.batch import run_batch
from toolkit.names import did_you_mean
from toolkit.paths import atomic_write
from toolkit.result import SimResult
from toolkit.sweep.plan import run_vectors
from toolkit.sweep.spec import FIXED_COLUMNS as _FIXED
from toolkit.sweep.spec import SweepError, keep_spec  # noqa: F401  (keep_spec: re-exported)


def choose(table, items, objective: str | None, metrics: list[str]) -> list[int]:
    """Run ids ``--keep`` asks for, in order, without repeats."""
    rows = table.to_pylist()
    ok = [r for r in rows if r["status"] == "ok"]
    chosen: list[int] = []
    key = objective
    for kind, n, *rest in items:
        if kind == "filter":
            if n not in table.column_names:
                raise SweepError(f"--keep {n}{rest[0]}{rest[1]:g}: the table has no column {n!r}"
                                 + did_you_mean(n, metrics) + f"; metrics: {', '.join(metrics)}")
            above = rest[0] == ">"
            picked = [r["run"] for r in ok if r[n] is not None
                      and (r[n] > rest[1] if above else r[n] < rest[1])]
        elif kind == "failed":
            picked = [r["run"] for r in rows if r["status"] != "ok"]
        elif kind == "run":
            if n not in {r["run"] for r in rows}:
                raise SweepError(f"--keep run:{n}: the sweep has runs 0..{len(rows) - 1}")
            picked = [n]
        else:
            if key is None:
                raise SweepError(f"--keep {kind}:{n}: rank by which metric? set objective = in "
                                 f"the sweep file (metrics: {', '.join(metrics) or 'none'})")
            if key not in table.column_names:
                raise SweepError(f"--keep {kind}:{n}: the objective {key!r} is not a column of "
                                 "the table" + did_you_mean(key, metrics)
                                 + f"; metrics: {', '.join(metrics) or 'none'}")
            ranked = sorted(ok, key=lambda r: (r[key] if r[key] is not None else math.inf))
            if kind == "worst":
                fails = [r["run"] for r in rows if r["status"] != "ok"]
                picked = (fails + [r["run"] for r in reversed(ranked)])[:n]
            else:
                picked = [r["run"] for r in ranked[:n]]
        chosen += [r for r in picked if r not in chosen]
    return chosen


def kept_results(outcome, runs: list[int]) -> dict[str, SimResult]:
    """Full signals of ``runs`` (``{label: SimResult}``), recomputed in one batch per variant."""
    targets, values, around, n_design = (outcome.targets, outcome.values, outcome.around,
                                          outcome.n_design)
    out: dict[str, SimResult] = {}
    names = list(targets)
    for run in runs:
        t = targets[names[run // n_design]]
        x0, p, u, _ = run_vectors(t, values, around, np.array([run % n_design]))
        cols = np.arange(t.flat.n_signals)
        res = run_batch(t.library, x0, p, u, t.n_steps, cols, t.t0)
        rows = res.rows(0)
        data, info = {}, {}
        for ref in t.flat.signals.names():
            c, inf = t.flat.signal_columns(ref)
            data[ref], info[ref] = res.recorded[0][:rows][:, c], inf
        label = f"run {run} ({t.variant})"
        out[label] = SimResult(t.t0 + np.arange(rows) * t.flat.sample_time, data, info,
                               {"diagram": t.flat.name, "run": run, "variant": t.variant,
                                "sample_time": t.flat.sample_time})
    return out


def write_outputs(outcome, keep) -> list[Path]:
    """Kept runs, figures and ``summary.md`` of a finished sweep; returns the files written."""
    from toolkit.sweep.run import read_table
    from toolkit.viz import plots

    table = read_table(outcome.out)
    value_cols = [c for a in outcome.spec.axes for c in _columns_of(outcome, a.key)]
    metrics = [n for n in table.column_names if n not in _FIXED and n not in value_cols]
    files: list[Path] = []
    figures = outcome.out / "figures"
    figures.mkdir(exist_ok=True)
    rows = table.to_pylist()
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    counts = {v: (sum(r["variant"] == v and r["status"] == "ok" for r in rows),
                  sum(r["variant"] == v for r in rows)) for v in variants}
    files += plots.sweep_success(counts, path=figures / "success_rate").paths
    varied = [c for c in value_cols if len({r[c] for r in rows}) > 1]
    for m in metrics:
        by_variant = {v: [r[m] for r in rows if r["variant"] == v and r["status"] == "ok"
                          and r[m] is not None] for v in variants}
        values = [x for vals in by_variant.values() for x in vals]
        if not values or min(values) == max(values):   # a constant metric says nothing
            continue
        files += plots.sweep_distribution(by_variant, metric=m,
                                          path=figures / f"dist_{_slug(m)}").paths
        if varied:
            pts = {c: {v: ([r[c] for r in rows if r["variant"] == v and r["status"] == "ok"
                            and r[m] is not None], by_variant[v]) for v in variants}
                   for c in varied}
            files += plots.sweep_scatter(pts, ylabel=m,
                                         path=figures / f"scatter_{_slug(m)}").paths
    kept_files: list[Path] = []
    if keep:
        chosen = choose(table, keep, outcome.spec.objective, metrics)
        results = kept_results(outcome, chosen)
        folder = outcome.out / "kept"
        folder.mkdir(exist_ok=True)
        for label, res in results.items():
            kept_files.append(res.save(folder / f"run-{res.metadata['run']:07d}.npz"))
        if results:
            from toolkit.viz.rerun import log_results

            kept_files.append(log_results(results, folder / "kept.rrd",
                                          # the package's, else the generic per-block one
                                          layout=outcome.rerun_layout,
                                          application_id="toolkit_sweep",
                                          recording_name=outcome.out.name))
    files += kept_files
    summary = outcome.out / "summary.md"
    atomic_write(summary, _summary(outcome, table, metrics, value_cols, counts, files,
                                   kept_files).encode())
    return [outcome.table_path, summary] + files


def _columns_of(outcome, key: str) -> list[str]:
    from toolkit.sweep.plan import value_columns

    first = next(iter(outcome.targets.values()))
    return value_columns(key, first.slices[key].width)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")


def _summary(outcome, table, metrics, value_cols, counts, figures, kept) -> str:
    rows = table.to_pylist()
    lines = [f"# Sweep {outcome.out.name}", "",
             f"{outcome.spec.description}".strip() or "(no description)", "",
             f"- diagram variants: {', '.join(counts)}; {outcome.total} runs, "
             f"{outcome.failed} failed; swept: {', '.join(value_cols) or '(nothing)'}",
             f"- table: `{outcome.table_path.name}` (one row per run)", "",
             "| variant | runs | succeeded | " + " | ".join(
                 f"{m} median [min, max]" for m in metrics) + " |",
             "|---|---|---|" + "---|" * len(metrics)]
    for v, (ok, n) in counts.items():
        cells = []
        for m in metrics:
            vals = np.array([r[m] for r in rows if r["variant"] == v and r["status"] == "ok"
                             and r[m] is not None], dtype=float)
            cells.append(f"{np.median(vals):.4g} [{vals.min():.4g}, {vals.max():.4g}]"
                         if vals.size else "–")
        lines.append(f"| {v} | {n} | {ok} ({100.0 * ok / max(n, 1):.0f} %) | "
                     + " | ".join(cells) + " |")
    fails = [r for r in rows if r["status"] != "ok"][:10]
    if fails:
        lines += ["", "Failed runs (first 10):", ""]
        lines += [f"- run {r['run']} ({r['variant']}): {r['message']} at step {r['fail_step']} "
                  f"(t = {r['fail_time']:.6g} s) {r['fail_signal']}" for r in fails]
    pngs = [f for f in figures if f.suffix == ".png"]
    if pngs:
        lines += ["", "## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in pngs]
    if kept:
        lines += ["", "Kept runs: " + ", ".join(f"`kept/{p.name}`" for p in kept)]
    return "\n".join(lines) + "\n"


__all__ = ["keep_spec", "choose", "kept_results", "write_outputs"]
