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
from toolkit.parameters import key_line, read_toml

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

_TOP = {"name", "description", "mode", "selection", "duration", "sample_time", "start",
        "reference", "force", "obstacle", "options"}
_START = {"x", "y", "phi_deg"}
_REF = {"kind", "goal", "ramp_time"}
_FORCE = {"stiffness", "influence_width", "desired_normal_force", "setpoint"}
_OBST = {"x", "y", "radius"}
#: Largest coordinate or radius a scenario may give [m]: the force field squares distances, and
#: far beyond any robot's workspace that overflows or loses every digit of a clearance.
MAX_COORDINATE = 1e6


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
    data, text = read_toml(p, ScenarioError)
    return _parse(data, text, p)


def _array_table_line(text: str, path: Path, table: str, i: int, key: str) -> str:
    """``file:line`` of ``key`` in the ``i``-th (0-based) ``[[table]]`` of a TOML text."""
    count, inside = -1, False
    for n, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped.startswith("["):
            inside = stripped.replace(" ", "").startswith(f"[[{table}]]")
            count += inside
            continue
        if inside and count == i and stripped.split("=", 1)[0].strip().strip('"') == key:
            return f"{path}:{n}"
    return str(path)


def _path_goal(value, where: str) -> tuple[float, float, None]:
    """The goal (x, y) of a path reference. A path ends at the heading its feasible-heading
    dynamics leave the robot with (§2.6), which no goal heading can change: one is refused
    rather than silently ignored."""
    numeric = isinstance(value, list) and all(
        isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
        for c in value)
    if numeric and len(value) == 3:
        raise ScenarioError(
            f"{where}: reference.goal = {value!r} gives a goal heading, but kind = \"path\" ends "
            "at the heading the path leaves the robot with (the feasible heading, §2.6), not at "
            f"a chosen one; write goal = [{value[0]!r}, {value[1]!r}], or use kind = \"minjerk\" "
            "for a straight reference that ends at a heading")
    if not numeric or len(value) != 2:
        raise ScenarioError(f"{where}: reference.goal must be a list of two numbers [x, y] for "
                            f"kind = \"path\", got {value!r}")
    return float(value[0]), float(value[1]), None


def _parse(data: dict, text: str, path: Path) -> Scenario:
    def at(key: str, table: str | None = None) -> str:
        line = key_line(text, key, table)
        return f"{path}:{line}" if line else str(path)

    def check_keys(table: dict, allowed: set, tname: str | None, label: str) -> None:
        for key in table:
            if key not in allowed:
                raise ScenarioError(
                    f"{at(key, tname)}: unknown key {key!r} in {label}"
                    + did_you_mean(key, allowed) + f"; allowed: {', '.join(sorted(allowed))}")

    def number(table: dict, key: str, tname: str | None, label: str, *, default=None,
               positive: bool = False, where: str | None = None, length: bool = False) -> float:
        if key not in table:
            if default is None:
                raise ScenarioError(f"{path}: {label or 'the scenario'} is missing the required key "
                                  f"{key!r}")
            return float(default)
        v = table[key]
        what = f"{label}.{key}" if label else key
        where = where or at(key, tname)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ScenarioError(f"{where}: {what} must be a finite number, got {v!r}")
        if positive and v <= 0:
            raise ScenarioError(f"{where}: {what} must be > 0, got {v!r}")
        if length:
            check_length(v, what, where)
        return float(v)

    def check_length(v: float, what: str, where: str) -> None:
        if abs(v) > MAX_COORDINATE:
            raise ScenarioError(f"{where}: {what} = {v:g} m is out of range: a scenario's "
                                f"coordinates and radii must lie within +-{MAX_COORDINATE:g} m")

    def choice(table: dict, key: str, options: tuple, default: str, tname=None) -> str:
        v = table.get(key, default)
        if v not in options:
            raise ScenarioError(f"{at(key, tname)}: {key} = {v!r} is not one of "
                                f"{', '.join(options)}" + did_you_mean(str(v), options))
        return v

    def triple(table: dict, key: str, tname: str, label: str) -> tuple[float, float, float]:
        v = table.get(key)
        if (not isinstance(v, list) or len(v) != 3
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)):
            raise ScenarioError(f"{at(key, tname)}: {label}.{key} must be a list of three numbers "
                                f"[x, y, phi_deg], got {v!r}")
        if not all(math.isfinite(c) for c in v):
            raise ScenarioError(f"{at(key, tname)}: {label}.{key} must be finite numbers, got "
                                f"{v!r}")
        for c, axis in zip(v[:2], "xy"):
            check_length(c, f"{label}.{key} {axis}", at(key, tname))
        return float(v[0]), float(v[1]), math.radians(float(v[2]))

    def table(key: str) -> dict:
        v = data.get(key, {})
        if not isinstance(v, dict):
            raise ScenarioError(f"{at(key)}: {key} must be a table [{key}]")
        return v

    check_keys(data, _TOP, None, "the scenario file")
    name = data.get("name", path.stem)
    mode = choice(data, "mode", MODES, "hybrid")
    selection = choice(data, "selection", SELECTIONS, "scalar")
    duration = number(data, "duration", None, "", positive=True)
    ts = number(data, "sample_time", None, "", default=1e-3, positive=True)

    start = table("start")
    check_keys(start, _START, "start", "[start]")
    sphi = start.get("phi_deg", "path")
    if sphi == "path":
        sphi_rad = None
    elif isinstance(sphi, (int, float)) and not isinstance(sphi, bool):
        sphi_rad = math.radians(float(sphi))
    else:
        raise ScenarioError(f"{at('phi_deg', 'start')}: start.phi_deg must be a number [deg] or "
                            f"\"path\", got {sphi!r}")
    start_pose = (number(start, "x", "start", "[start]", default=0.0, length=True),
                  number(start, "y", "start", "[start]", default=0.0, length=True), sphi_rad)

    ref = table("reference")
    check_keys(ref, _REF, "reference", "[reference]")
    kind = choice(ref, "kind", REFERENCES, "step", "reference")
    if "goal" not in ref:
        raise ScenarioError(f"{path}: [reference] needs goal = "
                            + ("[x, y]" if kind == "path" else "[x, y, phi_deg]"))
    goal = _path_goal(ref["goal"], at("goal", "reference")) if kind == "path" else \
        triple(ref, "goal", "reference", "[reference]")
    ramp = number(ref, "ramp_time", "reference", "[reference]", default=5.0, positive=True)
    if kind == "step" and "ramp_time" in ref:
        raise ScenarioError(f"{at('ramp_time', 'reference')}: reference.ramp_time has no effect "
                            "with kind = \"step\" (the set-point applies at once); remove it or "
                            "use kind = \"minjerk\"")
    if sphi_rad is None and kind != "path":
        raise ScenarioError(f"{at('phi_deg', 'start')}: start.phi_deg = \"path\" needs "
                            f"reference.kind = \"path\"; give a number of degrees")

    force = table("force")
    check_keys(force, _FORCE, "force", "[force]")
    k_e = number(force, "stiffness", "force", "[force]", default=100.0, positive=True)
    rho0 = number(force, "influence_width", "force", "[force]", default=0.30, positive=True)
    f_nd = number(force, "desired_normal_force", "force", "[force]", default=2 * math.sqrt(2))
    if not 0 <= f_nd < k_e * rho0:
        raise ScenarioError(f"{at('desired_normal_force', 'force')}: force.desired_normal_force "
                            f"must lie in [0, k_e*rho0) = [0, {k_e * rho0:g}) N so that the "
                            "desired clearance is positive")
    setpoint = triple(force, "setpoint", "force", "[force]") if "setpoint" in force else None
    if mode == "force" and setpoint is None:
        raise ScenarioError(f"{path}: mode = \"force\" needs [force] setpoint = [fx, fy, phi_deg]")

    obstacles = []
    raw_obst = data.get("obstacle", [])
    if not isinstance(raw_obst, list):
        raise ScenarioError(f"{at('obstacle')}: obstacles are written as [[obstacle]] tables")
    for i, o in enumerate(raw_obst):
        label = f"[[obstacle]] #{i + 1}"
        check_keys(o, _OBST, "obstacle", label)
        obstacles.append(Obstacle(*(
            number(o, key, "obstacle", label, positive=key == "radius", length=True,
                   where=_array_table_line(text, path, "obstacle", i, key))
            for key in ("x", "y", "radius"))))
    if mode == "force" and not obstacles:
        # Without an obstacle the virtual force is zero everywhere: no contact to regulate.
        # Hybrid mode without obstacles is valid: S ≡ 1, pure position control.
        raise ScenarioError(f"{path}: mode = 'force' needs at least one [[obstacle]] to push "
                            "against; add one, or use mode = \"position\" or \"hybrid\"")

    opts = table("options")
    options = dict(DEFAULT_OPTIONS)
    for key, value in opts.items():
        if key not in DEFAULT_OPTIONS:
            raise ScenarioError(f"{at(key, 'options')}: unknown option {key!r}"
                                + did_you_mean(key, DEFAULT_OPTIONS)
                                + f"; options: {', '.join(DEFAULT_OPTIONS)}")
        default = DEFAULT_OPTIONS[key]
        ok = (isinstance(value, type(default)) or
              (isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool)))
        if not ok:
            raise ScenarioError(f"{at(key, 'options')}: option {key} must be a "
                                f"{type(default).__name__} like {default!r}, got {value!r}")
        options[key] = float(value) if isinstance(default, float) else value
    body_radius(options, at("body_radius", "options"))

    return Scenario(name=str(name), description=str(data.get("description", "")), mode=mode,
                    selection=selection, duration=duration, sample_time=ts, start=start_pose,
                    reference=kind, goal=goal, ramp_time=ramp, stiffness=k_e,
                    influence_width=rho0, desired_normal_force=f_nd, force_setpoint=setpoint,
                    obstacles=tuple(obstacles), options=options, source=str(path))
