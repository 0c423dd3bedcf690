"""Run a flattened diagram for many samples inside compiled code.

``simulate(flat, settings)`` generates C for the diagram's step Function and a small C driver loop,
compiles both into one shared library (cached by content hash) and calls the loop once per chunk
of samples; each sample's signals are written straight into a preallocated numpy buffer. Between
chunks Python shows progress, hands the new samples to ``on_chunk`` (live streaming) and honours
Ctrl-C. A non-finite state stops the run with a :class:`SimulationError` that names the step, the
time and the first non-finite state component.

``simulate_python(flat, n_steps)`` calls the step from Python once per sample: the slow reference
used by the benchmark and as a cross-check. Both return a :class:`toolkit.result.SimResult` with
sample ``k`` at ``t0 + k*dt`` (signals are the block outputs at that time; the state after the
last sample is ``metadata["x_final"]``).

The step is called as ``step(t, x, u, p) -> (x_next, y, signals)``, the toolkit's one argument
order for dynamics (arguments ``arg[0..3]`` of the generated C function). The loop is
``NAME_run`` of :mod:`toolkit.drivers` (``toolkit/drivers/run.c``, one per diagram ``NAME``)::

    int NAME_run(const double* x0, double t0, long k0, double dt, const double* p,
                 const double* u, long n, double* x_out_last, double* signals_out,
                 long* bad);

runs samples ``k0 .. k0+n-1`` at times ``t0 + k*dt`` (computed this way, not accumulated, so a run
is bit-identical whatever its chunking) with external inputs ``u`` (``n`` rows of ``nu``), writes
``n`` rows of signals, leaves the last state in ``x_out_last`` and returns a
:class:`toolkit.drivers.Status`: 0, or 1 when a state became non-finite (its sample index,
relative to ``k0``, in ``*bad``; ``x_out_last`` then holds that non-finite state), 2 when the step
function failed, -1 when memory ran out.
"""

from __future__ import annotations

import ctypes
import os
import time as _time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from toolkit import drivers
from toolkit.drivers import doubles, ints, longs
from toolkit.codegen import (GeneratedCode, LoopLibrary, SharedLibrary, compile_loop,
                             load_functions)
from toolkit.diagram import ContinuousPart, FlatDiagram
from toolkit.errors import SimulationError, ToolkitError
from toolkit.names import did_you_mean
# Progress and InterruptFlag moved to toolkit.progress; still importable from here
from toolkit.progress import InterruptFlag, Progress, status_line
from toolkit.result import SignalInfo, SimResult

#: Samples of the first call of the compiled loop (progress, streaming and Ctrl-C act between
#: calls); with ``chunk=None`` later calls grow until one takes about CHUNK_SECONDS.
DEFAULT_CHUNK = 1000
CHUNK_SECONDS = 0.05
#: Largest chunk the growth reaches (it bounds the copy buffer of a run that records a subset).
MAX_CHUNK = 1 << 20
#: Most samples a run may have: sample indices and times stay exact in a double below 2**53.
MAX_STEPS = 2 ** 53
#: Memory [bytes] one element of a CasADi SX expression takes (casadi 3.8, measured: about 90
#: per symbol and 110 per operation), for lower bounds of what building a structure needs.
SX_ELEMENT_BYTES = 100
#: Share of the available memory a run may plan to use; the rest is left to everything else.
MEMORY_SHARE = 0.9


@dataclass
class CompiledStep:
    """The step of a FlatDiagram compiled with its loop driver (``toolkit/drivers/run.c``) into
    one shared library.

    ``external`` is the compiled step as a ``casadi.external`` Function (same signature as
    ``flat.step``); :meth:`run` calls the driver loop.
    """

    flat: FlatDiagram
    loop: LoopLibrary
    external: ca.Function

    @property
    def code(self) -> GeneratedCode:
        return self.loop.code

    @property
    def driver_c(self) -> Path:
        return self.loop.driver_c

    @property
    def library(self) -> SharedLibrary:
        return self.loop.library

    def run(self, x0: np.ndarray, k0: int, t0: float, p: np.ndarray, u_rows: np.ndarray,
            signals_out: np.ndarray) -> tuple[int, np.ndarray, int]:
        """Run ``len(signals_out)`` samples from sample ``k0``; returns (status, x_last, bad)."""
        n = signals_out.shape[0]
        x0 = np.ascontiguousarray(x0, dtype=float)
        p = np.ascontiguousarray(p, dtype=float)
        u_rows = np.ascontiguousarray(u_rows, dtype=float)
        if signals_out.dtype != np.float64 or not signals_out.flags.c_contiguous:
            raise SimulationError("signals buffer must be a C-contiguous float64 array")
        x_last = np.empty(max(self.flat.nx, 1))
        bad = ctypes.c_long(-1)
        status = self.loop["run"](doubles(x0), ctypes.c_double(t0),
                                  ctypes.c_long(k0), ctypes.c_double(self.flat.sample_time),
                                  doubles(p), doubles(u_rows), ctypes.c_long(n),
                                  doubles(x_last), doubles(signals_out),
                                  ctypes.byref(bad))
        return int(status), x_last[:self.flat.nx].copy(), int(bad.value)


def driver_source(flat: FlatDiagram) -> str:
    """C source of the sample loop ``NAME_run`` for ``flat`` (deterministic text)."""
    name = flat.c_name
    return drivers.render("run", name, f"{name}.h", {"STEP": name}, nx=flat.nx, nu=flat.nu,
                          n_params=flat.n_params, n_signals=flat.n_signals)


def compile_step(flat: FlatDiagram, *, cc: str | None = None,
                 opt_flags: Sequence[str] | None = None,
                 status: Callable[[str], None] | None = None) -> CompiledStep:
    """Generate, compile (cached by content hash) and load the step and its driver loop.

    The result is also remembered on ``flat`` for these ``cc``/``opt_flags``. ``status(text)``
    receives a line before and after each stage (generating C, compiling) of a new build.
    """
    key = ("compiled", cc, None if opt_flags is None else tuple(opt_flags))
    if key in flat.cache:
        return flat.cache[key]
    say = status or (lambda text: None)
    name = flat.c_name
    started = _time.perf_counter()
    say(f"{flat.name}: generating C for the step ({flat.step.n_instructions():,} "
        "instructions)...")
    loop = compile_loop("run", name, {"STEP": flat.step}, prefix=name, nx=flat.nx, nu=flat.nu,
                        n_params=flat.n_params, n_signals=flat.n_signals, cc=cc,
                        opt_flags=opt_flags, library=name,
                        generated=lambda code: say(
                            f"{flat.name}: compiling {code.c_file.stat().st_size / 1e3:,.0f} kB "
                            "of C (cached by content)..."))
    say(f"{flat.name}: step " + ("found in the compile cache" if loop.library.cache_hit
                                 else "compiled")
        + f", {_time.perf_counter() - started:.1f} s")
    external = load_functions(loop.library, [name])[name]
    compiled = CompiledStep(flat, loop, external)
    flat.cache[key] = compiled
    return compiled


#: ``SimulationSettings.solver`` values: "rk4" is the diagram's own fixed-step integrator
#: inside its step (rk4 or euler, with its substeps), bit for bit as ever; the others
#: integrate the continuous states with a variable-step solver between sample instants.
SOLVERS = ("rk4", "dopri5", "rodas4")


@dataclass
class CompiledHybrid:
    """A diagram compiled with the variable-step loop ``toolkit/drivers/hybrid.c``: the sample
    instants by the SAMPLE Function, the continuous states between them by ode_core.c's
    Dormand-Prince or RODAS4. :meth:`run` has :meth:`CompiledStep.run`'s shape."""

    flat: FlatDiagram
    loop: LoopLibrary
    part: ContinuousPart
    method: int
    rtol: float
    atol: float
    stats: dict
    #: what one compiled call leaves the next of the run (hybrid.c's ``carry``: the step to
    #: try next, the Zeno count, the last event's instant and indicator)
    carry: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -np.inf, -1.0]))
    #: the events of the run so far (at most ``RECORDED_EVENTS`` per call), in time order
    events: list = field(default_factory=list)

    def run(self, x0: np.ndarray, k0: int, t0: float, p: np.ndarray, u_rows: np.ndarray,
            signals_out: np.ndarray) -> tuple[int, np.ndarray, int]:
        """Run ``len(signals_out)`` samples from sample ``k0``; returns (status, x_last, bad)
        and adds the solver's counters of the call to :attr:`stats`."""
        from toolkit.solvers import RECORDED_EVENTS, STATS, SolverSettings

        n = signals_out.shape[0]
        x0 = np.ascontiguousarray(x0, dtype=float)
        p = np.ascontiguousarray(p, dtype=float)
        u_rows = np.ascontiguousarray(u_rows, dtype=float)
        x_last = np.empty(max(self.flat.nx, 1))
        stats = np.zeros(len(STATS))
        bad = ctypes.c_long(-1)
        part = self.part
        directions, terminate = (np.array(v or [0], dtype=np.intc)
                                 for v in (part.directions, part.terminate))
        rules = SolverSettings()
        capacity = RECORDED_EVENTS if part.events else 0
        rec_t, rec_i = np.zeros(max(capacity, 1)), np.zeros(max(capacity, 1), dtype=np.int_)
        rec_x = np.zeros((max(capacity, 1), 2 * max(part.continuous.size, 1)))
        status = self.loop["hybrid"](
            self.method, doubles(x0), t0, k0, self.flat.sample_time, doubles(p),
            doubles(u_rows), n, part.continuous.size, longs(part.continuous), self.rtol,
            self.atol, doubles(self.carry), 1e300, 1_000_000_000, ints(directions),
            ints(terminate), rules.min_event_interval, rules.max_events, capacity,
            doubles(rec_t), longs(rec_i), doubles(rec_x), doubles(x_last), doubles(signals_out),
            doubles(stats), ctypes.byref(bad))
        self.events += [(float(rec_t[r]), part.events[int(rec_i[r])])
                        for r in range(min(int(stats[8]), capacity))]
        for key, value in zip(STATS, stats):
            if key in ("t_reached", "last_step"):
                self.stats[key] = float(value)
            else:
                self.stats[key] = self.stats.get(key, 0) + int(value)
        return int(status), x_last[:self.flat.nx].copy(), int(bad.value)


def compile_hybrid(flat: FlatDiagram, solver: str, rtol: float, atol: float, *,
                   cc: str | None = None, opt_flags: Sequence[str] | None = None,
                   status: Callable[[str], None] | None = None) -> CompiledHybrid:
    """The variable-step loop of ``flat`` for ``solver`` ("dopri5" or "rodas4"), compiled
    (cached by content) and remembered on ``flat``; ``rtol``/``atol`` as in
    :class:`toolkit.solvers.SolverSettings` (checked there)."""
    from toolkit.solvers import METHODS, SolverSettings

    SolverSettings(method=solver, rtol=rtol, atol=atol)  # the checks of every variable-step run
    if flat.continuous_part is None:
        raise SimulationError(f"diagram {flat.name}: solver {solver!r} cannot run it: only its "
                              "fixed-step step is known (it calls blocks as MX Functions, or "
                              "it was read back from an FMU); use solver='rk4'")
    key = ("hybrid", cc, None if opt_flags is None else tuple(opt_flags))
    if key not in flat.cache:
        say = status or (lambda text: None)
        part = flat.continuous_part()
        name = f"{flat.c_name}_vs"
        say(f"{flat.name}: generating C for the {solver} loop...")
        loop = compile_loop("hybrid", name, dict(part.functions), prefix=name,
                            nx=part.continuous.size, nu=part.n_held, n_params=flat.n_params,
                            n_signals=flat.n_signals, cc=cc, opt_flags=opt_flags,
                            defines={"NEV": len(part.events), "NREL": 0, "NXF": flat.nx,
                                     "NUF": flat.nu})
        flat.cache[key] = (loop, part)
    loop, part = flat.cache[key]
    return CompiledHybrid(flat, loop, part, METHODS[solver], float(rtol), float(atol), {})


# ------------------------------------------------------------------------------------ settings
@dataclass(frozen=True)
class SimulationSettings:
    """How :func:`simulate` runs a flattened diagram (what :func:`simulate_python` uses of it:
    the run, its vectors, ``record`` and ``metadata``).

    * the run: ``n_steps`` samples or ``duration`` [s] (exactly one), from ``t0`` [s];
    * ``x0``, ``p``: full vectors or overrides ``{"block.state": value, "plant.x.phi": 0.1,
      "gain.k": 2}`` of the diagram's initial state and parameters;
    * ``u``: external inputs (Inports): a constant vector, ``(n, nu)`` rows per sample, or
      ``{inport: value or per-sample array}``; default the Inports' defaults;
    * ``record``: signals to keep: ``None`` (all block outputs as ``"block.port"`` and every
      Outport by name), a list of references, or ``{friendly name: "block.port"}``;
    * ``chunk``: samples per compiled call (default: start at 1000 and grow while a call takes
      under ~50 ms, so tiny steps do not pay for the calls); ``progress``: True for a status
      line on stderr, False, or ``fn(done, total)``; ``on_chunk(result)`` receives each chunk's
      new samples. Results do not depend on the chunking (bit for bit);
    * ``metadata``: extra entries of the result's metadata; ``cc``, ``opt_flags``: the C
      compiler and its optimisation flags (default: ``codegen.default_opt_flags``);
    * ``solver``: ``"rk4"`` (the diagram's fixed-step integrator inside its step, as it
      declares it: rk4 or euler with its substeps) or a variable-step solver, ``"dopri5"``
      (Dormand-Prince 5(4)) or ``"rodas4"`` (stiff), that integrates the continuous states
      between the sample instants with the local error below ``atol + rtol*|x|``; sampled
      blocks still run at their instants, their outputs held in between (``docs/solvers.md``).
    """

    n_steps: int | None = None
    duration: float | None = None
    x0: object = None
    p: object = None
    u: object = None
    t0: float = 0.0
    record: object = None
    chunk: int | None = None
    progress: bool | Callable[[int, int], None] = True
    on_chunk: Callable[[SimResult], None] | None = None
    metadata: Mapping | None = None
    cc: str | None = None
    opt_flags: Sequence[str] | None = None
    solver: str = "rk4"
    rtol: float = 1e-6
    atol: float = 1e-9

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise SimulationError(f"solver {self.solver!r} is unknown; the solvers: "
                                  f"{', '.join(SOLVERS)}" + did_you_mean(str(self.solver),
                                                                       SOLVERS))


_SETTING_NAMES = tuple(f.name for f in fields(SimulationSettings))
#: The settings a run stepped from Python uses (no compiled code, chunks or progress).
_PYTHON_SETTINGS = ("n_steps", "duration", "x0", "p", "u", "t0", "record", "metadata")


def simulation_settings(settings: SimulationSettings | int | None = None, *, caller: str,
                        allowed: Sequence[str] = _SETTING_NAMES,
                        **options) -> SimulationSettings:
    """``settings`` (a :class:`SimulationSettings`, or the number of samples as the old second
    argument of :func:`simulate` was) with keyword ``options`` replacing its fields."""
    unknown = [k for k in options if k not in allowed]
    if unknown:
        raise TypeError(f"{caller}() got an unknown option {unknown[0]!r}"
                        + did_you_mean(unknown[0], allowed)
                        + f"; its options are {', '.join(allowed)}")
    if settings is None:
        return SimulationSettings(**options)
    if isinstance(settings, SimulationSettings):
        return replace(settings, **options) if options else settings
    if "n_steps" in options:
        raise TypeError(f"{caller}() got n_steps twice (as the second argument and as a "
                        "keyword)")
    return SimulationSettings(n_steps=settings, **options)


# ------------------------------------------------------------------------------------ planning
@dataclass
class _Plan:
    """Everything a run needs, checked: vectors, sample count, recorded columns."""

    flat: FlatDiagram
    n: int
    t0: float
    x0: np.ndarray
    p: np.ndarray
    u: np.ndarray          # (n, nu)
    names: list[str]       # recorded signal names
    infos: list[SignalInfo]
    columns: np.ndarray    # signal columns, concatenated over the recorded signals
    metadata: dict

    def time(self, a: int, b: int) -> np.ndarray:
        return self.t0 + np.arange(a, b, dtype=float) * self.flat.sample_time

    def result(self, rec: np.ndarray, a: int, b: int, extra: dict) -> SimResult:
        """A SimResult of recorded rows ``a:b`` (``rec`` holds those rows)."""
        data, info, start = {}, {}, 0
        for name, inf in zip(self.names, self.infos):
            data[name] = rec[:, start:start + inf.width]
            info[name] = inf
            start += inf.width
        return SimResult(self.time(a, b), data, info, {**self.metadata, **extra})


def step_count(step_size: float, n_steps: int | None = None, duration: float | None = None, *,
               error: type[ToolkitError] = SimulationError, step_name: str = "sample",
               run_name: str = "a simulation") -> int:
    """The number of steps of ``step_size`` [s] in a run given by ``n_steps`` or ``duration``.

    Exactly one of the two is given: ``n_steps`` an integer, or ``duration`` [s] a whole number
    of steps (relative tolerance 1e-9); the run must have at least one step. Otherwise raises
    ``error`` with a message that calls a step ``step_name`` and the run ``run_name`` (a
    simulation's samples, a co-simulation's macro steps).
    """
    if (n_steps is None) == (duration is None):
        raise error(f"give exactly one of n_steps ({step_name}s) or duration (seconds)")
    if duration is not None:
        ratio = float(duration) / step_size
        if ratio > MAX_STEPS:   # also an infinite ratio: 1e308 s / 1 ms
            count = f"{ratio:.3g}" if np.isfinite(ratio) else "more than 1e308"
            raise error(f"duration {duration!r} s is too long: it would be {count} "
                        f"{step_name}s of {step_size:g} s, and a run counts at most "
                        f"{MAX_STEPS:.3g}; give a shorter duration")
        # round() of an infinite or NaN ratio raises, so those are caught before it
        n = int(round(ratio)) if np.isfinite(ratio) else 0
        if not np.isfinite(ratio) or abs(ratio - n) > 1e-9 * max(1.0, abs(ratio)):
            raise error(f"duration {duration!r} s is not a whole number of {step_name}s of "
                        f"{step_size:g} s")
    else:
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)):
            raise error(f"n_steps must be an integer, got {n_steps!r}")
        n = int(n_steps)
    if n < 1:
        raise error(f"{run_name} needs at least one {step_name}, got {n}")
    return n


def available_memory() -> int | None:
    """Memory [bytes] the system can give a new allocation without swapping (None: unknown).

    Linux's ``MemAvailable``; elsewhere the free physical pages.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(n: float) -> str:
    """``n`` bytes as a short text with a binary unit (``74.5 GiB``)."""
    if abs(n) < 1024:
        return f"{n:.0f} B"
    for unit in ("KiB", "MiB", "GiB", "TiB", "PiB"):
        n /= 1024
        if abs(n) < 1024:
            break
    return f"{n:.1f} {unit}"


def memory_problem(needed: float, what: str, change: str) -> str | None:
    """Why ``needed`` bytes for ``what`` cannot be had (None when they fit): how much ``what``
    needs, how much is available, and ``change`` (what to change). With the available memory
    unknown nothing is refused."""
    available = available_memory()
    if available is None or needed <= MEMORY_SHARE * available:
        return None
    return (f"{what} needs {format_bytes(needed)} of memory, but {format_bytes(available)} are "
            f"available; {change}")


def check_memory(needed: float, what: str, change: str,
                 error: type[ToolkitError] = SimulationError) -> None:
    """Raise ``error`` with the :func:`memory_problem` of ``needed`` bytes, if there is one."""
    problem = memory_problem(needed, what, change)
    if problem:
        raise error(problem)


def run_memory(flat: FlatDiagram, n: int, n_columns: int) -> dict[str, int]:
    """Bytes a compiled run of ``n`` samples recording ``n_columns`` columns allocates, by use."""
    chunk = min(n, MAX_CHUNK)
    return {"results": 8 * n * (n_columns + 1),            # the columns and the time vector
            "inputs": 8 * n * flat.nu,
            "buffers": 8 * chunk * flat.n_signals + 16 * (flat.nx + flat.n_params)}


def _input_rows(flat: FlatDiagram, u, n: int) -> np.ndarray:
    """External inputs as (n, nu): None, a constant vector, (n, nu) rows, or {inport: values}."""
    if u is None:
        return np.tile(flat.u0, (n, 1))
    if isinstance(u, Mapping):
        rows = np.tile(flat.u0, (n, 1))
        for name, values in u.items():
            slot = flat.inputs[name]
            v = np.asarray(values, dtype=float)
            if v.size == slot.width:
                rows[:, slot.start:slot.stop] = v.ravel()
            elif v.shape in ((n, slot.width), (n,)) and v.size == n * slot.width:
                rows[:, slot.start:slot.stop] = v.reshape(n, slot.width)
            else:
                raise SimulationError(
                    f"input {name!r}: give {slot.width} value(s) or an array of shape "
                    f"({n}, {slot.width}) (one row per sample), got shape {v.shape}")
        return rows
    v = np.asarray(u, dtype=float)
    if v.size == flat.nu and v.ndim <= 1:
        return np.tile(v.ravel(), (n, 1))
    if v.shape == (n, flat.nu):
        return v.copy()
    raise SimulationError(f"u: give {flat.nu} value(s) or an array of shape ({n}, {flat.nu}) "
                          f"(inputs {', '.join(flat.inputs.names()) or 'none'}), got {v.shape}")


def _recorded(flat: FlatDiagram, record) -> tuple[list[str], list[SignalInfo], np.ndarray]:
    if record is None:
        refs = {n: n for n in flat.signals.names()}
        refs.update({n: n for n in flat.outport_sources})
    elif isinstance(record, Mapping):
        refs = dict(record)
    elif isinstance(record, str):
        refs = {record: record}
    else:
        refs = {r: r for r in record}
    names, infos, cols = [], [], []
    for name, ref in refs.items():
        c, inf = flat.signal_columns(str(ref))
        names.append(name)
        infos.append(SignalInfo(name, inf.components, inf.units, inf.description))
        cols.append(c)
    columns = np.concatenate(cols).astype(np.intp) if cols else np.zeros(0, dtype=np.intp)
    return names, infos, columns


def _plan(flat: FlatDiagram, settings: SimulationSettings, engine: str) -> _Plan:
    from toolkit import __version__

    s = settings
    x0, p, u, t0, record, metadata = s.x0, s.p, s.u, s.t0, s.record, s.metadata
    n = step_count(flat.sample_time, s.n_steps, s.duration)
    if isinstance(t0, bool) or not isinstance(t0, (int, float, np.number)) or not np.isfinite(t0):
        raise SimulationError(f"t0 must be a finite start time in seconds, got {t0!r}")
    x0v, pv = flat.initial_state(x0), flat.parameter_vector(p)
    bad = np.flatnonzero(~np.isfinite(x0v))
    if bad.size:
        name = flat.states.component_names()[bad[0]]
        raise SimulationError(f"initial state {name} = {x0v[bad[0]]} is not finite; give a "
                              "finite x0")
    names, infos, columns = _recorded(flat, record)
    need = run_memory(flat, n, columns.size)
    check_memory(sum(need.values()),
                 f"diagram {flat.name}: a run of {n} samples recording {columns.size} signal "
                 f"columns (results {format_bytes(need['results'])}, inputs and buffers "
                 f"{format_bytes(need['inputs'] + need['buffers'])})",
                 "shorten the run (a shorter duration, fewer samples) or record fewer signals")
    meta = dict(metadata or {})
    meta.update({
        "diagram": flat.name, "sample_time": flat.sample_time, "t0": float(t0), "n_steps": n,
        "integrator": flat.integrator, "substeps": flat.substeps,
        "parameters": flat.params.by_name(pv), "x0": x0v.tolist(),
        "state_names": flat.states.component_names(), "toolkit_version": __version__,
        "engine": engine,
    })
    return _Plan(flat, n, float(t0), x0v, pv, _input_rows(flat, u, n), names, infos, columns,
                 meta)


def _non_finite(plan: _Plan, k: int, x_bad: np.ndarray, partial: SimResult) -> SimulationError:
    comps = plan.flat.states.component_names()
    idx = np.flatnonzero(~np.isfinite(x_bad))
    first = idx[0]
    t = plan.t0 + k * plan.flat.sample_time
    others = f" ({idx.size - 1} more non-finite)" if idx.size > 1 else ""
    err = SimulationError(
        f"diagram {plan.flat.name}: the state became non-finite in step {k} (t = {t:.9g} s -> "
        f"{t + plan.flat.sample_time:.9g} s): {comps[first]} = {x_bad[first]}{others}; check "
        "the parameters and initial state, or reduce the sample time")
    err.partial_result = partial
    err.step, err.time, err.state = k, t, comps[first]
    return err


# ------------------------------------------------------------------------------------- running
def not_a_flat_diagram(obj) -> str:
    """What to do instead, when ``simulate`` is given something else than a FlatDiagram."""
    kind = type(obj).__name__
    if kind == "FinalizedModel":
        return ("simulate() runs a flattened diagram, got a FinalizedModel; run a model alone "
                "with toolkit.open_loop.simulate_model(model, duration=..., sample_time=..., "
                "inputs={...})")
    if kind == "Diagram":
        return "simulate() runs a flattened diagram, got a Diagram; pass diagram.flatten()"
    return f"simulate() runs a flattened diagram (Diagram.flatten()), got a {kind}"


def simulate(flat: FlatDiagram, settings: SimulationSettings | int | None = None, /,
             **options) -> SimResult:
    """Simulate ``flat`` in compiled code as ``settings`` say (a :class:`SimulationSettings`:
    ``n_steps`` samples or ``duration`` seconds, start vectors, recorded signals, chunks,
    progress, ...).

    The fields may also be given as keywords, alone or replacing those of ``settings``:
    ``simulate(flat, duration=3.0, p={"gain.k": 2})``, and the second argument may be the
    number of samples: ``simulate(flat, 400, x0=x0)``.

    Ctrl-C stops between chunks and returns the samples so far (``metadata["interrupted"]``).
    Raises :class:`SimulationError` when a state becomes non-finite (with ``.partial_result``).
    """
    if not isinstance(flat, FlatDiagram):
        raise SimulationError(not_a_flat_diagram(flat))
    settings = simulation_settings(settings, caller="simulate", **options)
    chunk, progress, on_chunk = settings.chunk, settings.progress, settings.on_chunk
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer))
                              or chunk < 1):
        raise SimulationError(f"chunk must be a positive number of samples, got {chunk!r}")
    size = int(chunk or DEFAULT_CHUNK)
    plan = _plan(flat, settings, "compiled")
    status = status_line if progress is True else None
    if settings.solver == "rk4":
        compiled = compile_step(flat, cc=settings.cc, opt_flags=settings.opt_flags,
                                status=status)
    else:
        compiled = compile_hybrid(flat, settings.solver, settings.rtol, settings.atol,
                                  cc=settings.cc, opt_flags=settings.opt_flags, status=status)
        plan.metadata.update({"solver": settings.solver, "rtol": settings.rtol,
                              "atol": settings.atol})
    n, ncols = plan.n, plan.columns.size
    rec = np.empty((n, ncols))
    # recording every signal in order: the compiled loop writes straight into the result
    direct = ncols == flat.n_signals and np.array_equal(plan.columns, np.arange(ncols))
    buf = None
    report = Progress(progress, flat.name, n)
    x, done, interrupted, stopped = plan.x0, 0, False, None
    with InterruptFlag() as stop:
        while done < n:
            m = min(size, n - done)
            if not direct and (buf is None or buf.shape[0] < m):
                buf = np.empty((m, flat.n_signals))
            out = rec[done:done + m] if direct else buf[:m]
            started = _time.perf_counter()
            status, x_last, bad = compiled.run(x, done, plan.t0, plan.p, plan.u[done:done + m],
                                               out)
            if chunk is None and _time.perf_counter() - started < CHUNK_SECONDS / 2:
                size = min(2 * size, MAX_CHUNK)
            ended = status in (drivers.Status.TERMINATED, drivers.Status.ZENO)
            if ended and settings.solver != "rk4":
                rows = bad + 1
                if not direct:
                    rec[done:done + rows] = buf[:rows, plan.columns]
                if on_chunk is not None:
                    on_chunk(plan.result(rec[done:done + rows].copy(), done, done + rows, {}))
                x, done = x_last, done + rows
                t_end = compiled.stats["t_reached"]
                stopped = (f"diagram {flat.name}: " + (
                    f"an event ended the run at t = {t_end:.12g} s"
                    if status == drivers.Status.TERMINATED else f"events accumulate at t = {t_end:.12g} s (a Zeno point); the run "
                    "ends there"))
                report(done, final=True, note="  (stopped by an event)")
                break
            if status not in (0, 1) and settings.solver != "rk4":
                from toolkit.solvers import _STATUS_TEXT

                raise SimulationError(
                    f"diagram {flat.name}: the {settings.solver} run stopped in step "
                    f"{done + max(bad, 0)} (t = {compiled.stats.get('t_reached', 0.0):.9g} s): "
                    + _STATUS_TEXT.get(status, f"status {status}"))
            if status not in (0, 1):
                raise SimulationError(
                    f"diagram {flat.name}: the compiled step failed (status {status}) at step "
                    f"{done + max(bad, 0)}" + ("; out of memory" if status == -1 else ""))
            rows = m if status == 0 else bad + 1
            if not direct:
                rec[done:done + rows] = buf[:rows, plan.columns]
            if on_chunk is not None and rows:
                on_chunk(plan.result(rec[done:done + rows].copy(), done, done + rows, {}))
            if status == 1:
                done += rows
                report(done, final=True, note="  (stopped: non-finite state)")
                partial = plan.result(rec[:done], 0, done, {"interrupted": False})
                raise _non_finite(plan, done - 1, x_last, partial)
            x, done = x_last, done + m
            report(done, final=done == n)
            if stop.set and done < n:
                interrupted = True
                report(done, final=True, note="  (interrupted)")
                break
    extra = {} if settings.solver == "rk4" else {
        "solver_stats": dict(compiled.stats), "stopped": stopped,
        "events": [{"t": t, "event": name} for t, name in compiled.events]}
    return plan.result(rec[:done], 0, done, {"interrupted": interrupted, "x_final": x.tolist(),
                                             "n_steps_done": done, **extra})


def simulate_python(flat: FlatDiagram, settings: SimulationSettings | int | None = None, /, *,
                    function: ca.Function | None = None, **options) -> SimResult:
    """Like :func:`simulate` but calling the step from Python once per sample (of the
    settings it uses the run, its vectors, ``record`` and ``metadata``; as keywords, those).

    ``function`` is the step to call as ``function(t, x, u, p) -> (x_next, y, signals)``
    (default ``flat.step``, evaluated symbolically; pass ``compile_step(flat).external`` for the
    compiled one). Slow; for cross-checks and benchmarks.
    """
    settings = simulation_settings(settings, caller="simulate_python", allowed=_PYTHON_SETTINGS,
                                   **options)
    plan = _plan(flat, settings, "python")
    step = function if function is not None else flat.step
    rec = np.empty((plan.n, plan.columns.size))
    x, dt = plan.x0, flat.sample_time
    for k in range(plan.n):
        x_new, _, sig = step(plan.t0 + float(k) * dt, x, plan.u[k], plan.p)
        rec[k] = np.asarray(sig, dtype=float).ravel()[plan.columns]
        x_new = np.asarray(x_new, dtype=float).ravel()
        if not np.all(np.isfinite(x_new)):
            raise _non_finite(plan, k, x_new, plan.result(rec[:k + 1], 0, k + 1,
                                                          {"interrupted": False}))
        x = x_new
    return plan.result(rec, 0, plan.n, {"interrupted": False, "x_final": x.tolist(),
                                        "n_steps_done": plan.n})


__all__ = ["simulate", "simulate_python", "SimulationSettings", "simulation_settings",
           "compile_step", "CompiledStep", "driver_source", "SOLVERS", "compile_hybrid",
           "CompiledHybrid",
           "step_count", "Progress", "InterruptFlag", "DEFAULT_CHUNK", "CHUNK_SECONDS",
           "MAX_CHUNK", "MAX_STEPS", "available_memory", "check_memory", "memory_problem",
           "format_bytes",
           "run_memory", "SX_ELEMENT_BYTES"]
