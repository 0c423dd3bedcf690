"""The C runtime through ctypes: state machine, argument checks, instances, threads, FMU state, AD."""

import ctypes
import re
import threading
from ctypes import byref, c_bool, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p

import numpy as np
import pytest

from fmu_cases import (ERROR, OK, Fmi2EventInfo, Instance, built, doubles, rk4_reference,
                       source, vr_of, vrs)

VERSIONS = (2, 3)


@pytest.fixture(scope="module", params=VERSIONS, ids=["fmi2", "fmi3"])
def pendulum(request):
    return built("pendulum", request.param)


@pytest.fixture(scope="module", params=VERSIONS, ids=["fmi2", "fmi3"])
def servo(request):
    return built("servo", request.param)


def fn(build, stem: str) -> str:
    """``"fmi2" + stem`` or ``"fmi3" + stem``, mapping the few names that differ."""
    names3 = {"GetReal": "GetFloat64", "SetReal": "SetFloat64", "GetFMUstate": "GetFMUState",
              "SetFMUstate": "SetFMUState", "FreeFMUstate": "FreeFMUState",
              "SerializedFMUstateSize": "SerializedFMUStateSize",
              "SerializeFMUstate": "SerializeFMUState",
              "DeSerializeFMUstate": "DeserializeFMUState",
              "GetDerivatives": "GetContinuousStateDerivatives"}
    return f"fmi{build.fmi_version}" + (names3.get(stem, stem) if build.fmi_version == 3 else stem)


def enter_init(inst: Instance) -> int:
    if inst.version == 2:
        return inst.call("fmi2EnterInitializationMode")
    return inst.call("fmi3EnterInitializationMode", 0, 0.0, 0.0, 0, 0.0)


# ------------------------------------------------------------------------ illegal sequences
def _to(inst: Instance, stage: str) -> None:
    """Drive a fresh instance (stop time 10 s) to ``stage``: instantiated, init, running or
    terminated."""
    if stage == "instantiated":
        return
    stop = (0, 0.0, 0.0, 1, 10.0)
    if inst.version == 2:
        assert inst.call("fmi2SetupExperiment", *stop) == OK
        assert inst.call("fmi2EnterInitializationMode") == OK
    else:
        assert inst.call("fmi3EnterInitializationMode", *stop) == OK
    if stage == "init":
        return
    assert inst.call(f"fmi{inst.version}ExitInitializationMode") == OK
    if inst.kind == "ME":
        assert inst.call(f"fmi{inst.version}EnterContinuousTimeMode") == OK
    if stage == "terminated":
        assert inst.call(f"fmi{inst.version}Terminate") == OK


theta, tau, out, fixed = "theta", "tau", "theta_deg", "fixed_step"
CASES = [
    # (id, kind, stage, action, expected message)
    ("doStep before initialization", "CS", "instantiated",
     lambda i, b: i.do_step(0.0, 1e-3), r"DoStep: illegal call in Instantiated"),
    ("doStep in initialization mode", "CS", "init",
     lambda i, b: i.do_step(0.0, 1e-3), r"DoStep: illegal call in InitializationMode"),
    ("exit initialization before entering it", "CS", "instantiated",
     lambda i, b: i.call(f"fmi{b.fmi_version}ExitInitializationMode"),
     r"ExitInitializationMode: illegal call in Instantiated; it is allowed only in: "
     r"InitializationMode"),
    ("enter initialization twice", "ME", "init", lambda i, b: enter_init(i),
     r"EnterInitializationMode: illegal call in InitializationMode"),
    ("get before initialization", "CS", "instantiated", lambda i, b: i.call(
        fn(b, "GetReal"), vrs([1]), 1, doubles([0]), *([1] if b.fmi_version == 3 else [])),
     r"Get(Real|Float64): illegal call in Instantiated"),
    ("set a state while stepping", "CS", "running",
     lambda i, b: i.set([vr_of(b, theta)], [0.1]),
     r"theta \(value reference 1\) cannot be set in Step(Complete|Mode); it can be set in: "
     r"Instantiated, InitializationMode$"),
    ("set an input after terminate", "CS", "terminated",
     lambda i, b: i.set([vr_of(b, tau)], [0.1]), r"Set(Real|Float64): illegal call in Terminated"),
    ("doStep after terminate", "CS", "terminated", lambda i, b: i.do_step(0.0, 1e-3),
     r"DoStep: illegal call in Terminated"),
    ("terminate twice", "ME", "terminated", lambda i, b: i.call(f"fmi{b.fmi_version}Terminate"),
     r"Terminate: illegal call in Terminated"),
    ("set fixed_step after initialization", "CS", "running",
     lambda i, b: i.set([vr_of(b, fixed)], [1e-4]),
     r"fixed_step \(value reference 13\) cannot be set in Step(Complete|Mode)"),
    ("set an output", "CS", "init", lambda i, b: i.set([vr_of(b, out)], [1.0]),
     r"theta_deg \(value reference 6\) is an output \(calculated\) and cannot be set"),
    ("set a derivative", "ME", "running", lambda i, b: i.set([vr_of(b, "der(theta)")], [1.0]),
     r"der\(theta\) \(value reference 3\) is a state derivative \(calculated\) and cannot be "
     r"set"),
    ("set time through its variable", "CS", "instantiated", lambda i, b: i.set([0], [1.0]),
     r"time \(value reference 0\) is the independent variable"),
    ("Model Exchange function on a Co-Simulation instance", "CS", "running",
     lambda i, b: i.call(f"fmi{b.fmi_version}SetTime", 1.0),
     r"SetTime: illegal call in Step(Complete|Mode)"),
    ("doStep on a Model Exchange instance", "ME", "running", lambda i, b: i.do_step(0.0, 1e-3),
     r"DoStep: illegal call in ContinuousTimeMode"),
    ("continuous-time mode from initialization", "ME", "init",
     lambda i, b: i.call(f"fmi{b.fmi_version}EnterContinuousTimeMode"),
     r"EnterContinuousTimeMode: illegal call in InitializationMode"),
    ("set continuous states in event mode", "ME", "init",
     lambda i, b: (i.call(f"fmi{b.fmi_version}ExitInitializationMode"),
                   i.call(f"fmi{b.fmi_version}SetContinuousStates", doubles([0, 0]), 2))[1],
     r"SetContinuousStates: illegal call in EventMode"),
    ("completed integrator step in event mode", "ME", "init",
     lambda i, b: (i.call(f"fmi{b.fmi_version}ExitInitializationMode"),
                   i.call(f"fmi{b.fmi_version}CompletedIntegratorStep", 1, None, None))[1],
     r"CompletedIntegratorStep: illegal call in EventMode"),
    ("doStep from the wrong communication point", "CS", "running",
     lambda i, b: i.do_step(0.5, 1e-3),
     r"currentCommunicationPoint 0.5 s is not the FMU's time 0 s"),
    ("doStep with a negative step", "CS", "running", lambda i, b: i.do_step(0.0, -1e-3),
     r"communicationStepSize must be > 0 and finite, got -0.001"),
    ("doStep past the stop time", "CS", "running", lambda i, b: i.do_step(0.0, 20.0),
     r"passes stopTime"),
    ("set a value outside its bounds", "CS", "init",
     lambda i, b: i.set([vr_of(b, tau)], [99.0]),
     r"value 99 for tau \(value reference 5\) is not a finite number within its bounds "
     r"\[-50, 50\]"),
    ("set NaN", "ME", "running", lambda i, b: i.set([vr_of(b, tau)], [float("nan")]),
     r"value nan for tau .* is not a finite number"),
    ("non-positive fixed_step", "CS", "instantiated", lambda i, b: i.set([vr_of(b, fixed)], [0.0]),
     r"fixed_step must be > 0 s, got 0"),
    ("directional derivative before initialization", "CS", "instantiated",
     lambda i, b: i.call(fn(b, "GetDirectionalDerivative"), vrs([3]), 1, vrs([1]), 1,
                         *(([doubles([1]), doubles([0])]) if b.fmi_version == 2 else
                           [doubles([1]), 1, doubles([0]), 1])),
     r"GetDirectionalDerivative: illegal call in Instantiated"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_illegal_call_is_refused_and_explained(pendulum, case):
    _, kind, stage, action, message = case
    inst = Instance(pendulum, kind)
    _to(inst, stage)
    before = len(inst.messages)
    status = action(inst, pendulum)
    assert status == ERROR
    errors = [text for s, cat, text in inst.messages[before:] if s == ERROR]
    assert errors and all(cat == "logStatusError" for _, cat, _ in inst.messages[before:])
    assert any(re.search(message, e) for e in errors), errors
    inst.free()


def test_refused_call_changes_nothing(pendulum):
    inst = Instance(pendulum, "CS")
    inst.initialize()
    refs = [vr_of(pendulum, "tau"), vr_of(pendulum, "g")]
    # The second value is out of bounds (g >= 0): the first must not be applied either.
    assert inst.set(refs, [2.0, -1.0]) == ERROR
    assert list(inst.get(refs)) == [0.1, 9.81]
    assert inst.do_step(0.0, 1e-3) == OK  # the instance is still usable
    inst.free()


def test_calls_without_an_instance_return_error(pendulum):
    lib = Instance(pendulum).lib
    v = pendulum.fmi_version
    if v == 2:
        assert lib.fmi2SetReal(None, vrs([1]), 1, doubles([1])) == ERROR
        assert lib.fmi2DoStep(None, 0.0, 1e-3, 1) == ERROR
        assert lib.fmi2EnterInitializationMode(None) == ERROR
    else:
        assert lib.fmi3SetFloat64(None, vrs([1]), 1, doubles([1]), 1) == ERROR
        assert lib.fmi3EnterInitializationMode(None, 0, 0.0, 0.0, 0, 0.0) == ERROR
    getattr(lib, f"fmi{v}FreeInstance")(None)  # must not crash


def test_instantiation_errors(pendulum, servo):
    bad = Instance(pendulum, "CS", token="{00000000-0000-0000-0000-000000000000}")
    assert bad.handle is None
    assert any("does not match this FMU" in e for e in bad.errors())
    me_of_sampled = Instance(servo, "ME")
    assert me_of_sampled.handle is None
    assert any("provides Co-Simulation only" in e for e in me_of_sampled.errors())
    empty = Instance(pendulum, "CS", name="")
    assert empty.handle is None and any("instanceName must be a non-empty" in e
                                        for e in empty.errors())


def test_unknown_value_references(pendulum):
    inst = Instance(pendulum, "CS")
    inst.initialize()
    nvr = pendulum.description.sizes["nvr"]
    assert inst.set([vr_of(pendulum, "tau"), 4711], [1.0, 2.0]) == ERROR
    assert f"unknown value reference 4711 (this FMU's value references are 0..{nvr - 1})" in \
        inst.errors()[-1]
    out = doubles([0.0])
    if pendulum.fmi_version == 2:
        assert inst.call("fmi2GetReal", vrs([nvr]), 1, out) == ERROR
        assert inst.call("fmi2GetInteger", vrs([1]), 1, (c_int * 1)()) == ERROR
        assert "theta (value reference 1) is not of type Integer" in inst.errors()[-1]
        assert inst.call("fmi2GetInteger", vrs([]), 0, (c_int * 1)()) == OK
        assert inst.call("fmi2GetString", vrs([999]), 1, (c_char_p * 1)()) == ERROR
        assert inst.call("fmi2GetReal", None, 1, out) == ERROR
        assert "valueReferences is NULL" in inst.errors()[-1]
    else:
        assert inst.call("fmi3GetFloat64", vrs([nvr]), 1, out, 1) == ERROR
        assert inst.call("fmi3GetFloat64", vrs([1]), 1, out, 2) == ERROR
        assert "nValues is 2 but nValueReferences is 1" in inst.errors()[-1]
        assert inst.call("fmi3GetInt32", vrs([1]), 1, (c_int * 1)(), 1) == ERROR
        assert "is not of type Int32" in inst.errors()[-1]
        assert inst.call("fmi3SetBoolean", vrs([999]), 1, (c_bool * 1)(), 1) == ERROR
        assert inst.call("fmi3GetFloat64", vrs([1]), 1, None, 1) == ERROR
    inst.free()


# ----------------------------------------------------------------------- instances, threads
def test_thousand_instantiate_free_cycles(pendulum):
    for k in range(1000):
        inst = Instance(pendulum, "CS" if k % 2 else "ME", name=f"cycle{k}")
        assert inst.handle
        inst.initialize()
        if inst.kind == "CS":
            assert inst.do_step(0.0, 1e-3) == OK
        inst.free()
        assert not inst.errors()


def _run(build, taus, results, key):
    inst = Instance(build, "CS", name=f"thread-{key}")
    inst.initialize()
    trace = []
    refs = [vr_of(build, "theta"), vr_of(build, "omega"), vr_of(build, "energy")]
    for k, value in enumerate(taus):
        assert inst.set([vr_of(build, "tau")], [value]) == OK
        assert inst.do_step(k * 1e-3, 1e-3) == OK
        trace.append(inst.get(refs))
    inst.free()
    results[key] = np.array(trace)


def test_two_instances_in_two_threads_equal_one(pendulum):
    taus = {"a": np.sin(np.arange(3000) * 1e-3), "b": np.cos(np.arange(3000) * 2e-3)}
    alone: dict = {}
    for key in taus:
        _run(pendulum, taus[key], alone, key)
    together: dict = {}
    threads = [threading.Thread(target=_run, args=(pendulum, taus[k], together, k)) for k in taus]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for key in taus:
        assert np.array_equal(together[key], alone[key])
    assert not np.array_equal(alone["a"], alone["b"])


# --------------------------------------------------------------------- Co-Simulation scheme
def test_cosimulation_equals_rk4_with_held_inputs(pendulum):
    system = source("pendulum")
    inst = Instance(pendulum, "CS")
    inst.initialize()
    taus = 0.3 * np.sin(np.arange(500) * 0.01)
    states = [inst.get([1, 2])]
    for k, value in enumerate(taus):
        inst.set([vr_of(pendulum, "tau")], [value])
        assert inst.do_step(k * 1e-3, 1e-3) == OK
        states.append(inst.get([1, 2]))
    ref = rk4_reference(system.dynamics, [0.4, -0.2], [[v] for v in taus],
                        system.parameter_values, 1e-3)
    assert np.max(np.abs(np.array(states) - ref)) <= 1e-13
    inst.free()


def test_large_communication_step_takes_equal_substeps(pendulum):
    system = source("pendulum")
    inst = Instance(pendulum, "CS")
    inst.initialize()
    # H = 2.5 fixed steps: ceil(2.5) = 3 equal RK4 steps of H/3.
    assert inst.do_step(0.0, 2.5e-3) == OK
    ref = rk4_reference(system.dynamics, [0.4, -0.2], [[0.1]] * 3, system.parameter_values,
                        2.5e-3 / 3)
    assert np.max(np.abs(inst.get([1, 2]) - ref[-1])) <= 1e-15
    assert inst.get([0])[0] == 2.5e-3
    # fixed_step is a parameter: 1e-4 makes the same H take 25 steps.
    other = Instance(pendulum, "CS")
    assert other.set([vr_of(pendulum, "fixed_step")], [1e-4]) == OK
    other.initialize()
    assert other.do_step(0.0, 2.5e-3) == OK
    ref = rk4_reference(system.dynamics, [0.4, -0.2], [[0.1]] * 25, system.parameter_values, 1e-4)
    assert np.max(np.abs(other.get([1, 2]) - ref[-1])) <= 1e-15
    inst.free()
    other.free()


def test_failed_step_restores_the_state_and_enters_error_mode(pendulum):
    inst = Instance(pendulum, "CS")
    # A huge fixed step on a stiff damping makes RK4 blow up to inf within one step.
    assert inst.set([vr_of(pendulum, "c"), vr_of(pendulum, "fixed_step")], [1e200, 1.0]) == OK
    inst.initialize()
    before = inst.get([1, 2])
    assert inst.do_step(0.0, 1.0) == ERROR
    assert "became" in inst.errors()[-1] and "Reduce fixed_step" in inst.errors()[-1]
    assert np.array_equal(inst.get([1, 2]), before)
    assert inst.get([0])[0] == 0.0
    assert inst.do_step(0.0, 1.0) == ERROR  # Error mode: stepping is over
    assert "illegal call in Error" in inst.errors()[-1]
    assert inst.call(f"fmi{inst.version}Reset") == OK
    inst.initialize()
    assert inst.do_step(0.0, 1e-3) == OK
    inst.free()


def test_reset_restores_start_values(pendulum):
    inst = Instance(pendulum, "CS")
    inst.set([vr_of(pendulum, "g")], [1.0])
    inst.initialize()
    first = []
    for k in range(10):
        inst.do_step(k * 1e-3, 1e-3)
        first.append(inst.get([1, 2]))
    assert inst.call(f"fmi{inst.version}Reset") == OK
    assert inst.do_step(0.0, 1e-3) == ERROR  # back in Instantiated
    inst.initialize()
    assert inst.get([vr_of(pendulum, "g"), 1, 2, 0]).tolist() == [9.81, 0.4, -0.2, 0.0]
    inst.free()


def test_get_after_terminate_returns_the_final_values(pendulum):
    inst = Instance(pendulum, "CS")
    inst.initialize()
    for k in range(5):
        inst.do_step(k * 1e-3, 1e-3)
    final = inst.get([0, 1, 2, vr_of(pendulum, "energy")])
    assert inst.call(f"fmi{inst.version}Terminate") == OK
    assert np.array_equal(inst.get([0, 1, 2, vr_of(pendulum, "energy")]), final)
    inst.free()


def test_sampled_system_steps_whole_samples(servo):
    flat = source("servo").flatten()
    inst = Instance(servo, "CS")
    inst.initialize()
    angle, states = vr_of(servo, "angle"), [1, 2, 3]
    assert inst.do_step(0.0, 0.015) == ERROR
    assert "is not a whole number of samples of 0.01" in inst.errors()[-1]
    assert inst.do_step(0.0, 0.03) == OK  # three samples at once
    x = flat.x0
    for k in range(3):
        x = flat.evaluate(k * 0.01, x)[0]
    assert np.array_equal(inst.get(states), x)
    assert inst.get([angle])[0] == flat.evaluate(0.03, x)[1][0]
    sample_time = inst.get([vr_of(servo, "sample_time")])[0]
    assert sample_time == 0.01
    assert inst.set([vr_of(servo, "sample_time")], [0.02]) == ERROR
    inst.free()


# ------------------------------------------------------------------------------ FMU state
def _steps(inst, t0, n, taus=None):
    out = []
    for k in range(n):
        if taus is not None:
            inst.set([vr_of(inst.build, "tau")], [taus[k]])
        assert inst.do_step(t0 + k * 1e-3, 1e-3) == OK
        out.append(inst.get([0, 1, 2, vr_of(inst.build, "energy")]))
    return np.array(out)


def test_fmu_state_get_set_round_trips_exactly(pendulum):
    inst = Instance(pendulum, "CS")
    inst.initialize()
    _steps(inst, 0.0, 100)
    state = c_void_p()
    assert inst.call(fn(pendulum, "GetFMUstate"), byref(state)) == OK
    taus = np.linspace(-1, 1, 200)
    first = _steps(inst, 0.1, 200, taus)
    assert inst.call(fn(pendulum, "SetFMUstate"), state) == OK
    again = _steps(inst, 0.1, 200, taus)
    assert np.array_equal(first, again)
    # Overwriting an existing state object reuses it.
    same = c_void_p(state.value)
    assert inst.call(fn(pendulum, "GetFMUstate"), byref(same)) == OK and same.value == state.value
    assert inst.call(fn(pendulum, "FreeFMUstate"), byref(state)) == OK and not state.value
    null = c_void_p()
    assert inst.call(fn(pendulum, "FreeFMUstate"), byref(null)) == OK  # freeing NULL is allowed
    inst.free()


def _serialized(inst: Instance) -> tuple[c_void_p, bytes]:
    """A new FMU state of ``inst`` and its serialized bytes."""
    state, size = c_void_p(), c_size_t()
    assert inst.call(fn(inst.build, "GetFMUstate"), byref(state)) == OK
    assert inst.call(fn(inst.build, "SerializedFMUstateSize"), state, byref(size)) == OK
    buffer = ctypes.create_string_buffer(size.value)
    assert inst.call(fn(inst.build, "SerializeFMUstate"), state, buffer, size.value) == OK
    return state, buffer.raw


def test_serialized_state_moves_between_instances(pendulum):
    a = Instance(pendulum, "CS")
    a.initialize()
    a.set([vr_of(pendulum, "g")], [3.7])
    _steps(a, 0.0, 50)
    state, data = _serialized(a)
    size = c_size_t()
    expected = _steps(a, 0.05, 100)

    b = Instance(pendulum, "CS")
    b.initialize()
    restored = c_void_p()
    assert b.call(fn(pendulum, "DeSerializeFMUstate"), data, len(data), byref(restored)) == OK
    assert b.call(fn(pendulum, "SetFMUstate"), restored) == OK
    assert b.get([vr_of(pendulum, "g")])[0] == 3.7
    assert np.array_equal(_steps(b, 0.05, 100), expected)

    # Corrupt, truncated, foreign and of the wrong interface: refused, never a crash.
    broken = bytearray(data)
    broken[0] ^= 0xFF
    assert b.call(fn(pendulum, "DeSerializeFMUstate"), bytes(broken), len(data),
                  byref(c_void_p())) == ERROR
    assert "not a serialized FMU state" in b.errors()[-1]
    assert b.call(fn(pendulum, "DeSerializeFMUstate"), data[:-8], len(data) - 8,
                  byref(c_void_p())) == ERROR
    assert f"has {len(data)} bytes, got {len(data) - 8}" in b.errors()[-1]
    token = bytearray(data)
    token[9] = ord("0") if token[9] != ord("0") else ord("1")
    assert b.call(fn(pendulum, "DeSerializeFMUstate"), bytes(token), len(data),
                  byref(c_void_p())) == ERROR
    assert "belongs to another FMU" in b.errors()[-1]
    me = Instance(pendulum, "ME")
    assert me.call(fn(pendulum, "DeSerializeFMUstate"), data, len(data), byref(c_void_p())) == \
        ERROR
    assert "is of a Co-Simulation instance, this is a Model Exchange instance" in me.errors()[-1]
    # A state of another instance is refused without being dereferenced.
    assert b.call(fn(pendulum, "SetFMUstate"), state) == ERROR
    assert "was not created by this instance" in b.errors()[-1]
    assert b.call(fn(pendulum, "SetFMUstate"), c_void_p(12345)) == ERROR
    assert b.call(fn(pendulum, "SerializedFMUstateSize"), state, byref(size)) == ERROR
    small = ctypes.create_string_buffer(8)
    assert a.call(fn(pendulum, "SerializeFMUstate"), state, small, 8) == ERROR
    assert "smaller than the" in a.errors()[-1]
    for inst in (a, b, me):
        inst.free()


@pytest.mark.parametrize("field, value, says", [
    (0, float("nan"), "time"), (3, float("nan"), "step"), (3, 0.0, "step"),
    (4, float("inf"), "theta"), (6, 99.0, "tau"), (8, -1.0, "L")])
def test_deserialized_state_with_bad_values_is_refused(pendulum, field, value, says):
    """Bytes whose doubles (time, startTime, stopTime, step, x, u, p) are non-finite, a step
    <= 0 or a value outside its bounds are refused like the same values given to a setter:
    restored, a NaN step made doStep cast NaN to a step count."""
    a = Instance(pendulum, "CS")
    a.initialize()
    data = bytearray(_serialized(a)[1])
    offset = 8 + 48 + 7 * 4 + 8 * field
    data[offset:offset + 8] = np.float64(value).tobytes()
    restored = c_void_p()
    assert a.call(fn(pendulum, "DeSerializeFMUstate"), bytes(data), len(data),
                  byref(restored)) == ERROR
    assert says in a.errors()[-1] and "serialized state" in a.errors()[-1]
    assert a.do_step(0.0, 1e-3) == OK  # the instance is untouched
    a.free()


# ---------------------------------------------------------------------------- derivatives
def _point(inst, build, rng):
    x, u, p = rng.normal(size=2), rng.normal(size=1), 1 + rng.random(5)
    inst.set([1, 2], x)
    inst.set([vr_of(build, "tau")], u)
    inst.set([v.value_reference for v in build.description.by_role("parameter")], p)
    return x, u, p


def test_directional_derivatives_equal_casadi_jacobians(pendulum):
    import casadi as ca

    system = source("pendulum")
    t, x, u, p = system.symbols()
    dyn, y = system.evaluate(t, x, u, p)
    jac = ca.Function("full_jacobian", [t, x, u, p], [ca.jacobian(ca.vertcat(dyn, y), ca.vertcat(x, u, p))])
    md = pendulum.description
    unknowns = [v.value_reference for v in md.by_role("derivative") + md.by_role("output")
                + md.by_role("state")]
    knowns = [v.value_reference for v in md.by_role("state") + md.by_role("input")
              + md.by_role("parameter")]
    rng = np.random.default_rng(7)
    inst = Instance(pendulum, "ME")
    inst.initialize()
    assert inst.call(fn(pendulum, "SetTime"), 0.37) == OK
    xv, uv, pv = _point(inst, pendulum, rng)
    expected = np.vstack([np.asarray(jac(0.37, xv, uv, pv)), np.hstack([np.eye(2),
                                                                         np.zeros((2, 6))])])
    sens = doubles([0.0] * len(unknowns))
    columns = []
    for j in range(len(knowns)):
        seed = doubles(np.eye(len(knowns))[j])
        extra = [] if pendulum.fmi_version == 2 else [len(knowns)]
        args = [vrs(unknowns), len(unknowns), vrs(knowns), len(knowns), seed, *extra, sens,
                *([] if pendulum.fmi_version == 2 else [len(unknowns)])]
        assert inst.call(fn(pendulum, "GetDirectionalDerivative"), *args) == OK
        columns.append(list(sens[:len(unknowns)]))
    assert np.allclose(np.array(columns).T, expected, rtol=1e-13, atol=1e-13)
    if pendulum.fmi_version == 3:
        rows = []
        for i in range(len(unknowns)):
            seed = doubles(np.eye(len(unknowns))[i])
            sens_k = doubles([0.0] * len(knowns))
            assert inst.call("fmi3GetAdjointDerivative", vrs(unknowns), len(unknowns),
                             vrs(knowns), len(knowns), seed, len(unknowns), sens_k,
                             len(knowns)) == OK
            rows.append(list(sens_k[:len(knowns)]))
        assert np.allclose(np.array(rows), expected, rtol=1e-13, atol=1e-13)
        # Argument errors.
        assert inst.call("fmi3GetAdjointDerivative", vrs(unknowns), len(unknowns), vrs(knowns),
                         len(knowns), seed, len(unknowns), sens_k, 1) == ERROR
        assert "nSensitivity (1) nKnowns" in inst.errors()[-1]
    bad = [] if pendulum.fmi_version == 2 else [1]
    assert inst.call(fn(pendulum, "GetDirectionalDerivative"), vrs([vr_of(pendulum, "g")]), 1,
                     vrs([1]), 1, doubles([1]), *bad, sens, *bad) == ERROR
    assert "g (value reference 8) is a parameter; unknowns must be" in inst.errors()[-1]
    assert inst.call(fn(pendulum, "GetDirectionalDerivative"), vrs([3]), 1, vrs([0]), 1,
                     doubles([1]), *bad, sens, *bad) == ERROR
    assert "time (value reference 0) is the independent variable" in inst.errors()[-1]
    inst.free()


def test_model_exchange_derivatives_and_no_event_indicators(pendulum):
    system = source("pendulum")
    inst = Instance(pendulum, "ME")
    inst.initialize()
    v = pendulum.fmi_version
    x = doubles([0.1, 0.7])
    assert inst.call(f"fmi{v}SetTime", 1.25) == OK
    assert inst.call(f"fmi{v}SetContinuousStates", x, 2) == OK
    xdot = doubles([0, 0])
    assert inst.call(fn(pendulum, "GetDerivatives"), xdot, 2) == OK
    expected = np.asarray(system.dynamics(1.25, [0.1, 0.7], [0.1],
                                          system.parameter_values)).ravel()
    assert list(xdot[:2]) == expected.tolist()
    assert inst.call(fn(pendulum, "GetDerivatives"), xdot, 3) == ERROR
    assert "derivatives has 3 elements but this FMU has 2 continuous states" in inst.errors()[-1]
    assert inst.call(f"fmi{v}GetEventIndicators", doubles([0]), 0) == OK
    assert inst.call(f"fmi{v}GetEventIndicators", doubles([0]), 1) == ERROR
    assert "asked for 1 event indicators but this FMU has none" in inst.errors()[-1]
    enter, stop = (c_int(), c_int()) if v == 2 else (c_bool(), c_bool())
    assert inst.call(f"fmi{v}CompletedIntegratorStep", 1, byref(enter), byref(stop)) == OK
    assert not enter.value and not stop.value
    assert inst.call(f"fmi{v}EnterEventMode") == OK
    if v == 2:
        info = Fmi2EventInfo(1, 1, 1, 1, 1, 1.0)
        assert inst.call("fmi2NewDiscreteStates", byref(info)) == OK
        assert (info.newDiscreteStatesNeeded, info.terminateSimulation,
                info.nextEventTimeDefined) == (0, 0, 0)
    else:
        flags = [c_bool(True) for _ in range(5)]
        when = c_double(1.0)
        assert inst.call("fmi3UpdateDiscreteStates", *[byref(f) for f in flags],
                         byref(when)) == OK
        assert not any(f.value for f in flags)
        count = c_size_t(99)
        assert inst.call("fmi3GetNumberOfEventIndicators", byref(count)) == OK
        assert count.value == 0
        assert inst.call("fmi3GetNumberOfContinuousStates", byref(count)) == OK
        assert count.value == 2
    inst.free()


def test_states_and_parameters_settable_in_model_exchange_running_modes(pendulum):
    # The documented extension CasADi's FMU import relies on (see fmu/README.md).
    inst = Instance(pendulum, "ME")
    inst.initialize()
    assert inst.set([1, vr_of(pendulum, "g")], [0.25, 5.0]) == OK
    assert inst.get([1, vr_of(pendulum, "g")]).tolist() == [0.25, 5.0]
    inst.free()


# ------------------------------------------------------------------- dependencies (FMI 3.0)
def test_fmi3_variable_dependencies_match_model_structure():
    build = built("pendulum", 3)
    md = build.description
    inst = Instance(build, "CS")
    assert enter_init(inst) == OK
    count = c_size_t()

    def dependencies(vr):
        assert inst.call("fmi3GetNumberOfVariableDependencies", vr, byref(count)) == OK
        n = count.value
        idx, ind, idx2, kinds = ((c_size_t * max(1, n))(), (c_uint * max(1, n))(),
                                 (c_size_t * max(1, n))(), (c_int * max(1, n))())
        assert inst.call("fmi3GetVariableDependencies", vr, idx, ind, idx2, kinds, n) == OK
        assert all(k == 5 for k in kinds[:n])  # fmi3Dependent
        return tuple(ind[:n])

    for unknown in md.initial_unknowns:
        assert dependencies(unknown.value_reference) == unknown.dependencies
    assert inst.call("fmi3ExitInitializationMode") == OK
    for unknown in md.outputs + md.derivatives:
        assert dependencies(unknown.value_reference) == unknown.dependencies
    assert inst.call("fmi3GetNumberOfVariableDependencies", 1, byref(count)) == ERROR
    assert "theta (value reference 1) is not an unknown of the ModelStructure" in \
        inst.errors()[-1]
    inst.free()


# ----------------------------------------------------------------------------------- logging
def test_logging_categories(pendulum):
    v = pendulum.fmi_version
    quiet = Instance(pendulum, "CS", logging_on=False)
    quiet.do_step(0.0, 1e-3)  # illegal: explained although debug logging is off
    assert [cat for _, cat, _ in quiet.messages] == ["logStatusError"]
    cats = (c_char_p * 1)(b"logCalls")
    assert quiet.call(f"fmi{v}SetDebugLogging", 1, 1, cats) == OK
    quiet.messages.clear()
    quiet.initialize()
    calls = [text for _, cat, text in quiet.messages if cat == "logCalls"]
    assert any(t.startswith(f"fmi{v}EnterInitializationMode") for t in calls)
    assert quiet.call(f"fmi{v}SetDebugLogging", 0, 0, None) == OK  # everything off
    quiet.messages.clear()
    assert quiet.do_step(5.0, 1e-3) == ERROR
    assert quiet.messages == []
    bad = (c_char_p * 1)(b"logEverything")
    assert quiet.call(f"fmi{v}SetDebugLogging", 1, 1, bad) == ERROR
    assert quiet.messages == []  # errors are off, so not even this one is logged
    assert quiet.call(f"fmi{v}SetDebugLogging", 1, 0, None) == OK
    assert quiet.call(f"fmi{v}SetDebugLogging", 1, 1, bad) == ERROR
    assert 'unknown log category "logEverything"' in quiet.errors()[-1]
    loud = Instance(pendulum, "CS", logging_on=True)
    loud.initialize()
    loud.do_step(0.0, 1e-3)
    assert any("DoStep(currentCommunicationPoint=0" in t for _, _, t in loud.messages)
    quiet.free()
    loud.free()


def test_fmi2_messages_escape_percent_for_the_format_string():
    build = built("pendulum", 2)
    inst = Instance(build, "CS", name="100%")
    assert inst.handle
    inst.call("fmi2DoStep", 0.0, 1e-3, 1)
    inst.free()
    # The logger receives a printf format: a literal '%' must arrive doubled.
    bad = Instance(build, "CS", token="{50%}")
    assert any("{50%%}" in e for e in bad.errors())


def test_refusing_capabilities_not_declared():
    for version in VERSIONS:
        build = built("pendulum", version)
        inst = Instance(build, "CS")
        inst.initialize()
        if version == 2:
            assert inst.call("fmi2CancelStep") == ERROR
            assert "no pending step" in inst.errors()[-1]
            assert inst.call("fmi2GetRealOutputDerivatives", vrs([6]), 1, (c_int * 1)(1),
                             doubles([0])) == ERROR
            assert "maxOutputDerivativeOrder=0" in inst.errors()[-1]
            assert inst.call("fmi2SetRealInputDerivatives", vrs([5]), 1, (c_int * 1)(1),
                             doubles([0])) == ERROR
            last = c_double()
            assert inst.call("fmi2GetRealStatus", 2, byref(last)) == OK  # LastSuccessfulTime
            status = c_int(-1)
            assert inst.call("fmi2GetStatus", 0, byref(status)) == OK and status.value == OK
        else:
            assert inst.call("fmi3EnterStepMode") == ERROR
            assert "hasEventMode=false" in inst.errors()[-1]
            assert inst.call("fmi3EnterConfigurationMode") == ERROR
            assert "no structural parameters" in inst.errors()[-1]
            assert inst.call("fmi3GetOutputDerivatives", vrs([6]), 1, (c_int * 1)(1),
                             doubles([0]), 1) == ERROR
            lib = inst.lib
            lib.fmi3InstantiateScheduledExecution.restype = c_void_p
            assert lib.fmi3InstantiateScheduledExecution(
                b"se", build.description.instantiation_token.encode(), b"", 0, 0, None,
                inst._logger, None, None, None) is None
        inst.free()


def test_entry_points_write_their_name_once():
    """Each FMI entry point names itself only in its signature: the opening macro takes the
    name from ``__func__`` for traces and messages (as the Reference FMUs' BEGIN_FUNCTION)."""
    from pathlib import Path

    runtime = Path(__file__).resolve().parents[1] / "fmu"
    for layer in ("fmi2_functions.c", "fmi3_functions.c"):
        text = (runtime / layer).read_text()
        defined = re.findall(r"^\w[\w *]*?\b(fmi[23]\w+)\(", text, flags=re.M)
        assert len(defined) > 40
        typed = sorted({name for name in defined if f'"{name}' in text})
        assert not typed, f"{layer}: entry points that type their own name again: {typed}"
