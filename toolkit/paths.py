"""Where the toolkit writes generated artefacts."""

from __future__ import annotations

import os
from pathlib import Path


def build_dir() -> Path:
    """Root of all generated artefacts: ``$TOOLKIT_BUILD_DIR`` or ``./build``."""
    return Path(os.environ.get("TOOLKIT_BUILD_DIR") or Path.cwd() / "build")


def writable_dir(path: Path | str, error: type[Exception], option: str = "--out") -> Path:
    """Create the folder ``path`` if needed and check that files can be written in it.

    Called before a long run, so an unusable output folder fails in a second, not after the
    computation. ``error`` (a ToolkitError subclass) names the folder and ``option``.
    """
    import tempfile

    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if path.exists() and not path.is_dir():
            reason = "it is a file, not a folder"
        raise error(f"cannot write into the output folder {path}: {reason}; choose a "
                    f"writable folder with {option}") from None
    return path


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: never half written."""
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        # mkstemp creates 0600; give the file the mode a plain open() would (0666 & ~umask)
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_if_changed(path: Path, data: bytes) -> bool:
    """:func:`atomic_write` ``data`` unless ``path`` already holds exactly it (keeps mtimes and
    build caches stable). Returns whether the file was written."""
    path = Path(path)
    if path.exists() and path.read_bytes() == data:
        return False
    atomic_write(path, data)
    return True


def current_umask() -> int:
    """The process umask (read without changing it for longer than the call)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def safe_file_name(name: str, fallback: str = "run") -> str:
    """``name`` as one file name: path separators and other unsafe characters become ``_`` and
    leading dots are dropped (``../../escape`` -> ``escape``), so it can neither leave its
    folder nor become a hidden file. Dots inside are kept (``E4.v2``)."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name))
    return safe.lstrip("._") or fallback


class FileSet:
    """The files of one run (``<stem>.npz``, ``.csv``, ``.rrd``, ...), written aside under
    temporary names and published together by :meth:`publish`: a folder holds the whole old set
    or the whole new one, never a mix. Ctrl-C during publishing is held until the set is in
    place; a failure before it (an exception, Ctrl-C, a full disk) removes every file written
    aside (``with FileSet(stem) as files: ...``)::

        with FileSet(out / "msd_default") as files:
            result.save(files.aside(".npz"))
            result.to_csv(files.aside(".csv"))
            written = files.publish()
    """

    def __init__(self, stem: Path | str):
        import uuid

        self.stem = Path(stem)
        self._token = uuid.uuid4().hex[:12]
        self._staged: dict[Path, Path] = {}   # final path -> the file written aside

    def path(self, suffix: str) -> Path:
        """The final path of the file ``<stem><suffix>`` (the whole stem kept: ``E4.v2``)."""
        return self.stem.with_name(self.stem.name + suffix)

    def aside(self, suffix: str) -> Path:
        """A hidden temporary path beside the folder's files, ending in ``suffix``, to write
        ``<stem><suffix>`` to; :meth:`publish` moves it into place."""
        tmp = self.stem.with_name(f".{self.stem.name}{suffix}.{self._token}{suffix}")
        self._staged[self.path(suffix)] = tmp
        return tmp

    def adopt(self, written: Path | str, suffix: str) -> None:
        """Publish the file ``written`` (a temporary one of another writer) as
        ``<stem><suffix>``."""
        self._staged[self.path(suffix)] = Path(written)

    def discard(self) -> None:
        """Remove every file written aside (the published set, old or new, stays)."""
        for tmp in self._staged.values():
            Path(tmp).unlink(missing_ok=True)
        self._staged.clear()

    def publish(self) -> list[Path]:
        """Rename every file written aside to its final name, Ctrl-C held until all are;
        returns the final paths in the order they were staged."""
        import signal
        import threading

        missing = [str(tmp) for tmp in self._staged.values() if not Path(tmp).is_file()]
        if missing:
            self.discard()
            raise FileNotFoundError(f"{missing[0]} was not written; nothing was published")
        held: list[int] = []
        # Only the main thread can hold Ctrl-C, and only over a handler Python installed.
        previous = signal.getsignal(signal.SIGINT) \
            if threading.current_thread() is threading.main_thread() else None
        if previous is not None:
            signal.signal(signal.SIGINT, lambda sig, frame: held.append(sig))
        try:
            for final, tmp in self._staged.items():
                os.replace(tmp, final)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        finals = list(self._staged)
        self._staged.clear()
        if held:
            raise KeyboardInterrupt("the run's files were all written: " +
                                    ", ".join(str(p) for p in finals))
        return finals

    def __enter__(self) -> "FileSet":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.discard()
