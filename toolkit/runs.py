"""What every run that writes files shares, commands and packages alike: the output name, the
recording streamed while it runs, the files published together, the ``--set`` overrides, and
the table comparing two runs of one system.

Not a command-line module: a model package's own spelling of a command (the wheeled robot's
scenario runs) uses these as the toolkit's commands do, without reaching into
``toolkit.commands``.
"""

from __future__ import annotations

from pathlib import Path

from toolkit.errors import SimulationError, ToolkitError
from toolkit.paths import FileSet, safe_file_name
from toolkit.result import SimResult
from toolkit.viz.rerun import sink_from_args


def output_stem(out_dir: Path, scenario_name: str, controller: str) -> Path:
    """``<out>/<scenario>_<controller>`` (no suffix; the whole name kept, ``E4.v2_pd``) with a
    file-name-safe name: no path separator, no leading dot (:func:`toolkit.paths.safe_file_name`).
    Add suffixes with :class:`toolkit.paths.FileSet` (``path(".npz")``), not ``with_suffix``."""
    return Path(out_dir) / safe_file_name(f"{safe_file_name(scenario_name, 'scenario')}_"
                                          f"{controller}")


def record_run(args, files: FileSet, execute, layout=None) -> SimResult:
    """``execute(on_chunk)``, streamed into ``<stem>.rrd`` when ``--rerun`` asks (the finished
    recording is staged in ``files``, published with the others); a Ctrl-C or a failure keeps
    what was recorded as ``<stem>.partial.rrd`` and writes nothing else."""
    sink = sink_from_args(args, files.path(".rrd"), layout)
    if sink is None:
        return completed(execute(None))
    sink.deferred = True
    try:
        with sink:
            result = completed(execute(sink.on_chunk))
    finally:   # staged even if a Ctrl-C comes right after: the set then discards it
        if sink.staged is not None:
            files.adopt(sink.staged, ".rrd")
    return result


def publish_run(files: FileSet, result: SimResult) -> list[Path]:
    """Write ``<stem>.npz`` and ``.csv`` aside, then publish them with the recording staged by
    :func:`record_run`, all together; returns the paths (.npz, .csv, then .rrd if any)."""
    result.save(files.aside(".npz"))
    result.to_csv(files.aside(".csv"))
    published = files.publish()
    return sorted(published, key=lambda path: path.suffix == ".rrd")


def completed(result: SimResult) -> SimResult:
    """``result`` if the run finished; a Ctrl-C that stopped it early writes no result files."""
    if result.metadata.get("interrupted"):
        when = f" at t = {result.time[-1]:g} s" if len(result) else ""
        raise KeyboardInterrupt(f"stopped{when}; no result files (.npz, .csv) were written")
    return result


def overrides_from(settings, error: type[ToolkitError] = SimulationError,
                   flag: str = "--set") -> dict[str, object]:
    """``{key: value}`` of the parsed ``--set KEY=VALUE`` options (or another ``flag``'s); a
    key given twice is an ``error``."""
    overrides: dict[str, object] = {}
    for key, value in settings or ():
        if key in overrides:
            raise error(f"{flag} {key} is given twice; give each option once")
        overrides[key] = value
    return overrides


def difference_table(cosimulated: SimResult, monolithic: SimResult) -> str:
    """Aligned lines ``signal  max|Δ|  (of max|x|)  units`` for every signal both results hold."""
    from toolkit.fmi.cosim import compare_results

    diffs = compare_results(cosimulated, monolithic)
    rows = []
    for name, diff in diffs.items():
        peak = float(abs(monolithic[name]).max()) if len(monolithic) else 0.0
        units = monolithic.info[name].units
        unit = units[0] if len(set(units)) == 1 else ", ".join(units)
        rows.append((name, f"{diff:.3g}", f"{peak:.3g}", unit))
    w = [max(len(r[i]) for r in rows) for i in range(3)] if rows else [0, 0, 0]
    head = f"  {'signal':<{w[0]}}  {'max |cosim - monolithic|':>24}  {'max |signal|':>12}  unit"
    return "\n".join([head] + [f"  {n:<{w[0]}}  {d:>24}  {p:>12}  {u}".rstrip()
                               for n, d, p, u in rows])


__all__ = ["output_stem", "record_run", "publish_run", "completed", "overrides_from",
           "difference_table"]
