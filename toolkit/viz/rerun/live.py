"""Recordings as runs are computed (:class:`LiveSink`) or after (:func:`log_results`).

Without a layout a recording gets :func:`~toolkit.viz.rerun.layout.default_layout` of its
first run; a model package passes its own (its ``rerun_layout``).
"""

from __future__ import annotations

import os
import sys
import uuid
from pathlib import Path
from typing import Callable, Mapping
from urllib.parse import urlparse

import numpy as np
import rerun as rr

from toolkit.errors import RerunError
from toolkit.paths import build_dir
from toolkit.result import SimResult

from . import viewer
from .layout import RerunLayout, default_layout, slug
from .recording import RUN_COLOURS, Extent, RunLog, blueprint, log_shapes, scene_extent
from .viewer import DEFAULT_URL, MODES, RerunTarget, normalise_url, parse_target

#: A layout, or a function of no arguments returning one (a package's ``rerun_layout`` hook).
LayoutArg = RerunLayout | Callable[[], RerunLayout] | None

def _stderr(message: str) -> None:
    print(f"toolkit: {message}", file=sys.stderr)


def _rrd_path(path: Path | str) -> Path:
    path = Path(path)
    return path if path.suffix == ".rrd" else path.with_name(path.name + ".rrd")


def _recording_name(result: SimResult, layout: RerunLayout | None) -> str | None:
    """The name the run's metadata gives the recording (``metadata[layout.name_key]``, the
    entry the layout declares; None without one)."""
    if layout is None or layout.name_key is None:
        return None
    entry = result.metadata.get(layout.name_key)
    name = entry.get("name") if isinstance(entry, Mapping) else entry
    return str(name) if isinstance(name, (str, int)) and str(name) else None


def _run_label(result: SimResult, layout: RerunLayout | None) -> str:
    """The label of a run logged without one: ``metadata[layout.label_key]``, the entry the
    layout declares, else ``run``."""
    key = layout.label_key if layout is not None else None
    return str((result.metadata.get(key) if key else None) or "run")


def _disconnect(rec: rr.RecordingStream, wait: float | None) -> None:
    """``rec.disconnect()``; after a failed flush (a file writer that died on a full disk may
    never return from it) waited for ``wait`` seconds at most, and if it hangs Rerun's exit
    handler is removed so that the process can still exit (the file is then found cut)."""
    if wait is None:
        rec.disconnect()
        return
    import threading

    closing = threading.Thread(target=rec.disconnect, daemon=True, name="rerun-disconnect")
    closing.start()
    closing.join(wait)
    if closing.is_alive():
        rr.unregister_shutdown()


def _resolved(layout: LayoutArg) -> RerunLayout | None:
    """A layout argument as a RerunLayout (calling a package's hook), or None."""
    if layout is None or isinstance(layout, RerunLayout):
        return layout
    made = layout() if callable(layout) else layout
    if not isinstance(made, RerunLayout):
        raise RerunError(f"Rerun layout {layout!r}: expected a RerunLayout or a function "
                         f"returning one, got {type(made).__name__}")
    return made


class LiveSink:
    """A recording that grows chunk by chunk as runs are computed; written to ``path`` always.

    ``target`` is ``"save"`` (file only), ``"spawn"`` (start a viewer listening at ``url`` and
    stream to it) or ``"connect"`` (stream to a running viewer at ``url``); ``url`` defaults to
    :data:`DEFAULT_URL` and may be a bare port or ``host:port``. The
    viewer is probed before connecting: if none listens (or no display can show a spawned
    one) the sink says so once through ``notify`` and keeps writing the file. The file is
    written under a temporary name and renamed on :meth:`close`; after a failed run (an
    exception or a Ctrl-C inside ``with``) what was streamed is kept as ``<name>.partial.rrd``,
    a complete recording of the part that ran, and ``notify`` says so.

    Pass :meth:`on_chunk` (or the sink itself) as ``simulate(..., on_chunk=...)``: it takes a
    SimResult holding the new rows of a chunk. Several runs go into one recording with
    ``on_chunk(part, label=...)`` or ``for_run(label)``; without a label the run is named after
    the metadata entry the layout declares (``RerunLayout.label_key``), else ``run``. The
    blueprint is sent whenever a run appears, so a live viewer shows the layout at once;
    ``blueprint_on_close=True`` sends it once, at :meth:`close` (each
    blueprint sent is one more blueprint store in the file). ``layout`` is a
    :class:`RerunLayout` or a package's hook returning one; None: the default layout of the
    first chunk (:func:`~toolkit.viz.rerun.layout.default_layout`).
    """

    def __init__(self, target: str | RerunTarget = "save", *, path: Path | str | None = None,
                 url: str | None = None, layout: LayoutArg = None,
                 application_id: str | None = None, recording_name: str | None = None,
                 notify: Callable[[str], None] | None = None, blueprint_on_close: bool = False):
        if isinstance(target, str):
            target = parse_target(target)
        elif target.mode not in MODES:
            raise RerunError(f"rerun target {target.mode!r}: choose one of {', '.join(MODES)}")
        if url is not None:
            if target.mode == "save":
                raise RerunError(f"viewer URL {url!r} given with target 'save' (file only); use "
                                 "'connect' or 'spawn'")
            target = RerunTarget(target.mode, normalise_url(url))
        self.target = target
        # None: the default layout of the first chunk, made when it arrives
        self.layout = _resolved(layout)
        self.path = _rrd_path(path) if path is not None else None
        self.application_id = application_id
        self.recording_name = recording_name
        self.notify = notify or _stderr
        self.viewer_url: str | None = None
        self._rec: rr.RecordingStream | None = None
        self._tmp: Path | None = None
        self._runs: dict[str, RunLog] = {}
        self._scene: tuple | None = None
        self._scene_box: Extent | None = None
        self._blueprint_key: tuple | None = None
        self.blueprint_on_close = blueprint_on_close
        self._closed = False
        #: True: close() leaves the finished recording at ``staged`` (a temporary name) for the
        #: caller to publish with a run's other files (:class:`toolkit.paths.FileSet`).
        self.deferred = False
        self.staged: Path | None = None
        self._prepare_viewer()

    # -------------------------------------------------------------------------- viewer side
    def _prepare_viewer(self) -> None:
        mode = self.target.mode
        if mode == "connect":
            url = self.target.url or DEFAULT_URL
            if viewer.viewer_listening(url):
                self.viewer_url = url
            else:
                self.notify(f"no Rerun viewer listens at {url}; writing the recording to the "
                            "file only (open it later with `toolkit view FILE.rrd`)")
        elif mode == "spawn":
            url = self.target.url or DEFAULT_URL
            if viewer.viewer_listening(url):
                self.viewer_url = url  # a viewer already runs there: reuse it
            elif not viewer.has_display():
                self.notify("no display to show a Rerun viewer on (DISPLAY/WAYLAND_DISPLAY "
                            "unset); writing the recording to the file only")
            else:
                try:
                    rr.spawn(port=urlparse(url).port, connect=False, hide_welcome_screen=True,
                             executable_path=str(viewer.rerun_executable()))
                except Exception as exc:  # the viewer is optional; the file is not
                    self.notify(f"could not start a Rerun viewer ({exc}); writing the file only")
                    return
                if viewer.viewer_listening(url, timeout=2.0):
                    self.viewer_url = url
                else:
                    self.notify("the spawned Rerun viewer does not listen; writing the "
                                "recording to the file only")

    def _open(self, first: SimResult) -> rr.RecordingStream:
        if self._closed:
            raise RerunError("this Rerun sink is closed; create a new LiveSink for another run")
        if self._rec is not None:
            return self._rec
        stem = slug(_recording_name(first, self.layout) or "run") or "run"
        if self.path is None:
            self.path = build_dir() / "rerun" / f"{stem}.rrd"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A fresh name the file sink creates itself, so the file gets the usual permissions
        # (mkstemp would make it private to its owner).
        self._tmp = self.path.with_name(
            f".{self.path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp.rrd")
        rec = rr.RecordingStream(self.application_id or f"toolkit_{stem}")
        sinks = [rr.FileSink(str(self._tmp))]
        if self.viewer_url:
            sinks.append(rr.GrpcSink(self.viewer_url))
        rec.set_sinks(*sinks)
        rec.send_recording_name(self.recording_name or _recording_name(first, self.layout)
                                or "run")
        if self.layout is not None and self.layout.map is not None:
            rec.log("/world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        self._rec = rec
        return rec

    # ---------------------------------------------------------------------------- logging
    def for_run(self, label: str) -> Callable[[SimResult], None]:
        """An ``on_chunk`` callback that logs into the run called ``label``."""
        return lambda part: self.on_chunk(part, label=label)

    def on_chunk(self, part: SimResult, label: str | None = None) -> None:
        """Log the new rows of one chunk of a run (or a whole finished run) in bulk."""
        if not isinstance(part, SimResult):
            raise RerunError(f"on_chunk expects a SimResult, got {type(part).__name__}")
        if self.layout is None and not self._closed:
            self.layout = default_layout(part)
        label = label or _run_label(part, self.layout)
        rec = self._open(part)
        run = self._runs.get(label)
        if run is None:
            if not self.layout.drawn_signals() & set(part.names):
                raise RerunError(
                    f"run {label!r} has none of the signals the Rerun layout draws "
                    f"({', '.join(sorted(self.layout.drawn_signals()))}); it has "
                    f"{', '.join(part.names)}: pass a RerunLayout that names them")
            path = slug(label) or "run"
            if any(r.slug == path for r in self._runs.values()):
                raise RerunError(f"run labels {label!r} and "
                                 f"{[r.label for r in self._runs.values() if r.slug == path][0]!r}"
                                 f" map to the same entity path "
                                 f"{'/world/' if self.layout.map else '/signals/<panel>/'}{path}"
                                 "; rename one")
            run = RunLog(label, path, RUN_COLOURS[len(self._runs) % len(RUN_COLOURS)],
                         self.layout)
            self._runs[label] = run
            self._log_scene_of(rec, part, run)
        run.log_rows(rec, part)
        if not self.blueprint_on_close:
            self._send_blueprint_if_changed(rec)

    __call__ = on_chunk

    def _log_scene_of(self, rec: rr.RecordingStream, part: SimResult, run: RunLog) -> None:
        lay = self.layout.map
        if lay is None or lay.scene is None:
            return
        scene = tuple(lay.scene(part, run.label))
        if not scene:
            return
        if self._scene is None:
            self._scene, self._scene_box = scene, scene_extent(scene)
            log_shapes(rec, "/world/scene", scene, run.colour)
        elif scene != self._scene:
            # A run of another scenario keeps its own map under its own path.
            log_shapes(rec, f"/world/{run.slug}/scene", scene, run.colour)

    def _send_blueprint_if_changed(self, rec: rr.RecordingStream) -> None:
        key = tuple((r.slug, tuple(r.panel_units), r.has_trajectory) for r in self._runs.values())
        if key != self._blueprint_key:
            rec.send_blueprint(blueprint(self.layout, list(self._runs.values()),
                                         self._scene_box))
            self._blueprint_key = key

    # ------------------------------------------------------------------------------ closing
    def close(self) -> Path:
        """Finish the recording: flush every sink and move the file into place. Returns it."""
        return self._finish(failed=None)

    def _finish(self, failed: str | None) -> Path:
        """Close the recording; ``failed`` says how the run ended early ("interrupted", ...)."""
        if self._closed:
            return self.path
        if self._rec is None:
            if failed:   # nothing was recorded: no file, nothing to say
                self._closed = True
                return self.path
            self._open(SimResult(np.zeros(0), {}, {}, {}))
        rec = self._rec
        if self._runs:
            self._send_blueprint_if_changed(rec)
        try:
            rec.flush(timeout_sec=10.0)
            flush_error = None
        except Exception as exc:  # a viewer that vanished must not cost the file
            flush_error = exc
        _disconnect(rec, wait=None if flush_error is None else 10.0)
        self._closed = True
        if not failed:
            self._check_written()
        if flush_error is not None and self.viewer_url:
            self.notify(f"the Rerun viewer did not take all data ({flush_error}); the file has it")
        if not failed and self.deferred:   # the caller publishes it with the run's other files
            self.staged = self._tmp
            return self.path
        target = self.path.with_name(self.path.stem + ".partial.rrd") if failed else self.path
        os.replace(self._tmp, target)
        if failed:
            self.notify(f"{failed}; what was recorded so far is kept in {target}")
        self.path = target
        return target

    def _check_written(self) -> None:
        """RerunError if the file sink could not write the whole recording (a full disk, a
        file-size limit): the cut file is removed, a file of the final name stays as it was."""
        try:
            viewer.check_complete(self._tmp)
        except RerunError:
            self._tmp.unlink(missing_ok=True)
            raise RerunError(f"{self.path}: the recording could not be written whole (the file "
                             "was cut short: a full disk or a file-size limit?); free space and "
                             "run again; an earlier file of that name is unchanged") from None

    def __enter__(self) -> "LiveSink":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self._finish(failed=None)
        else:
            self._finish(failed="interrupted" if issubclass(exc_type, KeyboardInterrupt)
                         else "run failed")


def log_results(results: Mapping[str, SimResult] | SimResult, path: Path | str | None = None, *,
                spawn: bool = False, connect: str | bool | None = None,
                layout: LayoutArg = None, application_id: str | None = None,
                recording_name: str | None = None,
                notify: Callable[[str], None] | None = None) -> Path:
    """Log finished runs in bulk into one recording; returns the ``.rrd`` path.

    ``results`` maps a run label (e.g. ``"PD"``, ``"ENN+fuzzy"``) to its SimResult; all runs
    share the map and the time-series views so they compare side by side. ``layout`` is a
    package's :class:`RerunLayout` (or its hook); without one, :func:`default_layout` of the
    runs. The file defaults to ``build/rerun/<name>.rrd`` (the metadata entry the layout
    declares, ``RerunLayout.name_key``, else ``run``). ``spawn=True`` also streams to a spawned
    viewer; ``connect=True`` or ``connect=URL`` to a running one (probed first, see
    :class:`LiveSink`).
    """
    if isinstance(results, SimResult):
        results = {_run_label(results, _resolved(layout)): results}
    if not results:
        raise RerunError("log_results: no results to log; pass {label: SimResult, ...}")
    if spawn and connect:
        raise RerunError("log_results: choose spawn=True or connect=URL, not both")
    if connect:
        target = RerunTarget("connect", DEFAULT_URL if connect is True else normalise_url(connect))
    else:
        target = RerunTarget("spawn" if spawn else "save")
    # The default layout covers the signals of every run, not only the first's.
    layout = _resolved(layout) or default_layout(results.values())
    sink = LiveSink(target, path=path, layout=layout, application_id=application_id,
                    recording_name=recording_name, notify=notify, blueprint_on_close=True)
    with sink:
        for label, result in results.items():
            sink.on_chunk(result, label=str(label))
    return sink.path
