"""Build FMUs: FMI 2.0 or 3.0, Model Exchange and Co-Simulation in one archive, with sources.

::

    path = export_fmu(plant, fmi_version=3)            # build/fmu/WheeledRobot_fmi3.fmu

Steps (no network, no tool beyond the C compiler and the Python dependencies):

1. :func:`toolkit.fmi.description.describe` builds the model description;
2. :func:`fmu_functions` builds the casadi Functions the runtime calls (the model's ``ode`` and
   ``out``, one classic RK4 step, forward and reverse AD), generated to C by
   :func:`toolkit.codegen.generate_c` as two translation units: the model code
   (``<id>_functions.c``) and its derivatives (``<id>_derivatives.c``);
3. each unit is compiled once per structure into an object file cached by content
   (:func:`toolkit.codegen.compile_object`): the Functions are named after the system's code
   name (a diagram's structure, not its scenario), so FMI 2.0 and 3.0 of one structure, and
   every parameter set or placement of it, share the two objects;
4. the generated header ``fmu_model.h`` (values, tables), the runtime of ``fmu/`` and the FMI
   headers shipped with fmpy are gathered in ``sources/``;
   :func:`toolkit.codegen.compile_shared` compiles the runtime and links it with the model
   objects, all with hidden visibility, so only the FMI API is exported;
5. ``modelDescription.xml`` (and ``sources/buildDescription.xml`` for FMI 3.0), the binary,
   the sources and the glass-box files (the casadi Functions serialized, with a manifest, see
   :mod:`toolkit.fmi.glassbox`) are zipped (fixed timestamps: identical inputs give an
   identical archive) into a temporary file that is renamed into place.

The sources build the binary as it is; defining ``FMI2_FUNCTION_PREFIX`` /
``FMI3_FUNCTION_PREFIX`` prefixes every external symbol (``fmu/README.md``), so several source
FMUs link into one program.

A sampled (discrete-time) system, see :func:`toolkit.fmi.description.sampled_system`, is
exported as Co-Simulation only: each doStep of one sample time executes one step.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import fmpy

from toolkit.codegen import (ObjectFile, compile_object, compile_shared, default_opt_flags,
                             generate_c)
from toolkit.errors import FmiError
from toolkit.fmi.c_header import render_build_description, render_model_header
from toolkit.fmi.description import (FmuSystem, ModelDescription, as_system, describe,
                                     hybrid_of, render_fmi2_xml, render_fmi3_xml)
from toolkit.fmi.glassbox import glassbox_entries
from toolkit.fmu_runtime import runtime_dir
from toolkit.paths import atomic_write, build_dir, write_if_changed

#: FMI headers each version's sources need (copied from fmpy's c-code folder at build time).
FMI_HEADERS = {
    2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}
RUNTIME_SOURCES = {2: "fmi2_functions.c", 3: "fmi3_functions.c"}
CORE_FILES = ("fmu_core.c", "fmu_core.h", "fmu_prefix.h")
#: Only the FMI API leaves the shared library; everything else (runtime, casadi code) is hidden.
VISIBILITY_FLAGS = ("-fvisibility=hidden",)
#: Runtime slots whose Functions go into the derivative unit ``<id>_derivatives.c``.
DERIVATIVE_SLOTS = ("fwd", "adj")
#: Optimisation of the derivative unit. Measured on the Fig. 1 closed loop (E4, ENN + fuzzy,
#: gcc 12, ``cc -c`` of each Function's C alone, one run each on the shared 2-core machine): its
#: forward and reverse AD (0.57 + 0.59 MB of C) compile in 3.5 + 2.9 s at -O0 against 23 + 41 s
#: at -O1 (85 % of it gcc's register allocation of long straight-line code), the step (0.16 MB)
#: in 2.0 s against 3.6 s. A directional derivative is asked for far less often than a step is
#: taken, so the derivatives trade run time for a build an order of magnitude quicker; the model
#: code (the step, RK4, ode, out) keeps the toolkit's default, -O1. ``benchmarks/fmu_export.py``
#: measures the whole export against the old single -O1 build.
DERIVATIVE_OPT_FLAGS = ("-O0",)
# 1980-01-01, the earliest zip timestamp: the archive does not depend on when it was built.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class FmuBuild:
    """A built FMU: the archive, its description, and the unpacked pieces under the build dir."""

    path: Path
    fmi_version: int
    description: ModelDescription
    library: Path  # the compiled binary (same bytes as in the archive)
    sources: Path  # the sources/ folder as shipped
    xml: str  # modelDescription.xml


def fmi_headers_dir() -> Path:
    """The folder of FMI 2.0/3.0 C headers shipped with fmpy."""
    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (folder / "fmi3Functions.h").is_file():
        raise FmiError(f"the FMI headers are missing from {folder}: reinstall fmpy "
                       "(pip install --force-reinstall fmpy==0.3.32)")
    return folder


def _platform(fmi_version: int) -> str:
    # FMI 2.0 names platforms like "linux64", FMI 3.0 with tuples like "x86_64-linux".
    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


def check_fmi_version(fmi_version, what: str = "FMI version") -> int:
    """``fmi_version`` as the int 2 or 3 (given as an int or a string, e.g. from a command line).

    Anything else raises :class:`FmiError` "<what> must be 2 or 3, got ...".
    """
    if str(fmi_version) not in ("2", "3"):
        raise FmiError(f"{what} must be 2 or 3, got {fmi_version!r}")
    return int(fmi_version)


def fmu_functions(system: FmuSystem, identifier: str) -> dict[str, ca.Function]:
    """The casadi Functions the C runtime calls, by slot (see ``fmu/fmu_core.c``).

    Continuous: ``dynamics`` (the model's ode), ``output`` (its out), ``rk4`` (one classic RK4
    step ``(t, x, u, p, h) -> x_next`` with u held constant), ``fwd`` and ``adj``. Sampled:
    ``dynamics`` = ``(t, x, u, p) -> (x_next, y)``, ``fwd`` and ``adj``.
    """
    t, x, u, p = system.symbols()
    names = ["t", "x", "u", "p"]
    kind = type(x)
    dynamics, y = system.evaluate(t, x, u, p)
    out: dict[str, ca.Function] = {}
    hybrid = hybrid_of(system)
    if hybrid is not None:
        out.update(_event_functions(system.source, hybrid, identifier))
    if system.sampled:
        out["dynamics"] = ca.Function(f"{identifier}_fmu_step", [t, x, u, p], [dynamics, y],
                                      names, ["x_next", "y"])
    else:
        out.setdefault("dynamics", system.dynamics)
        out["output"] = system.output
        h = kind.sym("h")

        def f(tt, xx):
            return system.dynamics(tt, xx, u, p)

        # The toolkit's fixed-step scheme: classic RK4, inputs held over the step.
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out["rk4"] = ca.Function(f"{identifier}_fmu_rk4", [t, x, u, p, h], [x_next],
                                 names + ["h"], ["x_next"])
    known = ca.vertcat(x, u, p)
    dx, du, dp = kind.sym("dx", system.nx), kind.sym("du", system.nu), kind.sym(
        "dp", system.n_parameters)
    seed = ca.vertcat(dx, du, dp)
    out["fwd"] = ca.Function(f"{identifier}_fmu_fwd", [t, x, u, p, dx, du, dp],
                             [ca.jtimes(dynamics, known, seed), ca.jtimes(y, known, seed)],
                             names + ["dx", "du", "dp"], ["d_dynamics", "dy"])
    dynamics_bar, y_bar = kind.sym("dynamics_bar", system.nx), kind.sym("y_bar", system.ny)
    bar = (ca.jtimes(dynamics, known, dynamics_bar, True)
           + ca.jtimes(y, known, y_bar, True))
    nx, nu = system.nx, system.nu
    out["adj"] = ca.Function(f"{identifier}_fmu_adj", [t, x, u, p, dynamics_bar, y_bar],
                             [bar[:nx], bar[nx:nx + nu], bar[nx + nu:]],
                             names + ["dynamics_bar", "y_bar"], ["x_bar", "u_bar", "p_bar"])
    return out


def _event_functions(model, hybrid, identifier: str) -> dict[str, ca.Function]:
    """The Functions of a model with events, all of ``(t, x, u, p_ext)`` with ``p_ext`` the
    parameters then the relations' modes (``FinalizedModel.hybrid``): ``dynamics`` (the state
    equations with the relations locked), ``events`` -> g, ``reset`` (``fired`` extra) ->
    x_plus, ``jac`` (d xdot/dx dense, d xdot/dt) for the stiff solver of Co-Simulation."""
    sym = model.symbols
    args, names = [sym["t"], sym["x"], sym["u"], hybrid.p_ext], ["t", "x", "u", "p"]
    x, t = sym["x"], sym["t"]
    return {"dynamics": ca.Function(f"{identifier}_fmu_ode", args, [hybrid.xdot], names,
                                    ["xdot"]),
            "jac": ca.Function(f"{identifier}_fmu_jac", args,
                               [ca.densify(ca.jacobian(hybrid.xdot, x)),
                                ca.densify(ca.jacobian(hybrid.xdot, t))], names,
                               ["dxdot_dx", "dxdot_dt"]),
            "events": ca.Function(f"{identifier}_fmu_events", args, [hybrid.g], names, ["g"]),
            "reset": ca.Function(f"{identifier}_fmu_reset", args + [hybrid.fired],
                                 [hybrid.x_plus], names + ["fired"], ["x_plus"])}


@dataclass(frozen=True)
class _ModelUnit:
    """One translation unit of generated model code, as shipped and as compiled."""

    functions: dict[str, ca.Function]  # by runtime slot
    c_file: str  # its name in sources/
    header: str
    object: ObjectFile


def _compile_model_code(system: FmuSystem, ident: str, sources: Path,
                        cc: str | None) -> list[_ModelUnit]:
    """Generate the model code and its derivatives, write them to ``sources/`` as
    ``<ident>_functions.c/.h`` and ``<ident>_derivatives.c/.h``, and compile each (cached).

    The code is generated under the system's code name, so its bytes (and the objects' cache
    keys) do not depend on the FMU's identifier, the FMI version or the parameter values.
    """
    code_name = system.code_name or system.name
    functions = fmu_functions(system, code_name)
    groups = {"functions": {k: f for k, f in functions.items() if k not in DERIVATIVE_SLOTS},
              "derivatives": {k: f for k, f in functions.items() if k in DERIVATIVE_SLOTS}}
    generated = build_dir() / "fmu" / "code" / code_name
    jobs = []
    for unit, group in groups.items():
        code = generate_c(list(group.values()), f"{code_name}_{unit}", generated)
        c_code = code.c_file.read_bytes()
        for path, suffix in ((code.c_file, ".c"), (code.h_file, ".h")):
            block = symbol_prefix_block(c_code, header=suffix == ".h")
            write_if_changed(sources / f"{ident}_{unit}{suffix}", block + path.read_bytes())
        # the model code as the simulation compiles it (loops of called blocks get -O3)
        opt = DERIVATIVE_OPT_FLAGS if unit == "derivatives" else \
            default_opt_flags(list(group.values()))
        jobs.append((group, f"{ident}_{unit}", code.c_file, opt))
    # The units are independent: compile them side by side (two cores halve a cold build).
    with ThreadPoolExecutor(max_workers=min(len(jobs), os.cpu_count() or 1)) as pool:
        objects = list(pool.map(lambda job: compile_object(
            job[2], cc=cc, opt_flags=job[3], extra_flags=VISIBILITY_FLAGS), jobs))
    return [_ModelUnit(group, f"{stem}.c", f"{stem}.h", obj)
            for (group, stem, _, _), obj in zip(jobs, objects)]


#: What casadi's code generator marks as an external symbol: ``CASADI_SYMBOL_EXPORT <type> NAME(``.
_CASADI_EXPORT = re.compile(rb"^CASADI_SYMBOL_EXPORT[ \t]+[^;{(\n]*?\b([A-Za-z_][A-Za-z0-9_]*)\s*\(",
                            re.MULTILINE)
#: The default prefix of its helpers (``casadi_sq`` is ``<unit>_sq``, some of them not static).
_CASADI_HELPER_PREFIX = re.compile(rb"^\s*#define CASADI_PREFIX\(ID\) ([A-Za-z_][A-Za-z0-9_]*) ## ID",
                                   re.MULTILINE)


def symbol_prefix_block(code: bytes, header: bool) -> bytes:
    """The lines that head a unit of generated casadi C in ``sources/`` (its ``.c``, or its
    ``.h`` if ``header``): they rename each external symbol of ``code`` (the unit's ``.c``) to
    ``FMU_PREFIXED(name)`` when the importer defines ``FMI2_FUNCTION_PREFIX`` /
    ``FMI3_FUNCTION_PREFIX`` (see ``fmu/fmu_prefix.h``), so that several source FMUs link into
    one program. Without either macro they rename nothing: the unit compiles to what the
    binary was built from."""
    names = sorted(set(m.group(1).decode() for m in _CASADI_EXPORT.finditer(code)))
    renames = [f"#define {name} FMU_PREFIXED({name})" for name in names]
    helpers = _CASADI_HELPER_PREFIX.search(code)
    if helpers and not header:
        # casadi's generated code tests CASADI_CODEGEN_PREFIX but pastes CODEGEN_PREFIX
        renames += ["#define CASADI_CODEGEN_PREFIX",
                    f"#define CODEGEN_PREFIX FMU_PREFIXED({helpers.group(1).decode()})"]
    lines = ["/* Added by the toolkit's FMU export: with FMI2_FUNCTION_PREFIX or "
             "FMI3_FUNCTION_PREFIX defined,", "   every external symbol below carries that "
             "prefix too (see fmu_prefix.h). */", '#include "fmu_prefix.h"', "#ifdef FMU_PREFIX",
             *renames, "#endif", "", ""]
    return "\n".join(lines).encode()


#: The variable-step solvers a Co-Simulation FMU of a model with events integrates with, and
#: their defaults (those of :class:`toolkit.solvers.SolverSettings`).
DEFAULT_SOLVER, DEFAULT_RTOL, DEFAULT_ATOL = "dopri5", 1e-6, 1e-9


def solver_settings(solver: str, rtol: float, atol: float):
    """The checked :class:`toolkit.solvers.SolverSettings` of an export (an :class:`FmiError`
    naming the bad one)."""
    from toolkit.errors import SimulationError
    from toolkit.solvers import SolverSettings

    try:
        return SolverSettings(method=solver, rtol=rtol, atol=atol)
    except SimulationError as exc:
        raise FmiError(f"export-fmu: {exc}") from None


def _compile_solver(units: list["_ModelUnit"], ident: str, code_name: str, md: ModelDescription,
                    sources: Path, cc: str | None) -> tuple[str, str, ObjectFile]:
    """The variable-step driver ``toolkit/drivers/ode.c`` rendered around the model's Functions
    (``sources/<ident>_solver.c``, the same template the toolkit's runs compile) and compiled;
    returns (its file name, its entry point, the object)."""
    from toolkit import drivers

    unit = next(u for u in units if "events" in u.functions)
    fns = unit.functions
    prefix = f"{code_name}_fmu_solver"
    text = drivers.render("ode", prefix, unit.header, {
        "ODE": fns["dynamics"].name(), "JAC": fns["jac"].name(), "EVT": fns["events"].name(),
        "RESET": fns["reset"].name()}, nx=md.sizes["nx"], nu=md.sizes["nu"],
        n_params=md.sizes["np"] + len(md.relation_strict), n_signals=0,
        defines={"NEV": md.n_event_indicators, "NREL": len(md.relation_strict)})
    entry = f"{prefix}_ode"
    head = ("/* The toolkit's variable-step solver for this FMU's Co-Simulation (with "
            "FMI2_FUNCTION_PREFIX or\n   FMI3_FUNCTION_PREFIX defined its entry point carries "
            'that prefix too, see fmu_prefix.h). */\n#include "fmu_prefix.h"\n'
            f"#ifdef FMU_PREFIX\n#define {entry} FMU_PREFIXED({entry})\n#endif\n")
    name = f"{ident}_solver.c"
    # the driver's own first line must stay before any system header: it defines
    # _POSIX_C_SOURCE (fmu_prefix.h includes none)
    write_if_changed(sources / name, (head + text).encode())
    obj = compile_object(sources / name, cc=cc, include_dirs=[sources],
                         extra_flags=VISIBILITY_FLAGS)
    return name, entry, obj


def _zip_bytes(entries: dict[str, bytes]) -> bytes:
    import io

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            zf.writestr(info, entries[name])
    return buffer.getvalue()


def warn_idle_inports(source) -> None:
    """One :class:`ToolkitWarning` line naming the Inports of a Diagram ``source`` that drive
    nothing: each still becomes an input of its FMU, one an importer can set to no effect."""
    from toolkit.blocks.library import Inport
    from toolkit.diagram import Diagram

    if not isinstance(source, Diagram):
        return
    driving = {c.src.block for c in source.connections}
    idle = [name for name, block in source.blocks.items()
            if isinstance(block, Inport) and name not in driving]
    if idle:
        import warnings

        from toolkit.errors import ToolkitWarning

        one = len(idle) == 1
        warnings.warn(f"diagram {source.name}: "
                      + (f"Inport {idle[0]} drives nothing but becomes an input of the FMU"
                         if one else f"Inports {', '.join(idle)} drive nothing but become "
                         "inputs of the FMU")
                      + f", where setting {'it' if one else 'them'} changes nothing; connect "
                      + ("it to a block or remove it" if one else "them or remove them"),
                      ToolkitWarning, stacklevel=2)


def build_fmu(source, fmi_version: int = 3, out_dir: Path | str | None = None, *,
              fixed_step: float = 1e-3, stop_time: float = 10.0, tolerance: float = 1e-6,
              model_identifier: str | None = None, cc: str | None = None,
              solver: str = DEFAULT_SOLVER, rtol: float = DEFAULT_RTOL,
              atol: float = DEFAULT_ATOL, diagram=None) -> FmuBuild:
    """Build the FMU of ``source`` and return the :class:`FmuBuild`; see :func:`export_fmu`.
    ``diagram``: the FlatDiagram a ``source`` System was made from, for the glass-box files
    (a Diagram or FlatDiagram source is its own)."""
    from toolkit.diagram import Diagram, FlatDiagram
    from toolkit.solvers import METHODS

    version = check_fmi_version(fmi_version)
    settings = solver_settings(solver, rtol, atol)
    warn_idle_inports(source)
    # a diagram is flattened once: its FmuSystem and its glass-box files come from the one flat
    flat = source.flatten() if isinstance(source, Diagram) else source
    system = as_system(flat)
    md = describe(system, fixed_step=fixed_step, stop_time=stop_time, tolerance=tolerance,
                  model_identifier=model_identifier)
    ident = md.model_identifier
    runtime_files = set(RUNTIME_SOURCES.values()) | set(CORE_FILES) | {"fmu_model.h"}
    clash = sorted(({f"{ident}_{unit}.{ext}" for unit in ("functions", "derivatives")
                     for ext in "ch"} | {f"{ident}_solver.c"}) & runtime_files)
    if clash:
        raise FmiError(f"model identifier {ident!r} would name the generated code "
                       f"{clash[0]}, a file of the FMU runtime; choose another identifier")
    out_dir = Path(out_dir) if out_dir is not None else build_dir() / "fmu"
    # Checked before the (slow) code generation and compilation.
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FmiError(f"cannot create the output folder {out_dir}: {exc.strerror}; choose "
                       "another one") from None
    work = build_dir() / "fmu" / "work" / f"{ident}_fmi{version}"
    sources = work / "sources"
    sources.mkdir(parents=True, exist_ok=True)

    units = _compile_model_code(system, ident, sources, cc)
    functions = {slot: fn for unit in units for slot, fn in unit.functions.items()}
    slots = {slot: fn.name() for slot, fn in functions.items()}
    slots["headers"] = [unit.header for unit in units]
    work_sizes = {key: max(getattr(fn, key)() for fn in functions.values())
                  for key in ("sz_arg", "sz_res", "sz_iw", "sz_w")}
    runtime = runtime_dir()
    for name in CORE_FILES + (RUNTIME_SOURCES[version],):
        write_if_changed(sources / name, (runtime / name).read_bytes())
    solver_file = None
    if md.n_event_indicators:  # Co-Simulation integrates with the variable-step solver
        solver_file, slots["solver"], solver_object = _compile_solver(
            units, ident, system.code_name or system.name, md, sources, cc)
    write_if_changed(sources / "fmu_model.h", render_model_header(
        md, slots, work_sizes, (METHODS[settings.method], settings.rtol, settings.atol)
        if solver_file else None).encode())
    headers = fmi_headers_dir()
    for name in FMI_HEADERS[version]:
        write_if_changed(sources / name, (headers / name).read_bytes())
    c_files = [RUNTIME_SOURCES[version], "fmu_core.c"] + [unit.c_file for unit in units] + (
        [solver_file] if solver_file else [])
    if version == 3:
        write_if_changed(sources / "buildDescription.xml",
                          render_build_description(md, c_files).encode())
    # Stale files of an earlier build (another FMI version's headers, say) must not ship.
    shipped = set(c_files) | set(CORE_FILES) | set(FMI_HEADERS[version]) | {
        "fmu_model.h", *(unit.header for unit in units)} | (
        {"buildDescription.xml"} if version == 3 else set())
    for stale in sorted(p for p in sources.iterdir() if p.name not in shipped):
        stale.unlink()

    # Only fmu_core.c (it includes fmu_model.h: this FMU's values and tables) is compiled per
    # FMU; the FMI version's layer does not see the model and, like the model code, comes as
    # an object cached by content.
    layer = compile_object(sources / RUNTIME_SOURCES[version], cc=cc, include_dirs=[sources],
                           extra_flags=VISIBILITY_FLAGS)
    library = compile_shared([sources / "fmu_core.c"], ident, cc=cc, include_dirs=[sources],
                             extra_flags=VISIBILITY_FLAGS,
                             objects=[layer.path] + [unit.object.path for unit in units]
                             + ([solver_object.path] if solver_file else []))
    xml = render_fmi2_xml(md, c_files) if version == 2 else render_fmi3_xml(md)
    entries = {"modelDescription.xml": xml.encode(),
               f"binaries/{_platform(version)}/{ident}.so": library.path.read_bytes()}
    for path in sorted(sources.iterdir()):
        entries[f"sources/{path.name}"] = path.read_bytes()
    entries.update(glassbox_entries(system, md, version,
                                    flat if isinstance(flat, FlatDiagram) else diagram))

    target = out_dir / f"{ident}_fmi{version}.fmu"
    # atomic_write, not a bare mkstemp: the archive gets the usual permissions, not 0600.
    atomic_write(target, _zip_bytes(entries))
    return FmuBuild(target, version, md, library.path, sources, xml)


def export_fmu(model, fmi_version: int = 3, out_dir: Path | str | None = None, *,
               fixed_step: float = 1e-3, stop_time: float = 10.0, tolerance: float = 1e-6,
               model_identifier: str | None = None, cc: str | None = None,
               solver: str = DEFAULT_SOLVER, rtol: float = DEFAULT_RTOL,
               atol: float = DEFAULT_ATOL) -> Path:
    """Write ``<identifier>_fmi<version>.fmu`` for ``model`` into ``out_dir``; return its path.

    ``model`` is a FinalizedModel (Model Exchange + Co-Simulation), a Diagram or FlatDiagram
    (a sampled system: Co-Simulation only, one step per sample), or an :class:`FmuSystem`. ``fmi_version`` is 2 or 3. ``out_dir`` defaults
    to ``build/fmu/``. ``fixed_step`` [s] is the default Co-Simulation RK4 step (a parameter of
    the FMU); ``stop_time`` [s] and ``tolerance`` form the default experiment. ``cc`` overrides
    the C compiler.

    A model with events (``Model.when``) gets event indicators in Model Exchange, and its
    Co-Simulation integrates with the variable-step ``solver`` (``"dopri5"`` or ``"rodas4"``,
    :mod:`toolkit.solvers`) at ``rtol``/``atol`` (defaults dopri5, 1e-6, 1e-9), handling the
    events inside each doStep; ``fixed_step`` is then unused.
    """
    return build_fmu(model, fmi_version, out_dir, fixed_step=fixed_step, stop_time=stop_time,
                     tolerance=tolerance, model_identifier=model_identifier, cc=cc,
                     solver=solver, rtol=rtol, atol=atol).path


def validate_fmu(path: Path | str) -> list[str]:
    """The problems fmpy's validator finds in the FMU at ``path`` (empty list: none).

    The same checks as ``fmpy.validation.validate_fmu`` (file paths, XML schema, variable
    names, ModelStructure, start values, causality/variability, units), with one saving: the
    check of the variable names against the FMI grammar depends on nothing but the names, and
    fmpy parses each name with an Earley parser (~20 ms a name: 10 s for the ~500 variables of
    a closed loop with a neural network), so a list of names fmpy has passed once is
    remembered (a marker under the build cache, keyed by fmpy's version, the naming convention
    and the names) and not parsed again. Every other check runs on every call.
    """
    from fmpy.model_description import ValidationError, read_model_description
    from fmpy.validation import validate_model_description

    path = Path(path)
    problems = []
    if path.is_file():
        with zipfile.ZipFile(path) as zf:
            problems = [f'The file path "{info.orig_filename}" contains a backslash.'
                        for info in zf.filelist if "\\" in info.orig_filename]
    try:
        md = read_model_description(str(path), validate=True, validate_variable_names=False,
                                    validate_model_structure=True)
    except ValidationError as exc:   # as fmpy's validate_fmu: these replace the path problems
        return list(exc.problems)
    except Exception as exc:  # fmpy reports any failure to read the FMU as its problem
        return [str(exc)]
    key = hashlib.sha256("\0".join([fmpy.__version__, md.variableNamingConvention or "", *(
        v.name for v in md.modelVariables)]).encode()).hexdigest()
    marker = build_dir() / "cache" / "fmpy-valid-names" / key[:32]
    if not marker.is_file():
        name_problems = validate_model_description(md, validate_variable_names=True)
        if name_problems:
            return name_problems
        marker.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(marker, b"")
    return problems


def unpack_fmu(path: Path | str, target: Path | str) -> Path:
    """Extract an FMU archive into ``target`` (replaced if it exists); return ``target``."""
    path, target = Path(path), Path(target)
    if not zipfile.is_zipfile(path):
        raise FmiError(f"{path} is not an FMU (not a zip archive)")
    if target.exists():
        shutil.rmtree(target)
    with zipfile.ZipFile(path) as zf:
        zf.extractall(target)
    return target


__all__ = ["FmuBuild", "build_fmu", "export_fmu", "fmu_functions", "fmi_headers_dir",
           "check_fmi_version", "unpack_fmu", "validate_fmu"]
