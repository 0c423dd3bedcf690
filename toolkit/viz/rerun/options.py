"""The ``--rerun`` option of the commands, without the Rerun SDK.

Every command that offers ``--rerun`` registers it when ``toolkit`` starts, also for ``--help``;
the SDK (``import rerun``, half a second) is imported only when a run asks for a recording
(:class:`~toolkit.viz.rerun.live.LiveSink`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from toolkit.errors import RerunError

from .viewer import DEFAULT_URL, RerunTarget, parse_target

if TYPE_CHECKING:
    from .live import LayoutArg, LiveSink


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--rerun save|spawn|connect[=URL]`` to a command (``args.rerun``: RerunTarget)."""

    def parse(text: str) -> RerunTarget:
        try:
            return parse_target(text)
        except RerunError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parser.add_argument(
        "--rerun", type=parse, default=None, metavar="save|spawn|connect[=URL]",
        help="stream the run to a Rerun recording as it is computed: save (file only), spawn "
        "(start a viewer), connect[=URL] (running viewer, default " + DEFAULT_URL + "); the "
        ".rrd file is always written")


def sink_from_args(args: argparse.Namespace, path: Path | str,
                   layout: LayoutArg = None) -> LiveSink | None:
    """The LiveSink the ``--rerun`` option asks for (None without ``--rerun``)."""
    target = getattr(args, "rerun", None)
    if target is None:
        return None
    from .live import LiveSink

    return LiveSink(target, path=path, layout=layout)
