"""``toolkit export-ssp``: a connection file as a standard SSP 1.0 archive.

::

    toolkit export-ssp loop.toml                  # build/ssp/loop.ssp
    toolkit export-ssp loop.toml --out dist --fmi 3

The participants are opened and checked as ``toolkit cosim`` opens them; each diagram is
exported as a Co-Simulation FMU (FMI 2.0 by default: FMPy's SSP master takes FMI 2.0 only),
each FMU participant's file goes in as it is, the file's values into ``resources/parameters.ssv``
(format: :mod:`toolkit.fmi.ssp_export`). ``toolkit cosim <out>/loop.ssp`` runs it again.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from toolkit.commands._common import add_option
from toolkit.errors import FmiError


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit export-ssp`` with parsed ``args``; returns the exit code."""
    from toolkit.fmi.connections import load_connections, open_setup
    from toolkit.fmi.ssp_export import export_ssp
    from toolkit.packages import build_diagram
    from toolkit.paths import build_dir, writable_dir

    if Path(args.connections).suffix.lower() != ".toml":
        raise FmiError(f"{args.connections}: export-ssp takes a connection file (.toml with "
                       "[[participant]] tables)")
    setup = load_connections(args.connections)
    out_dir = writable_dir(args.out if args.out is not None else build_dir() / "ssp", FmiError)
    opened = open_setup(setup, build_diagram)
    path = export_ssp(opened, out_dir / f"{setup.path.stem}.ssp",
                      fmi_version=int(args.fmi) if args.fmi is not None else 2)
    print(f"wrote {path}")
    return 0


def register(subparsers) -> None:
    """Add the ``export-ssp`` subcommand."""
    p = subparsers.add_parser(
        "export-ssp", help="write a connection file as an SSP 1.0 system (.ssp)",
        description="Write CONNECTIONS (a connection file) as <out>/<name>.ssp: the System "
        "Structure Description, the FMUs (each diagram exported as a Co-Simulation FMU) and the "
        "file's values as an .ssv parameter set. toolkit cosim, FMPy and other SSP tools read "
        "it.")
    p.add_argument("connections", metavar="CONNECTIONS",
                   help="a connection file (.toml with [[participant]] tables)")
    add_option(p, "--out", "default: build/ssp")
    add_option(p, "--fmi", "of the diagrams' FMUs (default: 2, which FMPy's SSP master needs)")
    p.set_defaults(func=run)


__all__ = ["register", "run"]
