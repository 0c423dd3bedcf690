"""Systems, FMUs and a ctypes binding shared by the FMU tests.

Every FMU is built once per test session (:func:`built`), under the session build dir set by
``conftest.py``. The ctypes binding follows the FMI headers' signatures; it is independent of
fmpy so that the runtime is exercised directly, including calls fmpy would never make.
"""

from __future__ import annotations

import ctypes
import functools
from ctypes import (CFUNCTYPE, POINTER, Structure, byref, c_char_p, c_double, c_int, c_size_t,
                    c_uint, c_void_p)

import casadi as ca
import numpy as np

from toolkit.blocks import Gain, Inport, Outport, PlantBlock, Sum, UnitDelay
from toolkit.diagram import Diagram
from toolkit.fmi.description import FmuSystem
from toolkit.fmi.export import FmuBuild, build_fmu
from toolkit.model import Model, Variable

OK, WARNING, DISCARD, ERROR, FATAL = range(5)


# ------------------------------------------------------------------------------------ systems
def forced_pendulum() -> FmuSystem:
    """A damped pendulum with a torque input and a drive ``A sin(w t)`` that depends on time.

    Small, but with every kind of variable, bounds, descriptions that need XML escaping and an
    ODE in t (so the RK4 stage times matter). Built directly as an :class:`FmuSystem` because a
    Model has no time symbol.
    """
    t, x, u, p = ca.SX.sym("t"), ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 5)
    g, length, c, amp, w = ca.vertsplit(p)
    xdot = ca.vertcat(x[1], -g / length * ca.sin(x[0]) - c * x[1] + u[0] + amp * ca.sin(w * t))
    y = ca.vertcat(x[0] * 180 / ca.pi, x[1] ** 2 / 2 + g / length * (1 - ca.cos(x[0])))
    args, names = [t, x, u, p], ["t", "x", "u", "p"]
    par = [("g", 9.81, "m/s2", 0.0, "gravity"), ("L", 0.8, "m", 0.01, "rod length"),
           ("c", 0.3, "1/s", 0.0, "damping"), ("A", 0.5, "rad/s2", -np.inf, "drive amplitude"),
           ("w", 2.0, "rad/s", -np.inf, "drive frequency")]
    return FmuSystem(
        name="ForcedPendulum",
        description='damped pendulum, drive A·sin(w t) <"test"> & co',
        sampled=False,
        states=(Variable("theta", "state", 0, "rad", "angle", 0.4, min=-10.0, max=10.0),
                Variable("omega", "state", 1, "rad/s", "angular rate", -0.2)),
        inputs=(Variable("tau", "input", 0, "rad/s2", "torque per inertia", 0.1, min=-50.0,
                         max=50.0),),
        outputs=(Variable("theta_deg", "output", 0, "deg", "angle in degrees"),
                 Variable("energy", "output", 1, "m2/s2", "specific energy & <more>")),
        parameters=tuple(Variable(n, "parameter", i, unit, d, value=v, min=lo)
                         for i, (n, v, unit, lo, d) in enumerate(par)),
        parameter_values=tuple(v for _, v, *_ in par),
        dynamics=ca.Function("ForcedPendulum_ode", args, [xdot], names, ["xdot"]),
        output=ca.Function("ForcedPendulum_out", args, [y], names, ["y"]))


def pendulum_model():
    """The same pendulum without drive, as a toolkit Model."""
    m = Model("Pendulum", "undriven pendulum")
    g = m.parameter("g", 9.81, unit="m/s2", min=0.0, description="gravity")
    length = m.parameter("L", 1.0, unit="m", min=0.01, description="length")
    th = m.state("theta", start=0.5, unit="rad")
    om = m.state("omega", start=0.2, unit="rad/s")
    tau = m.input("tau", start=0.1, unit="rad/s2")
    m.der(th, om)
    m.der(om, -g / length * ca.sin(th) + tau)
    m.output("theta_deg", th * 180 / ca.pi, unit="deg")
    return m.finalize()


def servo_diagram(kp: float = 4.0, name: str = "servo") -> Diagram:
    """A closed sampled loop: set-point in, P controller (``kp`` from the angle error [rad] to
    the torque per inertia [rad/s2]), unit delay, pendulum plant, angle out. Another ``kp`` is
    the same structure with other numbers (and the same C: the code is named ``servo``)."""
    d = Diagram(name, sample_time=1e-2, description="P control of a pendulum angle",
                code_name="servo")
    d.add(Inport("setpoint", unit="rad", default=0.3), Sum("err", "+-", unit="rad"),
          Gain("kp", kp), UnitDelay("hold", 0.0), PlantBlock("plant", pendulum_model()),
          Outport("angle", unit="rad"))
    d.connect("setpoint.y", "err.u1")
    d.connect("plant.y[0]", "err.u2")
    d.connect("err.y", "kp.u")
    d.connect("kp.y", "hold.u")
    d.connect("hold.y", "plant.u")
    d.connect("plant.y[0]", "angle.u")
    return d


def cart_pole():
    """The cart-pole plant of the template package (4 states, force inputs F and F_dist)."""
    from toolkit.models.cart_pole.plant import cart_pole_plant

    return cart_pole_plant()


CASES = {"pendulum": forced_pendulum, "cart_pole": cart_pole, "servo": servo_diagram}


@functools.lru_cache(maxsize=None)
def source(case: str):
    """The system of a test case, built once."""
    return CASES[case]()


@functools.lru_cache(maxsize=None)
def built(case: str, version: int) -> FmuBuild:
    """The FMU of a test case (``pendulum``, ``cart_pole``, ``servo``) for FMI ``version``."""
    return build_fmu(source(case), version)


def rk4_reference(ode, x0, inputs, p, h: float, t0: float = 0.0) -> np.ndarray:
    """States of n classic RK4 steps of ``ode(t, x, u, p)`` with ``inputs[k]`` held over step k."""
    f = lambda t, x, u: np.asarray(ode(t, x, u, p), dtype=float).ravel()  # noqa: E731
    x = np.asarray(x0, dtype=float)
    out = [x.copy()]
    for k, u in enumerate(inputs):
        t = t0 + k * h
        k1 = f(t, x, u)
        k2 = f(t + h / 2, x + h / 2 * k1, u)
        k3 = f(t + h / 2, x + h / 2 * k2, u)
        k4 = f(t + h, x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out)


# ---------------------------------------------------------------------------- ctypes binding
def vrs(values) -> ctypes.Array:
    """A C array of value references."""
    values = list(values)
    return (c_uint * max(1, len(values)))(*values)


def doubles(values) -> ctypes.Array:
    """A C array of doubles."""
    values = [float(v) for v in values]
    return (c_double * max(1, len(values)))(*values)


class Fmi2Callbacks(Structure):
    """fmi2CallbackFunctions."""

    _fields_ = [("logger", CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)),
                ("allocateMemory", CFUNCTYPE(c_void_p, c_size_t, c_size_t)),
                ("freeMemory", CFUNCTYPE(None, c_void_p)),
                ("stepFinished", CFUNCTYPE(None, c_void_p, c_int)),
                ("componentEnvironment", c_void_p)]


class Fmi2EventInfo(Structure):
    """fmi2EventInfo."""

    _fields_ = [("newDiscreteStatesNeeded", c_int), ("terminateSimulation", c_int),
                ("nominalsOfContinuousStatesChanged", c_int),
                ("valuesOfContinuousStatesChanged", c_int), ("nextEventTimeDefined", c_int),
                ("nextEventTime", c_double)]


FMI3_LOGGER = CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)
_P = POINTER
# Signatures after the instance argument (restype c_int unless noted), from the FMI headers.
_FMI2 = {
    "fmi2SetDebugLogging": [c_int, c_size_t, _P(c_char_p)],
    "fmi2SetupExperiment": [c_int, c_double, c_double, c_int, c_double],
    "fmi2EnterInitializationMode": [], "fmi2ExitInitializationMode": [], "fmi2Terminate": [],
    "fmi2Reset": [],
    "fmi2GetReal": [_P(c_uint), c_size_t, _P(c_double)],
    "fmi2SetReal": [_P(c_uint), c_size_t, _P(c_double)],
    "fmi2GetInteger": [_P(c_uint), c_size_t, _P(c_int)],
    "fmi2SetInteger": [_P(c_uint), c_size_t, _P(c_int)],
    "fmi2GetBoolean": [_P(c_uint), c_size_t, _P(c_int)],
    "fmi2GetString": [_P(c_uint), c_size_t, _P(c_char_p)],
    "fmi2GetFMUstate": [_P(c_void_p)], "fmi2SetFMUstate": [c_void_p],
    "fmi2FreeFMUstate": [_P(c_void_p)],
    "fmi2SerializedFMUstateSize": [c_void_p, _P(c_size_t)],
    "fmi2SerializeFMUstate": [c_void_p, c_char_p, c_size_t],
    "fmi2DeSerializeFMUstate": [c_char_p, c_size_t, _P(c_void_p)],
    "fmi2GetDirectionalDerivative": [_P(c_uint), c_size_t, _P(c_uint), c_size_t, _P(c_double),
                                     _P(c_double)],
    "fmi2EnterEventMode": [], "fmi2NewDiscreteStates": [_P(Fmi2EventInfo)],
    "fmi2EnterContinuousTimeMode": [],
    "fmi2CompletedIntegratorStep": [c_int, _P(c_int), _P(c_int)],
    "fmi2SetTime": [c_double], "fmi2SetContinuousStates": [_P(c_double), c_size_t],
    "fmi2GetDerivatives": [_P(c_double), c_size_t],
    "fmi2GetEventIndicators": [_P(c_double), c_size_t],
    "fmi2GetContinuousStates": [_P(c_double), c_size_t],
    "fmi2GetNominalsOfContinuousStates": [_P(c_double), c_size_t],
    "fmi2SetRealInputDerivatives": [_P(c_uint), c_size_t, _P(c_int), _P(c_double)],
    "fmi2GetRealOutputDerivatives": [_P(c_uint), c_size_t, _P(c_int), _P(c_double)],
    "fmi2DoStep": [c_double, c_double, c_int], "fmi2CancelStep": [],
    "fmi2GetStatus": [c_int, _P(c_int)], "fmi2GetRealStatus": [c_int, _P(c_double)],
    "fmi2GetBooleanStatus": [c_int, _P(c_int)],
}
_FMI3 = {
    "fmi3SetDebugLogging": [c_int, c_size_t, _P(c_char_p)],
    "fmi3EnterInitializationMode": [c_int, c_double, c_double, c_int, c_double],
    "fmi3ExitInitializationMode": [], "fmi3EnterEventMode": [], "fmi3Terminate": [],
    "fmi3Reset": [],
    "fmi3GetFloat64": [_P(c_uint), c_size_t, _P(c_double), c_size_t],
    "fmi3SetFloat64": [_P(c_uint), c_size_t, _P(c_double), c_size_t],
    "fmi3GetInt32": [_P(c_uint), c_size_t, _P(c_int), c_size_t],
    "fmi3SetBoolean": [_P(c_uint), c_size_t, _P(ctypes.c_bool), c_size_t],
    "fmi3GetNumberOfVariableDependencies": [c_uint, _P(c_size_t)],
    "fmi3GetVariableDependencies": [c_uint, _P(c_size_t), _P(c_uint), _P(c_size_t), _P(c_int),
                                    c_size_t],
    "fmi3GetFMUState": [_P(c_void_p)], "fmi3SetFMUState": [c_void_p],
    "fmi3FreeFMUState": [_P(c_void_p)],
    "fmi3SerializedFMUStateSize": [c_void_p, _P(c_size_t)],
    "fmi3SerializeFMUState": [c_void_p, c_char_p, c_size_t],
    "fmi3DeserializeFMUState": [c_char_p, c_size_t, _P(c_void_p)],
    "fmi3GetDirectionalDerivative": [_P(c_uint), c_size_t, _P(c_uint), c_size_t, _P(c_double),
                                     c_size_t, _P(c_double), c_size_t],
    "fmi3GetAdjointDerivative": [_P(c_uint), c_size_t, _P(c_uint), c_size_t, _P(c_double),
                                 c_size_t, _P(c_double), c_size_t],
    "fmi3EnterConfigurationMode": [], "fmi3ExitConfigurationMode": [],
    "fmi3UpdateDiscreteStates": [_P(ctypes.c_bool)] * 5 + [_P(c_double)],
    "fmi3EnterContinuousTimeMode": [],
    "fmi3CompletedIntegratorStep": [ctypes.c_bool, _P(ctypes.c_bool), _P(ctypes.c_bool)],
    "fmi3SetTime": [c_double], "fmi3SetContinuousStates": [_P(c_double), c_size_t],
    "fmi3GetContinuousStateDerivatives": [_P(c_double), c_size_t],
    "fmi3GetEventIndicators": [_P(c_double), c_size_t],
    "fmi3GetContinuousStates": [_P(c_double), c_size_t],
    "fmi3GetNumberOfEventIndicators": [_P(c_size_t)],
    "fmi3GetNumberOfContinuousStates": [_P(c_size_t)],
    "fmi3EnterStepMode": [], "fmi3GetOutputDerivatives": [_P(c_uint), c_size_t, _P(c_int),
                                                          _P(c_double), c_size_t],
    "fmi3DoStep": [c_double, c_double, ctypes.c_bool, _P(ctypes.c_bool), _P(ctypes.c_bool),
                   _P(ctypes.c_bool), _P(c_double)],
}


@functools.lru_cache(maxsize=None)
def library(build: FmuBuild) -> ctypes.CDLL:
    """The FMU's binary, loaded once, with the signatures of the FMI functions the tests use."""
    lib = ctypes.CDLL(str(build.library))
    for name, args in (_FMI2 if build.fmi_version == 2 else _FMI3).items():
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = [c_void_p] + args, c_int
    if build.fmi_version == 2:
        lib.fmi2Instantiate.argtypes = [c_char_p, c_int, c_char_p, c_char_p, _P(Fmi2Callbacks),
                                        c_int, c_int]
        lib.fmi2Instantiate.restype = c_void_p
        lib.fmi2FreeInstance.argtypes, lib.fmi2FreeInstance.restype = [c_void_p], None
    else:
        lib.fmi3InstantiateModelExchange.argtypes = [c_char_p, c_char_p, c_char_p, c_int, c_int,
                                                     c_void_p, FMI3_LOGGER]
        lib.fmi3InstantiateCoSimulation.argtypes = [c_char_p, c_char_p, c_char_p, c_int, c_int,
                                                    c_int, c_int, _P(c_uint), c_size_t, c_void_p,
                                                    FMI3_LOGGER, c_void_p]
        for name in ("fmi3InstantiateModelExchange", "fmi3InstantiateCoSimulation"):
            getattr(lib, name).restype = c_void_p
        lib.fmi3FreeInstance.argtypes, lib.fmi3FreeInstance.restype = [c_void_p], None
    return lib


class Instance:
    """One FMU instance through ctypes: ``call("fmi2DoStep", t, h, 1)`` returns the status.

    ``kind`` is ``"ME"`` or ``"CS"``; log messages are collected in ``messages`` as
    ``(status, category, text)``.
    """

    def __init__(self, build: FmuBuild, kind: str = "CS", *, logging_on: bool = False,
                 name: str = "instance", token: str | None = None):
        self.build, self.version, self.kind = build, build.fmi_version, kind
        self.lib = library(build)
        self.messages: list[tuple[int, str, str]] = []
        token = (token or build.description.instantiation_token).encode()
        if self.version == 2:
            self._logger = Fmi2Callbacks._fields_[0][1](self._log2)
            self.callbacks = Fmi2Callbacks(self._logger, Fmi2Callbacks._fields_[1][1](),
                                           Fmi2Callbacks._fields_[2][1](),
                                           Fmi2Callbacks._fields_[3][1](), None)
            self.handle = self.lib.fmi2Instantiate(name.encode(), 0 if kind == "ME" else 1,
                                                   token, b"", byref(self.callbacks), 0,
                                                   int(logging_on))
        else:
            self._logger = FMI3_LOGGER(self._log3)
            if kind == "ME":
                self.handle = self.lib.fmi3InstantiateModelExchange(
                    name.encode(), token, b"", 0, int(logging_on), None, self._logger)
            else:
                self.handle = self.lib.fmi3InstantiateCoSimulation(
                    name.encode(), token, b"", 0, int(logging_on), 0, 0, None, 0, None,
                    self._logger, None)

    def _log2(self, env, name, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))

    def _log3(self, env, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))

    def call(self, name: str, *args) -> int:
        """Call an FMI function of this instance; returns its status."""
        return getattr(self.lib, name)(self.handle, *args)

    def errors(self) -> list[str]:
        """The texts of the logged error messages."""
        return [text for status, _, text in self.messages if status == ERROR]

    # -------------------------------------------------------------------- version-neutral use
    def get(self, refs) -> np.ndarray:
        """Values of value references (status must be OK)."""
        refs = list(refs)
        out = doubles([0.0] * len(refs))
        if self.version == 2:
            status = self.call("fmi2GetReal", vrs(refs), len(refs), out)
        else:
            status = self.call("fmi3GetFloat64", vrs(refs), len(refs), out, len(refs))
        assert status == OK, self.errors()
        return np.array(out[:len(refs)])

    def set(self, refs, values) -> int:
        """Set value references; returns the status."""
        refs, values = list(refs), list(values)
        if self.version == 2:
            return self.call("fmi2SetReal", vrs(refs), len(refs), doubles(values))
        return self.call("fmi3SetFloat64", vrs(refs), len(refs), doubles(values), len(values))

    def initialize(self, start: float = 0.0, stop: float | None = None) -> None:
        """Enter and leave initialization mode (ME: then continuous-time mode)."""
        stop_defined, stop = (0, 0.0) if stop is None else (1, stop)
        if self.version == 2:
            assert self.call("fmi2SetupExperiment", 0, 0.0, start, stop_defined, stop) == OK
            assert self.call("fmi2EnterInitializationMode") == OK
            assert self.call("fmi2ExitInitializationMode") == OK
            if self.kind == "ME":
                assert self.call("fmi2EnterContinuousTimeMode") == OK
        else:
            assert self.call("fmi3EnterInitializationMode", 0, 0.0, start, stop_defined,
                             stop) == OK
            assert self.call("fmi3ExitInitializationMode") == OK
            if self.kind == "ME":
                assert self.call("fmi3EnterContinuousTimeMode") == OK

    def do_step(self, t: float, h: float) -> int:
        """One communication step; returns the status."""
        if self.version == 2:
            return self.call("fmi2DoStep", t, h, 1)
        flags = [ctypes.c_bool() for _ in range(3)]
        last = c_double()
        return self.call("fmi3DoStep", t, h, True, *[byref(f) for f in flags], byref(last))

    def free(self) -> None:
        """Free the instance (once)."""
        if self.handle:
            getattr(self.lib, f"fmi{self.version}FreeInstance")(self.handle)
            self.handle = None


def vr_of(build: FmuBuild, name: str) -> int:
    """The value reference of a variable of a built FMU."""
    return build.description.variable(name).value_reference
