"""One model description, two standards: FMI 2.0 and FMI 3.0 ``modelDescription.xml`` and the C header.

Everything an FMU says about itself is derived here, once, from the system it is built from:

* :class:`FmuSystem` is what an FMU is made of: variable tables (states, inputs, outputs,
  parameters as :class:`toolkit.model.Variable`) and casadi Functions. :func:`system_from_model`
  makes one from a :class:`~toolkit.model.FinalizedModel` (continuous time: Model Exchange and
  Co-Simulation); :func:`sampled_system` from a discrete-time ``step`` (Co-Simulation only).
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
    last             fixed_step [s] (continuous: RK4 step of Co-Simulation, fixed parameter)
                     or sample_time [s] (sampled: a constant)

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
from toolkit.errors import FmiError, ToolkitWarning
from toolkit.model import FinalizedModel, Variable

#: Roles of FMU variables, in value-reference order.
ROLES = ("time", "state", "derivative", "input", "output", "parameter", "fixed_step",
         "sample_time")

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
@dataclass(frozen=True)
class FmuSystem:
    """What an FMU is built from: variable tables, parameter values and casadi Functions.

    ``sampled`` is False for a continuous-time model: ``dynamics(t, x, u, p) -> xdot`` and
    ``output(t, x, u, p) -> y``. It is True for a discrete-time system with sample time
    ``sample_time`` [s]: ``dynamics(t, x, u, p) -> (x_next, y)`` gives the state at the next sample
    and the outputs at this one; ``output`` is then None.
    """

    name: str
    description: str
    sampled: bool
    states: tuple[Variable, ...]
    inputs: tuple[Variable, ...]
    outputs: tuple[Variable, ...]
    parameters: tuple[Variable, ...]
    parameter_values: tuple[float, ...]
    dynamics: ca.Function
    output: ca.Function | None = None
    sample_time: float | None = None
    #: Names the generated C (default: ``name``): systems of one structure share a code name,
    #: so their FMUs share compiled model code (a diagram's ``FlatDiagram.c_name``).
    code_name: str = ""

    def __post_init__(self):
        where = f"system {self.name}"
        if len(self.parameter_values) != len(self.parameters):
            raise FmiError(f"{where}: {len(self.parameters)} parameters but "
                           f"{len(self.parameter_values)} parameter values")
        if self.sampled:
            if not (isinstance(self.sample_time, (int, float))
                    and math.isfinite(self.sample_time) and self.sample_time > 0):
                raise FmiError(f"{where}: sample_time must be a positive number of seconds, "
                               f"got {self.sample_time!r}")
            shapes = {"dynamics": (self.dynamics, ("x_next", self.nx), ("y", self.ny))}
            expected = "(t, x, u, p) -> (x_next, y, ...)"
        else:
            shapes = {"dynamics": (self.dynamics, ("xdot", self.nx)),
                      "output": (self.output, ("y", self.ny))}
            expected = "(t, x, u, p) -> xdot / y"
        sizes_in = (("t", 1), ("x", self.nx), ("u", self.nu), ("p", self.n_parameters))
        for slot, (fn, *outs) in shapes.items():
            if not isinstance(fn, ca.Function) or fn.n_in() != 4 or fn.n_out() < len(outs):
                raise FmiError(f"{where}: {slot} must be a casadi Function {expected}, got "
                               f"{fn!r}")
            for i, (what, n) in enumerate(sizes_in):
                if fn.numel_in(i) != n:
                    raise FmiError(f"{where}: input {i} ({what}) of {fn.name()} has "
                                   f"{fn.numel_in(i)} elements but the variable table has {n}")
            for i, (what, n) in enumerate(outs):
                if fn.numel_out(i) != n:
                    raise FmiError(f"{where}: output {i} ({what}) of {fn.name()} has "
                                   f"{fn.numel_out(i)} elements but the variable table has {n}")

    @property
    def nx(self) -> int:
        return len(self.states)

    @property
    def nu(self) -> int:
        return len(self.inputs)

    @property
    def ny(self) -> int:
        return len(self.outputs)

    @property
    def n_parameters(self) -> int:
        return len(self.parameters)

    def symbols(self) -> tuple:
        """Fresh symbols ``(t, x, u, p)`` of the right sizes (SX, or MX for MX Functions)."""
        kind = ca.SX if self.dynamics.is_a("SXFunction") else ca.MX
        return (kind.sym("t"), kind.sym("x", self.nx), kind.sym("u", self.nu),
                kind.sym("p", self.n_parameters))

    def evaluate(self, t, x, u, p) -> tuple:
        """``(dynamics, y)`` as expressions of the given symbols or numbers.

        ``dynamics`` is xdot (continuous) or x_next (sampled).
        """
        if self.sampled:
            x_next, y = self.dynamics(t, x, u, p)[:2]
            return x_next, y
        return self.dynamics(t, x, u, p), self.output(t, x, u, p)


def system_from_model(model: FinalizedModel) -> FmuSystem:
    """The continuous-time :class:`FmuSystem` of a finalized model (its ``ode`` and ``out``)."""
    if not isinstance(model, FinalizedModel):
        raise FmiError(f"expected a FinalizedModel (Model(...).finalize()), got "
                       f"{type(model).__name__}")
    return FmuSystem(
        name=model.name, description=model.description, sampled=False,
        states=tuple(model.states), inputs=tuple(model.inputs), outputs=tuple(model.outputs),
        parameters=tuple(model.parameters.values()),
        parameter_values=tuple(float(v) for v in model.p),
        dynamics=model.ode, output=model.out)


def sampled_system(name: str, step: ca.Function, *, states: Sequence[Variable],
                   inputs: Sequence[Variable], outputs: Sequence[Variable],
                   parameters: Sequence[Variable] = (), parameter_values: Sequence[float] = (),
                   sample_time: float, description: str = "", code_name: str = "") -> FmuSystem:
    """A discrete-time :class:`FmuSystem`: ``step(t, x, u, p) -> (x_next, y, ...)`` every ``sample_time`` s.

    Extra outputs of ``step`` after ``y`` are ignored. The sizes of ``step``'s inputs and outputs
    must match the variable tables (checked, like everything else, by :class:`FmuSystem`).
    """
    return FmuSystem(
        name=name, description=description, sampled=True, states=tuple(states),
        inputs=tuple(inputs), outputs=tuple(outputs), parameters=tuple(parameters),
        parameter_values=tuple(float(v) for v in parameter_values), dynamics=step,
        output=None, sample_time=sample_time, code_name=code_name)


def _layout_variables(layout, kind: str, values) -> tuple[Variable, ...]:
    """One scalar Variable per element of a diagram layout (names ``block.port[.label|[i]]``)."""
    out = []
    for slot in layout:
        for i in range(slot.width):
            k = slot.start + i
            unit = slot.units[i] if i < len(slot.units) else ""
            value = float(values[k]) if values is not None else 0.0
            out.append(Variable(name=slot.component_name(i), kind=kind, index=k, unit=unit,
                                description=slot.description, start=value, value=value))
    return tuple(out)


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


def system_from_diagram(diagram) -> FmuSystem:
    """The sampled :class:`FmuSystem` of a :class:`toolkit.diagram.Diagram` or its FlatDiagram.

    One FMU sample is one ``step``: states, external inputs (Inports) and parameters keep the
    diagram's names and units. Its outputs are the Outports, then the recorded signals
    (:meth:`toolkit.diagram.Diagram.record`), each with the unit and description of its port;
    the value after a step to ``t_k`` is the signal at ``t_k``, as a run records it. A diagram
    with neither gets a :class:`ToolkitWarning`: its FMU shows an importer nothing.
    """
    from toolkit.diagram import Diagram, FlatDiagram

    flat = diagram.flatten() if isinstance(diagram, Diagram) else diagram
    if not isinstance(flat, FlatDiagram):
        raise FmiError(f"expected a Diagram or FlatDiagram, got {type(diagram).__name__}")
    params = _layout_variables(flat.params, "parameter", flat.p0)
    outputs = list(_layout_variables(flat.outputs, "output", None))
    recorded, columns = _recorded_variables(flat)
    outputs += [replace(v, index=len(outputs) + i) for i, v in enumerate(recorded)]
    if not outputs:
        warnings.warn(f"diagram {flat.name} has no Outports and records no signals, so its FMU "
                      "has no outputs; add Outport blocks or name signals with "
                      "diagram.record(name, 'block.port')", ToolkitWarning, stacklevel=3)
    step = flat.step
    if columns:
        # Outports, then the recorded columns of the step's third output (the diagram's signals).
        t, x, u, p = (ca.SX.sym("t"), ca.SX.sym("x", flat.nx), ca.SX.sym("u", flat.nu),
                      ca.SX.sym("p", flat.n_params))
        x_next, y, signals = flat.step(t, x, u, p)
        step = ca.Function(f"{flat.c_name}_with_recorded", [t, x, u, p],
                           [x_next, ca.vertcat(y, signals[columns])], ["t", "x", "u", "p"],
                           ["x_next", "y"])
    # The step already has the runtime's argument order (t, x, u, p).
    return sampled_system(
        flat.name, step, states=_layout_variables(flat.states, "state", flat.x0),
        inputs=_layout_variables(flat.inputs, "input", flat.u0), outputs=outputs,
        parameters=params, parameter_values=[v.value for v in params],
        sample_time=flat.sample_time, description=flat.description, code_name=flat.c_name)


def as_system(source) -> FmuSystem:
    """An :class:`FmuSystem` from a FinalizedModel, Diagram or FlatDiagram (or an FmuSystem)."""
    if isinstance(source, FmuSystem):
        return source
    if isinstance(source, FinalizedModel):
        return system_from_model(source)
    from toolkit.diagram import Diagram, FlatDiagram

    if isinstance(source, (Diagram, FlatDiagram)):
        return system_from_diagram(source)
    raise FmiError(f"cannot build an FMU from a {type(source).__name__}: give a FinalizedModel "
                   "(Model(...).finalize()), a Diagram or a FlatDiagram")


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
class UnitDefinition:
    """A unit and its SI base-unit exponents (``base`` empty when the unit is not understood)."""

    name: str
    base: tuple[tuple[str, int], ...] = ()
    factor: float = 1.0
    offset: float = 0.0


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
                        "ceil(H/fixed_step) equal steps (unused in Model Exchange)",
            min=0.0)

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
        units=units, default_experiment=experiment)


# ------------------------------------------------------------------------------------------ units
_SI_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
# symbol -> (base exponents, factor)
_UNIT_SYMBOLS: dict[str, tuple[dict[str, int], float]] = {
    "kg": ({"kg": 1}, 1.0), "g": ({"kg": 1}, 1e-3), "m": ({"m": 1}, 1.0),
    "s": ({"s": 1}, 1.0), "A": ({"A": 1}, 1.0), "K": ({"K": 1}, 1.0),
    "mol": ({"mol": 1}, 1.0), "cd": ({"cd": 1}, 1.0), "rad": ({"rad": 1}, 1.0),
    "sr": ({"rad": 2}, 1.0), "deg": ({"rad": 1}, math.pi / 180), "rev": ({"rad": 1}, 2 * math.pi),
    "min": ({"s": 1}, 60.0), "h": ({"s": 1}, 3600.0), "Hz": ({"s": -1}, 1.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0), "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0),
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0), "W": ({"kg": 1, "m": 2, "s": -3}, 1.0),
    "C": ({"A": 1, "s": 1}, 1.0), "V": ({"kg": 1, "m": 2, "s": -3, "A": -1}, 1.0),
    "Ohm": ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0), "l": ({"m": 3}, 1e-3),
    "S": ({"kg": -1, "m": -2, "s": 3, "A": 2}, 1.0), "F": ({"kg": -1, "m": -2, "s": 4, "A": 2}, 1.0),
    "Wb": ({"kg": 1, "m": 2, "s": -2, "A": -1}, 1.0), "T": ({"kg": 1, "s": -2, "A": -1}, 1.0),
    "H": ({"kg": 1, "m": 2, "s": -2, "A": -2}, 1.0),
    # A temperature difference in degC is one in K; the offset of an absolute temperature is
    # declared by unit_definition for the plain unit "degC" only.
    "degC": ({"K": 1}, 1.0),
}
#: Offset to SI of units that are absolute temperatures (value in K = factor * value + offset).
_UNIT_OFFSETS = {"degC": 273.15}
_PREFIXES = {"k": 1e3, "M": 1e6, "G": 1e9, "c": 1e-2, "m": 1e-3, "u": 1e-6, "n": 1e-9,
             "d": 1e-1}


def _parse_unit(text: str) -> tuple[dict[str, int], float]:
    """Base exponents and factor of a Modelica unit expression; ValueError if not understood."""
    pos = 0

    def expression() -> tuple[dict[str, int], float]:
        nonlocal pos
        num = numerator()
        if pos < len(text) and text[pos] == "/":
            pos += 1
            den = group() if text.startswith("(", pos) else factor()
            return _combine(num, den, -1)
        return num

    def group() -> tuple[dict[str, int], float]:
        nonlocal pos
        pos += 1
        inner = expression()
        if not text.startswith(")", pos):
            raise ValueError("missing ')'")
        pos += 1
        return inner

    def numerator() -> tuple[dict[str, int], float]:
        nonlocal pos
        if text.startswith("(", pos):
            return group()
        if text.startswith("1", pos):
            pos += 1
            return {}, 1.0
        result = factor()
        while pos < len(text) and text[pos] == ".":
            pos += 1
            result = _combine(result, factor(), 1)
        return result

    def factor() -> tuple[dict[str, int], float]:
        nonlocal pos
        m = re.compile(r"([A-Za-z]+)([+-]?\d+)?").match(text, pos)
        if not m:
            raise ValueError(f"expected a unit symbol at position {pos}")
        pos = m.end()
        base, scale = _operand(m.group(1))
        exp = int(m.group(2) or 1)
        return {k: v * exp for k, v in base.items()}, scale ** exp

    result = expression()
    if pos != len(text):
        raise ValueError(f"unexpected {text[pos]!r} at position {pos}")
    return {k: v for k, v in result[0].items() if v}, result[1]


def _operand(symbol: str) -> tuple[dict[str, int], float]:
    if symbol in _UNIT_SYMBOLS:
        return _UNIT_SYMBOLS[symbol]
    if len(symbol) > 1 and symbol[0] in _PREFIXES and symbol[1:] in _UNIT_SYMBOLS:
        base, factor = _UNIT_SYMBOLS[symbol[1:]]
        return base, factor * _PREFIXES[symbol[0]]
    raise ValueError(f"unknown unit symbol {symbol!r}")


def _combine(a, b, sign: int):
    exps = dict(a[0])
    for k, v in b[0].items():
        exps[k] = exps.get(k, 0) + sign * v
    return exps, a[1] * (b[1] if sign > 0 else 1.0 / b[1])


def unit_definition(unit: str, used_by: str = "") -> UnitDefinition:
    """The :class:`UnitDefinition` of a Modelica unit string such as ``N.m``, ``m/s2``, ``kg.m2``.

    A unit the parser does not understand is declared without base units (legal FMI) and a
    :class:`ToolkitWarning` says so, naming ``used_by`` (the first variable with that unit).
    """
    try:
        exps, factor = _parse_unit(unit)
    except ValueError as exc:
        user = f" of {used_by}" if used_by else ""
        warnings.warn(f"unit {unit!r}{user} is not a Modelica/SI unit expression ({exc}); it is "
                      "declared in the FMU without base units; write it like 'N.m', 'm/s2' or "
                      "'kg.m2'", ToolkitWarning, stacklevel=3)
        return UnitDefinition(unit)
    base = tuple((k, exps[k]) for k in _SI_BASE if exps.get(k))
    return UnitDefinition(unit, base, float(factor), _UNIT_OFFSETS.get(unit, 0.0))


# ---------------------------------------------------------------------------------------- render
def _esc(text: str) -> str:
    """XML attribute value: escapes &, <, >, quotes and line breaks."""
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;").replace("\n", "&#10;").replace("\r", "&#13;")
            .replace("\t", "&#9;"))


def _num(value: float) -> str:
    """Shortest decimal that reads back as the same double."""
    text = repr(float(value))
    return "0" if text == "-0.0" else text


def _attrs(pairs) -> str:
    return "".join(f' {k}="{_esc(v)}"' for k, v in pairs if v is not None and v != "")


def _unit_xml(md: ModelDescription, indent: str) -> list[str]:
    lines = [f"{indent}<UnitDefinitions>"]
    for u in md.units:
        if not u.base:
            lines.append(f'{indent}  <Unit name="{_esc(u.name)}"/>')
            continue
        base = [(k, str(v)) for k, v in u.base]
        if u.factor != 1.0:
            base.append(("factor", _num(u.factor)))
        if u.offset != 0.0:
            base.append(("offset", _num(u.offset)))
        lines += [f'{indent}  <Unit name="{_esc(u.name)}">',
                  f"{indent}    <BaseUnit{_attrs(base)}/>", f"{indent}  </Unit>"]
    lines.append(f"{indent}</UnitDefinitions>")
    return lines if md.units else []


def _bounds(v: ScalarVariable) -> list[tuple[str, str]]:
    out = []
    if math.isfinite(v.min):
        out.append(("min", _num(v.min)))
    if math.isfinite(v.max):
        out.append(("max", _num(v.max)))
    return out


def _capabilities(md: ModelDescription, version: int, kind: str) -> list[tuple[str, str]]:
    if version == 2:
        common = [("modelIdentifier", md.model_identifier),
                  ("canNotUseMemoryManagementFunctions", "true"),
                  ("canGetAndSetFMUstate", "true"), ("canSerializeFMUstate", "true"),
                  ("providesDirectionalDerivative", "true")]
        if kind == "ModelExchange":
            return common[:1] + [("completedIntegratorStepNotNeeded", "true")] + common[1:]
        return common[:1] + [("canHandleVariableCommunicationStepSize", "true"),
                             ("canInterpolateInputs", "false"),
                             ("maxOutputDerivativeOrder", "0"),
                             ("canRunAsynchronuously", "false")] + common[1:]
    common = [("modelIdentifier", md.model_identifier), ("canGetAndSetFMUState", "true"),
              ("canSerializeFMUState", "true"), ("providesDirectionalDerivatives", "true"),
              ("providesAdjointDerivatives", "true")]
    if kind == "ModelExchange":
        return common + [("needsCompletedIntegratorStep", "false")]
    return common + [("canHandleVariableCommunicationStepSize", "true"),
                     ("maxOutputDerivativeOrder", "0"), ("hasEventMode", "false"),
                     ("providesIntermediateUpdate", "false")]


def _header(md: ModelDescription, version: int) -> list[str]:
    token = ("guid", md.instantiation_token) if version == 2 else (
        "instantiationToken", md.instantiation_token)
    attrs = [("fmiVersion", "2.0" if version == 2 else "3.0"), ("modelName", md.model_name),
             token, ("description", md.description), ("generationTool", md.generation_tool),
             ("variableNamingConvention", "structured")]
    if version == 2:
        attrs.append(("numberOfEventIndicators", "0"))
    return ['<?xml version="1.0" encoding="UTF-8"?>', f"<fmiModelDescription{_attrs(attrs)}>"]


def _experiment(md: ModelDescription) -> str:
    e = md.default_experiment
    return (f'  <DefaultExperiment startTime="{_num(e.start_time)}" stopTime="{_num(e.stop_time)}"'
            f' tolerance="{_num(e.tolerance)}" stepSize="{_num(e.step_size)}"/>')


def _log_categories(md: ModelDescription) -> list[str]:
    return (["  <LogCategories>"]
            + [f"    <Category{_attrs([('name', n), ('description', d)])}/>"
               for n, d in md.log_categories]
            + ["  </LogCategories>"])


def render_fmi2_xml(md: ModelDescription, source_files: Sequence[str] = ()) -> str:
    """``modelDescription.xml`` for FMI 2.0 (``source_files``: C files in ``sources/``)."""
    index = {v.value_reference: i + 1 for i, v in enumerate(md.variables)}  # 1-based, FMI 2
    lines = _header(md, 2)
    for kind in md.interfaces:
        files = [f'      <File name="{_esc(f)}"/>' for f in source_files]
        body = ["    <SourceFiles>", *files, "    </SourceFiles>"] if files else []
        attrs = _attrs(_capabilities(md, 2, kind))
        lines += ([f"  <{kind}{attrs}>", *body, f"  </{kind}>"] if body
                  else [f"  <{kind}{attrs}/>"])
    lines += _unit_xml(md, "  ") + _log_categories(md) + [_experiment(md), "  <ModelVariables>"]
    for v in md.variables:
        attrs = [("name", v.name), ("valueReference", str(v.value_reference)),
                 ("description", v.description), ("causality", v.causality),
                 ("variability", v.variability), ("initial", v.initial)]
        real = [("unit", v.unit)]
        if v.causality != "independent":
            real += _bounds(v)
        if v.start is not None:
            real.append(("start", _num(v.start)))
        if v.derivative_of is not None:
            real.append(("derivative", str(index[v.derivative_of])))
        lines += [f"    <!-- index {index[v.value_reference]} -->",
                  f"    <ScalarVariable{_attrs(attrs)}>", f"      <Real{_attrs(real)}/>",
                  "    </ScalarVariable>"]
    lines += ["  </ModelVariables>", "  <ModelStructure>"]

    def unknowns(tag: str, items: Sequence[Unknown]) -> list[str]:
        if not items:
            return []
        rows = [f'      <Unknown index="{index[u.value_reference]}" dependencies="'
                + " ".join(str(index[d]) for d in u.dependencies) + '"/>' for u in items]
        return [f"    <{tag}>", *rows, f"    </{tag}>"]

    lines += unknowns("Outputs", md.outputs) + unknowns("Derivatives", md.derivatives)
    lines += unknowns("InitialUnknowns", md.initial_unknowns)
    lines += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def render_fmi3_xml(md: ModelDescription) -> str:
    """``modelDescription.xml`` for FMI 3.0."""
    lines = _header(md, 3)
    for kind in md.interfaces:
        lines.append(f"  <{kind}{_attrs(_capabilities(md, 3, kind))}/>")
    lines += _unit_xml(md, "  ") + _log_categories(md) + [_experiment(md), "  <ModelVariables>"]
    for v in md.variables:
        attrs = [("name", v.name), ("valueReference", str(v.value_reference)),
                 ("description", v.description), ("causality", v.causality),
                 ("variability", v.variability), ("initial", v.initial), ("unit", v.unit)]
        if v.causality != "independent":
            attrs += _bounds(v)
        if v.start is not None:
            attrs.append(("start", _num(v.start)))
        if v.derivative_of is not None:
            attrs.append(("derivative", str(v.derivative_of)))
        lines.append(f"    <Float64{_attrs(attrs)}/>")
    lines += ["  </ModelVariables>", "  <ModelStructure>"]

    def unknowns(tag: str, items: Sequence[Unknown]) -> list[str]:
        return [f'    <{tag} valueReference="{u.value_reference}" dependencies="'
                + " ".join(str(d) for d in u.dependencies) + '"/>' for u in items]

    lines += unknowns("Output", md.outputs) + unknowns("ContinuousStateDerivative", md.derivatives)
    lines += unknowns("InitialUnknown", md.initial_unknowns)
    lines += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


__all__ = [
    "FmuSystem", "system_from_model", "system_from_diagram", "sampled_system", "as_system", "ScalarVariable", "Unknown",
    "UnitDefinition", "DefaultExperiment", "ModelDescription", "describe", "unit_definition",
    "check_structured_name", "render_fmi2_xml", "render_fmi3_xml", "LOG_CATEGORIES", "ROLES",
]
