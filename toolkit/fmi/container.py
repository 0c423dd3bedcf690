"""Co-Simulation FMUs packed into one container FMU by ``fmucontainer`` (fmu-manipulation-toolbox,
a co-simulation master in C): :func:`pack_container`."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from toolkit.errors import FmiError
from toolkit.fmi.participants import _check_participant_name, _finite_value
from toolkit.names import did_you_mean
from toolkit.paths import atomic_write, build_dir


@dataclass(frozen=True)
class ContainerBuild:
    """A container FMU built by fmucontainer: the archive, its description (CSV), its log, the
    step order of its FMUs and whether it steps them in sequence (else in parallel)."""

    path: Path
    description: Path
    log: str
    order: tuple[str, ...]
    sequential: bool


def _fmucontainer_command() -> list[str]:
    try:
        import fmu_manipulation_toolbox  # noqa: F401
    except ImportError:
        raise FmiError("packing a container needs fmu-manipulation-toolbox, the toolkit's "
                       "'container' extra: pip install 'toolkit[container]' (in a checkout: "
                       "pip install -e '.[container]')") from None
    return [sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmucontainer"]


def pack_container(fmus: Sequence[tuple[str, Path | str]], *, links: Sequence[tuple[str, str]],
                   outputs: Mapping[str, str], start: Mapping[str, float] | None = None,
                   step_size: float, fmi_version: int, out: Path | str,
                   sequential: bool = True) -> ContainerBuild:
    """Pack Co-Simulation FMUs into one container FMU with ``fmucontainer``; write it to ``out``.

    ``fmus`` are ``(name, path)`` pairs; in sequential mode the container steps them in this
    order, each after the outputs of the previous ones were propagated (the default, parallel
    mode steps all of them with the outputs of the previous step: a one-step delay on every
    link). ``links`` are ``("a.output", "b.input")`` pairs, ``outputs`` maps an exposed container
    output name to ``"a.variable"``, ``start`` sets ``{"a.variable": value}`` before
    initialization. ``step_size`` [s] is the container's internal step; ``fmi_version`` (2 or 3)
    its interface. Only explicit links, inputs and outputs are created. Any error the tool logs
    fails the build (:class:`FmiError` quoting its log).
    """
    from toolkit.fmi.export import check_fmi_version

    fmi_version = check_fmi_version(fmi_version, "container FMI version")
    step_size = _finite_value("container step_size", step_size)
    known = {}
    for name, path in fmus:
        _check_participant_name(name)
        if name in known:
            raise FmiError(f"container: FMU name {name!r} is given twice")
        if not Path(path).is_file():
            raise FmiError(f"container: FMU {name!r}: {path} does not exist")
        known[name] = Path(path)

    def split(text: str, where: str) -> tuple[str, str]:
        fmu, _, var = str(text).partition(".")
        if fmu not in known or not var:
            raise FmiError(f"container {where} {text!r}: write 'fmu.variable' with fmu one of "
                           f"{', '.join(known)}" + did_you_mean(fmu, known))
        return f"{fmu}.fmu", var

    rows = ["rule;from_fmu;from_port;to_fmu;to_port"]
    rows += [f"FMU;{name}.fmu;;;" for name in known]
    for src, dst in links:
        a, b = split(src, "link"), split(dst, "link")
        rows.append(f"LINK;{a[0]};{a[1]};{b[0]};{b[1]}")
    for exposed, src in outputs.items():
        a = split(src, "output")
        rows.append(f"OUTPUT;{a[0]};{a[1]};;{exposed}")
    for key, value in (start or {}).items():
        a = split(key, "start value")
        rows.append(f"START;{a[0]};{a[1]};{_finite_value(f'start value {key}', value)!r};")
    out = Path(out)
    work = build_dir() / "cosim" / "container" / out.stem
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    for name, path in known.items():
        shutil.copyfile(path, work / f"{name}.fmu")
    description = work / f"{out.stem}.csv"
    description.write_text("\n".join(rows) + "\n", encoding="utf-8")
    argv = _fmucontainer_command() + [
        "-container", f"{description.name}:{step_size!r}", "-fmi", str(fmi_version),
        "-fmu-directory", str(work), "-no-auto-input", "-no-auto-link", "-no-auto-output"]
    if sequential:
        argv.append("-sequential")
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=work)
    log = (proc.stdout + proc.stderr).strip()
    built = work / f"{out.stem}.fmu"
    errors = [line for line in log.splitlines()
              if re.match(r"^\s*(ERROR|CRITICAL|FATAL)\b", line)]
    if proc.returncode != 0 or errors or not built.is_file():
        raise FmiError(f"fmucontainer could not pack {', '.join(known)} (exit {proc.returncode})"
                       f"; description {description}; its log:\n"
                       + "\n".join((errors or log.splitlines())[-20:]))
    atomic_write(out, built.read_bytes())
    kept = out.with_suffix(".csv")
    atomic_write(kept, description.read_bytes())
    return ContainerBuild(out, kept, log, tuple(known), sequential)


__all__ = ["pack_container", "ContainerBuild"]
