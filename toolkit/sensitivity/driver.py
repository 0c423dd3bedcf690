"""The compiled sensitivity loops (forward, adjoint, tangent passes): the step's derivative
Functions built for a flattened diagram and compiled with the loop templates of
:mod:`toolkit.drivers` (``sensitivity_adjoint.c``, ``sensitivity_tangent.c``)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import casadi as ca

from toolkit.drivers import doubles, longs
from toolkit.codegen import DEFAULT_OPT_FLAGS, LoopLibrary, compile_loop
from toolkit.diagram import FlatDiagram

#: The loops' array arguments (toolkit.drivers' pointers, under the names the engine uses).
_ptr, _lptr = doubles, longs


def _symbols(flat: FlatDiagram):
    t = ca.SX.sym("t")
    x, u, p = (ca.SX.sym(n, size) for n, size in (("x", flat.nx), ("u", flat.nu),
                                                  ("p", flat.n_params)))
    return t, x, u, p


@dataclass
class _Library:
    """One compiled library of sensitivity loops and the SX Functions it was generated from."""

    functions: dict[str, ca.Function]
    loop: LoopLibrary
    nd: int = 0

    def instructions(self, role: str) -> int:
        """SX instructions of one Function (``"step"``, ``"adjoint"``, ``"tangent"``)."""
        return self.functions[role].n_instructions()


def _compile(flat: FlatDiagram, kind: str, directions: tuple[int, ...] = ()) -> _Library:
    """The adjoint library, or the tangent library for the parameter ``directions`` (indices
    into p, one per direction: compiled in, so the tangent code holds only their terms)."""
    nd = len(directions)
    key = ("sensitivity", kind, directions)
    if key in flat.cache:
        return flat.cache[key]
    t, x, u, p = _symbols(flat)
    x_next, y, sig = flat.step(t, x, u, p)
    name = flat.c_name
    lib_name = f"{name}_sens_{kind}" + (str(nd) if nd else "")
    if directions:
        lib_name += "_" + hashlib.sha256(repr(directions).encode()).hexdigest()[:10]
    fns: dict[str, ca.Function] = {}
    if kind == "adjoint":
        lam, mu = ca.SX.sym("lam", flat.nx), ca.SX.sym("mu", flat.n_signals)
        phi = ca.dot(lam, x_next) + ca.dot(mu, sig)
        grad = ca.gradient(phi, ca.vertcat(x, p))
        fns["step"] = ca.Function(f"{name}_sfwd", [t, x, u, p], [x_next, y, sig],
                                  {"cse": True})
        fns["adjoint"] = ca.Function(f"{name}_sadj", [t, x, u, p, lam, mu],
                                     [grad[:flat.nx], grad[flat.nx:]], {"cse": True})
        roles = {"STEP": fns["step"], "ADJOINT": fns["adjoint"]}
    else:
        dx = ca.SX.sym("dx", flat.nx, nd)
        dp = ca.SX.sym("dp", ca.Sparsity.triplet(flat.n_params, nd, list(directions),
                                                 list(range(nd))))
        both = ca.jtimes(ca.vertcat(x_next, sig), ca.vertcat(x, p), ca.vertcat(dx, dp))
        fns["tangent"] = ca.Function(f"{name}_stan", [t, x, u, p, dx, dp],
                                     [x_next, ca.densify(both[:flat.nx, :]), sig,
                                      ca.densify(both[flat.nx:, :])], {"cse": True})
        roles = {"TANGENT": fns["tangent"]}
    # compiled at the default flags whatever the size (as before the one driver module)
    loop = compile_loop(f"sensitivity_{kind}", lib_name, roles, prefix=name, nx=flat.nx,
                        nu=flat.nu, n_params=flat.n_params, n_signals=flat.n_signals,
                        defines={"ND": max(nd, 1)} if kind == "tangent" else None,
                        library=lib_name, opt_flags=DEFAULT_OPT_FLAGS)
    compiled = _Library(fns, loop, nd)
    flat.cache[key] = compiled
    return compiled
