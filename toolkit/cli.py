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
    "export_ssp",
    "view",
    "report",
    "linearize",
    "sweep",
    "sensitivity",
    "tune",
    "fit",
)


class _Listed(Exception):
    """Raised by :class:`_Listing` once a command has added its parser."""


class _Listing:
    """The subparsers as ``register(sub)`` sees them for the toolkit's own help, which shows
    each command's name and help line only: the command adds its parser, and its ``register``
    stops there (before the options, and the model packages' options, that its own help
    shows)."""

    def __init__(self, sub):
        self._sub = sub

    def __getattr__(self, name: str):
        return getattr(self._sub, name)

    def add_parser(self, *args, **kwargs):
        self._sub.add_parser(*args, **kwargs)
        raise _Listed


def _register(register, sub) -> None:
    try:
        register(sub)
    except _Listed:
        pass


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser, with what ``argv`` needs, so that a command imports what it needs
    and no more: for a command line that names one of the toolkit's own commands
    (``argv[0]``), that command; for the toolkit's own help (no command, or an option first),
    every command's name and help line; otherwise (a package's own command, a misspelt name,
    ``argv`` None) every command in full."""
    parser = argparse.ArgumentParser(
        prog="toolkit",
        description="Model-based design toolkit: symbolic plants, compiled block diagrams, "
        "FMU export and co-simulation, Rerun inspection.",
    )
    parser.add_argument("--version", action="version", version=f"toolkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    named = {mod.replace("_", "-"): mod for mod in COMMANDS}.get(argv[0]) if argv else None
    if named:
        importlib.import_module(f"toolkit.commands.{named}").register(sub)
        return parser
    adds = _Listing(sub) if argv is not None and (not argv or argv[0].startswith("-")) else sub
    for mod in COMMANDS:
        _register(importlib.import_module(f"toolkit.commands.{mod}").register, adds)
    from toolkit.packages import installed_packages

    for pkg in installed_packages():
        for name, register in pkg.subcommands.items():
            if name in sub.choices:  # a package cannot replace a command, nor another's
                continue
            _register(register, adds)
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
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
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
