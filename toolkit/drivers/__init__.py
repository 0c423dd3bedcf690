"""The compiled loop drivers: C templates that call generated CasADi Functions sample by sample.

Every loop the toolkit runs in compiled code is one template file beside this module, real C
that compiles once a short prologue defines its prefix, sizes and Functions:

==========================  ==================================  ===============================
template                    entry points (``PREFIX_...``)       used by
==========================  ==================================  ===============================
``run.c``                   ``run``                             :mod:`toolkit.simulation`
``batch.c``                 ``batch``                           :mod:`toolkit.batch`
``sensitivity_adjoint.c``   ``sens_forward``, ``sens_backward`` :mod:`toolkit.sensitivity`
``sensitivity_tangent.c``   ``sens_tangent``                    :mod:`toolkit.sensitivity`
``ode.c``                   ``ode``                             :mod:`toolkit.solvers`
``hybrid.c``                ``hybrid``                          :mod:`toolkit.simulation`
==========================  ==================================  ===============================

The variable-step loops (``ode.c``, ``hybrid.c``) share one solver core, ``ode_core.c``
(Dormand-Prince, RODAS4, step control, event location), pasted between ``common.c`` and them
(:data:`CORES`).

``common.c`` is pasted in front of each: the work arrays, the finiteness test, the sample
time ``t0 + k*dt`` and the driver ABI every loop keeps, so a new solver (an adaptive or a stiff
one) is one more template with its entry points in :data:`ENTRY_POINTS`:

* exported names are ``PREFIX_entry`` (``PREFIX`` is the diagram's C name), nothing else is
  exported (helpers are ``static``);
* a loop returns a :class:`Status` (a batch writes one per run);
* ``*bad`` names the sample at fault, counted from the first sample of the call, -1 if none.

:func:`render` gives the C text (deterministic: identical arguments, identical bytes);
:func:`bind` sets the ctypes signature of every entry point of a loaded library, from the one
table :data:`ENTRY_POINTS`. Compiling and caching is :func:`toolkit.codegen.compile_loop`'s.
"""

from __future__ import annotations

import ctypes
import enum
from functools import lru_cache
from pathlib import Path
from typing import Mapping, Sequence

from toolkit.errors import CodegenError

HERE = Path(__file__).resolve().parent


class Status(enum.IntEnum):
    """What a loop driver returns (``LOOP_*`` in ``common.c``)."""

    OK = 0
    NON_FINITE = 1     # a state (or a derivative a loop carries) became NaN or Inf
    STEP_FAILED = 2    # a generated Function reported an error
    TOO_MANY_STEPS = 3  # a variable-step solver used its step budget
    STEP_TOO_SMALL = 4  # a variable-step solver's step fell below round-off of the time
    SINGULAR = 5       # a stiff solver's iteration matrix stayed singular
    BAD_ARGUMENT = 6   # an argument the loop does not know (a solver method number)
    TERMINATED = 7     # an event asked to end the run (not an error)
    ZENO = 8           # events accumulate (successive instants closer than the limit)
    CHATTERING = 9     # the event iteration at one instant did not settle
    TOO_MANY_EVENTS = 10
    NO_MEMORY = -1


_DBL = ctypes.POINTER(ctypes.c_double)
_LONGS = ctypes.POINTER(ctypes.c_long)
_INTS = ctypes.POINTER(ctypes.c_int)
_D, _L = ctypes.c_double, ctypes.c_long

#: ``template -> {entry: (restype, argtypes)}``: the C signature of every entry point, written
#: once (the templates' comments say what each argument is).
ENTRY_POINTS: dict[str, dict[str, tuple]] = {
    "run": {
        # x0, t0, k0, dt, p, u, n, x_out_last, signals_out, bad
        "run": (ctypes.c_int, [_DBL, _D, _L, _D, _DBL, _DBL, _L, _DBL, _DBL, _LONGS]),
    },
    "batch": {
        # K, x0, t0, dt, p, u, n, ncols, cols, x_last, rec, status, bad, seconds
        "batch": (None, [_L, _DBL, _D, _D, _DBL, _DBL, _L, _L, _LONGS, _DBL, _DBL, _INTS,
                         _LONGS, _DBL]),
    },
    "sensitivity_adjoint": {
        # x0, t0, k0, dt, p, u, n, cols, m, stride, ck, x_last, g_out, bad
        "sens_forward": (ctypes.c_int, [_DBL, _D, _L, _D, _DBL, _DBL, _L, _LONGS, _L, _L,
                                        _DBL, _DBL, _DBL, _LONGS]),
        # ck, stride, t0, dt, p, u, k_lo, k_hi, cols, m, seed, lam, gp, bad
        "sens_backward": (ctypes.c_int, [_DBL, _L, _D, _D, _DBL, _DBL, _L, _L, _LONGS, _L,
                                         _DBL, _DBL, _DBL, _LONGS]),
    },
    "sensitivity_tangent": {
        # x0, dx0, t0, k0, dt, p, u, n, dp, cols, m, x_last, dx_last, g_out, dg_out, bad
        "sens_tangent": (ctypes.c_int, [_DBL, _DBL, _D, _L, _D, _DBL, _DBL, _L, _DBL, _LONGS,
                                        _L, _DBL, _DBL, _DBL, _DBL, _LONGS]),
    },
    "ode": {
        # method, u_rows, x0, p, u, n_out, t_out, rtol, atol, h0, hmax, max_steps, dir,
        # terminate, min_interval, max_events, capacity, rec_t, rec_i, rec_x, x_out, stats,
        # bad
        "ode": (ctypes.c_int, [ctypes.c_int, ctypes.c_int, _DBL, _DBL, _DBL, _L, _DBL, _D, _D,
                               _D, _D, _L, _INTS, _INTS, _D, _L, _L, _DBL, _LONGS, _DBL,
                               _DBL, _DBL, _LONGS]),
    },
    "hybrid": {
        # method, x0, t0, k0, dt, p, u, n, n_cont, cont, rtol, atol, carry, hmax, max_steps,
        # dir, terminate, min_interval, max_events, capacity, rec_t, rec_i, rec_x,
        # x_out_last, signals_out, stats, bad
        "hybrid": (ctypes.c_int, [ctypes.c_int, _DBL, _D, _L, _D, _DBL, _DBL, _L, _L, _LONGS,
                                  _D, _D, _DBL, _D, _L, _INTS, _INTS, _D, _L, _L, _DBL, _LONGS,
                                  _DBL, _DBL, _DBL, _DBL, _LONGS]),
    },
}

#: ``template -> the shared parts pasted between common.c and it``.
CORES: dict[str, tuple[str, ...]] = {"ode": ("ode_core",), "hybrid": ("ode_core",)}

#: ``template -> the roles of the Functions it calls`` (each role a macro of its text).
ROLES: dict[str, tuple[str, ...]] = {
    "run": ("STEP",), "batch": ("STEP",), "sensitivity_adjoint": ("STEP", "ADJOINT"),
    "sensitivity_tangent": ("TANGENT",), "ode": ("ODE", "JAC", "EVT", "RESET"),
    "hybrid": ("SAMPLE", "ODE", "JAC", "EVT", "RESET"),
}


@lru_cache(maxsize=None)
def template_text(template: str) -> str:
    """The text of ``template.c`` (or ``common.c``) beside this module."""
    return (HERE / f"{template}.c").read_text(encoding="ascii")


def _check_template(template: str) -> None:
    if template not in ENTRY_POINTS:
        raise CodegenError(f"no loop driver template {template!r}; there are "
                         f"{', '.join(sorted(ENTRY_POINTS))}")


def render(template: str, prefix: str, header: str, functions: Mapping[str, str], *,
           nx: int, nu: int, n_params: int, n_signals: int,
           defines: Mapping[str, int] | None = None) -> str:
    """C source of loop ``template`` for the generated Functions ``functions`` (role -> C name,
    the roles of :data:`ROLES`) declared in ``header``; entry points ``prefix_ENTRY``."""
    _check_template(template)
    missing = [r for r in ROLES[template] if r not in functions]
    if missing:
        raise CodegenError(f"loop driver {template!r} needs Functions for {', '.join(missing)}")
    names: Sequence[str] = list(dict.fromkeys(functions[r] for r in ROLES[template]))
    lines = [f"/* Loop driver {template}.c for {prefix} (generated by toolkit.drivers; do not "
             "edit). */",
             f"#define LOOP_PREFIX {prefix}", f'#define LOOP_HEADER "{header}"',
             "#define LOOP_FUNCTIONS(X) " + " ".join(f"X({n})" for n in names),
             *(f"#define {role} {functions[role]}" for role in ROLES[template]),
             f"#define NX {nx}", f"#define NU {nu}", f"#define NP {n_params}",
             f"#define NSIG {n_signals}",
             *(f"#define {k} {v}" for k, v in (defines or {}).items())]
    return "\n".join(lines) + "\n" + "\n".join(
        template_text(part) for part in ("common", *CORES.get(template, ()), template))


def _pointer(kind, dtype):
    def pointer(a):
        """The address of the array ``a``'s elements for a loop's argument (an empty array
        gets a one-element spare: a loop never receives a null pointer). The pointer keeps
        its array alive."""
        import numpy as np

        return (a if a.size else np.zeros(1, dtype=dtype)).ctypes.data_as(kind)
    return pointer


#: Pointers to numpy arrays of float64, C long (int64 here) and C int: the arguments of the
#: entry points in :data:`ENTRY_POINTS`, written once for every caller.
doubles, longs, ints = (_pointer(_DBL, "float64"), _pointer(_LONGS, "int64"),
                        _pointer(_INTS, "intc"))


def bind(lib: ctypes.CDLL, template: str, prefix: str) -> dict[str, ctypes._CFuncPtr]:
    """The entry points of loop ``template`` in ``lib``, with their ctypes signatures set."""
    _check_template(template)
    out = {}
    for entry, (restype, argtypes) in ENTRY_POINTS[template].items():
        fn = getattr(lib, f"{prefix}_{entry}")
        fn.restype, fn.argtypes = restype, argtypes
        out[entry] = fn
    return out


__all__ = ["Status", "ENTRY_POINTS", "CORES", "ROLES", "render", "bind", "template_text",
           "doubles", "longs", "ints"]
