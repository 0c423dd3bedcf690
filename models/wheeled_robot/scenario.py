"""Scenarios of the wheeled-robot experiments as data: TOML files, validated with clear errors.

A scenario fixes the task (mode, start, reference, obstacles, force set-point, duration) and every
assumption of the spec that a user may want to override (``[options]``). The controller (PD, FPD,
ENN_PD, ENN_FPD) is chosen separately: it is a configuration of the same Fig. 1 diagram.

File layout (see ``scenarios/E4.toml``)::

    name = "E4"
    description = "..."
    mode = "hybrid"            # position | force | hybrid
    selection = "scalar"       # scalar | rc   (hybrid mode only)
    duration = 8.0             # [s]
    sample_time = 0.001        # [s]

    [start]                    # task-point pose at t = 0
    x = 0.0                    # [m]
    y = 0.0                    # [m]
    phi_deg = "path"           # [deg], or "path": direction of the planned path's first segment

    [reference]
    kind = "path"              # step | minjerk | path
    goal = [2.0, 2.0]          # x [m], y [m]; step and minjerk also take phi [deg] third
    ramp_time = 5.0            # [s], minjerk and path

    [force]
    stiffness = 100.0          # k_e [N/m]
    influence_width = 0.30     # rho0 [m]
    desired_normal_force = 2.8284271247461903  # f_nd [N] -> rho_d = rho0 - f_nd / k_e
    # setpoint = [2.0, 2.0, 45.0]   # constant F_d (force mode): f_x [N], f_y [N], phi [deg]

    [[obstacle]]
    x = 0.6                    # centre [m]
    y = 0.65
    radius = 0.2               # [m]

    [options]                  # spec [A] items; defaults in DEFAULT_OPTIONS
    enn_learning_rate = 0.002
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from toolkit.errors import ScenarioError
from toolkit.names import did_you_mean
from toolkit.schema import Array, Document, Field, Table, read

from .body import body_radius

SCENARIO_DIR = Path(str(resources.files("toolkit.models.wheeled_robot") / "scenarios"))

MODES = ("position", "force", "hybrid")
SELECTIONS = ("scalar", "rc")
REFERENCES = ("step", "minjerk", "path")

#: The spec's overridable assumptions ([A] items) with their default values.
DEFAULT_OPTIONS: dict[str, object] = {
    "plant_variant": "derived",          # §1.5: "derived" | "paper"
    "plant_params": "consistent",        # §1.7: "consistent" | "paper_tableI" | path.toml
    "ctrl_model_variant": "paper",       # §1.7: controller's D̂ from eq. (11) ("paper") or "derived"
    "ctrl_params": "paper_tableI",       # §1.7
    "C_hat": "zero",                     # §1.5: "zero" (eq. 12) | "model"
    "h_ff": True,                        # §1.6: J^T ĥ feed-forward in the force branch
    "load": [9.2, 8.7, 2.0],             # §1.6: h = (f1 [N], f2 [N], u [N.m]) acting on the plant
    "task_point": "P_d",                 # §2.1: "P_d" (d ahead of the axle) | "P0"
    "Kp0": [3000.0, 2000.0, 1000.0],     # Table III
    "Kd0": [80.0, 60.0, 15.0],           # Table III
    "fuzzy_range": 0.3,                  # §5: K = K0 (1 + 0.3 ΔK)
    "enn_out": "per_axis",               # §4: "per_axis" | "broadcast"
    "enn_hidden": 8,                     # §4
    "enn_learning_rate": 0.002,          # §4: η
    "enn_phi_max": 0.3,                  # §4: Φ_max
    "enn_filter_time": 0.1,              # §4: τ_Φ [s]
    "enn_seed_position": 0,              # §4
    "enn_seed_force": 1,                 # §4
    "integrator": "rk4",                 # §6: plant integration per sample
    "substeps": 1,                       # §6
    "body_radius": 0.25,                 # §3.1: footprint circle about the axle midpoint [m]
    "keep_body_clear": False,            # §3.1: plan and avoid with obstacles grown by body_radius
}

#: Largest coordinate or radius a scenario may give [m]: the force field squares distances, and
#: far beyond any robot's workspace that overflows or loses every digit of a clearance.
MAX_COORDINATE = 1e6


def _coordinate(v: float) -> str | None:
    if abs(v) > MAX_COORDINATE:
        return (f"= {v:g} m is out of range: a scenario's coordinates and radii must lie within "
                f"+-{MAX_COORDINATE:g} m")
    return None


def _coordinates(v: list) -> str | None:
    return next((f"{axis} {problem}" for c, axis in zip(v[:2], "xy")
                 if (problem := _coordinate(c))), None)


def _heading(v) -> str | None:
    return None if not isinstance(v, str) or v == "path" else \
        f"must be a number [deg] or \"path\", got {v!r}"


def _length(name: str, doc: str, **kw) -> Field:
    return Field(name, float, unit="m", check=_coordinate, doc=doc, **kw)


#: The field tables of a scenario file (cross-field rules are in :func:`_parse`).
START = Table("[start]", (
    _length("x", "task point at t = 0", default=0.0),
    _length("y", "task point at t = 0", default=0.0),
    Field("phi_deg", (float, str), default="path", unit="deg", check=_heading,
          doc='heading at t = 0, or "path": the planned path\'s first segment'),
))
REFERENCE = Table("[reference]", (
    Field("kind", str, default="step", choices=REFERENCES),
    Field("goal", list, doc="[x, y] for a path, [x, y, phi_deg] for step and minjerk"),
    Field("ramp_time", float, default=5.0, min=0.0, exclusive_min=True, unit="s",
          doc="minjerk and path"),
))
FORCE = Table("[force]", (
    Field("stiffness", float, default=100.0, min=0.0, exclusive_min=True, unit="N/m",
          doc="k_e"),
    Field("influence_width", float, default=0.30, min=0.0, exclusive_min=True, unit="m",
          doc="rho0"),
    Field("desired_normal_force", float, default=2 * math.sqrt(2), unit="N",
          doc="f_nd: rho_d = rho0 - f_nd / k_e"),
    Field("setpoint", list, items=float, length=3, check=_coordinates,
          doc="constant F_d (force mode): f_x [N], f_y [N], phi [deg]"),
))
OBSTACLE = Table("[[obstacle]]", (
    _length("x", "centre", required=True),
    _length("y", "centre", required=True),
    _length("radius", "", required=True, min=0.0, exclusive_min=True),
), make=lambda **values: Obstacle(**values))   # (the class comes below)
OPTIONS = Table("[options]", tuple(
    Field(key, float if isinstance(default, float) else type(default), default=default)
    for key, default in DEFAULT_OPTIONS.items()))
SCENARIO_FILE = Table("a scenario file", (
    Field("name", str, doc="default: the file's stem"),
    Field("description", str, default=""),
    Field("mode", str, default="hybrid", choices=MODES),
    Field("selection", str, default="scalar", choices=SELECTIONS, doc="hybrid mode only"),
    Field("duration", float, required=True, min=0.0, exclusive_min=True, unit="s"),
    Field("sample_time", float, default=1e-3, min=0.0, exclusive_min=True, unit="s"),
    Field("start", START, default={}),
    Field("reference", REFERENCE, default={}),
    Field("force", FORCE, default={}),
    Field("obstacle", Array(OBSTACLE), default=[]),
    Field("options", OPTIONS, default={}, doc="the spec's [A] items"),
))


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle: centre (x, y) [m] and radius [m]."""

    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class Scenario:
    """One experiment: task definition plus the spec's assumptions (``options``)."""

    name: str
    description: str
    mode: str
    selection: str
    duration: float
    sample_time: float
    start: tuple[float, float, float | None]   # phi None = direction of the path's first segment
    reference: str
    goal: tuple[float, float, float | None]    # x [m], y [m], phi [rad]; None: path's own end
    ramp_time: float
    stiffness: float
    influence_width: float
    desired_normal_force: float
    force_setpoint: tuple[float, float, float] | None
    obstacles: tuple[Obstacle, ...]
    options: dict = field(default_factory=dict)
    source: str = ""

    @property
    def desired_clearance(self) -> float:
        """ρ_d = ρ0 − f_nd / k_e [m] (spec §3)."""
        return self.influence_width - self.desired_normal_force / self.stiffness

    @property
    def n_steps(self) -> int:
        """Number of samples in the run."""
        return int(round(self.duration / self.sample_time))

    def metadata(self) -> dict:
        """The JSON-serialisable ``scenario`` metadata of a run (see signals.METADATA_KEYS)."""
        return {
            "name": self.name, "description": self.description, "mode": self.mode,
            "selection": self.selection,
            "obstacles": [[o.x, o.y, o.radius] for o in self.obstacles],
            "influence_width": self.influence_width,
            "desired_clearance": self.desired_clearance, "start": list(self.start),
            "goal": list(self.goal), "duration": self.duration, "reference": self.reference,
            "ramp_time": self.ramp_time, "options": dict(self.options), "source": self.source,
        }

    def with_duration(self, duration: float) -> "Scenario":
        """The same scenario run for another ``duration`` [s] (e.g. shortened tests)."""
        from dataclasses import replace

        return replace(self, duration=float(duration))


def available() -> list[str]:
    """Names of the scenarios shipped with the toolkit."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``E4``) or a scenario file by path."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        shipped = SCENARIO_DIR / f"{name_or_path}.toml"
        if not shipped.is_file():
            raise ScenarioError(
                f"unknown scenario {str(name_or_path)!r}" + did_you_mean(str(name_or_path), available())
                + f"; shipped scenarios: {', '.join(available())}, or give a path to a .toml file")
        p = shipped
    return _parse(read(p, SCENARIO_FILE, error=ScenarioError))


def _numbers(value) -> bool:
    return isinstance(value, list) and all(
        isinstance(c, (int, float)) and not isinstance(c, bool) for c in value)


def _path_goal(value, where: str) -> tuple[float, float, None]:
    """The goal (x, y) of a path reference. A path ends at the heading its feasible-heading
    dynamics leave the robot with (§2.6), which no goal heading can change: one is refused
    rather than silently ignored."""
    numeric = _numbers(value) and all(math.isfinite(c) for c in value)
    if numeric and len(value) == 3:
        raise ScenarioError(
            f"{where}: reference.goal = {value!r} gives a goal heading, but kind = \"path\" ends "
            "at the heading the path leaves the robot with (the feasible heading, §2.6), not at "
            f"a chosen one; write goal = [{value[0]!r}, {value[1]!r}], or use kind = \"minjerk\" "
            "for a straight reference that ends at a heading")
    if not numeric or len(value) != 2:
        raise ScenarioError(f"{where}: field 'reference.goal' must be a list of two numbers "
                            f"[x, y] for kind = \"path\", got {value!r}")
    return _goal(value + [0.0], where)[:2] + (None,)


def _goal(value, where: str) -> tuple[float, float, float]:
    """The goal (x [m], y [m], phi [rad]) of a step or minjerk reference."""
    if not _numbers(value) or len(value) != 3:
        raise ScenarioError(f"{where}: field 'reference.goal' must be a list of three numbers "
                            f"[x, y, phi_deg], got {value!r}")
    if not all(math.isfinite(c) for c in value):
        raise ScenarioError(f"{where}: field 'reference.goal' must be finite numbers, got "
                            f"{value!r}")
    problem = _coordinates(value)
    if problem:
        raise ScenarioError(f"{where}: field 'reference.goal' {problem}")
    return float(value[0]), float(value[1]), math.radians(float(value[2]))


def _parse(doc: Document) -> Scenario:
    """The scenario of a checked file: the rules across fields (mode, reference, force)."""
    data, raw = doc.values, doc.raw
    start, ref, force = data["start"], data["reference"], data["force"]
    sphi = start["phi_deg"]
    sphi_rad = None if sphi == "path" else math.radians(sphi)

    kind = ref["kind"]
    if "goal" not in ref:
        raise doc.error(("reference",), "[reference] needs goal = "
                        + ("[x, y]" if kind == "path" else "[x, y, phi_deg]"))
    where = doc.where("reference", "goal")
    goal = _path_goal(ref["goal"], where) if kind == "path" else _goal(ref["goal"], where)
    if kind == "step" and "ramp_time" in raw.get("reference", {}):
        raise doc.error(("reference", "ramp_time"), "reference.ramp_time has no effect with "
                        "kind = \"step\" (the set-point applies at once); remove it or use "
                        "kind = \"minjerk\"")
    if sphi_rad is None and kind != "path":
        raise doc.error(("start", "phi_deg"), "start.phi_deg = \"path\" needs reference.kind = "
                        "\"path\"; give a number of degrees")

    k_e, rho0 = force["stiffness"], force["influence_width"]
    f_nd = force["desired_normal_force"]
    if not 0 <= f_nd < k_e * rho0:
        raise doc.error(("force", "desired_normal_force"), "force.desired_normal_force must lie "
                        f"in [0, k_e*rho0) = [0, {k_e * rho0:g}) N so that the desired "
                        "clearance is positive")
    setpoint = force.get("setpoint")
    if setpoint is not None:
        setpoint = (setpoint[0], setpoint[1], math.radians(setpoint[2]))
    mode = data["mode"]
    if mode == "force" and setpoint is None:
        raise doc.error((), "mode = \"force\" needs [force] setpoint = [fx, fy, phi_deg]")
    obstacles = tuple(data["obstacle"])
    if mode == "force" and not obstacles:
        # Without an obstacle the virtual force is zero everywhere: no contact to regulate.
        # Hybrid mode without obstacles is valid: S ≡ 1, pure position control.
        raise doc.error((), "mode = 'force' needs at least one [[obstacle]] to push against; "
                        "add one, or use mode = \"position\" or \"hybrid\"")
    options = {key: data["options"][key] for key in DEFAULT_OPTIONS}   # in the spec's order
    body_radius(options, doc.where("options", "body_radius"))

    return Scenario(name=str(data.get("name", doc.path.stem)), description=data["description"],
                    mode=mode, selection=data["selection"], duration=data["duration"],
                    sample_time=data["sample_time"], start=(start["x"], start["y"], sphi_rad),
                    reference=kind, goal=goal, ramp_time=ref["ramp_time"], stiffness=k_e,
                    influence_width=rho0, desired_normal_force=f_nd, force_setpoint=setpoint,
                    obstacles=obstacles, options=options, source=str(doc.path))
