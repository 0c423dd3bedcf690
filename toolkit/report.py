"""Reports as folders of files: a markdown document builder, check results, atomic publishing.

Generic: nothing here knows a model. A report is a folder (``paper-reproduction.md``, figures,
tables) built in a staging folder beside its destination and swapped into place only when it is
complete and every link of its markdown files resolves, so a failed or interrupted run leaves the
previous report untouched::

    with ReportFolder("reports") as folder:            # folder.path: the staging folder
        doc = Document(folder.path / "report.md", title="Reproduction")
        doc.heading("Results")
        doc.figure(folder.path / "figures" / "x.png", "Fig. 2: x(t)")
        doc.checks([Check("B1", "e_ss halves", PASS, "0.1 ≤ 0.5·0.4")])
        doc.write()
        write_json(folder.path / "metrics.json", {"runs": ...})
    # now reports/ holds the new files; the old ones are gone

Tables are written as CSV and JSON with deterministic text (insertion order, every float rounded
to :data:`SIGNIFICANT_DIGITS`), so the same numbers give byte-identical files on every machine;
:func:`compare_numbers` compares two such JSON trees within a tolerance.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from toolkit.errors import ReportError
from toolkit.paths import atomic_write, current_umask

#: Statuses of a check: it held, it did not, the test suite checks it (not re-evaluated by the
#: report), or it cannot be evaluated on this run (e.g. a metric undefined on a shortened run).
PASS, FAIL, TESTED, NOT_EVALUATED = "PASS", "FAIL", "TESTED", "N/A"
STATUSES = (PASS, FAIL, TESTED, NOT_EVALUATED)

#: Name of the marker file that identifies a folder written by :class:`ReportFolder`.
MARKER_NAME = ".toolkit-report"


# ------------------------------------------------------------------------------------ checks
@dataclass(frozen=True)
class Check:
    """One acceptance check: ``id`` (e.g. ``"B1"``), what it ``claims``, its ``status``, the
    numbers it rests on (``detail``, markdown), an ``explanation`` (why it failed, or how it is
    checked) and ``values``: the JSON-ready numbers behind it."""

    id: str
    claim: str
    status: str
    detail: str = ""
    explanation: str = ""
    values: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ReportError(f"check {self.id}: status {self.status!r} is not one of "
                              f"{', '.join(STATUSES)}")

    @property
    def passed(self) -> bool:
        return self.status == PASS

    def as_json(self) -> dict:
        """The check as a JSON-ready dict (id, status, values)."""
        return {"status": self.status, "values": dict(self.values)}


def status_of(condition: bool | None) -> str:
    """PASS for True, FAIL for False, N/A for None (a condition that could not be evaluated)."""
    if condition is None:
        return NOT_EVALUATED
    return PASS if condition else FAIL


def tally(checks: Iterable[Check]) -> dict[str, int]:
    """How many checks have each status, in :data:`STATUSES` order."""
    counts = dict.fromkeys(STATUSES, 0)
    for check in checks:
        counts[check.status] += 1
    return counts


def tally_text(checks: Sequence[Check]) -> str:
    """``"7 PASS, 1 FAIL, 2 TESTED"`` (statuses that occur, in order)."""
    return ", ".join(f"{n} {status}" for status, n in tally(checks).items() if n)


# ---------------------------------------------------------------------------------- markdown
def escape_cell(text: str) -> str:
    """Text safe inside a markdown table cell (pipes escaped, newlines as spaces)."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]],
                   align: Sequence[str] | None = None) -> str:
    """A markdown table; ``align`` per column is ``"l"``, ``"r"`` or ``"c"`` (default left)."""
    header = [escape_cell(h) for h in header]
    marks = {"l": " --- ", "r": " ---: ", "c": " :---: "}
    align = list(align or ["l"] * len(header))
    if len(align) != len(header) or any(a not in marks for a in align):
        raise ReportError(f"markdown table: give one alignment of l, r, c per column "
                          f"({len(header)} columns), got {align!r}")
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(marks[a] for a in align) + "|"]
    for i, row in enumerate(rows):
        cells = [escape_cell(c) for c in row]
        if len(cells) != len(header):
            raise ReportError(f"markdown table row {i + 1} has {len(cells)} cells for "
                              f"{len(header)} columns: {cells!r}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


class Document:
    """A markdown document built block by block; links are relative to the document's folder.

    ``path`` is where :meth:`write` puts it (inside the staging folder of a :class:`ReportFolder`
    for a report). Figures and file links take real paths and must exist when added, so a report
    cannot link to a file it did not write.
    """

    def __init__(self, path: Path | str, title: str):
        self.path = Path(path)
        self._blocks: list[str] = [f"# {title}\n"]

    # ------------------------------------------------------------------------------ blocks
    def heading(self, text: str, level: int = 2) -> None:
        """A heading of ``level`` 2–6 (the title is level 1)."""
        if not 2 <= level <= 6:
            raise ReportError(f"heading {text!r}: level {level} must be 2 to 6")
        self._blocks.append(f"{'#' * level} {text}\n")

    def paragraph(self, text: str) -> None:
        """A paragraph of markdown text."""
        self._blocks.append(text.strip() + "\n")

    def bullets(self, items: Iterable[str]) -> None:
        """A bullet list, one markdown item each."""
        lines = [f"* {item.strip()}" for item in items]
        if lines:
            self._blocks.append("\n".join(lines) + "\n")

    def table(self, header: Sequence[str], rows: Iterable[Sequence[Any]],
              align: Sequence[str] | None = None) -> None:
        """A table (see :func:`markdown_table`)."""
        self._blocks.append(markdown_table(header, rows, align))

    def raw(self, markdown: str) -> None:
        """A block of markdown as given (e.g. a :func:`toolkit.metrics.metrics_table`)."""
        self._blocks.append(markdown.rstrip() + "\n")

    def link(self, target: Path | str, text: str | None = None) -> str:
        """Markdown for a link to an existing file, relative to the document (not added)."""
        return f"[{text or Path(target).name}]({self.relative(target)})"

    def relative(self, target: Path | str) -> str:
        """The POSIX path of ``target`` relative to the document's folder; it must exist."""
        target = Path(target)
        if not target.exists():
            raise ReportError(f"{self.path.name}: cannot link to {target}: no such file; write "
                              "it before linking it")
        return Path(os.path.relpath(target.resolve(), self.path.parent.resolve())).as_posix()

    def figure(self, image: Path | str, caption: str, alt: str | None = None,
               extra: Sequence[Path] = ()) -> None:
        """An image with its caption in italics underneath; ``extra`` files (e.g. the SVG of
        the same figure) are linked after the caption."""
        more = "".join(f" ({self.link(p, p.suffix.lstrip('.').upper())})" for p in map(Path, extra))
        self._blocks.append(f"![{alt or caption}]({self.relative(image)})\n\n*{caption.strip()}*"
                            f"{more}\n")

    def checks(self, checks: Sequence[Check], explain_statuses: Sequence[str] = (FAIL,)) -> None:
        """A table of checks (id, status, claim, numbers), then the explanation of every check
        whose status is in ``explain_statuses`` as a bullet list."""
        self.table(["check", "status", "criterion", "numbers"],
                   [(c.id, f"**{c.status}**", c.claim, c.detail) for c in checks])
        # checks that fail for the same reason share one note
        shared: dict[str, list[Check]] = {}
        for c in checks:
            if c.status in explain_statuses and c.explanation:
                shared.setdefault(c.explanation, []).append(c)
        self.bullets(f"**{', '.join(c.id for c in group)} "
                     f"{'/'.join(dict.fromkeys(c.status for c in group))}.** {text}"
                     for text, group in shared.items())

    # ------------------------------------------------------------------------------- output
    def text(self) -> str:
        """The document as markdown text (blocks separated by blank lines)."""
        return "\n".join(self._blocks)

    def write(self) -> Path:
        """Write the document atomically; returns its path."""
        atomic_write(self.path, self.text().encode("utf-8"))
        return self.path


# link text may hold escapes and balanced brackets one level deep ("ρ_min [m]")
_LINK = re.compile(r"!?\[(?:[^\[\]\\]|\\.|\[[^\[\]]*\])*\]"
                   r"\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def markdown_links(text: str) -> list[str]:
    """Targets of the inline links and images of a markdown text, in order (code spans and
    fenced code blocks are ignored)."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    return [m.group(1) for m in _LINK.finditer(text)]


def broken_links(markdown_file: Path | str) -> list[str]:
    """Local link targets of a markdown file that do not exist (URLs and anchors are skipped)."""
    markdown_file = Path(markdown_file)
    missing = []
    for target in markdown_links(markdown_file.read_text(encoding="utf-8")):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue
        local = target.split("#", 1)[0]
        if not (markdown_file.parent / local).exists():
            missing.append(target)
    return missing


# ------------------------------------------------------------------------------------ tables
#: Significant digits of every float a table file holds (JSON, CSV). Reports print at most four,
#: so six keep two guard digits. Full precision would not be reproducible: the same run on
#: another machine differs in the last bit of a few values (measured on this project's report:
#: 4 of 1738 values, by 2e-16 relative), and at six digits such a difference changes the
#: written text only for a value within 1e-16 of a rounding boundary (about once in 1e10).
SIGNIFICANT_DIGITS = 6


def rounded(value: float, digits: int | None = SIGNIFICANT_DIGITS) -> float:
    """``value`` rounded to ``digits`` significant digits (None: unchanged; so are NaN, ±inf)."""
    if digits is None or not math.isfinite(value) or value == 0.0:
        return value
    return float(f"{value:.{digits - 1}e}")


def _json_ready(value: Any, digits: int | None = SIGNIFICANT_DIGITS) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v, digits) for v in value]
    if hasattr(value, "item") and callable(value.item):   # numpy scalars
        value = value.item()
    if isinstance(value, float):
        return rounded(value, digits)
    return value


def json_text(data: Mapping[str, Any], digits: int | None = SIGNIFICANT_DIGITS) -> str:
    """Deterministic JSON text: insertion order, indent 1, floats rounded to ``digits``
    significant digits (None: full precision) and written in their shortest form.

    Non-finite numbers are written as ``NaN``/``Infinity`` (Python's :mod:`json` reads them
    back; an undefined metric is ``NaN``, a settling time that never happens ``Infinity``).
    """
    return json.dumps(_json_ready(data, digits), indent=1, ensure_ascii=False) + "\n"


def write_json(path: Path | str, data: Mapping[str, Any],
               digits: int | None = SIGNIFICANT_DIGITS) -> Path:
    """Write :func:`json_text` of ``data`` atomically; returns the path."""
    path = Path(path)
    atomic_write(path, json_text(data, digits).encode("utf-8"))
    return path


def _csv_cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else
                                                          ("inf" if value > 0 else "-inf"))
    return "" if value is None else str(value)


def csv_text(columns: Sequence[str], rows: Iterable[Mapping[str, Any]],
             digits: int | None = SIGNIFICANT_DIGITS) -> str:
    """CSV text with a header row; each row a mapping (a missing key is an empty cell).
    Floats are rounded to ``digits`` significant digits, as in :func:`json_text`."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        unknown = set(row) - set(columns)
        if unknown:
            raise ReportError(f"CSV row has columns {sorted(unknown)} that the header lacks")
        writer.writerow([_csv_cell(_json_ready(row.get(c), digits)) for c in columns])
    return buffer.getvalue()


def write_csv(path: Path | str, columns: Sequence[str], rows: Iterable[Mapping[str, Any]],
              digits: int | None = SIGNIFICANT_DIGITS) -> Path:
    """Write :func:`csv_text` atomically; returns the path."""
    path = Path(path)
    atomic_write(path, csv_text(columns, rows, digits).encode("utf-8"))
    return path


def compare_numbers(fresh: Any, committed: Any, *, rtol: float = 1e-9, atol: float = 1e-12,
                    where: str = "") -> list[str]:
    """Differences between two JSON trees, one line each; numbers agree within
    |a − b| ≤ atol + rtol·|b| (NaN equals NaN, infinities must match), everything else exactly.
    An empty list means the trees agree."""
    label = where or "(root)"
    if isinstance(committed, Mapping) and isinstance(fresh, Mapping):
        problems = []
        for key in committed:
            if key not in fresh:
                problems.append(f"{where}/{key}: missing from the fresh result")
        for key in fresh:
            if key not in committed:
                problems.append(f"{where}/{key}: new, not in the committed result")
            else:
                problems += compare_numbers(fresh[key], committed[key], rtol=rtol, atol=atol,
                                            where=f"{where}/{key}")
        return problems
    if isinstance(committed, list) and isinstance(fresh, list):
        if len(fresh) != len(committed):
            return [f"{label}: {len(fresh)} items, committed {len(committed)}"]
        problems = []
        for i, (a, b) in enumerate(zip(fresh, committed)):
            problems += compare_numbers(a, b, rtol=rtol, atol=atol, where=f"{where}[{i}]")
        return problems
    numbers = (int, float)
    if (isinstance(fresh, numbers) and isinstance(committed, numbers)
            and not isinstance(fresh, bool) and not isinstance(committed, bool)):
        a, b = float(fresh), float(committed)
        if math.isnan(a) and math.isnan(b):
            return []
        if math.isinf(a) or math.isinf(b):
            return [] if a == b else [f"{label}: {a!r}, committed {b!r}"]
        if abs(a - b) <= atol + rtol * abs(b):
            return []
        return [f"{label}: {a!r}, committed {b!r} (difference {a - b:.3g})"]
    return [] if fresh == committed else [f"{label}: {fresh!r}, committed {committed!r}"]


# ----------------------------------------------------------------------------- publishing
def check_destination(destination: Path | str) -> Path:
    """The absolute report folder, after checking that a report may be written there.

    A folder is acceptable if it does not exist, is empty, or carries the marker of an earlier
    report; anything else raises :class:`ReportError` (call it before a long computation).
    """
    dest = Path(destination).absolute()
    if dest.exists() and not dest.is_dir():
        raise ReportError(f"report folder {dest} is a file; give a folder with --out")
    if dest.is_dir() and any(dest.iterdir()) and not (dest / MARKER_NAME).is_file():
        raise ReportError(
            f"report folder {dest} holds files that no report wrote (no {MARKER_NAME} "
            "marker); choose an empty or new folder with --out, or delete it first")
    return dest


class ReportFolder:
    """Build a report folder in a staging folder and swap it into ``destination`` on success.

    Use as a context manager. On a clean exit every markdown file in the staging folder is
    checked for broken links (:class:`ReportError` if any), a marker file is added, and the
    folder replaces ``destination`` by two renames; on an exception (or Ctrl-C) the staging
    folder is deleted and ``destination`` is left as it was. An existing, non-empty
    ``destination`` is only replaced if it carries the marker of an earlier report, so a typo in
    ``--out`` cannot wipe an unrelated folder.
    """

    def __init__(self, destination: Path | str):
        self.destination = check_destination(destination)
        self.path: Path | None = None

    def __enter__(self) -> "ReportFolder":
        parent = self.destination.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.path = Path(tempfile.mkdtemp(dir=parent, prefix=f".{self.destination.name}.new-"))
        except OSError as exc:
            raise ReportError(f"cannot create a staging folder in {parent}: {exc.strerror}; "
                              "choose a writable --out") from None
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        try:
            self._publish()
        except BaseException:
            shutil.rmtree(self.path, ignore_errors=True)
            raise

    def _publish(self) -> None:
        staging = self.path
        for md in sorted(staging.rglob("*.md")):
            missing = broken_links(md)
            if missing:
                raise ReportError(f"{md.relative_to(staging)}: links to missing files "
                                  f"{', '.join(missing)}; the report was not published")
        written = sorted(str(f.relative_to(staging)) for f in staging.rglob("*") if f.is_file())
        dest = check_destination(self.destination)   # it may have changed in the meantime
        self._keep_foreign_files(dest, staging)
        (staging / MARKER_NAME).write_text(
            "This folder is written by `toolkit report`; running it again replaces the files "
            "listed below and keeps every other file.\n" + "".join(f"{w}\n" for w in written),
            encoding="utf-8")
        os.chmod(staging, 0o777 & ~current_umask())   # mkdtemp made it 0700
        old = None
        if dest.exists():
            old = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}.old-"))
            os.replace(dest, old / dest.name)
        try:
            os.replace(staging, dest)
        except OSError:
            if old is not None:
                os.replace(old / dest.name, dest)   # put the previous report back
                old.rmdir()
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


    @staticmethod
    def _keep_foreign_files(dest: Path, staging: Path) -> None:
        """Copy into ``staging`` the files of ``dest`` that no report wrote (e.g. benchmarks.md).

        The marker lists the files the previous report wrote; everything else in the folder is
        someone else's and survives the swap (unless the new report writes a file of that name).
        """
        marker = dest / MARKER_NAME
        if not marker.is_file():
            return
        owned = set(marker.read_text(encoding="utf-8").splitlines()[1:]) | {MARKER_NAME}
        for f in sorted(dest.rglob("*")):
            rel = f.relative_to(dest)
            if f.is_file() and str(rel) not in owned and not (staging / rel).exists():
                (staging / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, staging / rel)
