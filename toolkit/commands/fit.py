"""``toolkit fit SPEC.toml``: estimate a model's parameters from measured data.

::

    toolkit fit models/drivetrain/calibration/motor_and_load.toml --out build/fit

SPEC is a fit spec (see :mod:`toolkit.fit.spec`): the model or diagram, the parameters to
estimate with bounds, the measured outputs with their noise levels, the data sets (CSV or
Parquet; some held out for validation) and solver options. Prints one line per iteration on
stderr, then the estimates with standard errors, 95 % intervals and correlations, the residual
variance, the identifiability analysis and the residual statistics (and those of the held-out
data). Writes, all together or none: ``<out>/<spec>_parameters.toml`` (the fitted set, a
parameter file: ``toolkit simulate MODEL --params FILE`` reads it; for a model also
``<out>/<spec>_plant_parameters.toml``, the same as ``"plant.NAME"`` keys, for a diagram with
the model as block ``plant``: ``--values`` of tune and sensitivity, ``simulate DIAGRAM
--params``), ``<out>/<spec>_report.txt``
and one figure ``<out>/<spec>_<data set>.png`` per data set (fit against data, residuals,
autocorrelation per signal).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from toolkit.commands._common import add_option

from toolkit.fit.data import FitError
from toolkit.fit.problem import PLANT
from toolkit.paths import FileSet, build_dir, safe_file_name, writable_dir


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit fit`` with parsed ``args``."""
    from toolkit.fit import fit, load_spec
    from toolkit.viz.plots import FitPanel, fit_panels

    spec = load_spec(args.spec)
    out = writable_dir(args.out if args.out is not None else build_dir() / "fit", FitError)
    result = fit(spec, report=None if args.no_progress else _progress)
    text = result.text()
    print(text)
    stem = Path(args.spec).stem
    with FileSet(out / stem) as files:
        files.aside("_parameters.toml").write_text(result.toml(Path(args.spec).name),
                                                   encoding="utf-8")
        if result.problem.target.model is not None:
            files.aside("_plant_parameters.toml").write_text(
                result.toml(Path(args.spec).name, block=PLANT), encoding="utf-8")
        files.aside("_report.txt").write_text(text + "\n", encoding="utf-8")
        for data in sorted({s.data for s in result.stats + result.validation}):
            rows = [s for s in result.stats + result.validation if s.data == data]
            panels = [FitPanel(f"{s.signal} [{s.unit or '1'}]", s.time, s.measured, s.model)
                      for s in rows]
            held = " (held out)" if rows[0] in result.validation else ""
            fit_panels(panels, path=files.aside(f"_{safe_file_name(data)}.png"),
                       title=f"{stem}: {data}{held}")
        written = files.publish()
    for path in written:
        print(f"wrote {path}")
    return 0


def register(subparsers) -> None:
    """Add the ``fit`` subcommand."""
    p = subparsers.add_parser(
        "fit", help="estimate parameters from measured data (least squares, exact Jacobian)",
        description="Fit parameters of a model or diagram to measured data sets (CSV or "
        "Parquet): weighted least squares by Levenberg-Marquardt with bounds and the exact "
        "Jacobian through the compiled run, several starts; estimates with standard errors, "
        "correlations, identifiability, residual statistics and plots, held-out validation, "
        "a parameter file of the result.")
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help="the fit spec")
    add_option(p, "--out", "default: build/fit")
    add_option(p, "--no-progress", "no iteration lines")
    p.set_defaults(func=run)
