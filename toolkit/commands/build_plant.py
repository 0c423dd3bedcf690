"""``toolkit build-plant``: generate, compile and describe the wheeled-robot plant.

Writes into ``build/plant/<variant>/`` (or ``--out``): the generated C source and header of
every plant Function, the compiled shared library (from the compile cache), the plant as an
FMI 2.0 and an FMI 3.0 FMU (each with Model Exchange and Co-Simulation), and ``manifest.json``
describing them (model, variables, functions, parameter values, sha256 of each file, cache hit,
compiler).

Other steps can add artefacts to the same manifest::

    build = build_plant("derived", "consistent")
    build.add_artefact("notes", path, note="...")
    build.write_manifest()
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from toolkit.commands.build import (FMI_VERSIONS, MANIFEST_NAME, ModelBuild, build_model,  # noqa: F401
                                    collect_warnings, describe_model, describe_variable,
                                    sha256_of, summary_text)
from toolkit.model import FinalizedModel
from toolkit.models.wheeled_robot.plant import (DEFAULT_PARAMETER_SET, VARIANTS,
                                                wheeled_robot_plant)
from toolkit.paths import build_dir

MANIFEST_FORMAT = "toolkit.PlantBuild/1"


@dataclass
class PlantBuild(ModelBuild):
    """The result of :func:`build_plant`: a :class:`ModelBuild` of one plant ``variant``."""

    variant: str = "derived"


def default_out_dir(variant: str) -> Path:
    """``build/plant/<variant>``: each variant keeps its own files and manifest."""
    return build_dir() / "plant" / variant


def _load_plant(variant: str, params: str | Path | Mapping[str, float]
                ) -> tuple[FinalizedModel, list[str]]:
    """The plant, with the plausibility warnings it raised collected (not printed)."""
    return collect_warnings(lambda: wheeled_robot_plant(variant, params))


def build_plant(variant: str = "derived",
                params: str | Path | Mapping[str, float] = DEFAULT_PARAMETER_SET,
                out_dir: Path | str | None = None, cc: str | None = None) -> PlantBuild:
    """Generate C for every plant Function, compile it (cached), write it and a manifest.

    ``out_dir`` defaults to ``build/plant/<variant>``. Every input is checked (variant, parameter
    set, compiler) before anything is written; files are staged and moved into place only when
    the build succeeded, so a failed build leaves no half-written artefact.
    """
    t0 = time.perf_counter()
    plant, notes = _load_plant(variant, params)
    timings = {"model": time.perf_counter() - t0}
    if isinstance(params, Mapping):
        source = "overrides of " + DEFAULT_PARAMETER_SET
    else:
        source = str(Path(plant.parameter_sets.get(str(params), params)).resolve())
    head = {
        "model": {"name": plant.name, "variant": variant, "description": plant.description},
        "parameter_set": {"name": plant.parameter_set_name, "source": source,
                          "values": plant.parameter_values()},
    }
    out = Path(out_dir) if out_dir is not None else default_out_dir(variant)
    build = build_model(plant, out, cc=cc, head=head, notes=notes, timings=timings,
                        manifest_format=MANIFEST_FORMAT)
    return PlantBuild(build.plant, build.out_dir, build.manifest, build.timings,
                      build.warnings, variant)


def run(args: argparse.Namespace) -> int:
    """Run ``toolkit build-plant`` with parsed ``args``."""
    build = build_plant(args.variant, args.params, args.out, args.cc)
    for note in build.warnings:
        print(f"toolkit build-plant: warning: {note}", file=sys.stderr)
    print(summary_text(build))
    return 0


def register(subparsers) -> None:
    """Add the ``build-plant`` subcommand."""
    p = subparsers.add_parser(
        "build-plant",
        help="generate and compile the wheeled-robot plant, export its FMUs, write a manifest",
        description="Generate C for the wheeled-robot plant (ode, out and their derivatives), "
        "compile it into a shared library (cached by content hash), export it as an FMI 2.0 and "
        "an FMI 3.0 FMU (Model Exchange and Co-Simulation) and write manifest.json.",
    )
    p.add_argument("--variant", choices=VARIANTS, default="derived",
                   help="plant variant: derived ((x, y) = axle midpoint, default) or paper "
                   "((x, y) = point P_d, eq. 11)")
    p.add_argument("--params", default=DEFAULT_PARAMETER_SET, metavar="NAME|FILE.toml",
                   help="parameter set name (consistent, paper_tableI) or a TOML parameter file "
                   f"(default: {DEFAULT_PARAMETER_SET})")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: build/plant/VARIANT)")
    p.add_argument("--cc", default=None, metavar="CC",
                   help="C compiler command (default: $CC, else cc)")
    p.set_defaults(func=run)
