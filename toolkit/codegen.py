"""C code generation and compilation of casadi Functions, with a content-hash cache.

``generate_c`` writes one translation unit (``NAME.c`` + ``NAME.h``) holding several Functions;
``compile_shared`` turns C sources (and object files) into a shared library with the system
compiler (``CC`` is respected), caching by a hash of the sources, the compiler's identity and the
flags; ``compile_object`` compiles one source into an object file under the same cache, so code
shared by several libraries (an FMU's model code, linked with each FMI version's runtime) is
compiled once; and ``load_functions`` loads the compiled Functions back through
``casadi.external``. ``compile_loop`` builds a loop driver of :mod:`toolkit.drivers` (simulate's
run, batch, the sensitivity passes) around generated Functions into one library under the same
cache, and loads and binds each library once per process.

Generated C is byte-identical for identical Functions (CasADi's generator is deterministic and we
add nothing time- or path-dependent).

Optimisation level: ``-O1`` by default, chosen by ``benchmarks/codegen_flags.py`` on the
wheeled-robot plant (all eight Functions, gcc 12, best of 5 interleaved rounds): ``ode`` takes
120 / 31 / 30 / 30 ns per call in a C loop at -O0 / -O1 / -O2 / -O3 and the library compiles in
0.14 / 0.26 / 0.37 / 0.38 s. -O1 runs within 3 % of -O2 and -O3 and compiles 30 % faster than
-O2; -O0 runs 4x slower. A caller whose generated code is evaluated far more often than it is
compiled (e.g. a long simulation of a large closed-loop step) may pass ``opt_flags=("-O2",)``.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import re
import shlex
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import casadi as ca

from toolkit import drivers
from toolkit.errors import CodegenError
from toolkit.paths import build_dir, current_umask, write_if_changed
# BuildStatus and STATUS_AFTER moved to toolkit.progress; still importable from here
from toolkit.progress import STATUS_AFTER, BuildStatus  # noqa: F401

#: Default optimisation flags: -O1, measured by ``benchmarks/codegen_flags.py`` (module docstring).
DEFAULT_OPT_FLAGS: tuple[str, ...] = ("-O1",)
#: Flags for code with loops (MX Functions: matrix operations of called blocks, see
#: ``Block.called``): an Elman network of 400 neurons (forward pass and learning step) runs in
#: 980 / 336 µs at -O1 / -O3 (-O2: 1.5-2.5x slower than -O3, its vectoriser does not version for
#: aliasing), and the whole E4 step with two of them compiles in 2.5 s at -O2 and 2.8 s at -O3.
LOOP_OPT_FLAGS: tuple[str, ...] = ("-O3",)
#: Straight-line code beyond this many instructions (an acausal system of thousands of
#: components) compiles at :data:`LARGE_OPT_FLAGS`, as OpenModelica compiles simulation code:
#: gcc's -O1 grows faster than the size of one huge function (the ODE of a chain of 10,000
#: masses, 120,000 instructions, 3 MB of C: 63 s at -O1, 24 s at -O0; 0.9 MB of outputs: 13.6 s
#: against 4.9 s), which then dominates building the model.
LARGE_INSTRUCTIONS = 100_000
LARGE_OPT_FLAGS: tuple[str, ...] = ("-O0",)
#: Flags every shared library needs.
BASE_FLAGS: tuple[str, ...] = ("-fPIC", "-shared", "-std=c99")
@dataclass(frozen=True)
class GeneratedCode:
    """The generated translation unit: ``c_file`` and ``h_file``, and the Functions it holds."""

    name: str
    c_file: Path
    h_file: Path
    functions: tuple[str, ...]
    digest: str  # sha256 of the C source


@dataclass(frozen=True)
class SharedLibrary:
    """A compiled shared library, and whether it came from the cache."""

    path: Path
    digest: str
    cache_hit: bool
    compiler: str
    flags: tuple[str, ...]
    compiler_identity: str = ""  # first line of ``CC --version``, part of the cache key


def generate_c(functions: Sequence[ca.Function], name: str, out_dir: Path | str) -> GeneratedCode:
    """Generate ``out_dir/NAME.c`` and ``NAME.h`` holding ``functions`` (one translation unit).

    The files are written atomically; a file whose content would not change is not rewritten.
    """
    if not functions:
        raise CodegenError(f"generate_c({name!r}): no functions given")
    names = [f.name() for f in functions]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise CodegenError(f"generate_c({name!r}): duplicate function names {sorted(dup)}")
    for f in functions:
        if f.has_free():
            free = f.free_sx() if f.is_a("SXFunction") else f.free_mx()
            raise CodegenError(
                f"function {f.name()!r} has free symbols {', '.join(s.name() for s in free)}: "
                "every symbol must be an input before C can be generated; add them as inputs "
                "or substitute values"
            )
    out_dir = Path(out_dir)
    size = sum(f.n_instructions() for f in functions)
    with BuildStatus(f"generating C for {name} ({len(functions)} function"
                     f"{'s' if len(functions) != 1 else ''}, {size:,} instructions)"), \
            tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        c_src = Path(tmp, f"{name}.c").read_bytes()
        h_src = Path(tmp, f"{name}.h").read_bytes()
    c_file, h_file = out_dir / f"{name}.c", out_dir / f"{name}.h"
    for path, data in ((c_file, c_src), (h_file, h_src)):
        write_if_changed(path, data)
    return GeneratedCode(name, c_file, h_file, tuple(names), hashlib.sha256(c_src).hexdigest())


def default_opt_flags(functions: Sequence[ca.Function]) -> tuple[str, ...]:
    """Optimisation flags for ``functions``: :data:`DEFAULT_OPT_FLAGS` for straight-line SX
    code (:data:`LARGE_OPT_FLAGS` beyond :data:`LARGE_INSTRUCTIONS`), :data:`LOOP_OPT_FLAGS`
    when any of them is an MX Function (it has loops)."""
    if any(not f.is_a("SXFunction") for f in functions):
        return LOOP_OPT_FLAGS
    if sum(f.n_instructions() for f in functions) > LARGE_INSTRUCTIONS:
        return LARGE_OPT_FLAGS
    return DEFAULT_OPT_FLAGS


def find_compiler(cc: str | None = None) -> list[str]:
    """The C compiler command (``cc`` argument, else ``$CC``, else ``cc``) as argv words."""
    cmd = shlex.split(cc or os.environ.get("CC") or "cc")
    if not cmd or shutil.which(cmd[0]) is None:
        raise CodegenError(
            f"C compiler {cmd[0] if cmd else cc!r} not found"
            + (f" (from CC={os.environ['CC']!r})" if os.environ.get("CC") and not cc else "")
            + ": install one (Debian/Ubuntu: apt-get install gcc) or set CC to a working compiler"
        )
    return cmd


def _compiler_identity(cmd: list[str]) -> str:
    return _identity_of(tuple(cmd))


@functools.lru_cache(maxsize=8)
def _identity_of(cmd: tuple[str, ...]) -> str:
    # Once per process and compiler: an export asks for it for every object it links.
    cmd = list(cmd)
    try:
        res = subprocess.run(cmd + ["--version"], capture_output=True, text=True, timeout=30)
        return (res.stdout.splitlines() or [""])[0]
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise CodegenError(f"C compiler {cmd[0]!r} does not run: {exc}") from None


_QUOTED_INCLUDE = re.compile(rb'^[ \t]*#[ \t]*include[ \t]*"([^"]+)"', re.MULTILINE)


def _quoted_headers(source: Path, include_dirs: Sequence[Path]) -> list[Path]:
    """The local headers ``source`` includes with ``#include "..."``, recursively, in order.

    Looked up as the compiler does: next to the including file, then in ``include_dirs``.
    """
    found: list[Path] = []
    todo = [source]
    while todo:
        current = todo.pop(0)
        for name in _QUOTED_INCLUDE.findall(current.read_bytes()):
            for folder in [current.parent, *include_dirs]:
                candidate = folder / name.decode()
                if candidate.is_file():
                    if candidate not in found:
                        found.append(candidate)
                        todo.append(candidate)
                    break
    return found


def _cache_key(cmd: list[str], identity: str, flags: Sequence[str],
               parts: Iterable[tuple[str, bytes]]) -> str:
    h = hashlib.sha256()
    h.update(identity.encode())
    h.update(" ".join(cmd).encode())
    h.update("\0".join(flags).encode())
    for name, data in parts:
        h.update(name.encode() + b"\0" + data)
    return h.hexdigest()


def _run_compiler(argv: list[str], target: Path, what: str, inputs: Sequence[Path]) -> None:
    """Run the compiler ``argv`` writing ``target`` (atomically: temp file, then rename)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.",
                               suffix=target.suffix)
    os.close(fd)
    argv = [*argv, "-o", tmp]
    cmd = argv[0]
    try:
        with BuildStatus(what):
            res = subprocess.run(argv, capture_output=True, text=True)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise CodegenError(f"C compiler {cmd!r} could not be started: {exc}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if res.returncode != 0:
        Path(tmp).unlink(missing_ok=True)
        msg = (res.stderr or res.stdout).strip().splitlines()
        import errno

        full = next((m for m in msg if os.strerror(errno.ENOSPC) in m), None)
        if full is not None:   # not the code's fault: say so, and where
            where = re.search(r"(/[^\s:]+)\s*:\s*" + os.strerror(errno.ENOSPC), full)
            place = where.group(1) if where else str(target.parent)
            raise CodegenError(
                f"the disk is full (OSError ENOSPC, {os.strerror(errno.ENOSPC)}) at {place}: "
                f"compiling {', '.join(str(s) for s in inputs)} could not write there; free "
                "space on that disk (or point TMPDIR or TOOLKIT_BUILD_DIR elsewhere) and run "
                "again")
        shown = "\n".join(msg[:40]) + (f"\n... ({len(msg) - 40} more lines)" if len(msg) > 40 else "")
        raise CodegenError(
            f"compiling {', '.join(str(s) for s in inputs)} failed (exit {res.returncode}) with\n"
            f"  {' '.join(argv)}\n{shown}"
        )
    os.chmod(tmp, 0o777 & ~current_umask())   # mkstemp made it private to its owner
    os.replace(tmp, target)


@dataclass(frozen=True)
class ObjectFile:
    """A compiled object file, and whether it came from the cache."""

    path: Path
    digest: str
    cache_hit: bool
    flags: tuple[str, ...]


#: Flags every object file for a shared library needs.
OBJECT_FLAGS: tuple[str, ...] = ("-fPIC", "-std=c99")


def compile_object(source: Path | str, *, cc: str | None = None,
                   opt_flags: Sequence[str] | None = None, extra_flags: Sequence[str] = (),
                   include_dirs: Sequence[Path | str] = (), cache_dir: Path | str | None = None,
                   ) -> ObjectFile:
    """Compile one C ``source`` into a position-independent object file, or reuse a cached one.

    The cache key hashes the source's bytes (not its name or folder), the local headers it
    includes (``#include "..."``, recursively), the compiler's identity and all flags: the same
    code generated under different names or folders compiles once. Link the object into a
    library with ``compile_shared(..., objects=[obj.path])``.
    """
    source = Path(source)
    if not source.is_file():
        raise CodegenError(f"C source {source} does not exist")
    cmd = find_compiler(cc)
    opt = tuple(opt_flags if opt_flags is not None else DEFAULT_OPT_FLAGS)
    flags = opt + OBJECT_FLAGS + tuple(extra_flags)
    incs = [Path(d) for d in include_dirs]
    identity = _compiler_identity(cmd)
    parts = [("source", source.read_bytes())] + [
        (hdr.name, hdr.read_bytes()) for hdr in _quoted_headers(source, incs)]
    digest = _cache_key(cmd, identity, flags, parts)
    cache = Path(cache_dir) if cache_dir else build_dir() / "cache"
    obj = cache / digest[:20] / f"{source.stem}.o"
    if obj.is_file():
        return ObjectFile(obj, digest, True, flags)
    _run_compiler(cmd + list(flags) + [f"-I{d}" for d in incs] + ["-c", str(source)], obj,
                  f"compiling {source.name} ({source.stat().st_size / 1e6:.1f} MB, "
                  f"{' '.join([cmd[0], *opt])})", [source])
    return ObjectFile(obj, digest, False, flags)


def compile_shared(sources: Iterable[Path | str], name: str, *, cc: str | None = None,
                   opt_flags: Sequence[str] | None = None, extra_flags: Sequence[str] = (),
                   include_dirs: Sequence[Path | str] = (), cache_dir: Path | str | None = None,
                   objects: Sequence[Path | str] = ()) -> SharedLibrary:
    """Compile C ``sources`` into ``lib<name>.so`` under the cache, or reuse a cached build.

    ``objects`` (e.g. from :func:`compile_object`) are linked in as they are. The cache key
    hashes every source's and object's bytes, every header in ``include_dirs`` and next to
    the sources, the compiler's identity and all flags, so any change rebuilds and nothing
    stale is reused. On failure the compiler's message is shown with the file at fault.
    """
    sources = [Path(s) for s in sources]
    objects = [Path(o) for o in objects]
    for s in sources + objects:
        if not s.is_file():
            raise CodegenError(f"{'C source' if s in sources else 'object file'} {s} does "
                               "not exist")
    cmd = find_compiler(cc)
    opt = tuple(opt_flags if opt_flags is not None else DEFAULT_OPT_FLAGS)
    flags = opt + BASE_FLAGS + tuple(extra_flags)
    incs = [Path(d) for d in include_dirs]
    identity = _compiler_identity(cmd)
    parts = [(s.name, s.read_bytes()) for s in sources + objects]
    for d in [s.parent for s in sources] + incs:
        parts += [(hdr.name, hdr.read_bytes()) for hdr in sorted(Path(d).glob("*.h"))]
    digest = _cache_key(cmd, identity, flags, parts)
    cache = Path(cache_dir) if cache_dir else build_dir() / "cache"
    lib = cache / digest[:20] / f"lib{name}.so"
    if lib.is_file():
        return SharedLibrary(lib, digest, True, cmd[0], flags, identity)
    source_bytes = sum(s.stat().st_size for s in sources)
    _run_compiler(cmd + list(flags) + [f"-I{d}" for d in incs] + [str(s) for s in sources]
                  + [str(o) for o in objects] + ["-lm"], lib,
                  f"compiling lib{name}.so ({len(sources)} C file"
                  f"{'s' if len(sources) != 1 else ''}, {source_bytes / 1e6:.1f} MB"
                  + (f", {len(objects)} object file{'s' if len(objects) != 1 else ''}"
                     if objects else "") + f", {' '.join([cmd[0], *opt])})",
                  sources + objects)
    return SharedLibrary(lib, digest, False, cmd[0], flags, identity)


def load_functions(lib: SharedLibrary | Path | str, names: Iterable[str]) -> dict[str, ca.Function]:
    """Load compiled Functions from a shared library through ``casadi.external``."""
    path = str(lib.path if isinstance(lib, SharedLibrary) else lib)
    out = {}
    for n in names:
        try:
            out[n] = ca.external(n, path)
        except RuntimeError as exc:
            raise CodegenError(f"cannot load function {n!r} from {path}: {exc}") from None
    return out


@dataclass(frozen=True)
class CompiledFunctions:
    """Generated code, its compiled library, and the loaded Functions by name."""

    code: GeneratedCode
    library: SharedLibrary
    functions: dict

    def __getitem__(self, name: str) -> ca.Function:
        try:
            return self.functions[name]
        except KeyError:
            raise CodegenError(
                f"compiled library {self.library.path.name} has no function {name!r}; it has "
                f"{', '.join(self.functions)}"
            ) from None


def compile_functions(functions: Sequence[ca.Function], name: str, *,
                      out_dir: Path | str | None = None, cc: str | None = None,
                      opt_flags: Sequence[str] | None = None) -> CompiledFunctions:
    """Generate, compile (cached) and load ``functions`` as one library called ``name``."""
    out_dir = Path(out_dir) if out_dir else build_dir() / "codegen" / name
    code = generate_c(functions, name, out_dir)
    flags = default_opt_flags(functions) if opt_flags is None else opt_flags
    lib = compile_shared([code.c_file], name, cc=cc, opt_flags=flags)
    return CompiledFunctions(code, lib, load_functions(lib, code.functions))


# -------------------------------------------------------------------------------- loop drivers
@dataclass(frozen=True)
class LoopLibrary:
    """A loop driver of :mod:`toolkit.drivers` compiled with the generated Functions it calls
    into one shared library, loaded, its entry points bound (``loop["run"]``)."""

    template: str
    prefix: str
    code: GeneratedCode
    driver_c: Path
    library: SharedLibrary
    entries: dict

    def __getitem__(self, entry: str):
        return self.entries[entry]


#: Entry points of every loop library this process loaded, by library file and template: a
#: library is loaded and bound once, whoever asks (one compile cache on disk, one here).
_LOADED_LOOPS: dict[tuple[str, str], dict] = {}


def load_loop(path: Path | str, template: str, prefix: str) -> dict:
    """The bound entry points of loop ``template`` (prefix ``prefix``) in the library ``path``,
    loaded once per process."""
    key = (str(path), template)
    entries = _LOADED_LOOPS.get(key)
    if entries is None:
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as exc:
            raise CodegenError(f"cannot load the loop library {path}: {exc}") from None
        entries = _LOADED_LOOPS[key] = drivers.bind(lib, template, prefix)
    return entries


def compile_loop(template: str, name: str, functions: dict[str, ca.Function], *,
                 prefix: str, nx: int, nu: int, n_params: int, n_signals: int,
                 defines: dict[str, int] | None = None, library: str | None = None,
                 cc: str | None = None, opt_flags: Sequence[str] | None = None,
                 out_dir: Path | str | None = None,
                 generated: Callable[[GeneratedCode], None] | None = None) -> LoopLibrary:
    """Generate C for ``functions`` (role -> Function, the roles of ``drivers.ROLES``) as the
    translation unit ``name``, render loop ``template`` around them (entry points
    ``prefix_ENTRY``), compile both into ``lib<library>.so`` (default ``NAME_TEMPLATE``; cached
    by content hash) and load it.

    ``opt_flags`` None: :func:`default_opt_flags` of the Functions. Sizes are those of the
    state, the inputs, the parameters and the signals; ``defines`` further sizes a template
    needs (``ND`` of the tangent loop). ``generated(code)`` is called once the C is written,
    before it compiles (a status line).
    """
    out_dir = Path(out_dir) if out_dir else build_dir() / "codegen" / name
    fns = list({f.name(): f for f in functions.values()}.values())
    code = generate_c(fns, name, out_dir)
    driver = out_dir / f"{name}_{template}.c"
    text = drivers.render(template, prefix, code.h_file.name,
                          {role: f.name() for role, f in functions.items()}, nx=nx, nu=nu,
                          n_params=n_params, n_signals=n_signals, defines=defines)
    write_if_changed(driver, text.encode())
    if generated is not None:
        generated(code)
    flags = default_opt_flags(fns) if opt_flags is None else opt_flags
    lib = compile_shared([code.c_file, driver], library or f"{name}_{template}", cc=cc,
                         opt_flags=flags)
    return LoopLibrary(template, prefix, code, driver, lib, load_loop(lib.path, template, prefix))
