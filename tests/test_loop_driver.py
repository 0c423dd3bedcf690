"""The one module of loop drivers (toolkit.drivers, compiled by toolkit.codegen.compile_loop):
the compiled loops of simulate, batch and the sensitivities give, bit for bit, what an
independent path gives (the same compiled Functions called once per sample from Python through
casadi.external); one ABI (prefix, status codes, the sample at fault) and one cache for all."""

import ctypes
import re
import subprocess

import casadi as ca
import numpy as np
import pytest

from toolkit import Model, drivers
from toolkit.batch import (STATUS_NON_FINITE, STATUS_OK, batch_driver_source, compile_batch,
                           run_batch)
from toolkit.blocks import (Constant, Gain, Integrator, PlantBlock, Saturation, Sum,
                            TimeFunction)
from toolkit.codegen import compile_loop, load_loop
from toolkit.diagram import Diagram
from toolkit.errors import CodegenError, SensitivityError
from toolkit.sensitivity import Run, RunDerivatives
from toolkit.sensitivity.driver import _compile
from toolkit.simulation import compile_step, driver_source, simulate


def pendulum():
    m = Model("DrivenPendulum")
    g, length, c = m.parameter("g", 9.81), m.parameter("l", 0.7), m.parameter("c", 0.3)
    phi, w = m.state("phi", start=0.9), m.state("w", start=-0.4)
    tau = m.input("tau")
    m.der(phi, w)
    m.der(w, -g / length * ca.sin(phi) - c * w + tau)
    m.output("tip_x", length * ca.sin(phi))
    m.output("tip_y", -length * ca.cos(phi))
    return m.finalize()


def controlled_pendulum(name="loop_pendulum"):
    """A non-linear plant (sin, cos) under a saturated PD law, pushed by a torque of time (so
    that the sample times enter the results)."""
    d = Diagram(name, 0.01)
    d.add(PlantBlock("plant", pendulum(), inputs={"tau": ["tau"]},
                     outputs={"angle": ["phi"], "state": ["phi", "w"], "tip": ["tip_x", "tip_y"]}),
          Constant("r", [0.2, 0.0]), Sum("e", "+-", width=2), Gain("K", [[4.0, 1.5]]),
          Saturation("limit", -1.2, 1.2),
          TimeFunction("push", lambda t: 0.4 * ca.sin(3.0 * t)), Sum("tau", "++"))
    d.connect("r.y", "e.u1")
    d.connect("plant.state", "e.u2")
    d.connect("e.y", "K.u")
    d.connect("K.y", "limit.u")
    d.connect("limit.y", "tau.u1")
    d.connect("push.y", "tau.u2")
    d.connect("tau.y", "plant.tau")
    return d


@pytest.fixture(scope="module")
def flat():
    return controlled_pendulum().flatten()


def python_loop(step, x0, p, u_rows, n, t0, dt):
    """Samples of ``step(t, x, u, p) -> (x_next, y, signals)`` called from Python."""
    x, rows = np.asarray(x0, dtype=float), []
    for k in range(n):
        x_next, _, sig = step(t0 + float(k) * dt, x, u_rows[k], p)
        rows.append(np.asarray(sig, dtype=float).ravel())
        x = np.asarray(x_next, dtype=float).ravel()
    return np.array(rows), x


def test_simulate_equals_the_compiled_step_called_per_sample_bitwise(flat):
    compiled = compile_step(flat)
    t0, n = 0.25, 900
    res = simulate(flat, n, t0=t0, progress=False, chunk=64)
    rows, x_last = python_loop(compiled.external, flat.initial_state(None),
                               flat.parameter_vector(None), np.tile(flat.u0, (n, 1)), n, t0,
                               flat.sample_time)
    for name in res.names:
        cols, _ = flat.signal_columns(name)
        assert np.array_equal(res[name].reshape(n, -1), rows[:, cols]), name
    assert np.array_equal(res.metadata["x_final"], x_last)
    # the run is not trivial: the law saturates and the pendulum swings
    assert np.ptp(rows[:, flat.signal_columns("limit.y")[0]]) > 1.0


def test_batch_runs_equal_the_compiled_step_called_per_sample_bitwise(flat):
    lib = compile_batch(flat)
    step = compile_step(flat).external
    k, n = 3, 400
    x0 = np.array([[0.9, -0.4], [2.5, 0.0], [-1.0, 3.0]])
    p = np.tile(flat.parameter_vector(None), (k, 1))
    p[1] = flat.parameter_vector({"K.k": [[6.0, 2.0]], "plant.c": 0.1})
    u = np.tile(flat.u0, (k, 1))
    out = run_batch(lib, x0, p, u, n, np.arange(flat.n_signals), t0=0.5)
    assert list(out.status) == [STATUS_OK] * k
    for r in range(k):
        rows, x_last = python_loop(step, x0[r], p[r], np.tile(u[r], (n, 1)), n, 0.5,
                                   flat.sample_time)
        assert np.array_equal(out.recorded[r], rows), r
        assert np.array_equal(out.x_last[r], x_last), r


def _external(loop, name):
    return ca.external(name, str(loop.library.path))


def test_sensitivity_loops_equal_their_functions_called_per_sample_bitwise(flat):
    run = Run.of(flat, duration=2.0)
    n, dt = run.n_steps, flat.sample_time
    eng = RunDerivatives(run, ["ise(e.y[0])", "final(plant.angle)"], ["K.k", "plant.c"],
                         stride=7)
    # forward pass (with checkpoints every 7 samples) against the compiled sfwd per sample
    fwd = eng.forward()
    adjoint_lib = _compile(flat, "adjoint")
    sfwd = _external(adjoint_lib.loop, f"{flat.c_name}_sfwd")
    xs, x = [], run.x0.copy()
    rows = []
    for k in range(n):
        xs.append(x)
        x_next, _, sig = sfwd(run.t0 + float(k) * dt, x, run.u[k], fwd.p)
        rows.append(np.asarray(sig).ravel()[eng.cols])
        x = np.asarray(x_next).ravel()
    assert np.array_equal(fwd.g, np.array(rows))
    assert np.array_equal(fwd.checkpoints, np.array(xs[::7]))
    # backward pass against the compiled sadj per sample, for an arbitrary seed
    seed = np.random.default_rng(3).normal(size=(n, eng.cols.size))
    gp = eng.backward(fwd, seed)
    sadj = _external(adjoint_lib.loop, f"{flat.c_name}_sadj")
    lam, total = np.zeros(flat.nx), np.zeros(flat.n_params)
    for k in range(n - 1, -1, -1):
        mu = np.zeros(flat.n_signals)
        mu[eng.cols] = seed[k]
        lam_new, gp_k = sadj(run.t0 + float(k) * dt, xs[k], run.u[k], fwd.p, lam, mu)
        total += np.asarray(gp_k).ravel()
        lam = np.asarray(lam_new).ravel()
    assert np.array_equal(gp, total)
    # tangent pass against the compiled stan per sample
    g, dg = eng.tangent()
    tangent_lib = _compile(flat, "tangent", tuple(int(i) for i in eng.selection.index))
    stan = _external(tangent_lib.loop, f"{flat.c_name}_stan")
    nd = len(eng.selection)
    x, dx = run.x0.copy(), np.zeros((flat.nx, nd))
    dp = ca.DM(ca.Sparsity.triplet(flat.n_params, nd, [int(i) for i in eng.selection.index],
                                   list(range(nd))), 1.0)   # one unit seed per direction
    for k in range(n):
        x_next, dx_next, sig, dsig = stan(run.t0 + float(k) * dt, x, run.u[k], run.p, dx, dp)
        assert np.array_equal(g[k], np.asarray(sig).ravel()[eng.cols]), k
        assert np.array_equal(dg[k], np.asarray(dsig)[eng.cols, :]), k
        x, dx = np.asarray(x_next).ravel(), np.asarray(dx_next)
    assert np.any(dg != 0.0)


def test_every_loop_exports_its_entry_points_under_the_prefix_and_nothing_else(flat):
    from toolkit.simulation import compile_hybrid
    from toolkit.solvers import CompiledOde

    libraries = {"run": (compile_step(flat).library.path, flat.c_name),
                 "sensitivity_adjoint": (_compile(flat, "adjoint").loop.library.path,
                                         flat.c_name),
                 "sensitivity_tangent": (_compile(flat, "tangent", (0,)).loop.library.path,
                                         flat.c_name),
                 "batch": (compile_batch(flat).path(), flat.c_name)}
    ode = CompiledOde(_ode_model())
    libraries["ode"] = (ode.loop.library.path, ode.loop.prefix)
    hybrid = compile_hybrid(flat, "dopri5", 1e-6, 1e-9).loop
    libraries["hybrid"] = (hybrid.library.path, hybrid.prefix)
    assert set(libraries) == set(drivers.ENTRY_POINTS)
    for template, (path, prefix) in libraries.items():
        out = subprocess.run(["nm", "-D", "--defined-only", str(path)], capture_output=True,
                             text=True, check=True).stdout
        exported = set(re.findall(r" T (\w+)$", out, re.MULTILINE))
        entries = {f"{prefix}_{e}" for e in drivers.ENTRY_POINTS[template]}
        assert entries <= exported, template
        # everything else is the generated CasADi code of the loop's Functions
        assert all(s.startswith(prefix) for s in exported - entries), template


def _ode_model():
    from toolkit import Model

    m = Model("decay")
    x = m.state("x", start=1.0)
    m.der(x, -x)
    return m.finalize()


def test_the_status_codes_are_those_of_the_c_text():
    text = drivers.template_text("common")
    defined = dict(re.findall(r"#define LOOP_([A-Z_]+) \(?(-?\d+)", text))
    assert {k: int(v) for k, v in defined.items()} == {s.name: s.value for s in drivers.Status}
    for template in drivers.ENTRY_POINTS:   # every loop returns through them, no bare numbers
        body = drivers.template_text(template)
        assert not re.search(r"status(\[r\])? = -?\d", body), template


def diverging(name="loop_diverging"):
    d = Diagram(name, 0.1)
    d.add(Integrator("x", initial=1.0), Gain("k", 1000.0))
    d.connect("x.y", "k.u")
    d.connect("k.y", "x.u")
    return d


def test_the_sample_at_fault_counts_from_the_first_sample_of_the_call():
    flat = diverging().flatten()
    compiled = compile_step(flat)
    whole = np.empty((400, flat.n_signals))
    status, _, bad = compiled.run(flat.initial_state(None), 0, 0.0,
                                  flat.parameter_vector(None), np.zeros((400, 0)), whole)
    assert status == drivers.Status.NON_FINITE and bad > 10
    # the same run from sample 10 on (its state there as start) reports 10 samples less
    _, x10, _ = compiled.run(flat.initial_state(None), 0, 0.0, flat.parameter_vector(None),
                             np.zeros((10, 0)), np.empty((10, flat.n_signals)))
    status, x_bad, late = compiled.run(x10, 10, 0.0, flat.parameter_vector(None),
                                       np.zeros((390, 0)), np.empty((390, flat.n_signals)))
    assert status == drivers.Status.NON_FINITE and late == bad - 10
    assert not np.all(np.isfinite(x_bad))
    out = run_batch(compile_batch(flat), [[1.0], [0.0]], np.tile(flat.parameter_vector(None),
                                                                 (2, 1)), np.zeros((2, 0)),
                    400, [0])
    assert list(out.status) == [STATUS_NON_FINITE, STATUS_OK] and out.bad_step[0] == bad


def test_one_cache_a_loop_library_is_loaded_and_bound_once_and_shares_the_step_code(flat):
    compiled = compile_step(flat)
    again = load_loop(compiled.library.path, "run", flat.c_name)
    assert again["run"] is compiled.loop["run"]
    assert again["run"].argtypes == drivers.ENTRY_POINTS["run"]["run"][1]
    assert again["run"].restype is ctypes.c_int
    # run and batch loops of one diagram are compiled around one generated translation unit
    rebuilt = compile_loop("batch", flat.c_name, {"STEP": flat.step}, prefix=flat.c_name,
                           nx=flat.nx, nu=flat.nu, n_params=flat.n_params,
                           n_signals=flat.n_signals)
    assert rebuilt.code.c_file == compiled.code.c_file
    assert rebuilt.code.digest == compiled.code.digest and rebuilt.library.cache_hit
    assert rebuilt.library.path == compile_batch(flat).path()
    # the public sources are the text compiled
    assert compiled.driver_c.read_text() == driver_source(flat)
    assert rebuilt.driver_c.read_text() == batch_driver_source(flat)


def test_rendering_is_deterministic_and_refuses_what_it_cannot_build(flat):
    args = dict(nx=2, nu=0, n_params=3, n_signals=4)
    a = drivers.render("run", "p", "p.h", {"STEP": "p"}, **args)
    assert a == drivers.render("run", "p", "p.h", {"STEP": "p"}, **args)
    assert "#define LOOP_PREFIX p\n" in a and a.endswith(drivers.template_text("run"))
    with pytest.raises(CodegenError, match="no loop driver template 'rk45'; there are batch"):
        drivers.render("rk45", "p", "p.h", {"STEP": "p"}, **args)
    with pytest.raises(CodegenError, match="needs Functions for ADJOINT"):
        drivers.render("sensitivity_adjoint", "p", "p.h", {"STEP": "p"}, **args)


def test_the_adjoint_pass_names_the_sample_at_fault_counted_from_the_first_of_its_call():
    m = Model("RootOffset")
    s = m.parameter("s", 0.0)
    x = m.state("x", start=1.0)
    m.der(x, -0.5 * x)
    m.output("y", ca.sqrt(s) + x)   # finite, but d y / d s is infinite at s = 0
    d = Diagram("loop_root_offset", 0.1)
    d.add(PlantBlock("plant", m.finalize(), outputs={"y": ["y"]}))
    flat = d.flatten()
    run = Run.of(flat, 12)
    eng = RunDerivatives(run, ["ise(plant.y)"], ["plant.s"], stride=1)
    with pytest.raises(SensitivityError, match=r"the adjoint became non-finite in step 11 "):
        eng.evaluate([{0: 1.0}], mode="adjoint")
    # the entry point itself: samples 11 down to 4, the first one fails, reported as 11 - 4
    fwd = eng.forward()
    seed = np.ones((run.n_steps, eng.cols.size))
    lam, gp, bad = np.zeros(flat.nx), np.zeros(flat.n_params), ctypes.c_long(-1)
    dbl = lambda a: a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
    status = _compile(flat, "adjoint").loop["sens_backward"](
        dbl(fwd.checkpoints), 1, run.t0, flat.sample_time, dbl(fwd.p), dbl(np.zeros(1)), 4, 12,
        eng.cols.ctypes.data_as(ctypes.POINTER(ctypes.c_long)), eng.cols.size, dbl(seed),
        dbl(lam), dbl(gp), ctypes.byref(bad))
    assert status == drivers.Status.NON_FINITE and bad.value == 7
