"""Model description: variables, value references, ModelStructure from sparsity, units, XML, header."""

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import casadi as ca
import fmpy
import numpy as np
import pytest
import xmlschema

from fmu_cases import forced_pendulum, pendulum_model, servo_diagram
from toolkit import Model, ToolkitWarning
from toolkit.errors import FmiError
from toolkit.fmi.c_header import render_build_description, render_model_header
from toolkit.fmi.description import (ROLES, FmuSystem, check_structured_name, describe,
                                     render_fmi2_xml, render_fmi3_xml, sampled_system,
                                     system_from_diagram, unit_definition)
from toolkit.model import Variable

SCHEMA = Path(fmpy.__file__).parent / "schema"


@pytest.fixture(scope="module")
def md():
    return describe(forced_pendulum(), fixed_step=2e-3, stop_time=5.0)


@pytest.fixture(scope="module")
def sampled():
    return describe(servo_diagram())


def test_variables_roles_and_value_references(md):
    names = [v.name for v in md.variables]
    assert names == ["time", "theta", "omega", "der(theta)", "der(omega)", "tau", "theta_deg",
                     "energy", "g", "L", "c", "A", "w", "fixed_step"]
    assert [v.value_reference for v in md.variables] == list(range(len(names)))
    # Roles are contiguous and in the documented order (the C runtime relies on it).
    order = [ROLES.index(v.role) for v in md.variables]
    assert order == sorted(order)
    by = {v.name: v for v in md.variables}
    assert (by["time"].causality, by["time"].start, by["time"].unit) == ("independent", None, "s")
    assert (by["theta"].causality, by["theta"].initial, by["theta"].start) == (
        "local", "exact", 0.4)
    assert (by["theta"].min, by["theta"].max) == (-10.0, 10.0)
    assert by["der(omega)"].derivative_of == by["omega"].value_reference
    assert by["der(omega)"].unit == "rad/s2" and by["der(theta)"].unit == "rad/s"
    assert (by["tau"].causality, by["tau"].start) == ("input", 0.1)
    assert (by["energy"].causality, by["energy"].initial, by["energy"].start) == (
        "output", "calculated", None)
    assert (by["g"].causality, by["g"].variability, by["g"].start) == (
        "parameter", "tunable", 9.81)
    assert (by["fixed_step"].variability, by["fixed_step"].start) == ("fixed", 2e-3)
    assert md.interfaces == ("ModelExchange", "CoSimulation")
    assert md.default_experiment.stop_time == 5.0 and md.default_experiment.step_size == 2e-3
    assert md.sizes == {"nx": 2, "nu": 1, "ny": 2, "np": 5, "nvr": 14}


def _expected_dependencies(system, out_index, in_index, row):
    t, x, u, p = system.symbols()
    dyn, y = system.evaluate(t, x, u, p)
    expr = [dyn, y][out_index][row]
    wrt = [None, x, u, p][in_index]
    jac = ca.Function("j", [t, x, u, p], [ca.jacobian(expr, wrt)])
    # Evaluate the Jacobian at random points: a structural non-zero shows up as a number.
    rng = np.random.default_rng(1)
    hits = set()
    for _ in range(5):
        vals = [rng.normal(), rng.normal(size=2), rng.normal(size=1), 1 + rng.random(5)]
        hits |= set(np.flatnonzero(np.asarray(jac(*vals)).ravel()))
    return hits


def test_model_structure_follows_sparsity(md):
    system = forced_pendulum()
    vr = {v.name: v.value_reference for v in md.variables}
    deriv = {u.value_reference: u.dependencies for u in md.derivatives}
    outputs = {u.value_reference: u.dependencies for u in md.outputs}
    initial = {u.value_reference: u.dependencies for u in md.initial_unknowns}
    # Hand check: der(theta) = omega; der(omega) depends on theta, omega, tau (and all p).
    assert deriv[vr["der(theta)"]] == (vr["omega"],)
    assert deriv[vr["der(omega)"]] == (vr["theta"], vr["omega"], vr["tau"])
    assert outputs[vr["theta_deg"]] == (vr["theta"],)
    assert outputs[vr["energy"]] == (vr["theta"], vr["omega"])
    assert initial[vr["der(omega)"]] == tuple(sorted(
        [vr[n] for n in ("theta", "omega", "tau", "g", "L", "c", "A", "w")]))
    assert initial[vr["energy"]] == (vr["theta"], vr["omega"], vr["g"], vr["L"])
    assert list(initial) == sorted(initial)
    # And against CasADi numerically, row by row.
    knowns = {1: ["theta", "omega"], 2: ["tau"], 3: ["g", "L", "c", "A", "w"]}
    for out_index, unknowns in ((0, md.derivatives), (1, md.outputs)):
        for row, unknown in enumerate(unknowns):
            expected = set()
            for in_index in (1, 2):
                expected |= {vr[knowns[in_index][j]] for j in
                             _expected_dependencies(system, out_index, in_index, row)}
            assert set(unknown.dependencies) == expected


def test_sampled_system_description(sampled):
    roles = [v.role for v in sampled.variables]
    assert "derivative" not in roles and "fixed_step" not in roles
    assert sampled.interfaces == ("CoSimulation",)
    # The diagram's state layout: discrete states first, then continuous ones.
    assert [v.name for v in sampled.by_role("state")] == ["hold.x", "plant.x.theta",
                                                          "plant.x.omega"]
    assert {v.variability for v in sampled.by_role("state")} == {"discrete"}
    assert [v.name for v in sampled.by_role("parameter")] == ["kp.k", "plant.g", "plant.L"]
    st = sampled.variable("sample_time")
    assert (st.causality, st.variability, st.start) == ("local", "constant", 1e-2)
    assert sampled.default_experiment.step_size == 1e-2
    # The angle is the plant state, read out: no direct feedthrough from the set-point.
    (angle,) = sampled.outputs
    assert angle.dependencies == ()
    assert sampled.derivatives == ()


def test_fmi2_xml_is_schema_valid_with_indices(md):
    xml = render_fmi2_xml(md, ["a.c", "b.c"])
    xmlschema.XMLSchema(str(SCHEMA / "fmi2" / "fmi2ModelDescription.xsd")).validate(xml)
    root = ET.fromstring(xml)
    assert root.get("numberOfEventIndicators") == "0"
    assert root.get("variableNamingConvention") == "structured"
    variables = root.find("ModelVariables")
    index = {sv.get("name"): i + 1 for i, sv in enumerate(variables)}
    der = variables[index["der(omega)"] - 1].find("Real")
    assert der.get("derivative") == str(index["omega"])  # FMI 2.0: 1-based index, not vr
    deps = {u.get("index"): u.get("dependencies")
            for u in root.find("ModelStructure/Derivatives")}
    assert deps[str(index["der(omega)"])] == f"{index['theta']} {index['omega']} {index['tau']}"
    files = [f.get("name") for f in root.find("CoSimulation/SourceFiles")]
    assert files == ["a.c", "b.c"]
    assert root.find("ModelExchange").get("providesDirectionalDerivative") == "true"


def test_fmi3_xml_is_schema_valid_with_value_references(md):
    xml = render_fmi3_xml(md)
    xmlschema.XMLSchema(str(SCHEMA / "fmi3" / "fmi3ModelDescription.xsd")).validate(xml)
    root = ET.fromstring(xml)
    assert root.get("instantiationToken") == md.instantiation_token
    floats = {v.get("name"): v for v in root.find("ModelVariables")}
    assert floats["der(omega)"].get("derivative") == floats["omega"].get("valueReference")
    cs = root.find("CoSimulation")
    assert cs.get("hasEventMode") == "false" and cs.get("providesAdjointDerivatives") == "true"
    derivs = root.find("ModelStructure").findall("ContinuousStateDerivative")
    assert [d.get("valueReference") for d in derivs] == ["3", "4"]


def test_sampled_xml_has_cosimulation_only(sampled):
    for xml in (render_fmi2_xml(sampled), render_fmi3_xml(sampled)):
        root = ET.fromstring(xml)
        assert root.find("ModelExchange") is None and root.find("CoSimulation") is not None
        assert not root.find("ModelStructure").findall("Derivatives")


def test_descriptions_are_xml_escaped(md):
    for xml in (render_fmi2_xml(md), render_fmi3_xml(md)):
        root = ET.fromstring(xml)  # would fail on a raw '<' or '&'
        assert root.get("description") == 'damped pendulum, drive A·sin(w t) <"test"> & co'
        assert "&lt;&quot;test&quot;&gt; &amp; co" in xml
    energy = md.variable("energy")
    assert energy.description == "specific energy & <more>"


def test_build_description_is_schema_valid(md):
    xml = render_build_description(md, ["fmi3_functions.c", "fmu_core.c"])
    xmlschema.XMLSchema(str(SCHEMA / "fmi3" / "fmi3BuildDescription.xsd")).validate(xml)
    root = ET.fromstring(xml)
    files = [f.get("name") for f in root.iter("SourceFile")]
    assert files == ["fmi3_functions.c", "fmu_core.c"]


def test_instantiation_token_is_deterministic_and_content_bound(md):
    again = describe(forced_pendulum(), fixed_step=2e-3, stop_time=5.0)
    assert again.instantiation_token == md.instantiation_token
    assert render_fmi3_xml(again) == render_fmi3_xml(md)
    assert re.fullmatch(r"\{[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}\}",
                        md.instantiation_token)
    other = describe(forced_pendulum(), fixed_step=1e-3, stop_time=5.0)
    assert other.instantiation_token != md.instantiation_token


def test_header_carries_sizes_value_references_and_tables(md):
    text = render_model_header(md, {"header": "m.h", "dynamics": "F_ode", "output": "F_out",
                                    "rk4": "F_rk4", "fwd": "F_fwd", "adj": "F_adj"},
                               {"sz_arg": 7, "sz_res": 3, "sz_iw": 0, "sz_w": 12})
    for line in ("#define FMU_NX 2", "#define FMU_NU 1", "#define FMU_NY 2", "#define FMU_NP 5",
                 "#define FMU_NVR 14", "#define FMU_SAMPLED 0", "#define FMU_VR_FIRST_STATE 1",
                 "#define FMU_VR_der_omega 4u", "#define FMU_VR_fixed_step 13u",
                 "#define FMU_STATE_START {0.4, -0.2}", "#define FMU_STATE_MIN {-10.0, -INFINITY}",
                 "#define FMU_FN_RK4 F_rk4", "#define FMU_SZ_IW 1", '#include "m.h"',
                 f'#define FMU_INSTANTIATION_TOKEN "{md.instantiation_token}"'):
        assert line in text
    # Dependency table of der(omega) (vr 4): theta, omega, tau.
    counts = re.search(r"#define FMU_DEPENDENCY_COUNT \{(.*)\}", text).group(1).split(", ")
    assert counts[4] == "3" and counts[0] == "-1"


def test_unit_definitions():
    assert unit_definition("N.m").base == (("kg", 1), ("m", 2), ("s", -2))
    assert unit_definition("kg.m2").base == (("kg", 1), ("m", 2))
    assert unit_definition("m/s2").base == (("m", 1), ("s", -2))
    assert unit_definition("rad/s").base == (("s", -1), ("rad", 1))
    assert unit_definition("1/s").base == (("s", -1),)
    deg = unit_definition("deg")
    assert deg.base == (("rad", 1),) and math.isclose(deg.factor, math.pi / 180)
    assert unit_definition("km/h").factor == pytest.approx(1000 / 3600)
    with pytest.warns(ToolkitWarning, match="unit 'furlong' is not a Modelica/SI unit"):
        assert unit_definition("furlong").base == ()
    with pytest.warns(ToolkitWarning, match=r"unit 'm, m, rad' of parameter 'e_scale\[0\]' is "
                                            r"not a Modelica/SI unit expression \(unexpected ','"):
        assert unit_definition("m, m, rad", "parameter 'e_scale[0]'").name == "m, m, rad"


def test_every_used_unit_is_defined(md):
    defined = {u.name for u in md.units}
    assert {v.unit for v in md.variables if v.unit} == defined


@pytest.mark.parametrize("name", ["x", "_x1", "plant.q", "enn.w[12]", "a.b[1,2].c", "der(x)",
                                  "der(plant.x.theta)"])
def test_structured_names_accepted(name):
    check_structured_name(name, "test")


@pytest.mark.parametrize("name", ["1x", "a b", "a-b", "x.", "a[]", "der x", "ä"])
def test_structured_names_rejected(name):
    with pytest.raises(FmiError, match="is not a legal FMI variable name"):
        check_structured_name(name, "test")


def _system(**changes) -> FmuSystem:
    base = forced_pendulum()
    fields = {f: getattr(base, f) for f in base.__dataclass_fields__}
    fields.update(changes)
    return FmuSystem(**fields)


def test_illegal_variable_name_names_the_variable():
    base = forced_pendulum()
    bad = (Variable("theta angle", "state", 0, "rad"),) + base.states[1:]
    with pytest.raises(FmiError, match=r"ForcedPendulum: state: 'theta angle' is not a legal FMI "
                                       r"variable name.*'theta_angle'"):
        describe(_system(states=bad))


def test_reserved_name_is_refused():
    base = forced_pendulum()
    bad = (Variable("fixed_step", "input", 0),)
    with pytest.raises(FmiError, match=r"input 'fixed_step': the name 'fixed_step' is reserved"):
        describe(_system(inputs=bad))
    assert base.inputs  # the original is untouched


def test_duplicate_name_is_refused():
    base = forced_pendulum()
    bad = (Variable("theta", "output", 0), base.outputs[1])
    with pytest.raises(FmiError, match=r"output 'theta': the name is already used by a state"):
        describe(_system(outputs=bad))


def test_non_finite_start_is_refused():
    base = forced_pendulum()
    bad = (Variable("theta", "state", 0, start=math.inf),) + base.states[1:]
    with pytest.raises(FmiError, match=r"start of state 'theta' is inf"):
        describe(_system(states=bad))


def test_control_characters_are_refused():
    base = forced_pendulum()
    bad = (Variable("theta", "state", 0, description="angle\x07"),) + base.states[1:]
    with pytest.raises(FmiError, match=r"description of state 'theta' contains the control "
                                       r"character U\+0007"):
        describe(_system(states=bad))


@pytest.mark.parametrize("kwargs, message", [
    ({"fixed_step": 0.0}, "fixed_step must be a positive number of seconds, got 0.0"),
    ({"stop_time": -1.0}, "stop_time must be a positive number of seconds"),
    ({"tolerance": float("nan")}, "tolerance must be a positive number"),
    ({"model_identifier": "my-model"}, "model identifier 'my-model' is not a C identifier"),
    ({"model_identifier": "pendulum_"}, "model identifier 'pendulum_' has a double or "
                                         "trailing underscore"),
])
def test_describe_argument_errors(kwargs, message):
    with pytest.raises(FmiError, match=re.escape(message)):
        describe(forced_pendulum(), **kwargs)


def test_describe_rejects_other_objects():
    with pytest.raises(FmiError, match="cannot build an FMU from a str"):
        describe("WheeledRobot")


def test_model_and_system_give_the_same_description():
    model = pendulum_model()
    from toolkit.fmi.description import system_from_model

    assert describe(model) == describe(system_from_model(model))


def test_sampled_system_checks():
    flat = servo_diagram().flatten()
    system = system_from_diagram(flat)
    kwargs = dict(states=system.states, inputs=system.inputs, outputs=system.outputs,
                  parameters=system.parameters, parameter_values=system.parameter_values)
    with pytest.raises(FmiError, match="sample_time must be a positive number of seconds"):
        sampled_system("s", system.dynamics, sample_time=0.0, **kwargs)
    with pytest.raises(FmiError, match=r"input 1 \(x\) of servo has 3 elements but the "
                                       r"variable table has 2"):
        sampled_system("s", system.dynamics, sample_time=0.01,
                       **{**kwargs, "states": system.states[:2]})
    with pytest.raises(FmiError, match="3 parameters but 2 parameter values"):
        sampled_system("s", system.dynamics, sample_time=0.01,
                       **{**kwargs, "parameter_values": (1.0, 2.0)})
    with pytest.raises(FmiError, match=r"dynamics must be a casadi Function \(t, x, u, p\) -> "
                                       r"\(x_next, y, \.\.\.\)"):
        sampled_system("s", flat.step.name(), sample_time=0.01, **kwargs)


def test_continuous_system_checks():
    base = forced_pendulum()
    with pytest.raises(FmiError, match=r"system ForcedPendulum: input 1 \(x\) of "
                                       r"ForcedPendulum_ode has 2 elements but the variable table "
                                       r"has 1"):
        _system(states=base.states[:1])
    with pytest.raises(FmiError, match=r"output must be a casadi Function \(t, x, u, p\) -> "
                                       r"xdot / y, got None"):
        _system(output=None)
    with pytest.raises(FmiError, match=r"output 0 \(y\) of ForcedPendulum_out has 2 elements but "
                                       r"the variable table has 1"):
        _system(outputs=base.outputs[:1])


def test_model_description_of_a_model_without_inputs():
    m = Model("Decay")
    k = m.parameter("k", 2.0, unit="1/s")
    x = m.state("x", start=1.0)
    m.der(x, -k * x)
    md = describe(m.finalize())
    assert md.sizes["nu"] == 0 and md.sizes["ny"] == 0
    assert md.variable("der(x)").unit == ""
    xmlschema.XMLSchema(str(SCHEMA / "fmi3" / "fmi3ModelDescription.xsd")).validate(
        render_fmi3_xml(md))
