"""One System (toolkit.system) for a model, a diagram and what an FMU export describes: the same
names, units, sizes and Jacobians whichever way it is reached."""

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from toolkit import Model
from toolkit.blocks.library import Inport, Outport
from toolkit.blocks.plant import PlantBlock
from toolkit.diagram import Diagram
from toolkit.errors import FmiError, LinearizationError, ModelError, SensitivityError
from toolkit.fmi.description import FmuSystem, describe, fmu_system
from toolkit.linearization import linearize
from toolkit.model import Variable
from toolkit.sensitivity import Run
from toolkit.system import System, as_system

from test_linearize import mass_spring_damper as spring  # m x'' + c x' + k x = F

TS = 1e-3


def spring_loop(record: bool = False) -> Diagram:
    """The spring sampled every TS s, driven by an Inport, its outputs on an Outport."""
    d = Diagram("spring_loop", sample_time=TS)
    d.add(Inport("F", unit="N"), PlantBlock("plant", spring()), Outport("y", 2, unit="m"))
    d.connect("F.y", "plant.u")
    d.connect("plant.y", "y.u")
    if record:
        d.record("speed", "plant.y[1]")
    return d


def tables(sys: System) -> dict:
    return {what: (axis.names, axis.units, axis.size) for what, axis in
            (("states", sys.states), ("inputs", sys.inputs), ("outputs", sys.outputs),
             ("parameters", sys.parameters))}


def jacobians(sys: System, x=None) -> list[np.ndarray]:
    x, u, p = sys.vectors(x, None, None)
    fn = sys.jacobians()[0]
    return [np.asarray(r.full()) for r in fn(0.0, x, u, p)]


def described(model_or_diagram) -> dict:
    """The names and units per role of the FMU's modelDescription."""
    roles = {"state": "states", "input": "inputs", "output": "outputs",
             "parameter": "parameters"}
    out = {v: ([], []) for v in roles.values()}
    for var in describe(model_or_diagram).variables:
        if var.role in roles:
            names, units = out[roles[var.role]]
            names.append(var.name)
            units.append(var.unit)
    return {k: (tuple(n), tuple(u), len(n)) for k, (n, u) in out.items()}


def test_a_model_and_its_fmu_description_are_one_system():
    model = spring()
    direct, fmu = as_system(model), fmu_system(model)
    assert direct.kind == "model" and direct.sample_time is None and direct.source is model
    assert tables(direct) == tables(fmu) == described(model)
    assert tables(direct)["states"] == (("x", "v"), ("m", "m/s"), 2)
    assert tables(direct)["parameters"] == (("m", "c", "k"), ("", "", ""), 3)
    for a, b in zip(jacobians(direct, [0.3, -0.2]), jacobians(fmu, [0.3, -0.2])):
        np.testing.assert_array_equal(a, b)
    A, B, C, D, _, _ = jacobians(direct)
    np.testing.assert_allclose(A, [[0, 1], [-2, -1.5]], atol=1e-15)
    np.testing.assert_allclose(B, [[0], [0.5]], atol=1e-15)
    np.testing.assert_array_equal(C, [[1, 0], [1, 0.5]])
    np.testing.assert_array_equal(D, [[0], [0]])


def test_a_diagram_and_its_fmu_description_are_one_system_sampled_from_the_model():
    loop, model = spring_loop(), spring()
    direct, fmu = as_system(loop), fmu_system(loop)
    assert direct.kind == "diagram" and direct.sample_time == TS
    assert tables(direct) == tables(fmu) == described(loop)
    assert tables(direct)["states"] == (("plant.x.x", "plant.x.v"), ("m", "m/s"), 2)
    assert tables(direct)["inputs"] == (("F",), ("N",), 1)
    # the model's parameters, named plant.NAME, with the model's units and values
    params = as_system(model).parameters
    assert direct.parameters.names == tuple(f"plant.{n}" for n in params.names)
    assert direct.parameters.units == params.units
    np.testing.assert_array_equal(direct.parameters.default, params.default)
    for a, b in zip(jacobians(direct), jacobians(fmu)):
        np.testing.assert_array_equal(a, b)
    # one RK4 step of the linear spring is exp(A Ts) to ~(|λ| Ts)^5 / 120; C and D are the model's
    A_c, _, C_c, D_c, _, _ = jacobians(as_system(model))
    A, _, C, D, _, _ = jacobians(direct)
    np.testing.assert_allclose(A, expm(A_c * TS), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(C, C_c)
    np.testing.assert_array_equal(D, D_c)


def test_the_fmu_of_a_diagram_adds_its_recorded_signals_as_outputs_only():
    loop = spring_loop(record=True)
    assert as_system(loop).outputs.names == ("y[0]", "y[1]")
    fmu = fmu_system(loop)
    assert fmu.outputs.names == ("y[0]", "y[1]", "speed.lead") and fmu.outputs.units[2] == "m"
    assert linearize(loop).outputs == ("y[0]", "y[1]")


def test_a_system_is_taken_as_it_is_and_linearized_like_a_model():
    model = spring()
    sys = as_system(model)
    assert as_system(sys) is sys and fmu_system(sys) is sys
    a, b = linearize(sys, {"x": 0.3}), linearize(model, {"x": 0.3})
    assert (a.states, a.inputs, a.outputs, a.state_units) == \
        (b.states, b.inputs, b.outputs, b.state_units)
    for m in "ABCD":
        np.testing.assert_array_equal(getattr(a, m), getattr(b, m))


def test_axis_vectors_take_names_and_full_vectors_and_name_what_is_wrong():
    sys = as_system(spring_loop())
    x, u, p = sys.vectors({"plant.x.v": 2.0}, [1.5], {"plant.k": 5.0})
    np.testing.assert_array_equal(x, [0.1, 2.0])
    np.testing.assert_array_equal(u, [1.5])
    np.testing.assert_array_equal(p, [2.0, 3.0, 5.0])
    with pytest.raises(ModelError, match=r"diagram spring_loop: state 'plant.x' has no "
                                         r"component 'w'"):
        sys.vectors({"plant.x.w": 1.0})
    with pytest.raises(ModelError, match=r"'F' is an input, not a state; give it in u0"):
        sys.vectors({"F": 1.0})
    with pytest.raises(ModelError, match=r"the input vector has 2 values, expected 1 \(F\)"):
        sys.vectors(None, [1.0, 2.0])
    with pytest.raises(ModelError, match=r"parameter plant.k not finite"):
        sys.vectors(p={"plant.k": np.inf})
    with pytest.raises(ModelError, match=r"model MassSpringDamper has no parameter 'kk' \(did "
                                         r"you mean 'k'\?\); its parameters are: m, c, k"):
        as_system(spring()).vectors(p={"kk": 1.0})


@pytest.mark.parametrize("obj, error, purpose, message", [
    ("spring.py", ModelError, "use as a system", r"^cannot use as a system a str: give a "),
    (Model("Open"), LinearizationError, "linearize", r"^model Open is not finalized"),
    (42, FmiError, "build an FMU from", r"^cannot build an FMU from a int"),
])
def test_as_system_refuses_other_objects_in_one_line(obj, error, purpose, message):
    with pytest.raises(error, match=message) as info:
        as_system(obj, error=error, purpose=purpose)
    assert "\n" not in str(info.value)


def test_a_system_checks_its_functions_against_its_tables():
    model = spring()
    sys = as_system(model)
    with pytest.raises(ModelError, match=r"system MassSpringDamper: input 1 \(x\) of "
                                         r"MassSpringDamper_ode has 2 "
                                         r"elements but the variable table has 1"):
        System("MassSpringDamper", sys.states[:1], sys.inputs, sys.outputs, sys.parameters,
               model.ode, model.out)
    with pytest.raises(FmiError, match=r"sample_time must be a positive number of seconds, got "
                                       r"None"):
        FmuSystem(name="s", sampled=True, states=sys.states, inputs=sys.inputs,
                  outputs=sys.outputs, parameters=sys.parameters, dynamics=model.ode)


def test_a_hand_made_system_keeps_its_variables_and_parameter_values():
    t, x, u, p = ca.SX.sym("t"), ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p")
    sys = FmuSystem(name="decay", sampled=False,
                    states=(Variable("q", "state", 0, "C", start=1.0),),
                    inputs=(Variable("i", "input", 0, "A"),), outputs=(),
                    parameters=(Variable("tau", "parameter", 0, "s", value=9.0),),
                    parameter_values=(2.0,),
                    dynamics=ca.Function("f", [t, x, u, p], [-x / p + u]),
                    output=ca.Function("g", [t, x, u, p], [ca.SX(0, 1)]))
    assert isinstance(sys, System) and sys.kind == "system" and sys.parameter_values == (2.0,)
    A, B, _, _, f, _ = jacobians(sys)
    assert A[0, 0] == -0.5 and B[0, 0] == 1.0 and f[0, 0] == -0.5


def test_a_run_takes_a_diagram_and_refuses_a_continuous_model_in_one_line():
    run = Run.of(spring_loop(), 10)
    assert run.n_steps == 10 and run.system.kind == "diagram"
    with pytest.raises(SensitivityError, match=r"^model MassSpringDamper is continuous: a run "
                                               r"needs a sampled diagram") as info:
        Run.of(spring(), 10)
    assert "\n" not in str(info.value)
