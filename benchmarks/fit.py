"""``toolkit fit`` against ``scipy.optimize.least_squares`` with finite differences, side by side.

The same model (the drivetrain), the same data (its test-bench step response, 602 weighted
residuals), the same bounds and start (the datasheet defaults) and the same scaling, solved

* by **toolkit fit**: Levenberg–Marquardt with the exact Jacobian from one tangent pass through
  the compiled run per iteration (:mod:`toolkit.fit.solve`);
* by **scipy FD**: ``least_squares(method="trf", jac="2-point")`` on the same compiled residual,
  each Jacobian from p + 1 runs;
* by **scipy exact**: the same scipy call with ``jac=`` the toolkit's exact Jacobian.

For each, the runs (passes over the whole record: a plain run, or a tangent pass carrying up to 8
parameter directions, so 11 unknowns take two) and the wall
time until the cost first reaches the best final cost of the three to a relative 1e-6, and the
final cost. Compilation is excluded (every library is built before timing). Two problems: the
example's 3 parameters, 7 (every motor parameter, the shaft and the load), and those 7 with 4
start values (every state but the load angle, which nothing measured depends on).

    python benchmarks/fit.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from scipy.optimize import least_squares

from toolkit.fit import build_problem, load_spec, resolve_target
from toolkit.fit.solve import levenberg_marquardt
from toolkit.fit.spec import Estimate
from toolkit.models.drivetrain.calibration import bench

SPEC = Path(bench.__file__).resolve().parent / "motor_and_load.toml"
WIDE = (Estimate("motor.R", 0.1, 10.0), Estimate("motor.L", 1e-5, 1e-2),
        Estimate("motor.k", 0.005, 0.5), Estimate("motor.J", 1e-6, 1e-3),
        Estimate("shaft.c", 1.0, 1e4), Estimate("shaft.d", 1e-4, 1.0),
        Estimate("load.J", 1e-4, 0.1))
#: Start values a bench record might not pin down (the load angle is left out: nothing sees it).
STARTS = (Estimate("motor.l.i", -5.0, 5.0), Estimate("motor.rotor.w", -50.0, 50.0),
          Estimate("shaft.phi_rel", -0.1, 0.1), Estimate("load.w", -5.0, 5.0))


class Recorder:
    """Wraps a problem's residual and Jacobian: counts runs and keeps (runs, time, cost)."""

    def __init__(self, problem):
        self.problem, self.trace, self.runs, self.t0 = problem, [], 0, time.perf_counter()
        self.before = self._passes()

    def _passes(self) -> int:
        return sum(seg.engine.counts.passes for e in self.problem.experiments
                   for seg in e.segments)

    def _keep(self, r):
        self.runs = self._passes() - self.before
        self.trace.append((self.runs, time.perf_counter() - self.t0, 0.5 * float(r @ r)))

    def residual(self, theta):
        r = self.problem.residual(theta)
        self._keep(r)
        return r

    def residual_jacobian(self, theta):
        r, jac = self.problem.residual_jacobian(theta)
        self._keep(r)
        return r, jac

    def __getattr__(self, name):
        return getattr(self.problem, name)


def _toolkit(problem):
    rec = Recorder(problem)
    sol = levenberg_marquardt(rec, problem.start, max_iter=200, tol=1e-12)
    return rec, sol.cost


def _scipy(problem, exact: bool):
    rec = Recorder(problem)
    scale = problem.scale
    cache = {}

    def fun(z):
        if exact:
            r, jac = rec.residual_jacobian(z * scale)
            cache["jac"] = jac * scale
            return r
        return rec.residual(z * scale)

    kw = dict(jac=(lambda z: cache["jac"]) if exact else "2-point")
    res = least_squares(fun, problem.start / scale, bounds=(problem.lower / scale,
                                                            problem.upper / scale),
                        method="trf", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=2000, **kw)
    return rec, 0.5 * float(res.fun @ res.fun)


def _reach(trace, target):
    for runs, t, cost in trace:
        if cost <= target:
            return runs, t
    return None, None


def compare(spec, label: str, repeats: int) -> list[str]:
    target = resolve_target(spec)
    problem = build_problem(spec, target)
    problem.residual_jacobian(problem.start)     # compile both libraries before timing
    problem.residual(problem.start)
    best = {}
    for _ in range(repeats):
        for name, solver in (("toolkit fit", _toolkit),
                             ("scipy FD", lambda p: _scipy(p, False)),
                             ("scipy exact", lambda p: _scipy(p, True))):
            rec, cost = solver(build_problem(spec, target))
            if name not in best or rec.trace[-1][1] < best[name][0].trace[-1][1]:
                best[name] = (rec, cost)
    goal = min(c for _, c in best.values()) * (1 + 1e-6)
    lines = [f"{label}: {len(problem.names)} unknowns, {problem.size} residuals, cost "
             f"target {goal:.9g} (best final cost + 1e-6 relative); best of {repeats}",
             f"{'solver':12s} {'runs to target':>15s} {'time to target':>15s} "
             f"{'runs in all':>12s} {'final cost':>14s}"]
    reached = {}
    for name, (rec, cost) in best.items():
        runs, t = _reach(rec.trace, goal)
        reached[name] = (runs, t)
        lines.append(f"{name:12s} {runs if runs else 'never':>15} "
                     f"{(f'{1e3 * t:.1f} ms') if t is not None else '-':>15s} "
                     f"{rec.runs:12d} {cost:14.9g}")
    ours, fd = reached["toolkit fit"], reached["scipy FD"]
    if ours[0] and fd[0]:
        lines.append(f"scipy FD / toolkit fit: {fd[0] / ours[0]:.1f}x the runs, "
                     f"{fd[1] / ours[1]:.1f}x the time (goal: >= 10x fewer runs)")
    elif ours[0]:
        lines.append("scipy FD never reached the cost toolkit fit reached")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    spec = load_spec(SPEC)
    print("\n".join(compare(spec, "the example (motor.R, motor.k, load.J)", args.repeats)))
    print()
    print("\n".join(compare(replace(spec, parameters=WIDE),
                            "every motor, shaft and load parameter", args.repeats)))
    print()
    print("\n".join(compare(replace(spec, parameters=WIDE, start_values=STARTS),
                            "those and 4 start values", args.repeats)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
