"""``toolkit report [PACKAGE]``: write a model package's report.

::

    toolkit report                       # the default package's report (the wheeled robot's
                                         # paper reproduction: reports/paper-reproduction.md)
    toolkit report cart_pole --out build/reports/cart_pole
    toolkit report my_models.py:package  # a package in one file

PACKAGE is an installed package (``toolkit list``) or ``FILE.py:FACTORY`` returning a
ModelPackage. A package writes its report through its ``report`` command hook
(``ModelPackage.commands["report"]``, which may add options of its own: the robot's
``--quick``, ``--duration-scale``, ``--no-rerun``) or its simple ``report(out_dir)`` hook
(default folder ``build/reports/<package>``). Without a PACKAGE the package whose report hook
says ``default=True`` is reported. A package without either hook gets a one-line error saying
how to add one: the toolkit does not invent a report for it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from toolkit.commands._common import add_option
from toolkit.errors import ReportError
from toolkit.packages import (ModelPackage, Registry, add_package_options, hooks_of, load_file,
                              refuse_foreign_options)
from toolkit.paths import build_dir, writable_dir


def default_package() -> ModelPackage:
    """The installed package whose report ``toolkit report`` writes without a PACKAGE."""
    defaults = [pkg for pkg, hook in hooks_of("report") if hook.default]
    if len(defaults) != 1:
        names = ", ".join(p.name for p in defaults) or "none"
        raise ReportError(f"{len(defaults)} installed packages declare the default report "
                          f"({names}); name one: toolkit report PACKAGE (see toolkit list)")
    return defaults[0]


def _package(ref: str | None) -> ModelPackage:
    if ref is None:
        return default_package()
    head, sep, _ = ref.rpartition(":")
    if sep and head.endswith(".py"):
        return load_file(ref)
    return Registry().package(ref)


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit report`` with parsed ``args``; the package's exit code."""
    pkg = _package(args.package)
    hook = pkg.hook("report")
    refuse_foreign_options(args, pkg.name if hook is not None else None,
                           f"the report of package {pkg.name!r}", ReportError)
    if hook is not None:
        return int(hook.write(args) or 0)
    if pkg.report is None:
        raise ReportError(f"model package {pkg.name!r} ({pkg.source}) has no report; its "
                          "author adds one as ModelPackage(report=write) with write(out_dir) "
                          "returning the files it wrote, or a ReportHook in "
                          "commands['report']")
    out = writable_dir(args.out if args.out is not None else
                       build_dir() / "reports" / pkg.name, ReportError)
    written = pkg.report(out)
    paths = [written] if isinstance(written, (str, Path)) else list(written or [])
    print(f"report of package {pkg.name}: " + (", ".join(str(p) for p in paths)
                                                 or f"written into {out}"))
    return 0


def register(subparsers) -> None:
    """Add the ``report`` subcommand."""
    p = subparsers.add_parser(
        "report",
        help="write a model package's report (default: the paper reproduction, "
        "reports/paper-reproduction.md)",
        description="Write the report of a model package (an installed one, see toolkit list, "
        "or FILE.py:FACTORY returning a ModelPackage). Without PACKAGE: the report of the "
        "package that declares the default one (the paper reproduction: build the plant and "
        "its FMUs, run every experiment, evaluate the Tier A and Tier B checks and write the "
        "report folder with figures, metrics.csv and metrics.json; it exits 1 if a Tier A "
        "check fails on the full durations). Packages may add options (listed below).",
    )
    p.add_argument("package", metavar="PACKAGE", nargs="?", default=None,
                   help="an installed model package or FILE.py:FACTORY (default: the package "
                   "that declares the default report)")
    add_option(p, "--out", "the report's; default: the package's own (reports for the paper "
               "reproduction, replaced atomically; build/reports/PACKAGE otherwise)")
    add_package_options(p, "report")
    p.set_defaults(func=run)
