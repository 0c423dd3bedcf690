"""Rerun recordings of simulation runs: layouts, bulk and live logging, viewer, screenshot.

Only this package imports ``rerun`` (the Rerun API moves between releases; every ``rr.`` call
lives here), and only when a recording is made or read. It works on any
:class:`~toolkit.result.SimResult`. Which signals it draws, and how, comes from a
:class:`RerunLayout`: a model package states its own (panels, a 2-D map, switch meanings); any
other run gets :func:`default_layout` (one view per block and unit, one series per signal
component, events where a discrete signal switches).

* :mod:`.layout` — :class:`RerunLayout`, :class:`Panel`, :class:`Series`, :class:`MapLayout`
  and map shapes, :func:`default_layout` (no rerun calls);
* :mod:`.recording` — one run's entities and the blueprint;
* :mod:`.live` — :class:`LiveSink`, :func:`log_results`;
* :mod:`.options` — the ``--rerun`` option (without the SDK: every command registers it);
* :mod:`.viewer` — targets and URLs, :func:`verify`, :func:`open_viewer`, :func:`screenshot`,
  :func:`recording_digest` (what a recording holds, without Rerun's ids and times).

Entity paths::

    /signals/<panel>/<run>     one Scalars entity per panel and run, one series per column;
                               series names carry the run and the unit (``PD: x [m]``)
    /events/<run>              text log: switches, warnings, non-finite values
    /world/...                 the layout's map, if it has one (y up through a static flip)

Timelines: ``sim_time`` (simulation time, a duration) and ``step`` (sample index).

Typical use::

    log_results(result)                                        # default layout -> build/rerun/
    log_results(runs, layout=package.rerun_layout)             # a package's own layout
    with LiveSink("connect", path=out) as sink:                # stream a running simulation
        simulate(..., on_chunk=sink.on_chunk)
    screenshot("build/rerun/E4.rrd", "build/rerun/E4.png")     # headless viewer
"""

from toolkit.errors import RerunError

from . import viewer
from .layout import (MAX_DISCRETE_VALUES, Body, MapArrows, MapBoxes, MapLayout, MapPoints,
                     MapStrips, Panel, RerunLayout, Series, default_layout)
from .options import add_rerun_arguments, sink_from_args
from .viewer import (DEFAULT_URL, MODES, PROBE_TIMEOUT, VULKAN_PACKAGE, NoRendererError,
                     RerunTarget, check_complete, has_display, normalise_url, open_viewer,
                     parse_target, recording_digest, renderer_problem, rerun_executable,
                     same_picture, screenshot, verify, viewer_listening)

#: Names whose modules import the Rerun SDK, imported on first use (PEP 562): the commands
#: register ``--rerun`` and the layouts are built without it. ``rr`` is the SDK itself (tests
#: replace ``rr.spawn`` / ``rr.GrpcSink`` through this name).
_WITH_SDK = {"LiveSink": ".live", "log_results": ".live", "RUN_COLOURS": ".recording",
             "SIM_TIME": ".recording", "STEP": ".recording"}


def __getattr__(name: str):
    if name == "rr":
        import rerun

        return rerun
    if name not in _WITH_SDK:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_WITH_SDK[name], __name__), name)
    globals()[name] = value
    return value


__all__ = [
    "Body", "DEFAULT_URL", "LiveSink", "MAX_DISCRETE_VALUES", "MODES", "MapArrows", "MapBoxes",
    "MapLayout", "MapPoints", "MapStrips", "NoRendererError", "PROBE_TIMEOUT", "Panel",
    "RUN_COLOURS", "RerunError", "RerunLayout", "RerunTarget", "SIM_TIME", "STEP", "Series",
    "VULKAN_PACKAGE", "add_rerun_arguments", "check_complete", "default_layout", "has_display",
    "log_results", "normalise_url", "open_viewer", "parse_target", "recording_digest",
    "renderer_problem",
    "rerun_executable", "same_picture", "screenshot", "sink_from_args", "verify", "viewer",
    "viewer_listening",
]
