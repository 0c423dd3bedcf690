"""One model description, two standards: FMI 2.0 and FMI 3.0 ``modelDescription.xml`` and the C header.

Everything an FMU says about itself is derived here, once, from the system it is built from:

* An FMU is made of a :class:`toolkit.system.System`: variable tables (states, inputs, outputs,
  parameters as :class:`toolkit.model.Variable`) and casadi Functions. :func:`fmu_system` makes
  one from a :class:`~toolkit.model.FinalizedModel` (continuous time: Model Exchange and
  Co-Simulation) or a diagram (its recorded signals as outputs); :func:`sampled_system` from a
  discrete-time ``step`` (Co-Simulation only).
* :func:`describe` turns it into a :class:`ModelDescription`: variables with causality,
  variability, initial, start, unit and description, value references, derivatives linked to
  their states, the ``ModelStructure`` with dependencies computed from CasADi sparsity, unit
  definitions, the default experiment and a deterministic instantiation token.
* :func:`render_fmi2_xml` and :func:`render_fmi3_xml` write it out; the C header and
  ``buildDescription.xml`` are written by :mod:`toolkit.fmi.c_header`. Nothing is typed twice.

Value references are contiguous per role, in this order (the C runtime relies on it)::

    0                time (independent variable)
    1 ...            states x            (local, initial exact)
    ...              derivatives der(x)  (local, calculated; continuous systems only)
    ...              inputs u
    ...              outputs y           (calculated)
    ...              parameters p        (tunable, initial exact)
    ...              fixed_step [s] (continuous: RK4 step of Co-Simulation, fixed parameter)
                     or sample_time [s] (sampled: a constant)
    ...              event indicators    (local, calculated; a model with events only: its
                                          ``when`` events, then one per relation)

Names follow the ``structured`` naming convention of FMI; every name is checked against its grammar.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import warnings
from dataclasses import dataclass, replace
from typing import Sequence

import casadi as ca

from toolkit import __version__
from toolkit.errors import FmiError, ModelError, ToolkitWarning
from toolkit.fmi.units import UnitDefinition, unit_definition
from toolkit.fmi.xml import render_fmi2_xml, render_fmi3_xml
from toolkit.model import FinalizedModel, Variable
from toolkit.system import System, diagram_system, model_system, variable_axis
from toolkit.system import as_system as _as_system

#: Roles of FMU variables, in value-reference order.
ROLES = ("time", "state", "derivative", "input", "output", "parameter", "fixed_step",
         "sample_time", "event_indicator")

#: The name of the variable of an event indicator: ``event_indicator.<event name>``.
EVENT_INDICATOR_PREFIX = "event_indicator"

#: Logging categories of the C runtime (name, description), declared in the XML.
LOG_CATEGORIES = (
    ("logStatusError", "why a call was refused or failed (illegal call sequence, unknown value "
                       "reference, bad argument, non-finite result)"),
    ("logCalls", "every call into the FMU with its arguments"),
)

FIXED_STEP_NAME = "fixed_step"
SAMPLE_TIME_NAME = "sample_time"
TIME_NAME = "time"

#: Reserved variable names: they are generated for every FMU.
RESERVED_NAMES = (TIME_NAME, FIXED_STEP_NAME, SAMPLE_TIME_NAME)

# FMI "structured" naming convention (FMI 2.0 sec. 2.2.9, FMI 3.0 sec. 2.4.7.5.1), without the
# quoted-name alternative: the toolkit never produces quoted names.
_B_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_INDICES = r"(\[[0-9]+(,[0-9]+)*\])?"
_IDENTIFIER = rf"{_B_NAME}{_INDICES}(\.{_B_NAME}{_INDICES})*"
_STRUCTURED_NAME = re.compile(rf"^({_IDENTIFIER}|der\({_IDENTIFIER}(,[0-9]+)?\))$")
_C_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# XML 1.0 forbids these characters even as character references.
_XML_ILLEGAL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


# ---------------------------------------------------------------------------------------- system
def FmuSystem(*, name: str, sampled: bool | None = None,  # noqa: N802 - the former class name
              parameter_values: Sequence[float] | None = None, **fields) -> System:
    """A :class:`toolkit.system.System` from FMU-style tables (the former ``FmuSystem`` class).

    ``states``, ``inputs``, ``outputs`` and ``parameters`` are :class:`toolkit.model.Variable`
    sequences (or axes); ``parameter_values`` (one per parameter) replaces their values;
    ``sampled`` says whether ``sample_time`` is meant (a sampled system needs one). Every other
    field is :class:`~toolkit.system.System`'s; a mismatch raises :class:`FmiError`.
    """
    where = f"system {name}"
    if parameter_values is not None:
        params = tuple(fields.get("parameters", ()))
        if len(parameter_values) != len(params):
            raise FmiError(f"{where}: {len(params)} parameters but {len(parameter_values)} "
                           "parameter values")
        fields["parameters"] = tuple(replace(v, value=float(value))
                                     for v, value in zip(params, parameter_values))
    if sampled is False:
        fields["sample_time"] = None
    elif sampled and fields.get("sample_time") is None:
        raise FmiError(f"{where}: sample_time must be a positive number of seconds, got None")
    try:
        return System(name=name, **fields)
    except ModelError as exc:
        raise FmiError(str(exc)) from None


def system_from_model(model: FinalizedModel) -> System:
    """The continuous-time system of a finalized model (its ``ode`` and ``out``)."""
    if not isinstance(model, FinalizedModel):
        raise FmiError(f"expected a FinalizedModel (Model(...).finalize()), got "
                       f"{type(model).__name__}")
    return model_system(model)


def sampled_system(name: str, step: ca.Function, *, states: Sequence[Variable],
                   inputs: Sequence[Variable], outputs: Sequence[Variable],
                   parameters: Sequence[Variable] = (), parameter_values: Sequence[float] = (),
                   sample_time: float, description: str = "", code_name: str = "") -> System:
    """A discrete-time system: ``step(t, x, u, p) -> (x_next, y, ...)`` every ``sample_time`` s.

    Extra outputs of ``step`` after ``y`` are ignored. The sizes of ``step``'s inputs and outputs
    must match the variable tables (checked, like everything else, by :class:`System`).
    """
    return FmuSystem(
        name=name, description=description, sampled=True, states=tuple(states),
        inputs=tuple(inputs), outputs=tuple(outputs), parameters=tuple(parameters),
        parameter_values=tuple(float(v) for v in parameter_values), dynamics=step,
        output=None, sample_time=sample_time, code_name=code_name)


def _recorded_variables(flat) -> tuple[list[Variable], list[int]]:
    """One output Variable per component of each recorded signal, and its column in signals."""
    variables, columns = [], []
    for name, ref in flat.recorded.items():
        cols, info = flat.signal_columns(ref)
        for i, (comp, col) in enumerate(zip(info.components, cols)):
            vname = name if comp == "" else f"{name}[{comp}]" if comp.isdigit() else \
                f"{name}.{comp}"
            unit = info.units[i] if i < len(info.units) else ""
            variables.append(Variable(name=vname, kind="output", index=0, unit=unit,
                                      description=info.description or f"recorded {ref}"))
            columns.append(int(col))
    return variables, columns


def system_from_diagram(diagram) -> System:
    """The sampled system an FMU of a :class:`toolkit.diagram.Diagram` (or FlatDiagram) shows.

    One FMU sample is one ``step``: states, external inputs (Inports) and parameters keep the
    diagram's names and units (:func:`toolkit.system.as_system`). Its outputs are the Outports,
    then the recorded signals (:meth:`toolkit.diagram.Diagram.record`), each with the unit and
    description of its port; the value after a step to ``t_k`` is the signal at ``t_k``, as a
    run records it. A diagram with neither gets a :class:`ToolkitWarning`: its FMU shows an
    importer nothing.
    """
    from toolkit.diagram import Diagram, FlatDiagram

    flat = diagram.flatten() if isinstance(diagram, Diagram) else diagram
    if not isinstance(flat, FlatDiagram):
        raise FmiError(f"expected a Diagram or FlatDiagram, got {type(diagram).__name__}")
    system = diagram_system(flat)
    outputs = list(system.outputs)
    recorded, columns = _recorded_variables(flat)
    outputs += [replace(v, index=len(outputs) + i) for i, v in enumerate(recorded)]
    if not outputs:
        warnings.warn(f"diagram {flat.name} has no Outports and records no signals, so its FMU "
                      "has no outputs; add Outport blocks or name signals with "
                      "diagram.record(name, 'block.port')", ToolkitWarning, stacklevel=3)
    if not columns:
        return system
    # Outports, then the recorded columns of the step's third output (the diagram's signals).
    t, x, u, p = (ca.SX.sym("t"), ca.SX.sym("x", flat.nx), ca.SX.sym("u", flat.nu),
                  ca.SX.sym("p", flat.n_params))
    x_next, y, signals = flat.step(t, x, u, p)
    step = ca.Function(f"{flat.c_name}_with_recorded", [t, x, u, p],
                       [x_next, ca.vertcat(y, signals[columns])], ["t", "x", "u", "p"],
                       ["x_next", "y"])
    return replace(system, outputs=variable_axis("output", outputs), dynamics=step, signals=None)


def fmu_system(source) -> System:
    """The system an FMU of ``source`` is built from: a FinalizedModel's, a Diagram's or a
    FlatDiagram's with its recorded signals as outputs (:func:`system_from_diagram`), or a
    :class:`~toolkit.system.System` as it is."""
    from toolkit.diagram import Diagram, FlatDiagram

    if isinstance(source, (Diagram, FlatDiagram)):
        return system_from_diagram(source)
    return _as_system(source, error=FmiError, purpose="build an FMU from")


#: The former name of :func:`fmu_system`.
as_system = fmu_system


# ---------------------------------------------------------------------------------- description
@dataclass(frozen=True)
class ScalarVariable:
    """One FMU variable: FMI attributes plus its ``role`` and ``index`` in the role's vector.

    ``derivative_of`` is the value reference of the state a derivative belongs to.
    """

    name: str
    value_reference: int
    role: str
    index: int
    causality: str
    variability: str
    initial: str | None
    start: float | None
    unit: str = ""
    description: str = ""
    min: float = -math.inf
    max: float = math.inf
    derivative_of: int | None = None


@dataclass(frozen=True)
class Unknown:
    """An entry of the ModelStructure: an unknown and the value references it depends on."""

    value_reference: int
    dependencies: tuple[int, ...]


@dataclass(frozen=True)
class DefaultExperiment:
    """Start and stop time [s], output step [s] and relative tolerance suggested to tools."""

    start_time: float
    stop_time: float
    step_size: float
    tolerance: float


@dataclass(frozen=True)
class ModelDescription:
    """Everything an FMU states about itself, independent of the FMI version it is written in."""

    model_name: str
    model_identifier: str
    description: str
    instantiation_token: str
    sampled: bool
    variables: tuple[ScalarVariable, ...]
    outputs: tuple[Unknown, ...]
    derivatives: tuple[Unknown, ...]
    initial_unknowns: tuple[Unknown, ...]
    units: tuple[UnitDefinition, ...]
    default_experiment: DefaultExperiment
    log_categories: tuple[tuple[str, str], ...] = LOG_CATEGORIES
    generation_tool: str = f"toolkit {__version__}"
    #: Per event indicator: its direction (-1 falling, 1 rising, 0 both) and whether its event
    #: ends the run; per relation (the last indicators): whether it is strict (``<``).
    event_directions: tuple[int, ...] = ()
    event_terminate: tuple[bool, ...] = ()
    relation_strict: tuple[bool, ...] = ()

    @property
    def n_event_indicators(self) -> int:
        """The number of event indicators (0: the model has no events)."""
        return len(self.event_directions)

    @property
    def interfaces(self) -> tuple[str, ...]:
        """FMI interfaces provided: a sampled system is Co-Simulation only."""
        return ("CoSimulation",) if self.sampled else ("ModelExchange", "CoSimulation")

    def by_role(self, role: str) -> tuple[ScalarVariable, ...]:
        """The variables of one role (see :data:`ROLES`), in value-reference order."""
        return tuple(v for v in self.variables if v.role == role)

    def variable(self, name: str) -> ScalarVariable:
        """The variable called ``name``."""
        for v in self.variables:
            if v.name == name:
                return v
        raise FmiError(f"FMU {self.model_identifier} has no variable {name!r}")

    @property
    def sizes(self) -> dict[str, int]:
        """Number of states, inputs, outputs, parameters and value references."""
        return {"nx": len(self.by_role("state")), "nu": len(self.by_role("input")),
                "ny": len(self.by_role("output")), "np": len(self.by_role("parameter")),
                "nvr": len(self.variables)}


def check_structured_name(name: str, where: str) -> None:
    """Raise :class:`FmiError` unless ``name`` is legal in FMI's ``structured`` naming convention."""
    if not isinstance(name, str) or not _STRUCTURED_NAME.match(name):
        raise FmiError(
            f"{where}: {name!r} is not a legal FMI variable name (naming convention "
            "'structured': letters, digits and '_', starting with a letter or '_', parts joined "
            "by '.', optional [i,j] indices); rename it, e.g. "
            f"{re.sub(r'[^A-Za-z0-9_.]', '_', str(name)).strip('._') or 'v'!r}")


def _checked_text(text: str, where: str) -> str:
    if _XML_ILLEGAL.search(text):
        bad = _XML_ILLEGAL.search(text).group()
        raise FmiError(f"{where} contains the control character U+{ord(bad):04X}, which XML "
                       "cannot carry: remove it")
    return text


def _finite(value: float, where: str) -> float:
    if not math.isfinite(value):
        raise FmiError(f"{where} is {value!r}: FMU start values must be finite numbers")
    return float(value)


def _dependency_rows(fn: ca.Function, out_index: int, in_index: int) -> dict[int, list[int]]:
    """Structural dependencies: for each element of output ``out_index``, the input elements."""
    rows: dict[int, list[int]] = {}
    if fn.numel_out(out_index) == 0 or fn.numel_in(in_index) == 0:
        return rows
    sp = fn.jac_sparsity(out_index, in_index)
    r, c = sp.get_triplet()
    for i, j in zip(r, c):
        rows.setdefault(int(i), []).append(int(j))
    return rows


def _derivative_unit(unit: str) -> str:
    """The unit of the time derivative of a quantity in ``unit`` (Modelica unit syntax)."""
    if unit in ("", "1"):
        return "1/s"
    if "/" not in unit:
        return f"{unit}/s"
    numerator, denominator = unit.rsplit("/", 1)
    m = re.fullmatch(r"s(\d*)", denominator)
    if m and "(" not in numerator:
        return f"{numerator}/s{int(m.group(1) or 1) + 1}"
    return f"({unit})/s"


def describe(source, *, fixed_step: float = 1e-3, stop_time: float = 10.0,
             tolerance: float = 1e-6, model_identifier: str | None = None) -> ModelDescription:
    """The :class:`ModelDescription` of a FinalizedModel or :class:`FmuSystem`.

    ``fixed_step`` [s] is the default RK4 step of Co-Simulation (continuous systems; exposed as
    the parameter ``fixed_step``); ``stop_time`` [s] and ``tolerance`` go into the default
    experiment. ``model_identifier`` (default: the system name) names the binary and must be a
    C identifier.
    """
    system = as_system(source)
    ident = model_identifier or system.name
    if not _C_IDENTIFIER.match(ident):
        raise FmiError(f"model identifier {ident!r} is not a C identifier: use letters, digits "
                       "and '_', starting with a letter")
    if "__" in ident or ident.endswith("_"):
        raise FmiError(f"model identifier {ident!r} has a double or trailing underscore, which "
                       "CasADi refuses in the names of the FMU's generated functions "
                       f"({ident}_fmu_step, ...); use single underscores")
    if not system.sampled and not (math.isfinite(fixed_step) and fixed_step > 0):
        raise FmiError(f"fixed_step must be a positive number of seconds, got {fixed_step!r}")
    if not (math.isfinite(stop_time) and stop_time > 0):
        raise FmiError(f"stop_time must be a positive number of seconds, got {stop_time!r}")
    step = system.sample_time if system.sampled else fixed_step
    if step > stop_time:
        what = "the sample time" if system.sampled else "fixed_step"
        raise FmiError(f"{what} {step:g} s is longer than stop_time {stop_time:g} s: the default "
                       "experiment would not take one step; give a smaller step or a later "
                       "stop_time")
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise FmiError(f"tolerance must be a positive number, got {tolerance!r}")
    _checked_text(system.description, f"description of {system.name}")

    seen: dict[str, str] = {}
    for kind, table in (("state", system.states), ("input", system.inputs),
                        ("output", system.outputs), ("parameter", system.parameters)):
        for v in table:
            where = f"{system.name}: {kind} {v.name!r}"
            check_structured_name(v.name, f"{system.name}: {kind}")
            if v.name in RESERVED_NAMES:
                raise FmiError(f"{where}: the name {v.name!r} is reserved for the FMU's own "
                               f"variables ({', '.join(RESERVED_NAMES)}); rename it")
            if v.name in seen:
                raise FmiError(f"{where}: the name is already used by a {seen[v.name]}")
            seen[v.name] = kind
            _checked_text(v.description, f"description of {kind} {v.name!r}")
            _checked_text(v.unit, f"unit of {kind} {v.name!r}")

    continuous = "discrete" if system.sampled else "continuous"
    variables: list[ScalarVariable] = []

    def add(**kw) -> ScalarVariable:
        var = ScalarVariable(value_reference=len(variables), **kw)
        variables.append(var)
        return var

    add(name=TIME_NAME, role="time", index=0, causality="independent", variability="continuous",
        initial=None, start=None, unit="s", description="simulation time")
    state_vars = [add(name=v.name, role="state", index=i, causality="local",
                      variability=continuous, initial="exact",
                      start=_finite(v.start, f"start of state {v.name!r}"), unit=v.unit,
                      description=v.description, min=v.min, max=v.max)
                  for i, v in enumerate(system.states)]
    if not system.sampled:
        for i, v in enumerate(system.states):
            add(name=f"der({v.name})", role="derivative", index=i, causality="local",
                variability="continuous", initial="calculated", start=None,
                unit=_derivative_unit(v.unit) if v.unit else "",
                description=f"time derivative of {v.name}",
                derivative_of=state_vars[i].value_reference)
    input_vars = [add(name=v.name, role="input", index=i, causality="input",
                      variability="continuous", initial=None,
                      start=_finite(v.start, f"start of input {v.name!r}"), unit=v.unit,
                      description=v.description, min=v.min, max=v.max)
                  for i, v in enumerate(system.inputs)]
    output_vars = [add(name=v.name, role="output", index=i, causality="output",
                       variability=continuous, initial="calculated", start=None, unit=v.unit,
                       description=v.description)
                   for i, v in enumerate(system.outputs)]
    param_vars = [add(name=v.name, role="parameter", index=i, causality="parameter",
                      variability="tunable", initial="exact",
                      start=_finite(value, f"value of parameter {v.name!r}"), unit=v.unit,
                      description=v.description, min=v.min, max=v.max)
                  for i, (v, value) in enumerate(zip(system.parameters, system.parameter_values))]
    if system.sampled:
        add(name=SAMPLE_TIME_NAME, role="sample_time", index=0, causality="local",
            variability="constant", initial="exact", start=system.sample_time, unit="s",
            description="sample time of the discrete-time system: each step advances one sample")
    else:
        add(name=FIXED_STEP_NAME, role="fixed_step", index=0, causality="parameter",
            variability="fixed", initial="exact", start=float(fixed_step), unit="s",
            description="Co-Simulation: maximum RK4 step; each doStep of H takes "
                        "ceil(H/fixed_step) equal steps (unused in Model Exchange)"
            if hybrid_of(system) is None else
            "unused: this model has events, its Co-Simulation integrates with the "
            "variable-step solver chosen at export", min=0.0)

    hybrid = hybrid_of(system)
    for e in hybrid.events if hybrid else ():
        way = {-1: "falling", 1: "rising", 0: "either way"}[e.direction]
        what = "the switching of a relation of the equations" if e.source == "relation" else \
            f"event {e.name}"
        add(name=f"{EVENT_INDICATOR_PREFIX}.{e.name}", role="event_indicator", index=e.index,
            causality="local", variability="continuous", initial="calculated", start=None,
            description=f"event indicator of {what}: it fires where this crosses zero {way}")

    # ---- ModelStructure from CasADi sparsity
    sym = system.symbols()
    dyn, y = system.evaluate(*sym)
    combined = ca.Function("structure", list(sym), [dyn, y])
    knowns = {1: state_vars, 2: input_vars, 3: param_vars}

    def deps(out_index: int, row: int, inputs: tuple[int, ...]) -> tuple[int, ...]:
        found = []
        for in_index in inputs:
            cols = dep_rows[(out_index, in_index)].get(row, [])
            found += [knowns[in_index][j].value_reference for j in cols]
        return tuple(sorted(found))

    dep_rows = {(o, i): _dependency_rows(combined, o, i) for o in (0, 1) for i in (1, 2, 3)}
    # Co-Simulation of a sampled system: only inputs are knowns of the importer (the discrete
    # states are internal); continuous systems also have Model Exchange, where states are known.
    output_inputs = (2,) if system.sampled else (1, 2)
    outputs = tuple(Unknown(v.value_reference, deps(1, v.index, output_inputs))
                    for v in output_vars)
    derivatives = tuple(Unknown(v.value_reference, deps(0, v.index, (1, 2)))
                        for v in variables if v.role == "derivative")
    initial = [Unknown(v.value_reference, deps(1, v.index, (1, 2, 3))) for v in output_vars]
    initial += [Unknown(v.value_reference, deps(0, v.index, (1, 2, 3)))
                for v in variables if v.role == "derivative"]
    initial_unknowns = tuple(sorted(initial, key=lambda u: u.value_reference))

    first_user: dict[str, str] = {}
    for v in variables:
        if v.unit:
            first_user.setdefault(v.unit, f"{v.role} {v.name!r}")
    units = tuple(unit_definition(u, first_user[u]) for u in sorted(first_user))
    step = system.sample_time if system.sampled else float(fixed_step)
    experiment = DefaultExperiment(0.0, float(stop_time), step, float(tolerance))

    token_source = json.dumps({
        "identifier": ident, "name": system.name, "sampled": system.sampled,
        "variables": [[v.name, v.value_reference, v.causality, v.variability, v.initial,
                       v.start, v.unit] for v in variables],
        "structure": [[u.value_reference, list(u.dependencies)] for u in outputs + derivatives],
    }, sort_keys=True).encode()
    digest = hashlib.sha256(token_source).hexdigest()
    token = "{%s-%s-%s-%s-%s}" % (digest[:8], digest[8:12], digest[12:16], digest[16:20],
                                  digest[20:32])
    return ModelDescription(
        model_name=system.name, model_identifier=ident, description=system.description,
        instantiation_token=token, sampled=system.sampled, variables=tuple(variables),
        outputs=outputs, derivatives=derivatives, initial_unknowns=initial_unknowns,
        units=units, default_experiment=experiment,
        event_directions=tuple(e.direction for e in hybrid.events) if hybrid else (),
        event_terminate=tuple(e.terminate for e in hybrid.events) if hybrid else (),
        relation_strict=tuple(hybrid.strict) if hybrid else ())


def hybrid_of(system: System):
    """The :class:`toolkit.model.Hybrid` of a continuous system made from a model with events
    (``Model.when``; its relations then become indicators too), else None. A model without
    declared events is exported as before, its relations unlocked."""
    model = system.source
    if system.sampled or not isinstance(model, FinalizedModel) or not model.events:
        return None
    return model.hybrid()


__all__ = [
    "FmuSystem", "system_from_model", "system_from_diagram", "sampled_system", "as_system",
    "ScalarVariable", "Unknown",
    "UnitDefinition", "DefaultExperiment", "ModelDescription", "describe", "unit_definition",
    "check_structured_name", "render_fmi2_xml", "render_fmi3_xml", "LOG_CATEGORIES", "ROLES",
    "EVENT_INDICATOR_PREFIX", "hybrid_of",
]
