"""The build of a finalized model: generated C of every Function, the compiled shared library,
its FMI 2.0 and 3.0 FMUs and a ``manifest.json`` describing them (:func:`build_model`).

Used by ``toolkit build`` (:mod:`toolkit.commands.build`) and by any package that builds its
own models (the wheeled robot's ``build-plant``); files are staged and moved into place only
when everything succeeded.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

from toolkit import __version__
from toolkit.codegen import compile_shared, find_compiler, generate_c
from toolkit.errors import CodegenError, ToolkitWarning
from toolkit.model import FinalizedModel, Variable
from toolkit.paths import atomic_write

MANIFEST_NAME = "manifest.json"
#: The model is written as an FMU of each of these FMI versions.
FMI_VERSIONS = (2, 3)
MANIFEST_FORMAT = "toolkit.ModelBuild/1"


def sha256_of(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _bound(value: float) -> float | None:
    # JSON has no infinity: an absent bound is written as null.
    return None if math.isinf(value) else value


def describe_variable(var: Variable, value: float | None = None) -> dict:
    """A JSON-ready description of one model variable (``value`` for parameters)."""
    entry = {"name": var.name, "index": var.index, "unit": var.unit,
             "description": var.description}
    if var.kind == "parameter":
        entry["value"] = value
    elif var.kind in ("state", "input"):
        entry["start"] = var.start
    if var.kind != "output":
        entry["min"], entry["max"] = _bound(var.min), _bound(var.max)
    return entry


def describe_model(plant: FinalizedModel) -> dict:
    """Variables (states, inputs, outputs, parameters) and Functions of a finalized model."""
    values = plant.parameter_values()
    functions = []
    for kind, fn in plant.functions().items():
        functions.append({
            "kind": kind,
            "name": fn.name(),
            "inputs": [{"name": fn.name_in(i), "size": [fn.size1_in(i), fn.size2_in(i)]}
                       for i in range(fn.n_in())],
            "outputs": [{"name": fn.name_out(i), "size": [fn.size1_out(i), fn.size2_out(i)]}
                        for i in range(fn.n_out())],
        })
    return {
        "variables": {
            "states": [describe_variable(v) for v in plant.states],
            "inputs": [describe_variable(v) for v in plant.inputs],
            "outputs": [describe_variable(v) for v in plant.outputs],
            "parameters": [describe_variable(v, values[n]) for n, v in plant.parameters.items()],
        },
        "functions": functions,
    }


def collect_warnings(make: Callable[[], FinalizedModel]) -> tuple[FinalizedModel, list[str]]:
    """``make()``, with the :class:`ToolkitWarning` messages it raised collected (not printed);
    other warnings pass through."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ToolkitWarning)
        plant = make()
    notes = []
    for w in caught:
        if issubclass(w.category, ToolkitWarning):
            notes.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return plant, notes


@dataclass
class ModelBuild:
    """The result of :func:`build_model`: the model, where its artefacts are, the manifest.

    ``timings`` holds seconds per stage (model, codegen, compile, fmu); they are printed, not
    put in the manifest, so that two identical builds give manifests that differ only in
    ``cache_hit``.
    """

    plant: FinalizedModel
    out_dir: Path
    manifest: dict
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def manifest_path(self) -> Path:
        return self.out_dir / MANIFEST_NAME

    def artefact(self, kind: str) -> dict:
        """The manifest entry of the first artefact of ``kind`` (e.g. ``"shared_library"``)."""
        for entry in self.manifest["artefacts"]:
            if entry["kind"] == kind:
                return entry
        raise KeyError(kind)

    def add_artefact(self, kind: str, path: Path, **details) -> dict:
        """Record a file in the manifest (path relative to ``out_dir`` when inside it)."""
        path = Path(path)
        try:
            shown = str(path.resolve().relative_to(self.out_dir.resolve()))
        except ValueError:
            shown = str(path.resolve())
        entry = {"kind": kind, "path": shown, "sha256": sha256_of(path),
                 "bytes": path.stat().st_size, **details}
        self.manifest["artefacts"].append(entry)
        return entry

    def write_manifest(self) -> Path:
        """Write ``manifest.json`` atomically; returns its path."""
        text = json.dumps(self.manifest, indent=2, ensure_ascii=False) + "\n"
        atomic_write(self.manifest_path, text.encode("utf-8"))
        return self.manifest_path


def build_model(plant: FinalizedModel, out_dir: Path | str, *, cc: str | None = None,
                head: Mapping | None = None, notes: list[str] | None = None,
                timings: dict[str, float] | None = None,
                manifest_format: str = MANIFEST_FORMAT) -> ModelBuild:
    """Generate C for every Function of ``plant``, compile it (cached), export its FMUs, and
    write them and ``manifest.json`` into ``out_dir``.

    ``head`` are the manifest's entries after the format and version (``model``,
    ``parameter_set``, ...), ``notes`` the warnings raised while building the model. The
    compiler is checked before anything is written; files are staged and moved into place only
    when the build succeeded, so a failed build leaves no half-written artefact (and no new
    folder).
    """
    from toolkit.fmi.export import export_fmu

    timings = dict(timings or {})
    notes = list(notes or [])
    compiler = find_compiler(cc)
    out = Path(out_dir)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CodegenError(f"cannot create output folder {out}: {exc.strerror}; choose another "
                           "--out") from None
    staging = Path(tempfile.mkdtemp(dir=out, prefix=".staging-"))
    try:
        t0 = time.perf_counter()
        code = generate_c(list(plant.functions().values()), plant.name, staging)
        timings["codegen"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        lib = compile_shared([code.c_file], plant.name, cc=cc)
        timings["compile"] = time.perf_counter() - t0
        c_file, h_file = out / code.c_file.name, out / code.h_file.name
        lib_file = out / lib.path.name
        t0 = time.perf_counter()
        fmus = {v: export_fmu(plant, v, staging / "fmu", cc=cc) for v in FMI_VERSIONS}
        timings["fmu"] = time.perf_counter() - t0
        os.replace(code.c_file, c_file)
        os.replace(code.h_file, h_file)
        atomic_write(lib_file, lib.path.read_bytes())
        fmu_files = {}
        for v, f in fmus.items():
            fmu_files[v] = out / f.name
            os.replace(f, fmu_files[v])
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    shutil.rmtree(staging, ignore_errors=True)

    manifest = {
        "format": manifest_format,
        "toolkit_version": __version__,
        **(head or {}),
        "warnings": notes,
        **describe_model(plant),
        "compiler": {"command": compiler, "identity": lib.compiler_identity,
                     "flags": list(lib.flags)},
        "artefacts": [],
    }
    build = ModelBuild(plant, out, manifest, timings, notes)
    build.add_artefact("c_source", c_file, functions=list(code.functions))
    build.add_artefact("c_header", h_file)
    build.add_artefact("shared_library", lib_file, cache_hit=lib.cache_hit,
                       cache_key=lib.digest, cached_copy=str(lib.path))
    for v, f in fmu_files.items():
        build.add_artefact("fmu", f, fmi_version=v, interfaces=["ModelExchange", "CoSimulation"])
    build.write_manifest()
    return build


def summary_text(build: ModelBuild) -> str:
    """The human summary printed by the command: model table, files, cache, timings."""
    lib = build.artefact("shared_library")
    lines = [build.plant.summary(), "", f"files in {build.out_dir}:"]
    for entry in build.manifest["artefacts"] + [
            {"path": MANIFEST_NAME, "bytes": build.manifest_path.stat().st_size, "sha256": ""}]:
        lines.append(f"  {entry['path']:<28} {entry['bytes']:>9} bytes  {entry['sha256'][:16]}")
    flags = " ".join(build.manifest["compiler"]["flags"])
    lines.append(f"compile cache: {'hit' if lib['cache_hit'] else 'miss (compiled)'}  "
                 f"[{' '.join(build.manifest['compiler']['command'])} {flags}]")
    lines.append("timings: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in
                                         build.timings.items())
                 + f", total {sum(build.timings.values()) * 1e3:.0f} ms")
    return "\n".join(lines)


__all__ = ["ModelBuild", "build_model", "collect_warnings", "summary_text", "sha256_of",
           "describe_model", "describe_variable", "MANIFEST_NAME", "MANIFEST_FORMAT",
           "FMI_VERSIONS"]
