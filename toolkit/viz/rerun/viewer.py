"""The Rerun viewer and recording files: targets and URLs, probe, verify, open, screenshot.

Where a recording goes besides its file (``save``, ``spawn``, ``connect[=URL]``), whether a
viewer listens, ``rerun rrd verify``, the native viewer, and headless screenshots with the
renderer check that explains a machine without Vulkan.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import io
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import NamedTuple
from urllib.parse import urlparse

import numpy as np

from toolkit.errors import RerunError
from toolkit.paths import atomic_write, writable_dir

#: Where a viewer started with ``rerun`` listens by default.
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
#: How long to wait for a viewer to answer the probe [s]; a local viewer answers in microseconds.
PROBE_TIMEOUT = 0.3

# ----------------------------------------------------------------------------- targets and URLs

class RerunTarget(NamedTuple):
    """Where a recording goes besides its file: ``save`` (file only), ``spawn`` or ``connect``."""

    mode: str
    url: str | None = None


MODES = ("save", "spawn", "connect")


def normalise_url(url: str | int) -> str:
    """A viewer URL (``rerun+http://host:port/proxy``) from a URL, ``host:port`` or a port."""
    text = str(url).strip()
    if re.fullmatch(r"\d+", text):
        text = f"127.0.0.1:{text}"
    if "://" not in text:
        text = f"rerun+http://{text}/proxy"
    parsed = urlparse(text)
    if parsed.scheme not in ("rerun", "rerun+http", "rerun+https") or not parsed.hostname:
        raise RerunError(f"viewer URL {url!r}: expected rerun+http://HOST:PORT/proxy, "
                         "HOST:PORT or PORT")
    try:
        parsed.port
    except ValueError:
        raise RerunError(f"viewer URL {url!r}: the port is not a number in 0-65535") from None
    if parsed.path.rstrip("/") != "/proxy":
        raise RerunError(f"viewer URL {url!r}: the path must be /proxy (e.g. "
                         f"rerun+http://{parsed.netloc}/proxy)")
    return text


def parse_target(text: str) -> RerunTarget:
    """Parse ``save``, ``spawn``, ``connect`` or ``connect=URL`` (the ``--rerun`` option)."""
    mode, _, url = str(text).partition("=")
    mode = mode.strip().lower()
    if mode not in MODES:
        raise RerunError(f"--rerun {text!r}: choose one of save, spawn, connect, connect=URL")
    if url and mode != "connect":
        raise RerunError(f"--rerun {text!r}: only connect takes a URL (connect=URL)")
    if mode == "connect":
        return RerunTarget("connect", normalise_url(url) if url else DEFAULT_URL)
    return RerunTarget(mode)


def viewer_listening(url: str, timeout: float = PROBE_TIMEOUT) -> bool:
    """True if something accepts TCP connections at the viewer URL's host and port.

    A gRPC sink to a port where nobody listens blocks for seconds and then drops the data
    silently, so every connection is probed first.
    """
    parsed = urlparse(normalise_url(url))
    port = parsed.port or (443 if parsed.scheme == "rerun+https" else 9876)
    try:
        with socket.create_connection((parsed.hostname, port), timeout=timeout):
            return True
    except OSError:
        return False


def has_display() -> bool:
    """True if a native viewer window can open here (an X11 or Wayland display is set)."""
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> Path:
    """The ``rerun`` viewer/CLI binary shipped with rerun-sdk."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec and spec.origin:
        exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file():
            return exe
    found = shutil.which("rerun")
    if found:
        return Path(found)
    raise RerunError("the rerun executable is missing; reinstall rerun-sdk "
                     "(pip install 'rerun-sdk>=0.41,<0.42')")


# ---------------------------------------------------------------------------- viewer and files


class NoRendererError(RerunError):
    """The headless viewer cannot render on this machine: a missing system package, not a bug.

    ``problem`` is the reason in one line, with what to install.
    """

    def __init__(self, message: str, problem: str):
        super().__init__(message)
        self.problem = problem


#: The Debian/Ubuntu package with a Vulkan driver that needs no GPU (Mesa's software renderer).
VULKAN_PACKAGE = "mesa-vulkan-drivers"


def _existing_rrd(rrd: Path | str) -> Path:
    rrd = Path(rrd)
    if rrd.is_dir():
        inside = sorted(p.name for p in rrd.glob("*.rrd"))[:3]
        raise RerunError(f"{rrd} is a folder, not a recording: give a .rrd file"
                         + (f" in it ({', '.join(inside)}{', ...' if len(inside) == 3 else ''})"
                            if inside else " (this folder holds none)"))
    if not rrd.is_file():
        raise RerunError(f"{rrd}: no such recording; write one with `toolkit simulate --rerun "
                         "save` or `toolkit report`")
    if rrd.suffix != ".rrd":
        raise RerunError(f"{rrd}: not a Rerun recording (expected a .rrd file)")
    return rrd


def check_complete(rrd: Path | str) -> Path:
    """``rrd`` if it is a whole Rerun recording; RerunError ("not a complete recording") if not.

    Reads the header and the closing footer only (milliseconds at any size). A foreign file has
    no Rerun header; a file cut short (copied in part, its writer killed) has no footer, and
    the viewer would wait for the rest of it forever.
    """
    rrd = _existing_rrd(rrd)
    again = "write it again (`toolkit simulate --rerun save`, `toolkit report`)"
    from rerun.chunk import RrdReader

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            RrdReader(rrd)
        except Exception as exc:   # rerun raises a bare RuntimeError for a file it cannot read
            reason = (str(exc).splitlines() or [type(exc).__name__])[0]
            reason = reason.replace(f"Failed to read RRD file at {rrd}: ", "")
            raise RerunError(f"{rrd}: not a complete recording ({reason}); {again}") from None
    if any("no footer" in str(w.message) for w in caught):
        raise RerunError(f"{rrd}: not a complete recording (it ends without the footer a "
                         f"finished recording has: cut short, or its writer did not finish); "
                         f"{again}")
    return rrd


#: ``rerun rrd verify``'s time limit: a base [s] plus the slowest rate it is given [bytes/s]
#: (measured: about 16 MB/s alone on one core, about 4 MB/s on a shared machine).
VERIFY_SECONDS = 60.0
VERIFY_RATE = 2**20


def verify_timeout(size: int) -> float:
    """Seconds ``rerun rrd verify`` is given for a file of ``size`` bytes."""
    return VERIFY_SECONDS + size / VERIFY_RATE


#: Columns of a recording that say when it was written, not what it holds.
_WALL_CLOCK_COLUMNS = ("log_time", "RecordingInfo:start_time")
#: Mantissa bits of a float64 (of 52) and a float32 (of 23) that :func:`recording_digest`
#: keeps: about 7 and 5 significant digits, far below what a picture shows, far above the
#: last-bit differences of the same computation on two machines.
_DIGEST_BITS = {64: 22, 32: 16}


def recording_digest(rrd: Path | str) -> str:
    """A SHA-256 of what a recording holds, the same for two recordings of the same data.

    A ``.rrd`` file is not byte-identical between two writes of the same runs: Rerun gives
    every recording, chunk and row a fresh id, stamps the recording's start time and the
    blueprint's ``log_time``, and batches logged rows into chunks as they come. The digest
    covers the decoded content instead: per store (recording, blueprint), entity path,
    timelines and component, the logged cells with their index values, in logging order,
    independent of how rows were grouped into chunks; row and chunk ids and wall-clock columns
    are left out. Floats keep :data:`_DIGEST_BITS` of their mantissa (rounded), so a
    last-bit difference between machines does not change it. Blueprint ids are part of the
    content: :func:`~toolkit.viz.rerun.recording.blueprint` makes them stable.
    """
    from rerun.chunk import RrdReader

    rrd = check_complete(rrd)
    reader = RrdReader(rrd)
    import pyarrow as pa

    cells: dict[tuple, list[list]] = {}
    for store in reader.recordings() + reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            fields = [(f, batch.column(i)) for i, f in enumerate(batch.schema)
                      if f.name not in _WALL_CLOCK_COLUMNS]
            kind = {f.name: (f.metadata or {}).get(b"rerun:kind", b"").decode()
                    for f, _ in fields}
            index = [(f, c) for f, c in fields if kind[f.name] == "index"]
            for f, column in fields:
                if kind[f.name] != "data":
                    continue
                logged = column.is_valid()
                key = (store.kind, chunk.entity_path, tuple(i.name for i, _ in index), f.name,
                       str(f.type))
                cells.setdefault(key, []).append(
                    [c.filter(logged) for _, c in index] + [column.filter(logged)])
    digest = hashlib.sha256(b"toolkit.RecordingDigest/1")
    for key in sorted(cells):
        digest.update(repr(key).encode())
        for parts in zip(*cells[key]):
            _digest_array(digest, pa.concat_arrays(list(parts)))
    return digest.hexdigest()


def _digest_array(digest, array) -> None:
    """Feed an Arrow array's values (nulls, lengths, leaves; floats rounded) into ``digest``."""
    import pyarrow as pa
    import pyarrow.compute as pc

    kind = array.type
    digest.update(f"{kind}:{len(array)}".encode())
    digest.update(np.asarray(array.is_valid(), dtype=np.uint8).tobytes())
    if pa.types.is_floating(kind):
        values = np.asarray(array.fill_null(0).to_numpy(zero_copy_only=False))
        width = values.dtype.itemsize * 8
        if width in _DIGEST_BITS:   # round half up in the mantissa's kept bits
            drop = {64: 52, 32: 23}[width] - _DIGEST_BITS[width]
            unsigned = np.dtype(f"u{width // 8}")
            bits = values.view(unsigned).copy()
            finite = np.isfinite(values)
            half, keep = unsigned.type(1 << (drop - 1)), unsigned.type(~((1 << drop) - 1)
                                                                       % (1 << width))
            bits[finite] = (bits[finite] + half) & keep
            values = bits
        digest.update(values.tobytes())
    elif pa.types.is_boolean(kind):
        digest.update(np.asarray(array.fill_null(False), dtype=np.uint8).tobytes())
    elif pa.types.is_integer(kind) or pa.types.is_temporal(kind):
        if pa.types.is_temporal(kind):
            array = array.cast(pa.int64())
        digest.update(np.asarray(array.fill_null(0).to_numpy(zero_copy_only=False)).tobytes())
    elif pa.types.is_list(kind) or pa.types.is_large_list(kind) \
            or pa.types.is_fixed_size_list(kind):
        lengths = (pc.list_value_length(array).fill_null(0) if len(array)
                   else pa.array([], pa.int64()))
        digest.update(np.asarray(lengths.to_numpy(zero_copy_only=False),
                                 dtype=np.int64).tobytes())
        _digest_array(digest, array.flatten())
    elif pa.types.is_struct(kind):
        for field in array.flatten():
            _digest_array(digest, field)
    else:   # strings, binary, unions: small columns
        digest.update(repr(array.to_pylist()).encode())


def verify(rrd: Path | str, timeout: float | None = None) -> None:
    """Check a recording: whole (:func:`check_complete`: an empty or cut file is refused), then
    ``rerun rrd verify`` within ``timeout`` [s] (default: :func:`verify_timeout` of its size);
    raise RerunError with its output if it fails."""
    rrd = _existing_rrd(rrd)
    size = rrd.stat().st_size
    if size == 0:
        raise RerunError(f"{rrd}: an empty file (0 bytes), not a recording; write it again "
                         "(`toolkit simulate --rerun save`, `toolkit report`)")
    check_complete(rrd)
    timeout = verify_timeout(size) if timeout is None else timeout
    try:
        proc = subprocess.run([str(rerun_executable()), "rrd", "verify", str(rrd)],
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise RerunError(f"{rrd}: rerun rrd verify did not finish within {timeout:.0f} s (the "
                         f"file has {size / 2**20:.0f} MiB); the machine may be busy: try again "
                         "when it is idle") from None
    if proc.returncode != 0:
        raise RerunError(f"{rrd}: rerun rrd verify rejects the file: "
                         f"{(proc.stderr or proc.stdout).strip()[-2000:]}")


def open_viewer(rrd: Path | str) -> int:
    """Open a recording in the native viewer and wait until it is closed; its exit code."""
    rrd = _existing_rrd(rrd)
    if not has_display():
        raise RerunError(f"no display to open the viewer on (DISPLAY/WAYLAND_DISPLAY unset): "
                         f"copy {rrd} to a machine with a display, or take a headless "
                         "screenshot with `toolkit view FILE.rrd --screenshot OUT.png`")
    return subprocess.call([str(rerun_executable()), str(rrd)])


# Run in a child process, so that a driver (Mesa's loads LLVM) never enters this one. Exit 0:
# Vulkan has a device; otherwise the reason on stdout.
_VULKAN_PROBE = r"""
import ctypes, sys
try:
    vk = ctypes.CDLL("libvulkan.so.1")
except OSError:
    sys.exit("the Vulkan loader libvulkan.so.1 is not installed")
class InstanceCreateInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p), ("flags", ctypes.c_uint32),
                ("pApplicationInfo", ctypes.c_void_p), ("enabledLayerCount", ctypes.c_uint32),
                ("ppEnabledLayerNames", ctypes.c_void_p),
                ("enabledExtensionCount", ctypes.c_uint32),
                ("ppEnabledExtensionNames", ctypes.c_void_p)]
instance = ctypes.c_void_p()
code = vk.vkCreateInstance(ctypes.byref(InstanceCreateInfo(1)), None, ctypes.byref(instance))
if code != 0:
    name = {-9: "VK_ERROR_INCOMPATIBLE_DRIVER", -3: "VK_ERROR_INITIALIZATION_FAILED"}
    sys.exit(f"the Vulkan loader finds no driver, {name.get(code, code)}")
count = ctypes.c_uint32(0)
code = vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), None)
vk.vkDestroyInstance(instance, None)
if code != 0 or count.value == 0:
    sys.exit("the Vulkan driver finds no device")
"""

#: Environment variables that change which Vulkan driver the loader finds.
_VULKAN_ENV = ("VK_ICD_FILENAMES", "VK_DRIVER_FILES", "VK_ADD_DRIVER_FILES", "LD_LIBRARY_PATH")


def renderer_problem() -> str | None:
    """Why the headless viewer cannot render here (one line, with what to install), or None.

    On Linux the viewer renders with Vulkan: the check creates a Vulkan instance and counts
    its devices, in a child process and with the environment the viewer gets (so
    ``VK_ICD_FILENAMES=/nonexistent`` hides a driver from both). About 0.1 s; remembered per
    environment. Other systems render with their own API and are not checked.
    """
    if sys.platform != "linux":
        return None
    return _vulkan_problem(tuple(os.environ.get(k) for k in _VULKAN_ENV))


@functools.lru_cache(maxsize=8)
def _vulkan_problem(environment: tuple) -> str | None:
    try:
        probe = subprocess.run([sys.executable, "-c", _VULKAN_PROBE], capture_output=True,
                               text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return None   # a slow driver is still a driver: let the viewer try
    if probe.returncode == 0:
        return None
    lines = (probe.stderr or probe.stdout).strip().splitlines()
    detail = lines[-1] if lines else f"the check exits with code {probe.returncode}"
    return (f"no Vulkan driver for the headless viewer ({detail}); install one, e.g. "
            f"`apt-get install {VULKAN_PACKAGE}`")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


#: How long the headless viewer's start-up notice stays on screen [s] (measured: ~3 s).
STARTUP_NOTICE_SECONDS = 5.0

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _viewer_says(log_file: Path) -> str:
    """What the viewer logged that explains a failure: its panic or errors, else its last lines."""
    try:
        lines = [_ANSI.sub("", line).strip()
                 for line in log_file.read_text(errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [line for line in lines if line]
    telling = [line for line in lines if "panicked at" in line or " ERROR " in line]
    shown = " | ".join(telling or lines[-3:])
    return f"; the viewer says: {shown[:600]}" if shown else ""


def _loading_failed(log_file: Path) -> bool:
    try:
        return "Failed to load" in log_file.read_text(errors="replace")
    except OSError:
        return False


#: Two screenshots show the same picture when they have the same size, at most this fraction of
#: their pixels differs by more than SAME_PICTURE_LEVELS (of 255) in a channel, and the mean
#: difference is below one level. Software renderers differ between machines by single pixels
#: at edges; a changed curve, layout or text changes thousands.
SAME_PICTURE_PIXELS = 1e-3
SAME_PICTURE_LEVELS = 24


def same_picture(a: bytes, b: bytes) -> bool:
    """True if the PNG images ``a`` and ``b`` show the same picture up to renderer noise."""
    from PIL import Image, UnidentifiedImageError

    try:
        pa_, pb_ = (np.asarray(Image.open(io.BytesIO(x)).convert("RGB"), dtype=np.int16)
                    for x in (a, b))
    except (UnidentifiedImageError, OSError, ValueError):
        return False
    if pa_.shape != pb_.shape:
        return False
    diff = np.abs(pa_ - pb_)
    return bool((diff.max(axis=2) > SAME_PICTURE_LEVELS).mean() <= SAME_PICTURE_PIXELS
                and diff.mean() < 1.0)


def screenshot(rrd: Path | str, png: Path | str, *, size: tuple[int, int] = (1600, 900),
               timeout: float = 120.0, like: Path | str | None = None) -> Path:
    """Render a recording in the real viewer, headless, and save a PNG (atomic). Returns it.

    Checks first that the file is a complete recording (:func:`check_complete`) and that the
    viewer can render here (:func:`renderer_problem`; :class:`NoRendererError` if not). Then
    starts ``rerun --headless`` on a free port with the file, waits until the viewer reports
    the recording loaded, and asks it for a screenshot. (``rerun --screenshot-to`` alone fires
    before the chunks of a multi-megabyte recording have arrived and shows empty plots.) Needs
    a Vulkan driver; without a GPU, Mesa's software one (Debian: ``mesa-vulkan-drivers``).
    ``size`` is the window size in logical points; ``timeout`` bounds the whole job [s]. If
    ``like`` is a PNG showing the same picture (:func:`same_picture`), its bytes are written,
    so a regenerated picture changes only when what it shows changes, not with the renderer's
    last bits on another machine.
    """
    # The viewer-control client is experimental in rerun 0.41: loaded only for screenshots.
    from rerun.experimental import ViewerClient

    rrd = check_complete(rrd).resolve()
    png = Path(png)
    writable_dir(png.parent, RerunError, "--screenshot")   # before the viewer renders, not after
    problem = renderer_problem()
    if problem:
        raise NoRendererError(f"{rrd}: no screenshot: {problem}", problem)
    port = _free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with tempfile.TemporaryDirectory(prefix="toolkit-viewer-") as tmp:
        log_file = Path(tmp) / "viewer.log"
        with open(log_file, "w") as log:
            viewer = subprocess.Popen(
                [str(rerun_executable()), "--headless", "--port", str(port),
                 "--hide-welcome-screen", "--window-size", f"{size[0]}x{size[1]}", str(rrd)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        try:
            frame = _capture(viewer, ViewerClient, url, rrd, log_file, timeout)
        finally:
            viewer.terminate()
            try:
                viewer.wait(timeout=10)
            except subprocess.TimeoutExpired:
                viewer.kill()
                viewer.wait()
    if like is not None and Path(like).is_file():
        previous = Path(like).read_bytes()
        if same_picture(frame, previous):
            frame = previous
    atomic_write(png, frame)
    return png


def _capture(viewer: subprocess.Popen, client_type, url: str, rrd: Path, log_file: Path,
             timeout: float) -> bytes:
    """The PNG bytes of the loaded, fully painted viewer; RerunError naming what went wrong."""
    deadline = time.monotonic() + timeout

    def fail(why: str) -> RerunError:
        return RerunError(f"{rrd}: no screenshot: {why}{_viewer_says(log_file)}")

    def stopped() -> RerunError | None:
        try:
            code = viewer.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            return None
        return fail(f"the headless viewer stopped (exit code {code})")

    while not viewer_listening(url):
        if viewer.poll() is not None:
            raise fail(f"the headless viewer stopped (exit code {viewer.returncode})")
        if time.monotonic() > deadline:
            raise fail(f"the headless viewer did not start within {timeout:g} s")
        time.sleep(0.05)
    try:
        client = client_type(url)
        while True:
            state = client.get_state()
            if state.recordings and all(r.timelines for r in state.recordings) \
                    and not state.loading:
                break
            if _loading_failed(log_file):
                raise fail("the viewer cannot load the recording")
            if time.monotonic() > deadline:
                raise fail(f"the recording did not finish loading within {timeout:g} s")
            time.sleep(0.1)
        # The viewer paints progressively (plots fill in) and shows a start-up notice that
        # stays a few seconds before it fades: wait out the notice, then until two consecutive
        # frames agree, so the picture is the same from run to run. The notice is counted from
        # the first painted frame: on a busy machine that comes seconds after the recording
        # is loaded (seen: a notice still in the picture when counted from the loading).
        frame, previous = client.take_screenshot(), None
        notice_gone = time.monotonic() + STARTUP_NOTICE_SECONDS
        while (frame != previous or time.monotonic() < notice_gone) \
                and time.monotonic() < deadline:
            time.sleep(0.3)
            frame, previous = client.take_screenshot(), frame
        broken = [f"{view.name}: {r.summary}" for view in client.get_state().views
                  for r in view.reports if r.severity == "error"]
    except (OSError, RuntimeError) as exc:
        # The control connection broke: the viewer died under it (a panic while rendering),
        # which is a viewer failure, never a disk problem.
        raise (stopped() or fail(f"the viewer's control connection failed ({exc})")) from None
    if not frame:
        raise fail("the viewer returned an empty image")
    if broken:
        raise RerunError(f"{rrd}: the viewer cannot draw {'; '.join(broken)}")
    return frame
