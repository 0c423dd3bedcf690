"""The stiff solver against scipy and CasADi's CVODES, at the same accuracy, side by side.

Problems: Van der Pol with μ = 1,000 over 3,000 s (x = 2, y = 0) and Robertson's chemical
kinetics over 1e5 s (1, 0, 0), each on a fixed output grid. The reference is scipy's Radau at
rtol 1e-12 (with the exact Jacobian). The error of a run is the largest deviation from the
reference over the grid, per state scaled by that state's largest |value|.

For every solver a ladder of tolerances (rtol = 1e-4 ... 1e-12, atol = rtol times a
per-problem scale) is tried and the loosest one that reaches the target error (1e-6) is timed,
best of ``--repeats``: "at the same accuracy" means each solver at the tolerance it needs.
Solvers: ``toolkit.solvers`` RODAS4 (compiled C; the compile is timed apart), scipy
``solve_ivp`` Radau, BDF and LSODA (the right-hand side and Jacobian as CasADi Functions called
from Python, the way a scipy user writes them), and CasADi's ``cvodes`` integrator (SUNDIALS
BDF with its own AD Jacobian). Ratios are the solver's time over ours.

    .venv/bin/python benchmarks/stiff_solvers.py [--repeats 3] [--target 1e-6]
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from toolkit import Model
from toolkit.solvers import CompiledOde, SolverSettings

LADDER = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)


def van_der_pol(mu: float = 1000.0):
    m = Model("vdp", "Van der Pol oscillator")
    mu_ = m.parameter("mu", mu)
    x, y = m.state("x", start=2.0), m.state("y", start=0.0)
    m.der(x, y)
    m.der(y, mu_ * (1 - x ** 2) * y - x)
    return m.finalize(), np.linspace(0.0, 3000.0, 601), 1.0


def robertson():
    m = Model("robertson", "Robertson's chemical kinetics")
    y1, y2, y3 = (m.state(n, start=s) for n, s in (("y1", 1.0), ("y2", 0.0), ("y3", 0.0)))
    m.der(y1, -0.04 * y1 + 1e4 * y2 * y3)
    m.der(y2, 0.04 * y1 - 1e4 * y2 * y3 - 3e7 * y2 ** 2)
    m.der(y3, 3e7 * y2 ** 2)
    return m.finalize(), np.concatenate([[0.0], np.logspace(-5, 5, 101)]), 1e-6


def scipy_functions(model):
    f, jac = model.ode, model.ode_jac
    u, p = model.u0, model.p
    return (lambda t, x: np.asarray(f(t, x, u, p)).ravel(),
            lambda t, x: np.asarray(jac(t, x, u, p)[0]))


def error(x, ref):
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-300)
    return float(np.max(np.abs(x - ref) / scale))


def best_time(run, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--target", type=float, default=1e-6)
    args = ap.parse_args()
    print(f"target error {args.target:g} (per state, scaled by its largest |value|); "
          f"time: best of {args.repeats}; ratio = time / RODAS4's\n")
    for build in (van_der_pol, robertson):
        model, grid, atol_scale = build()
        f, jac = scipy_functions(model)
        x0 = model.x0
        t0 = time.perf_counter()
        ref = solve_ivp(f, (grid[0], grid[-1]), x0, method="Radau", t_eval=grid, rtol=1e-12,
                        atol=1e-12 * atol_scale, jac=jac).y.T
        t_ref = time.perf_counter() - t0
        t0 = time.perf_counter()
        ours = CompiledOde(model)
        t_compile = time.perf_counter() - t0

        def run_ours(rtol):
            sol = ours.solve(grid, settings=SolverSettings("rodas4", rtol=rtol,
                                                           atol=rtol * atol_scale))
            return sol.x, sol.stats["steps"]

        def run_scipy(method):
            def run(rtol):
                r = solve_ivp(f, (grid[0], grid[-1]), x0, method=method, t_eval=grid, rtol=rtol,
                              atol=rtol * atol_scale, jac=jac)
                if r.status != 0:
                    raise RuntimeError(r.message)
                return r.y.T, r.t.size and r.nfev
            return run

        xs, ps = ca.SX.sym("x", model.nx), ca.SX.sym("p", len(model.p))
        ode_expr = model.ode(0.0, xs, model.u0, ps)

        built = {}  # rtol -> integrator: its construction is not timed

        def run_cvodes(rtol):
            if rtol not in built:
                built[rtol] = ca.integrator(
                    "cv", "cvodes", {"x": xs, "p": ps, "ode": ode_expr}, grid[0], grid[1:],
                    {"abstol": rtol * atol_scale, "reltol": rtol, "max_num_steps": 10 ** 7})
            integ = built[rtol]
            return (np.vstack([x0, np.asarray(integ(x0=x0, p=model.p)["xf"]).T]),
                    integ.stats().get("nsteps", 0))

        solvers = [("toolkit rodas4", run_ours), ("scipy Radau", run_scipy("Radau")),
                   ("scipy BDF", run_scipy("BDF")), ("scipy LSODA", run_scipy("LSODA")),
                   ("casadi cvodes", run_cvodes)]
        print(f"## {model.name}: {model.description}, {grid.size} output times to "
              f"t = {grid[-1]:g} s (reference: Radau at rtol 1e-12, {t_ref:.1f} s; RODAS4 "
              f"compiled in {t_compile:.2f} s)\n")
        print("| solver | rtol needed | error | steps / f-evals | time [ms] | ratio |")
        print("|---|---|---|---|---|---|")
        base = None
        for name, run in solvers:
            for rtol in LADDER:
                try:
                    x, count = run(rtol)
                except Exception as exc:  # noqa: BLE001 - a solver that fails at this rtol
                    x, count = None, str(exc)[:40]
                if x is not None and error(x, ref) <= args.target:
                    break
            else:
                print(f"| {name} | (none reaches it) | | | | |")
                continue
            seconds, _ = best_time(lambda: run(rtol), args.repeats)
            base = seconds if base is None else base
            print(f"| {name} | {rtol:g} | {error(x, ref):.1e} | {count} | {seconds * 1e3:.2f} | "
                  f"{seconds / base:.1f} |")
        print()


if __name__ == "__main__":
    main()
