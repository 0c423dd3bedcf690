"""The ``toolkit`` command line: one subcommand per job, each in ``toolkit/commands/``, and the
commands the installed model packages add (``ModelPackage.subcommands``)."""

from __future__ import annotations

import argparse
import importlib
import sys

from toolkit import __version__
from toolkit.errors import ToolkitError

#: Subcommand modules, in the order ``toolkit --help`` lists them. Each has ``register(sub)``.
COMMANDS = (
    "list",
    "build",
    "simulate",
    "export_fmu",
    "cosim",
    "view",
    "report",
    "linearize",
    "sweep",
    "sensitivity",
    "tune",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="toolkit",
        description="Model-based design toolkit: symbolic plants, compiled block diagrams, "
        "FMU export and co-simulation, Rerun inspection.",
    )
    parser.add_argument("--version", action="version", version=f"toolkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        importlib.import_module(f"toolkit.commands.{mod}").register(sub)
    from toolkit.packages import installed_packages

    for pkg in installed_packages():
        for name, register in pkg.subcommands.items():
            if name in sub.choices:  # a package cannot replace a command, nor another's
                continue
            register(sub)
    return parser


def show_toolkit_warnings() -> None:
    """Format each :class:`~toolkit.errors.ToolkitWarning` as one line for people (``toolkit:
    warning: ...``), without the toolkit's file, line and source line; other warnings keep
    Python's format. (A format, not a ``showwarning``: code that records warnings still does.)"""
    import warnings

    from toolkit.errors import ToolkitWarning

    if getattr(warnings.formatwarning, "toolkit_lines", False):
        return
    python_format = warnings.formatwarning

    def formatwarning(message, category, filename, lineno, line=None):
        if not issubclass(category, ToolkitWarning):
            return python_format(message, category, filename, lineno, line)
        return "toolkit: warning: " + " ".join(str(message).split()) + "\n"

    formatwarning.toolkit_lines = True
    warnings.formatwarning = formatwarning


def main(argv: list[str] | None = None) -> int:
    """Entry point: run a subcommand; a ToolkitError prints one clear message and exits 1."""
    show_toolkit_warnings()
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ToolkitError as exc:
        print(f"toolkit {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        # A filesystem failure no check foresaw (a full disk, a folder made read-only meanwhile):
        # name the file and the reason, without a traceback.
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"toolkit {args.command}: error: {where}{exc.strerror or exc}; check the path, "
              "its permissions and the free disk space", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        # A command that kept something (a partial recording) has said so and says here what
        # it did not write.
        kept = str(exc) or "nothing half written was kept"
        print(f"toolkit {args.command}: interrupted; {kept}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
