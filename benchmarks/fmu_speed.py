"""FMU speed, measured side by side in one run; prints ratios.

1. The Co-Simulation FMU of the wheeled-robot plant, ``doStep`` called directly through ctypes,
   against the limit: a plain C loop over the same generated RK4 step function.
2. ``fmpy.simulate_fmu`` of 10 s at 1 ms: our FMU against CasADi's own exported FMU of the same
   plant (``DaeBuilder.export_fmu``, FMI 3.0 Model Exchange only), with the solvers fmpy offers.

Run: ``.venv/bin/python benchmarks/fmu_speed.py`` (artefacts go under ``build/bench/``).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import time
from pathlib import Path

import casadi as ca
import numpy as np
from fmpy import simulate_fmu

from toolkit.codegen import compile_shared, generate_c
from toolkit.fmi.description import system_from_model
from toolkit.fmi.export import build_fmu, fmi_headers_dir, fmu_functions
from toolkit.models.wheeled_robot.model.plant import wheeled_robot_plant
from toolkit.paths import build_dir

H = 1e-3
TAU = (0.5, 0.2)  # N·m, constant wheel torques
REPEATS = 3


def best_of(fn, repeats: int = REPEATS) -> tuple[float, object]:
    """Shortest wall time [s] of ``repeats`` calls, and the last result."""
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


PLAIN_LOOP = """
#include "{header}"
/* The limit: the generated RK4 step in a plain C loop, no FMI layer. */
void plain_loop(long n, double h, double *x, const double *u, const double *p) {{
    const casadi_real *arg[{fn}_SZ_ARG];
    casadi_real *res[{fn}_SZ_RES];
    casadi_int iw[{fn}_SZ_IW + 1];
    casadi_real w[{fn}_SZ_W + 1];
    double next[{nx}], t;
    long k;
    int i;
    for (k = 0; k < n; k++) {{
        t = k * h;
        arg[0] = &t; arg[1] = x; arg[2] = u; arg[3] = p; arg[4] = &h;
        res[0] = next;
        {fn}(arg, res, iw, w, 0);
        for (i = 0; i < {nx}; i++) x[i] = next[i];
    }}
}}
"""


def plain_c_loop(plant):
    """ctypes function ``plain_loop(n, h, x, u, p)`` over the FMU's own RK4 step."""
    ident = f"{plant.name}Bench"
    rk4 = fmu_functions(system_from_model(plant), ident)["rk4"]
    folder = build_dir() / "bench" / "plain_loop"
    code = generate_c([rk4], f"{ident}_rk4", folder)
    driver = folder / "plain_loop.c"
    driver.write_text(PLAIN_LOOP.format(header=code.h_file.name, fn=rk4.name(), nx=plant.nx))
    lib = ctypes.CDLL(str(compile_shared([driver, code.c_file], f"{ident}_loop").path))
    d = ctypes.POINTER(ctypes.c_double)
    lib.plain_loop.argtypes = [ctypes.c_long, ctypes.c_double, d, d, d]
    return lib.plain_loop


class CoSimulation:
    """A ctypes FMI 2.0 Co-Simulation instance of a built FMU (just what the benchmark needs)."""

    def __init__(self, build, inputs):
        lib = ctypes.CDLL(str(build.library))
        vp, dbl, cint, uint_p = ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_void_p
        lib.fmi2Instantiate.restype = vp
        lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, cint, ctypes.c_char_p, ctypes.c_char_p,
                                        vp, cint, cint]
        lib.fmi2SetupExperiment.argtypes = [vp, cint, dbl, dbl, cint, dbl]
        lib.fmi2EnterInitializationMode.argtypes = [vp]
        lib.fmi2ExitInitializationMode.argtypes = [vp]
        lib.fmi2SetReal.argtypes = [vp, uint_p, ctypes.c_size_t, vp]
        lib.fmi2GetReal.argtypes = [vp, uint_p, ctypes.c_size_t, vp]
        lib.fmi2DoStep.argtypes = [vp, dbl, dbl, cint]
        lib.fmi2FreeInstance.argtypes = [vp]
        md = build.description
        # Five callback pointers, all NULL: no logger, the FMU's own memory management.
        self.callbacks = (ctypes.c_void_p * 5)()
        self.lib, self.t = lib, 0.0
        self.c = lib.fmi2Instantiate(b"bench", 1, md.instantiation_token.encode(), b"",
                                     self.callbacks, 0, 0)

        def refs(role):
            return (ctypes.c_uint * md.sizes[role])(*[v.value_reference
                                                      for v in md.by_role(ROLE[role])])

        self.u_refs, self.x_refs, self.y_refs = refs("nu"), refs("nx"), refs("ny")
        self.u = (ctypes.c_double * len(inputs))(*inputs)
        self.x = (ctypes.c_double * md.sizes["nx"])()
        self.y = (ctypes.c_double * md.sizes["ny"])()
        lib.fmi2SetupExperiment(self.c, 0, 0.0, 0.0, 0, 0.0)
        lib.fmi2EnterInitializationMode(self.c)
        lib.fmi2SetReal(self.c, self.u_refs, len(inputs), self.u)
        lib.fmi2ExitInitializationMode(self.c)

    def steps(self, n: int, per_call: int = 1, exchange: bool = False) -> None:
        """n RK4 steps in doStep calls of ``per_call`` steps, optionally with set/get per call."""
        lib, c, h = self.lib, self.c, per_call * H
        for _ in range(n // per_call):
            if exchange:
                lib.fmi2SetReal(c, self.u_refs, len(self.u), self.u)
            if lib.fmi2DoStep(c, self.t, h, 1) != 0:
                raise RuntimeError("fmi2DoStep failed")
            self.t += h
            if exchange:
                lib.fmi2GetReal(c, self.y_refs, len(self.y), self.y)

    def states(self) -> np.ndarray:
        self.lib.fmi2GetReal(self.c, self.x_refs, len(self.x), self.x)
        return np.array(self.x[:])

    def free(self) -> None:
        self.lib.fmi2FreeInstance(self.c)


ROLE = {"nu": "input", "nx": "state", "ny": "output"}


def casadi_fmu(plant, folder: Path) -> Path:
    """CasADi's own FMU of the plant (DaeBuilder.export_fmu, compile_fmu, pack_fmu)."""
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / "WheeledRobotCasadi.fmu"
    if target.exists():
        return target
    with contextlib.chdir(folder):  # CasADi writes into the current directory
        dae = ca.DaeBuilder("WheeledRobotCasadi")
        x = ca.vertcat(*[dae.add(v.name, "local", "continuous", {"start": v.start})
                         for v in plant.states])
        u = ca.vertcat(*[dae.add(v.name, "input", "continuous", {"start": v.start})
                         for v in plant.inputs])
        p = ca.vertcat(*[dae.add(n, "parameter", "tunable", {"start": float(value)})
                         for n, value in zip(plant.parameters, plant.p)])
        xdot, y = plant.ode(0, x, u, p), plant.out(0, x, u, p)
        for i in range(plant.nx):
            dae.eq(dae.der(x[i]), xdot[i])
        for i, v in enumerate(plant.outputs):
            dae.eq(dae.add(v.name, "output", "continuous"), y[i])
        files = dae.export_fmu({"no_warning": True, "with_serialization": False})
        files = dae.compile_fmu(files, {"include_dirs": [str(fmi_headers_dir())]})
        packed = Path(dae.pack_fmu(files, {}))
    return folder / packed.name


def main() -> None:
    plant = wheeled_robot_plant()
    build = build_fmu(plant, 2, build_dir() / "bench")
    print(f"plant {plant.name}: {plant.nx} states; RK4 step h = {H * 1e3:g} ms; best of "
          f"{REPEATS}; {os.cpu_count()} CPUs\n")

    # ---- 1. doStep through ctypes against the plain C loop
    n = 200_000
    loop = plain_c_loop(plant)
    d = ctypes.c_double
    u, p = (d * plant.nu)(*TAU), (d * len(plant.p))(*plant.p)

    def run_plain(steps=n):
        x = (d * plant.nx)(*plant.x0)
        loop(steps, H, x, u, p)
        return np.array(x[:])

    t_plain, x_plain = best_of(run_plain)

    def run_fmu(per_call, exchange=False, steps=n):
        sim = CoSimulation(build, TAU)
        sim.steps(steps, per_call, exchange)
        x = sim.states()
        sim.free()
        return x

    t_one, x_one = best_of(lambda: run_fmu(n))
    n_py = 20_000
    x_plain_short = run_plain(n_py)
    t_each, x_each = best_of(lambda: run_fmu(1, steps=n_py))
    t_exchange, _ = best_of(lambda: run_fmu(1, True, steps=n_py))
    per_plain = t_plain / n
    rows = [
        ("plain C loop over the RK4 step (the limit)", t_plain / n, n),
        ("FMU: one fmi2DoStep(H = n h), n internal steps", t_one / n, n),
        ("FMU: fmi2DoStep(h) per step through ctypes", t_each / n_py, n_py),
        ("FMU: SetReal(u) + DoStep(h) + GetReal(y) per step", t_exchange / n_py, n_py),
    ]
    # Same computation: H/n differs from h in the last bit, so the states agree to round-off.
    print("1. Co-Simulation step cost (max |x_fmu - x_plain| after the steps: "
          f"{np.max(np.abs(x_one - x_plain)):.1e} one doStep, "
          f"{np.max(np.abs(x_each - x_plain_short)):.1e} per-step doStep)")
    for label, per_step, steps in rows:
        print(f"   {label:<52} {per_step * 1e9:9.0f} ns/step  {per_step / per_plain:7.2f}x "
              f"({steps} steps)")

    # ---- 2. fmpy.simulate_fmu of 10 s at 1 ms: ours against CasADi's exported FMU
    theirs = casadi_fmu(plant, build_dir() / "bench" / "casadi_fmu")
    start = {"tau_R": TAU[0], "tau_L": TAU[1]}
    common = dict(stop_time=10.0, output_interval=H, start_values=start,
                  output=["x", "y", "phi"])
    runs = [
        ("ours, Co-Simulation (RK4, 1 ms)", build.path, {}),
        ("ours, Model Exchange, CVode", build.path, {"fmi_type": "ModelExchange"}),
        ("CasADi's, Model Exchange, CVode", theirs, {"fmi_type": "ModelExchange"}),
        ("ours, Model Exchange, Euler 1 ms", build.path,
         {"fmi_type": "ModelExchange", "solver": "Euler", "step_size": H}),
        ("CasADi's, Model Exchange, Euler 1 ms", theirs,
         {"fmi_type": "ModelExchange", "solver": "Euler", "step_size": H}),
    ]
    times, results, failures = {}, {}, {}
    for label, path, extra in runs:
        try:
            times[label], results[label] = best_of(
                lambda: simulate_fmu(str(path), **common, **extra), repeats=2)
        except Exception as exc:  # a tool's failure is a result of this benchmark
            failures[label] = f"{type(exc).__name__}: {exc}"
    ref = results["ours, Co-Simulation (RK4, 1 ms)"]
    base_label = "CasADi's, Model Exchange, CVode"
    base = times.get(base_label)
    print("\n2. fmpy.simulate_fmu, 10 s at 1 ms output (10001 points)")
    for label, _, _ in runs:
        if label in failures:
            print(f"   {label:<40} failed: {failures[label]}")
            continue
        res = results[label]
        diff = max(np.max(np.abs(res[k] - ref[k])) for k in ("x", "y", "phi"))
        versus = f"{times[label] / base:6.2f}x of CasADi's CVode run" if base else ""
        print(f"   {label:<40} {times[label]:7.3f} s  {versus}  "
              f"(max |pose - ours CS| = {diff:.1e})")
    for solver, ours, theirs in (("CVode", runs[1][0], runs[2][0]),
                                 ("Euler", runs[3][0], runs[4][0])):
        if ours in times and theirs in times:
            print(f"   same solver ({solver}): ours / CasADi's = "
                  f"{times[ours] / times[theirs]:.2f}x")

if __name__ == "__main__":
    main()
