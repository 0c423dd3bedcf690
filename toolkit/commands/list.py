"""``toolkit list``: the installed model packages and what each offers.

::

    toolkit list                 # packages, models, diagrams, experiments (nothing is built)
    toolkit list --check         # also build every model and check every experiment against it
    toolkit list --file my.py:make_plant   # the same for a one-file model

A package that fails to load is listed with its one-line error and makes the command exit 1.
"""

from __future__ import annotations

import argparse
import sys

from toolkit.errors import ToolkitError
from toolkit.packages import ModelPackage, Registry, load_file


def package_lines(pkg: ModelPackage, check: bool = False) -> tuple[list[str], list[ToolkitError]]:
    """The lines ``toolkit list`` prints for one package, and the errors found; with ``check``,
    every model is built and every experiment read and checked against its model."""
    lines = [f"{pkg.name}: {pkg.description}" if pkg.description else pkg.name,
             f"  source: {pkg.source}"]
    errors: list[ToolkitError] = []
    try:
        experiments = pkg.experiment_files()
    except ToolkitError as exc:
        experiments, errors = {}, [exc]
    for kind, names in (("model", pkg.models), ("diagram", pkg.diagrams),
                        ("experiment", experiments)):
        if not names:
            continue
        lines.append(f"  {kind}s:")
        width = max(len(n) for n in names) + 2
        for name in names:
            try:
                if check and kind == "model":
                    about = _checked_model(pkg, name)
                elif check and kind == "experiment":
                    about = getattr(pkg.check_experiment(name), "description", "")
                else:
                    about = pkg.describe(kind, name)
            except ToolkitError as exc:
                about = "FAILED (see the error below)"
                errors.append(exc)
            lines.append(f"    {name:<{width}}{about}")
    return lines, errors


def _checked_model(pkg: ModelPackage, name: str) -> str:
    """Build model ``name`` and load each of its parameter sets (a missing or bad file raises);
    the first line of its summary. Plausibility warnings of a set are not errors here."""
    import warnings

    from toolkit.errors import ToolkitWarning

    model = pkg.model(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ToolkitWarning)
        for set_name in model.parameter_sets:
            try:
                model.with_parameters(set_name)
            except ToolkitError as exc:
                raise type(exc)(f"model package {pkg.name!r}: model {name!r}: parameter set "
                                f"{set_name!r}: {exc}") from None
    return model.summary().splitlines()[0]


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit list`` with parsed ``args``."""
    if args.file is not None:
        packages, failed = [load_file(args.file)], []
    else:
        registry = Registry()
        packages, failed = registry.packages(), list(registry.errors.values())
        if not packages and not failed:
            print("no model packages installed (entry-point group toolkit.model_packages)")
    for pkg in packages:
        lines, errors = package_lines(pkg, args.check)
        print("\n".join(lines))
        failed.extend(errors)
    for exc in failed:
        print(f"toolkit list: error: {exc}", file=sys.stderr)
    return 1 if failed else 0


def register(subparsers) -> None:
    """Add the ``list`` subcommand."""
    p = subparsers.add_parser(
        "list", help="list the installed model packages: models, diagrams, experiments",
        description="List every model package installed in the entry-point group "
        "toolkit.model_packages (or the one FILE.py:FACTORY of --file) with its models, "
        "diagrams and experiments.")
    p.add_argument("--check", action="store_true",
                   help="build every model and check every experiment against its model")
    p.add_argument("--file", default=None, metavar="FILE.py:FACTORY",
                   help="list a one-file model instead of the installed packages")
    p.set_defaults(func=run)
