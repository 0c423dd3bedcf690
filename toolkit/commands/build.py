"""``toolkit build MODEL``: generate, compile and describe any model a package offers.

::

    toolkit build cart_pole                          # build/models/cart_pole/cart_pole/
    toolkit build cart_pole --experiment heavy_pole  # with the experiment's parameters
    toolkit build my_plants:servo --params rig2.toml --out dist/
    toolkit build path/to/msd.py:msd

MODEL is ``NAME`` (a model of an installed package, see ``toolkit list``), ``PACKAGE:NAME`` or
``FILE.py:FACTORY``. Writes the generated C source and header of every model Function, the
compiled shared library (from the compile cache), the model as an FMI 2.0 and an FMI 3.0 FMU
(each with Model Exchange and Co-Simulation, checked by fmpy's validator) and ``manifest.json``
describing them; files are staged and moved into place only when everything succeeded.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from toolkit.commands._common import add_option
from toolkit.errors import FmiError, PackageError
from toolkit.model import FinalizedModel
from toolkit.model_build import ModelBuild, build_model, collect_warnings, summary_text
from toolkit.paths import build_dir

def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)


def build_packaged_model(ref: str, *, params: str | None = None, experiment: str | None = None,
                         out_dir: Path | str | None = None, cc: str | None = None
                         ) -> ModelBuild:
    """:func:`build_model` for the model ``ref`` names (``NAME``, ``PACKAGE:NAME``,
    ``FILE.py:FACTORY``), with a parameter set (``params``: a registered name or a TOML file)
    or an ``experiment`` of its package (its parameter overrides, checked). Default folder:
    ``build/models/<package>/<model>``."""
    from toolkit.experiment import Experiment
    from toolkit.packages import Registry, resolve, resolve_experiment

    t0 = time.perf_counter()
    registry = Registry()
    try:
        found = resolve(ref, ("model",), registry=registry)
    except PackageError as not_a_model:
        try:
            resolve(ref, ("diagram",), registry=registry)
        except PackageError:
            raise not_a_model from None
        raise PackageError(f"{ref!r} is a diagram, not a model: toolkit build generates and "
                           "compiles a model (its C, library and FMUs); export a diagram with "
                           f"`toolkit export-fmu {ref}`, run it with `toolkit simulate {ref}`, or "
                           "give build the model the diagram runs (FILE.py:FACTORY returning "
                           "a finalized Model)") from None
    pkg = found.package

    def make() -> FinalizedModel:
        plant = found.build()
        if params is not None:
            plant = plant.with_parameters(params)
        if experiment is not None:
            exp = resolve_experiment(found, experiment)
            if not isinstance(exp, Experiment):
                raise PackageError(f"experiment {experiment!r} of package {pkg.name!r} is not "
                                   "in the toolkit's experiment format; give --params instead")
            exp.check(plant)
            if exp.parameters:
                plant = plant.with_parameters(dict(exp.parameters))
        return plant

    plant, notes = collect_warnings(make)
    if params is not None and Path(str(params)).suffix == ".toml":
        source = str(Path(params).resolve())
    else:
        source = params or (f"experiment {experiment}" if experiment else "model defaults")
    head = {
        "model": {"name": plant.name, "ref": f"{pkg.name}:{found.name}", "package": pkg.name,
                  "package_source": pkg.source, "description": plant.description},
        "parameter_set": {"name": plant.parameter_set_name, "source": source,
                          "values": plant.parameter_values()},
    }
    out = Path(out_dir) if out_dir is not None else (
        build_dir() / "models" / _slug(pkg.name) / _slug(found.name))
    return build_model(plant, out, cc=cc, head=head, notes=notes,
                       timings={"model": time.perf_counter() - t0})


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit build`` with parsed ``args``."""
    if args.params is not None and args.experiment is not None:
        raise PackageError("give --params or --experiment, not both: an experiment sets its "
                           "own parameters")
    build = build_packaged_model(args.model, params=args.params, experiment=args.experiment,
                                 out_dir=args.out, cc=args.cc)
    for note in build.warnings:
        print(f"toolkit build: warning: {note}", file=sys.stderr)
    print(summary_text(build))
    from toolkit.fmi.export import validate_fmu

    for entry in build.manifest["artefacts"]:
        if entry["kind"] == "fmu":
            problems = validate_fmu(build.out_dir / entry["path"])
            if problems:
                raise FmiError(f"{build.out_dir / entry['path']} fails fmpy's validation: "
                               + "; ".join(problems))
    print("fmpy validation of the FMUs: no problems")
    return 0


def register(subparsers) -> None:
    """Add the ``build`` subcommand."""
    p = subparsers.add_parser(
        "build", help="generate and compile any packaged model, export its FMUs, write a "
        "manifest",
        description="Generate C for a model's Functions (ode, out and their derivatives), "
        "compile it into a shared library (cached by content hash), export it as an FMI 2.0 and "
        "an FMI 3.0 FMU (Model Exchange and Co-Simulation) and write manifest.json. MODEL is a "
        "model of an installed package (toolkit list), PACKAGE:NAME or FILE.py:FACTORY.")
    p.add_argument("model", metavar="MODEL",
                   help="NAME, PACKAGE:NAME, FILE.py:FACTORY or a glass-box FILE.fmu")
    add_option(p, "--params", "a set the model registers, or a TOML file of its parameters")
    add_option(p, "--experiment", "build with its parameters")
    add_option(p, "--out", "default: build/models/PACKAGE/MODEL")
    add_option(p, "--cc")
    p.set_defaults(func=run)
