"""Benchmark: C optimisation level for generated model code (compile time vs evaluation time).

For each of -O0 … -O3 the wheeled-robot plant's generated C (all eight Functions, as
``toolkit build-plant`` compiles it) is compiled into a shared library with
``toolkit.codegen.compile_shared`` (fresh cache, so the compiler really runs), and the library's
``ode`` and ``ode_jac`` are evaluated in a plain C loop (a small driver that dlopens the library,
so it measures exactly the artefact the toolkit ships). For scale, the same ``ode`` is also
called from Python through ``casadi.external`` and as the symbolic SX Function.

Every configuration is measured side by side in the same run, interleaved over several rounds,
and the best round is kept. The script prints ratios; it asserts nothing and is not a test.

    .venv/bin/python benchmarks/codegen_flags.py [--rounds 3] [--evals 2000000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from toolkit.codegen import compile_shared, find_compiler, generate_c
from toolkit.models.wheeled_robot.model.plant import wheeled_robot_plant
from toolkit.paths import build_dir

LEVELS = ("-O0", "-O1", "-O2", "-O3")

# The driver reads each input's nonzeros from stdin (in argument order), calls the function
# `evals` times through a pointer from dlopen, and prints nanoseconds per call and a checksum
# (the checksum keeps the calls from being optimised away).
DRIVER_C = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
typedef long long int casadi_int;
typedef int (*eval_t)(const double**, double**, casadi_int*, double*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
typedef const casadi_int* (*sparsity_t)(casadi_int);
typedef casadi_int (*count_t)(void);

static void* sym(void* lib, const char* fn, const char* suffix) {
    char name[256];
    snprintf(name, sizeof name, "%s%s", fn, suffix);
    void* p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing symbol %s\n", name); exit(2); }
    return p;
}

/* CasADi writes a dense pattern compactly as {nrow, ncol, 1}; otherwise colind[ncol] = nnz. */
static casadi_int nnz(const casadi_int* sp) {
    return sp[2] == 1 ? sp[0] * sp[1] : sp[2 + sp[1]];
}

int main(int argc, char** argv) {
    if (argc != 4) { fprintf(stderr, "usage: driver LIB FUNCTION EVALS\n"); return 2; }
    void* lib = dlopen(argv[1], RTLD_NOW);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    const char* fn = argv[2];
    long evals = atol(argv[3]);
    eval_t eval = (eval_t)sym(lib, fn, "");
    casadi_int n_in = ((count_t)sym(lib, fn, "_n_in"))();
    casadi_int n_out = ((count_t)sym(lib, fn, "_n_out"))();
    sparsity_t sp_in = (sparsity_t)sym(lib, fn, "_sparsity_in");
    sparsity_t sp_out = (sparsity_t)sym(lib, fn, "_sparsity_out");
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    ((work_t)sym(lib, fn, "_work"))(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const double** arg = calloc(sz_arg, sizeof *arg);
    double** res = calloc(sz_res, sizeof *res);
    casadi_int* iw = calloc(sz_iw + 1, sizeof *iw);
    double* w = calloc(sz_w + 1, sizeof *w);
    double* x = NULL;
    for (casadi_int i = 0; i < n_in; ++i) {
        casadi_int k = nnz(sp_in(i));
        double* buf = calloc(k + 1, sizeof *buf);
        for (casadi_int j = 0; j < k; ++j)
            if (scanf("%lf", &buf[j]) != 1) { fprintf(stderr, "short input\n"); return 2; }
        arg[i] = buf;
        if (i == 1) x = buf;
    }
    for (casadi_int i = 0; i < n_out; ++i) res[i] = calloc(nnz(sp_out(i)) + 1, sizeof(double));
    double checksum = 0.0, x0 = x[0];
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long e = 0; e < evals; ++e) {
        x[0] = x0 + 1e-9 * (double)(e & 1023);
        eval(arg, res, iw, w, 0);
        checksum += res[0][0];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double ns = ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / (double)evals;
    printf("%.3f %.17g\n", ns, checksum);
    return 0;
}
"""


def build_driver(work: Path) -> Path:
    """Compile the timing driver once (its loop is trivial; the callee is what is measured)."""
    src = work / "driver.c"
    src.write_text(DRIVER_C)
    exe = work / "driver"
    subprocess.run(find_compiler() + ["-O2", str(src), "-o", str(exe), "-ldl"], check=True)
    return exe


def c_loop_ns(driver: Path, lib: Path, fn: str, inputs: list[np.ndarray], evals: int) -> float:
    """Nanoseconds per call of ``fn`` from ``lib`` in the C driver's loop."""
    stdin = " ".join(repr(float(v)) for arr in inputs for v in np.ravel(arr, order="F"))
    out = subprocess.run([str(driver), str(lib), fn, str(evals)], input=stdin, text=True,
                         capture_output=True, check=True).stdout.split()
    return float(out[0])


def python_call_ns(fn: ca.Function, inputs: list[np.ndarray], calls: int) -> float:
    """Nanoseconds per call of a casadi Function called from Python."""
    t0 = time.perf_counter()
    for _ in range(calls):
        fn(*inputs)
    return (time.perf_counter() - t0) / calls * 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best is kept)")
    ap.add_argument("--evals", type=int, default=2_000_000, help="C-loop calls per measurement")
    ap.add_argument("--py-calls", type=int, default=20_000, help="Python calls per measurement")
    args = ap.parse_args()

    plant = wheeled_robot_plant()
    work = build_dir() / "bench" / "codegen_flags"
    work.mkdir(parents=True, exist_ok=True)
    code = generate_c(list(plant.functions().values()), plant.name, work)
    driver = build_driver(work)
    rng = np.random.default_rng(0)
    x = plant.x0 + rng.uniform(-1, 1, plant.nx)
    inputs = [np.array([0.0]), x, np.array([0.5, 0.2]), plant.p]

    compile_s = {lv: [] for lv in LEVELS}
    eval_ns = {(lv, k): [] for lv in LEVELS for k in ("ode", "ode_jac")}
    ext_ns = {lv: [] for lv in LEVELS}
    sx_ns = []
    for rnd in range(args.rounds):
        for lv in LEVELS:
            with tempfile.TemporaryDirectory(dir=work) as cache:
                t0 = time.perf_counter()
                lib = compile_shared([code.c_file], plant.name, opt_flags=[lv], cache_dir=cache)
                compile_s[lv].append(time.perf_counter() - t0)
                for kind in ("ode", "ode_jac"):
                    eval_ns[(lv, kind)].append(
                        c_loop_ns(driver, lib.path, f"{plant.name}_{kind}", inputs, args.evals))
                ext = ca.external(f"{plant.name}_ode", str(lib.path))
                ext_ns[lv].append(python_call_ns(ext, inputs, args.py_calls))
                del ext
        sx_ns.append(python_call_ns(plant.ode, inputs, args.py_calls))
        print(f"round {rnd + 1}/{args.rounds} done", file=sys.stderr, flush=True)

    best = lambda v: min(v)  # noqa: E731  (least disturbed by the other engineers' jobs)
    ref_c, ref_e = best(compile_s["-O0"]), best(eval_ns[("-O0", "ode")])
    print(f"\nplant {plant.name}: ode {plant.ode.n_instructions()} SX instructions, "
          f"ode_jac {plant.ode_jac.n_instructions()}; best of {args.rounds} rounds")
    print(f"{'flags':<6} {'compile s':>9} {'vs -O0':>7} {'ode ns':>8} {'vs -O0':>7} "
          f"{'jac ns':>8} {'vs -O0':>7} {'external ns':>12} {'ext/C':>6}")
    for lv in LEVELS:
        c, e = best(compile_s[lv]), best(eval_ns[(lv, "ode")])
        j, x_ns = best(eval_ns[(lv, "ode_jac")]), best(ext_ns[lv])
        print(f"{lv:<6} {c:>9.3f} {c / ref_c:>7.2f} {e:>8.1f} {e / ref_e:>7.2f} "
              f"{j:>8.1f} {j / best(eval_ns[('-O0', 'ode_jac')]):>7.2f} {x_ns:>12.0f} "
              f"{x_ns / e:>6.0f}")
    print(f"symbolic SX Function from Python: {best(sx_ns):.0f} ns per ode call "
          f"({best(sx_ns) / best(eval_ns[('-O2', 'ode')]):.0f}x the -O2 C loop)")


if __name__ == "__main__":
    main()
