"""The paper's Fig. 1: the hybrid force/position closed loop as one block diagram.

::

    reference ─ Z_d, Ż_d, Z̈_d ──┬─────────────── force_reference ─ F_d, Ḟ_d, F̈_d
                                │                                    │
    plant ─ Z, v̇ ─┬─ force_field ─ F, δ ─ switch ─ S, Sel, learn ─┐   │
                  └────────────── errors (e_P, ė_P, e_F, ė_F) ◄──┼───┘
          e_P, ė_P ─ fuzzy_position ─ K_P,P, K_D,P;  enn_position ─ Φ_P
          e_F, ė_F ─ fuzzy_force    ─ K_P,F, K_D,F;  enn_force    ─ Φ_F
    everything ─ law (eq. 18, switch S) ─ τ ─ plant

The four controllers of the paper's comparison are CONFIGURATIONS of this one diagram, set by
block parameters only (so one compiled step serves all four and every learning-rate sweep):

=========== ================================ ============================
controller  fuzzy gain schedulers             Elman compensators
=========== ================================ ============================
``pd``      ``fuzzy_gain`` = 0 (Table III)    ``enable`` = 0 (Φ ≡ 0)
``fpd``     ``fuzzy_gain`` = fuzzy_range      ``enable`` = 0
``enn_pd``  ``fuzzy_gain`` = 0                ``enable`` = 1
``enn_fpd`` ``fuzzy_gain`` = fuzzy_range      ``enable`` = 1 (the paper's method)
=========== ================================ ============================

Every option of the scenario (``scenario.DEFAULT_OPTIONS``, spec [A] items) takes effect here:
plant variant and parameter set, controller model (D̂, Ĉ), ĥ feed-forward, the load h, the
task point, nominal gains, fuzzy range, ENN output mode/size/rate/bound/filter/seeds and the
plant integrator. Options that are block parameters or initial states change only the vectors
p and x0 of a run; the others change the diagram's structure and give another compiled step.
The scenario's numbers are data too: start pose, goal, obstacle positions and radii, clearance
and the planned path's lines and arcs (parameter tables, :class:`.path.PathTables`). The
compiled step is named after its structure (``Diagram.code_name``), not after the scenario, so
experiments that differ only in numbers share one compiled library; :func:`experiment` gives
the structure key, the step and the experiment's own x0 and p.

State layout (per-axis ENNs: 324 numbers): ``plant.x`` (x, y, φ, θR, θL, θ̇R, θ̇L; (x, y) is the
axle midpoint P0 in the derived plant, P_d in the paper plant) | ``reference.phi_r`` (feasible
heading; path reference only) | ``enn_position.w`` (147), ``.c`` (8), ``.phi_filt`` (3) |
``enn_force.w``, ``.c``, ``.phi_filt``.

A run records the signals :func:`assemble` names with ``Diagram.record`` (:func:`_record`);
their components, units and descriptions are those of the block ports they come from
(``build.diagram.recorded_info()``), and the same names, units and descriptions are the CSV
columns, the SimResult signals and the outputs of the diagram's FMU. A run also carries the
metadata keys of :data:`.signals.METADATA_KEYS`.
"""

from __future__ import annotations

import hashlib
import math
import numbers
import re
import sys
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from toolkit.blocks.plant import PlantBlock, PortSpec
from toolkit.diagram import INTEGRATORS, Diagram, FlatDiagram
from toolkit.errors import ScenarioError, ToolkitError, ToolkitWarning
from toolkit.names import did_you_mean
from toolkit.parameters import key_line
from toolkit.result import SimResult
from toolkit.simulation import SX_ELEMENT_BYTES, memory_problem, simulate

from ..model.body import avoidance_obstacles
from ..model.path import sample_path, segment_slots
from ..model.plant import VARIANTS, controller_model, wheeled_robot_plant
from ..model.scenario import DEFAULT_OPTIONS, SELECTIONS, Scenario, load_scenario
from .blocks import (FORCE_ERROR_SCALE, POSITION_ERROR_SCALE, POSITION_RATE_SCALE,
                     ElmanCompensator, ElmanSettings, ForceReference, FuzzyGainScheduler,
                     HybridForcePositionLaw, ReferenceGenerator, SelectionSwitch, TaskErrors,
                     VirtualForceField, force_rate_scale)
from .elman import OUTPUT_MODES, layout_for

#: The controller configurations of the paper's comparison (spec §7).
CONTROLLERS = ("pd", "fpd", "enn_pd", "enn_fpd")
#: What each configuration switches on: (fuzzy gain scheduling, Elman compensators).
CONFIGURATIONS = {"pd": (False, False), "fpd": (True, False), "enn_pd": (False, True),
                  "enn_fpd": (True, True)}
CONTROLLER_DESCRIPTIONS = {
    "pd": "Table III PD gains, no compensation (Φ ≡ 0)",
    "fpd": "self-tuning fuzzy PD gains, no compensation",
    "enn_pd": "Table III PD gains with both Elman compensators learning online",
    "enn_fpd": "fuzzy PD gains and both Elman compensators (the paper's method)",
}

#: Block names of the diagram (also the prefixes of its state, parameter and signal names).
PLANT, REFERENCE, FORCE_REFERENCE, FORCE_FIELD = "plant", "reference", "force_reference", \
    "force_field"
SWITCH, ERRORS, LAW = "switch", "errors", "law"
FUZZY_POSITION, FUZZY_FORCE = "fuzzy_position", "fuzzy_force"
ENN_POSITION, ENN_FORCE = "enn_position", "enn_force"

TASK_POINTS = ("P_d", "P0")
C_HAT_CHOICES = ("zero", "model")
#: Overridable scenario fields besides the options (structural: they rebuild the diagram).
SCENARIO_OVERRIDES = ("selection",)
#: Spacing of the sampled planned path in the run metadata [m].
PATH_SAMPLE_SPACING = 0.005
#: Compiled steps kept in memory (one per scenario structure).
FLAT_CACHE_SIZE = 16


def check_controller(controller: str) -> str:
    """The canonical controller name (``enn-fpd`` and ``ENN_FPD`` mean ``enn_fpd``).

    Raises :class:`ScenarioError` with a did-you-mean hint for an unknown name.
    """
    name = str(controller).strip().lower().replace("-", "_")
    if name not in CONTROLLERS:
        raise ScenarioError(f"unknown controller {controller!r}" + did_you_mean(name, CONTROLLERS)
                            + f"; choose one of {', '.join(CONTROLLERS)}")
    return name


# --------------------------------------------------------------------------------- options
def _location(scenario: Scenario, key: str) -> str:
    """``file:line`` of ``key`` in the scenario's [options], else the file, else the name."""
    source = Path(scenario.source) if scenario.source else None
    if source is not None and source.is_file():
        line = key_line(source.read_text(encoding="utf-8"), key, "options")
        return f"{source}:{line}" if line else str(source)
    return f"scenario {scenario.name!r}"


def _numbers(value, count: int) -> list[float] | None:
    if (isinstance(value, (list, tuple)) and len(value) == count
            and all(isinstance(v, numbers.Real) and not isinstance(v, bool)
                    and math.isfinite(v) for v in value)):
        return [float(v) for v in value]
    return None


def _option_problem(key: str, value) -> str | None:
    """Why ``options[key] = value`` cannot be used (None when it can)."""
    def choice(allowed):
        return None if value in allowed else (
            f"{key} = {value!r} is not one of {', '.join(map(str, allowed))}"
            + did_you_mean(str(value), allowed))

    def number(low: float, *, strict=False, high: float | None = None, integer=False):
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool) \
            and math.isfinite(value)
        ok = ok and (value > low if strict else value >= low) and (high is None or value < high)
        if integer:
            ok = ok and isinstance(value, numbers.Integral)
        if ok:
            return None
        rule = f"{'>' if strict else '>='} {low:g}" + (f" and < {high:g}" if high else "")
        return f"{key} must be {'an integer' if integer else 'a number'} {rule}, got {value!r}"

    if key in ("plant_variant", "ctrl_model_variant"):
        return choice(VARIANTS)
    if key in ("plant_params", "ctrl_params"):
        return None if isinstance(value, str) and value else (
            f"{key} must be a parameter set name or a .toml path, got {value!r}")
    if key == "C_hat":
        return choice(C_HAT_CHOICES)
    if key in ("h_ff", "keep_body_clear"):
        return None if isinstance(value, bool) else f"{key} must be true or false, got {value!r}"
    if key == "body_radius":
        return number(0.0)
    if key == "task_point":
        return choice(TASK_POINTS)
    if key == "load":
        return None if _numbers(value, 3) else (
            f"load must be three numbers [f1 N, f2 N, u N.m], got {value!r}")
    if key in ("Kp0", "Kd0"):
        gains = _numbers(value, 3)
        return None if gains and min(gains) >= 0 else (
            f"{key} must be three numbers >= 0 (x, y, phi gains), got {value!r}")
    if key == "fuzzy_range":
        return number(0.0, high=1.0)
    if key == "enn_out":
        return choice(OUTPUT_MODES)
    if key == "enn_hidden":
        return number(1, integer=True) or _enn_memory_problem(value)
    if key in ("enn_learning_rate", "enn_filter_time"):
        return number(0.0)
    if key == "enn_phi_max":
        return number(0.0, strict=True)
    if key in ("enn_seed_position", "enn_seed_force"):
        return number(0, integer=True)
    if key == "integrator":
        return choice(INTEGRATORS)
    if key == "substeps":
        return number(1, integer=True)
    if key == "selection":
        return choice(SELECTIONS)
    return None


def _enn_memory_problem(n_hidden: int) -> str | None:
    """Why ``n_hidden`` neurons cannot be built in this machine's memory (None if they can).

    Checked before the weights are allocated. A lower bound: each of the two compensators'
    states (weights, context, filter) is a number in x0 and at least two SX elements (its
    symbol and its update) in the step being built.
    """
    layout = layout_for("per_axis", n_hidden)   # the larger of the two output modes
    states = 2 * (layout.n_weights + layout.n_hidden + layout.n_out)
    return memory_problem(states * (8 + 2 * SX_ELEMENT_BYTES),
                          f"enn_hidden = {n_hidden}: building the two Elman compensators "
                          f"({layout.n_weights:,} weights each) at least",
                          f"use fewer hidden neurons (default {DEFAULT_OPTIONS['enn_hidden']})")


def check_options(scenario: Scenario) -> Scenario:
    """Raise :class:`ScenarioError` (file and line of the option) for an unusable option value."""
    for key, value in scenario.options.items():
        problem = _option_problem(key, value)
        if problem:
            raise ScenarioError(f"{_location(scenario, key)}: option {problem}")
    if scenario.selection == "rc" and scenario.mode != "hybrid":
        raise ScenarioError(f"scenario {scenario.name!r}: selection 'rc' needs mode 'hybrid', "
                            f"not {scenario.mode!r}")
    return scenario


def with_overrides(scenario: Scenario, overrides: Mapping | None) -> Scenario:
    """``scenario`` with option overrides ``{key: value}`` applied and checked.

    Keys: those of ``DEFAULT_OPTIONS`` and ``selection``. Values have the option's type (an int
    is accepted for a float option, a tuple for a list).
    """
    if not overrides:
        return check_options(scenario)
    options, fields = dict(scenario.options), {}
    allowed = list(DEFAULT_OPTIONS) + list(SCENARIO_OVERRIDES)
    for key, value in overrides.items():
        if key not in allowed and "." in str(key):
            raise ScenarioError(
                f"--set {key}: a wheeled-robot scenario run (also fig1 SCENARIO) takes scenario "
                "options, not block parameters (block.name=VALUE is for the toolkit's diagrams "
                "run with an experiment); give the plant's parameters with --params "
                "FILE.toml|NAME (or --set plant_params=...); options: " + ", ".join(allowed))
        if key not in allowed:
            raise ScenarioError(f"override {key!r} is not a scenario option"
                                + did_you_mean(str(key), allowed)
                                + f"; options: {', '.join(allowed)}")
        if isinstance(value, tuple):
            value = list(value)
        problem = _option_problem(key, value)
        if problem is None and key in DEFAULT_OPTIONS:
            default = DEFAULT_OPTIONS[key]
            integer_for_float = isinstance(default, float) and isinstance(value, numbers.Real) \
                and not isinstance(value, bool)
            if not (isinstance(value, type(default)) or integer_for_float):
                problem = (f"{key} must be a {type(default).__name__} like {default!r}, "
                           f"got {value!r}")
            elif integer_for_float:
                value = float(value)
        if problem:
            raise ScenarioError(f"override {problem}")
        if key in DEFAULT_OPTIONS:
            options[key] = value
        else:
            fields[key] = value
    return check_options(replace(scenario, options=options, **fields))


def _scenario(scenario: Scenario | str | Path) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    return load_scenario(scenario)


# ------------------------------------------------------------------------------- assembly
@dataclass(frozen=True)
class Fig1Build:
    """One scenario and controller wired as Fig. 1, before flattening.

    ``structure`` is hashable and equal for two builds exactly when their flattened steps are
    the same Function (only parameters and initial states may differ; the diagram's display
    name is not part of it, its ``code_name`` is derived from it); ``metadata`` holds the
    metadata of a run (scenario, controller, path, robot; see :data:`.signals.METADATA_KEYS`).
    """

    diagram: Diagram
    scenario: Scenario
    controller: str
    structure: tuple
    metadata: dict
    warnings: tuple[str, ...]

    def parameter_values(self) -> dict[str, np.ndarray]:
        """``{"block.param": value}`` of every block parameter, as built."""
        return {f"{b}.{n}": q.value for b, blk in self.diagram.blocks.items()
                for n, q in blk.params.items()}

    def initial_states(self) -> dict[str, np.ndarray]:
        """``{"block.state": value}`` of every state's initial value, as built."""
        return {f"{b}.{n}": s.initial for b, blk in self.diagram.blocks.items()
                for decls in (blk.discrete_states, blk.continuous_states)
                for n, s in decls.items()}


def _model_with_option(what: str, scenario: Scenario, key: str, build: Callable):
    """Build the plant or controller model, reporting a bad option with its location."""
    try:
        return build()
    except ToolkitError as exc:
        raise ScenarioError(f"{_location(scenario, key)}: option {key} = "
                            f"{scenario.options[key]!r} ({what}): {exc}") from None


def _start_configuration(scenario: Scenario, heading: float, variant: str, task_point: str,
                         plant_values: Mapping[str, float]) -> dict[str, float]:
    """Plant (x, y, φ) so that the task point starts at the scenario's start, at rest.

    The derived plant's (x, y) is the axle midpoint P0 = P_d − d·t(φ) − a·n(φ); the paper
    plant's is P_d itself. ``plant_values`` gives d and a [m].
    """
    x, y = scenario.start[0], scenario.start[1]
    d, a = plant_values["d"], plant_values["a"]
    forward = np.array([math.cos(heading), math.sin(heading)])
    left = np.array([-math.sin(heading), math.cos(heading)])
    offset = d * forward + a * left
    task = np.array([x, y])
    if variant == "derived" and task_point == "P_d":
        x, y = task - offset
    elif variant == "paper" and task_point == "P0":
        x, y = task + offset
    return {"x": float(x), "y": float(y), "phi": float(heading)}


def _slug(name: str) -> str:
    """A scenario name as a C-safe identifier part: runs of other characters, and repeated
    underscores (which CasADi reserves in function names), become one underscore."""
    text = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
    return text or "scenario"


def assemble(scenario: Scenario | str | Path, controller: str = "enn_fpd",
             overrides: Mapping | None = None, *, path_capacity: bool = False) -> Fig1Build:
    """Wire the Fig. 1 diagram for ``scenario`` (a Scenario, name or TOML path) and controller.

    ``overrides`` are option overrides (see :func:`with_overrides`). The planned path's segment
    tables are padded to the capacity of the obstacle count (:func:`.path.table_rows`: room for
    every path around up to 8 obstacles, so any placement of them is one structure; beyond, room
    grown in steps of 8, 16, 32, ... bypassed obstacles); ``path_capacity`` sizes them for every
    path around any number of obstacles (one structure for every placement, at the cost of
    evaluating a padding row per obstacle). Raises :class:`ScenarioError` for an unknown
    controller or an unusable option.
    """
    controller = check_controller(controller)
    scenario = with_overrides(_scenario(scenario), overrides)
    opt = scenario.options
    fuzzy_on, enn_on = CONFIGURATIONS[controller]
    notes: list[str] = []

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ToolkitWarning)
        plant_model = _model_with_option(
            "plant", scenario, "plant_params",
            lambda: wheeled_robot_plant(opt["plant_variant"], opt["plant_params"]))
    notes += [str(w.message) for w in caught if issubclass(w.category, ToolkitWarning)]
    with warnings.catch_warnings():
        # The load does not change the masses the plausibility check has just judged.
        warnings.simplefilter("ignore", ToolkitWarning)
        plant_model = plant_model.with_parameters(dict(zip(("f1", "f2", "u_h"), opt["load"])))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ToolkitWarning)
        ctrl = _model_with_option(
            "controller model", scenario, "ctrl_params",
            lambda: controller_model(opt["ctrl_model_variant"], opt["ctrl_params"]))
    if opt["ctrl_params"] != DEFAULT_OPTIONS["ctrl_params"]:
        # Table I's m < m_c is the spec's deliberate default for D̂ (§1.7); other sets warn.
        notes += [str(w.message) for w in caught if issubclass(w.category, ToolkitWarning)]
    for note in notes:
        warnings.warn(f"scenario {scenario.name}: {note}", ToolkitWarning, stacklevel=2)

    plant_values = plant_model.parameter_values()
    task_offset = ctrl.parameters["d"] if opt["task_point"] == "P_d" else 0.0
    geometry = {"r": ctrl.parameters["r"], "l": ctrl.parameters["l"], "d": task_offset}
    obstacles = avoidance_obstacles(scenario)   # grown by the footprint with keep_body_clear
    k_e, rho0 = scenario.stiffness, scenario.influence_width
    force_rates = force_rate_scale(k_e)
    force_units = {"error_scale": FORCE_ERROR_SCALE, "rate_scale": force_rates,
                   "error_units": ("N", "N", "rad"), "rate_units": ("N/s", "N/s", "rad/s")}

    start = (scenario.start[0], scenario.start[1], scenario.start[2] or 0.0)
    # a path sets its own final heading (the scenario refuses a goal heading for it)
    goal = (scenario.goal[0], scenario.goal[1], scenario.goal[2] or 0.0)
    reference = ReferenceGenerator(
        REFERENCE, scenario.reference, goal=goal, start=start,
        ramp_time=scenario.ramp_time, obstacles=obstacles,
        clearance=scenario.desired_clearance, task_offset=task_offset,
        initial_heading=scenario.start[2],
        path_rows=segment_slots(len(obstacles)) if path_capacity else None)
    heading = reference.path.start_heading if scenario.start[2] is None else scenario.start[2]

    z_outputs = ["x_task", "y_task"] if opt["task_point"] == "P_d" else ["x_axle", "y_axle"]
    plant = PlantBlock(
        PLANT, plant_model, inputs={"tau": ["tau_R", "tau_L"]},
        outputs={
            "Z": PortSpec(z_outputs + ["phi_task"], ("x", "y", "phi"),
                          "task-point pose (point P_d, or P0 with option task_point, and "
                          "heading)"),
            "wheel_rates": PortSpec(["wheel_rate_R", "wheel_rate_L"], ("R", "L"),
                                    "wheel angular rates"),
            "q": PortSpec(["x_axle", "y_axle", "phi", "theta_R", "theta_L"],
                          ("x", "y", "phi", "theta_R", "theta_L"),
                          "plant configuration: axle midpoint (x, y), heading, wheel angles"),
        },
        x0=_start_configuration(scenario, heading, opt["plant_variant"], opt["task_point"],
                                plant_values))
    if scenario.force_setpoint is not None:
        force_reference = ForceReference(FORCE_REFERENCE, "constant",
                                         setpoint=scenario.force_setpoint)
    else:
        force_reference = ForceReference(FORCE_REFERENCE, "field", obstacles=obstacles,
                                         stiffness=k_e, influence_width=rho0)
    gain_range = opt["fuzzy_range"] if fuzzy_on else 0.0
    gains = {"kp0": opt["Kp0"], "kd0": opt["Kd0"], "fuzzy_gain": gain_range}
    enn = ElmanSettings(enn_out=opt["enn_out"], n_hidden=opt["enn_hidden"],
                        learning_rate=opt["enn_learning_rate"], phi_max=opt["enn_phi_max"],
                        filter_time=opt["enn_filter_time"], enable=1.0 if enn_on else 0.0,
                        error_scale=POSITION_ERROR_SCALE, rate_scale=POSITION_RATE_SCALE)
    blocks = [
        plant, reference, force_reference,
        VirtualForceField(FORCE_FIELD, obstacles, stiffness=k_e, influence_width=rho0),
        SelectionSwitch(SWITCH, scenario.mode, scenario.selection),
        TaskErrors(ERRORS, geometry=geometry, stiffness=k_e),
        FuzzyGainScheduler(FUZZY_POSITION, error_scale=POSITION_ERROR_SCALE,
                           rate_scale=POSITION_RATE_SCALE, branch="position", **gains),
        ElmanCompensator(ENN_POSITION, replace(enn, seed=opt["enn_seed_position"]),
                         branch="position"),
        FuzzyGainScheduler(FUZZY_FORCE, branch="force", **gains, **force_units),
        ElmanCompensator(ENN_FORCE, replace(enn, seed=opt["enn_seed_force"], **force_units),
                         branch="force"),
        HybridForcePositionLaw(LAW, ctrl.D_hat, C_hat=opt["C_hat"],
                               C_hat_coefficient=ctrl.coriolis_coefficient,
                               h_hat=opt["load"], h_ff=opt["h_ff"], stiffness=k_e,
                               geometry=geometry, load_offset=ctrl.parameters["d"]),
    ]
    diagram = Diagram(_diagram_name(scenario), scenario.sample_time,
                      integrator=opt["integrator"], substeps=opt["substeps"],
                      description=f"Fig. 1 hybrid force/position control, scenario "
                      f"{scenario.name} ({scenario.mode}, {scenario.reference} reference)")
    diagram.add(*blocks)
    _wire(diagram, scenario)
    _record(diagram)
    diagram.check()

    structure = _structure(diagram, scenario)
    # The compiled step is named after its structure, not the scenario: two scenarios that
    # differ only in numbers generate the same C and share one compiled library.
    diagram.code_name = "fig1_" + hashlib.sha256(repr(structure).encode()).hexdigest()[:12]
    metadata = {
        "scenario": scenario.metadata(), "scenario_name": scenario.name,
        "controller": controller, "path": _path_points(scenario, reference),
        "robot": {k: float(plant_values[k]) for k in ("r", "l", "d")},
        "sample_time": scenario.sample_time, "plant_warnings": list(notes),
    }
    return Fig1Build(diagram, scenario, controller, structure, metadata, tuple(notes))


def _diagram_name(scenario: Scenario) -> str:
    """``fig1_<scenario>``, plus a digest of the structural options when they differ from the
    defaults, so that every structure generates its own C (and never overwrites another's)."""
    keys = ("plant_variant", "task_point", "C_hat", "h_ff", "enn_out", "enn_hidden",
            "integrator", "substeps")
    changed = {k: scenario.options[k] for k in keys if scenario.options[k] != DEFAULT_OPTIONS[k]}
    name = f"fig1_{_slug(scenario.name)}"
    if changed:
        name += "_" + hashlib.sha256(repr(sorted(changed.items())).encode()).hexdigest()[:8]
    return name


def _wire(d: Diagram, scenario: Scenario) -> None:
    """The connections of Fig. 1 (each source fans out to every block that reads it)."""
    c = d.connect
    c(f"{PLANT}.Z", f"{FORCE_FIELD}.Z", f"{ERRORS}.Z", f"{LAW}.Z")
    c(f"{PLANT}.wheel_rates", f"{ERRORS}.wheel_rates", f"{LAW}.wheel_rates")
    c(f"{REFERENCE}.Z_d", f"{ERRORS}.Z_d", f"{LAW}.Z_d")
    c(f"{REFERENCE}.Zdot_d", f"{ERRORS}.Zdot_d", f"{LAW}.Zdot_d")
    c(f"{REFERENCE}.Zddot_d", f"{LAW}.Zddot_d")
    if scenario.force_setpoint is None:
        c(f"{REFERENCE}.Z_d", f"{FORCE_REFERENCE}.Z_d")
        c(f"{REFERENCE}.Zdot_d", f"{FORCE_REFERENCE}.Zdot_d")
        c(f"{REFERENCE}.Zddot_d", f"{FORCE_REFERENCE}.Zddot_d")
    c(f"{FORCE_REFERENCE}.F_d", f"{ERRORS}.F_d", f"{LAW}.F_d")
    c(f"{FORCE_REFERENCE}.Fdot_d", f"{ERRORS}.Fdot_d", f"{LAW}.Fdot_d")
    c(f"{FORCE_REFERENCE}.Fddot_d", f"{LAW}.Fddot_d")
    c(f"{FORCE_FIELD}.F", f"{ERRORS}.F", f"{LAW}.F")
    if scenario.mode == "hybrid":
        c(f"{FORCE_FIELD}.delta", f"{SWITCH}.delta")
    if scenario.selection == "rc":
        c(f"{FORCE_FIELD}.F", f"{SWITCH}.F")
    c(f"{SWITCH}.S", f"{LAW}.S")
    c(f"{SWITCH}.Sel", f"{LAW}.Sel")
    c(f"{SWITCH}.learn_position", f"{ENN_POSITION}.learn")
    c(f"{SWITCH}.learn_force", f"{ENN_FORCE}.learn")
    for branch, fuzzy, enn in (("P", FUZZY_POSITION, ENN_POSITION), ("F", FUZZY_FORCE, ENN_FORCE)):
        c(f"{ERRORS}.e_{branch}", f"{fuzzy}.e", f"{enn}.e")
        c(f"{ERRORS}.edot_{branch}", f"{fuzzy}.edot", f"{enn}.edot")
        c(f"{fuzzy}.Kp", f"{LAW}.Kp_{branch}")
        c(f"{fuzzy}.Kd", f"{LAW}.Kd_{branch}")
        c(f"{enn}.Phi", f"{LAW}.Phi_{branch}")
    c(f"{LAW}.tau", f"{PLANT}.tau")


def _record(d: Diagram) -> None:
    """Name the signals a run records (and the outputs of the diagram's FMU) by the names the
    metrics, figures, report and Rerun layout use; their components, units and descriptions are
    the ports' (the clearance to each obstacle only where there are obstacles)."""
    for name, source in (
            ("Z", f"{PLANT}.Z"), ("Z_d", f"{REFERENCE}.Z_d"), ("Zdot", f"{ERRORS}.Zdot"),
            ("Zdot_d", f"{REFERENCE}.Zdot_d"), ("F", f"{FORCE_FIELD}.F"),
            ("F_d", f"{FORCE_REFERENCE}.F_d"), ("tau", f"{LAW}.tau"), ("S", f"{SWITCH}.S"),
            ("Phi_P", f"{ENN_POSITION}.Phi"), ("Phi_F", f"{ENN_FORCE}.Phi"),
            ("Kp_P", f"{FUZZY_POSITION}.Kp"), ("Kd_P", f"{FUZZY_POSITION}.Kd"),
            ("Kp_F", f"{FUZZY_FORCE}.Kp"), ("Kd_F", f"{FUZZY_FORCE}.Kd"), ("q", f"{PLANT}.q"),
            ("wheel_rates", f"{PLANT}.wheel_rates")):
        d.record(name, source)
    if "clearance" in d.blocks[FORCE_FIELD].outputs:
        d.record("clearance", f"{FORCE_FIELD}.clearance")


def _structure(d: Diagram, scenario: Scenario) -> tuple:
    """Everything the step Function depends on besides parameter and initial-state values (the
    path's segment tables are parameters sized by the capacity of the obstacle count, part of
    the layout)."""
    layout = tuple(
        (b, type(blk).__name__,
         tuple((n, q.width) for n, q in blk.params.items()),
         tuple((n, s.width) for n, s in blk.discrete_states.items()),
         tuple((n, s.width) for n, s in blk.continuous_states.items()))
        for b, blk in d.blocks.items())
    opt = scenario.options
    return (d.sample_time, d.integrator, d.substeps, scenario.mode, scenario.selection,
            scenario.reference, scenario.force_setpoint is None,
            opt["plant_variant"], opt["task_point"], opt["C_hat"], opt["h_ff"], opt["enn_out"],
            opt["enn_hidden"], layout, tuple(str(c) for c in d.connections))


def _path_points(scenario: Scenario, reference: ReferenceGenerator) -> list | None:
    """The planned path [[x, y], ...] [m]; the straight line for min-jerk; None for a step."""
    if reference.path is not None:
        return sample_path(reference.path, PATH_SAMPLE_SPACING).tolist()
    if scenario.reference == "minjerk":
        return [[scenario.start[0], scenario.start[1]], [scenario.goal[0], scenario.goal[1]]]
    return None


# ---------------------------------------------------------------------------------- public
def build_diagram(scenario: Scenario | str | Path, controller: str = "enn_fpd", *,
                  overrides: Mapping | None = None) -> Diagram:
    """The checked Fig. 1 :class:`Diagram` of ``scenario`` configured as ``controller``."""
    return assemble(scenario, controller, overrides).diagram


_FLAT_CACHE: "OrderedDict[tuple, FlatDiagram]" = OrderedDict()


def _flat_of(build: Fig1Build, progress: bool = False) -> FlatDiagram:
    """The flattened step of ``build``'s structure, under ``build``'s diagram name and with the
    signals it records (the copy shares the step and its compiled library with every build of
    the structure)."""
    flat = _FLAT_CACHE.get(build.structure)
    if flat is None:
        started = time.perf_counter()
        if progress:
            sys.stderr.write(f"{build.diagram.name}: flattening the diagram "
                             f"({len(build.scenario.obstacles)} obstacles)...\n")
        flat = build.diagram.flatten()
        if progress:
            sys.stderr.write(f"{build.diagram.name}: flattened in "
                             f"{time.perf_counter() - started:.1f} s, "
                             f"{flat.step.n_instructions()} instructions\n")
        _FLAT_CACHE[build.structure] = flat
        while len(_FLAT_CACHE) > FLAT_CACHE_SIZE:
            _FLAT_CACHE.popitem(last=False)
    else:
        _FLAT_CACHE.move_to_end(build.structure)
    if (flat.name, flat.description, list(flat.recorded.items())) != \
            (build.diagram.name, build.diagram.description, list(build.diagram.recorded.items())):
        # What a diagram records selects columns of the step's signals, not the step itself.
        flat = replace(flat, name=build.diagram.name, description=build.diagram.description,
                       recorded=dict(build.diagram.recorded))
    return flat


def flat_diagram(scenario: Scenario | str | Path, *, overrides: Mapping | None = None
                 ) -> FlatDiagram:
    """The flattened Fig. 1 step of ``scenario``, cached in-process per diagram structure.

    The same FlatDiagram (and so the same compiled library) serves every controller and every
    parameter-only option; its ``x0``/``p0`` are those of the first build: runs pass their own
    vectors (see :func:`run_vectors`).
    """
    return _flat_of(assemble(scenario, "enn_fpd", overrides))


def run_vectors(build: Fig1Build, flat: FlatDiagram) -> tuple[np.ndarray, np.ndarray]:
    """Initial state x0 and parameter vector p of ``build`` laid out for ``flat``."""
    return (flat.initial_state(build.initial_states()),
            flat.parameter_vector(build.parameter_values()))


@dataclass(frozen=True)
class Experiment:
    """One experiment as data for a compiled structure: ``flat`` (the step, shared by every
    experiment with the same ``structure``) and the numbers ``x0`` and ``p`` of this one.

    ``simulate(exp.flat, duration=..., x0=exp.x0, p=exp.p)`` runs it; experiments with equal
    ``structure`` differ only in ``x0`` and ``p`` and share one compiled library.
    """

    structure: tuple
    flat: FlatDiagram
    x0: np.ndarray
    p: np.ndarray
    build: Fig1Build

    def start_values(self) -> dict[str, float]:
        """``{variable name: value}`` of every parameter and initial state: what an FMU of
        this structure (``toolkit export-fmu fig1``) is given to run this experiment."""
        return {**dict(zip(self.flat.params.component_names(), map(float, self.p))),
                **dict(zip(self.flat.states.component_names(), map(float, self.x0)))}


def experiment(scenario: Scenario | str | Path, controller: str = "enn_fpd", *,
               overrides: Mapping | None = None, path_capacity: bool = False,
               progress: bool = False) -> Experiment:
    """The :class:`Experiment` of ``scenario`` (Scenario, name or TOML path) run with
    ``controller`` and option ``overrides`` (or the :class:`Fig1Build` of an earlier
    :func:`assemble`, so that a caller who checked the build first does not build twice): its
    structure key, the flattened step of that
    structure (cached in process) and its own initial state and parameter vector.

    Every number of the scenario (start pose, goal, obstacles, clearance, path segments, gains,
    learning rates, plant parameters) lands in ``x0`` or ``p``; only the structure (blocks,
    widths, number of obstacles, path-table capacity, controller configuration options) selects
    the step. ``path_capacity`` (see :func:`assemble`) makes the structure independent of how
    many obstacles the path bypasses, also beyond 8 obstacles. ``progress`` reports the
    flattening of a new structure on stderr.
    """
    if isinstance(scenario, Fig1Build):
        build = scenario
        if build.controller != check_controller(controller) or overrides:
            raise ScenarioError(f"the given build is for controller {build.controller}; "
                                "pass the scenario instead to run it with another controller "
                                "or other overrides")
    else:
        build = assemble(scenario, controller, overrides, path_capacity=path_capacity)
    flat = _flat_of(build, progress)
    x0, p = run_vectors(build, flat)
    return Experiment(build.structure, flat, x0, p, build)


def run(scenario: Scenario | str | Path | Fig1Build, controller: str, *,
        duration: float | None = None,
        overrides: dict | None = None, progress: bool = True,
        on_chunk: Callable[[SimResult], None] | None = None) -> SimResult:
    """Simulate ``scenario`` (Scenario, shipped name or TOML path) with ``controller``.

    ``duration`` [s] defaults to the scenario's; ``overrides`` are option overrides
    (``{"enn_learning_rate": 0.005}``, see :func:`with_overrides`). The task point starts at
    the scenario's start pose, at rest. ``progress`` shows a status line on stderr;
    ``on_chunk(part)`` receives each chunk of new samples (e.g. a Rerun live sink). Returns the
    :class:`SimResult` of the diagram's recorded signals (:func:`_record`), with the
    components, units and descriptions of their ports. ``scenario`` may also be the
    :class:`Fig1Build` of an earlier :func:`assemble` (built with this ``controller`` and its
    overrides), so that a caller who checked the build first does not build (and warn) twice.
    """
    exp = experiment(scenario, controller, overrides=overrides, progress=progress)
    build, flat, x0, p = exp.build, exp.flat, exp.x0, exp.p
    scen = build.scenario if duration is None else build.scenario.with_duration(duration)
    metadata = dict(build.metadata, scenario=scen.metadata())
    return simulate(flat, duration=scen.duration, x0=x0, p=p, record=flat.recorded,
                    progress=progress, on_chunk=on_chunk, metadata=metadata)


def diagram_svg(scenario: Scenario | str | Path, path: Path | str) -> Path:
    """Draw Fig. 1 for ``scenario`` from its real wiring into the SVG file ``path``."""
    return build_diagram(scenario).render_svg(path)


def connection_table(scenario: Scenario | str | Path) -> str:
    """The printable block and connection table of the Fig. 1 diagram of ``scenario``."""
    return build_diagram(scenario).connection_table()


__all__ = ["CONTROLLERS", "CONFIGURATIONS", "CONTROLLER_DESCRIPTIONS", "Fig1Build",
           "Experiment", "experiment", "assemble", "build_diagram", "flat_diagram", "run",
           "run_vectors", "diagram_svg",
           "connection_table", "check_controller", "check_options", "with_overrides"]
