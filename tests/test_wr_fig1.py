"""The Fig. 1 closed loop: acceptance tests A5, A7, A8, the controller configurations, the options
and the wiring (spec §2–§7).

Compile cost dominates: each diagram structure is compiled once per session and shared (the
in-process cache of fig1 plus the module fixtures below).
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from toolkit import metrics
from toolkit.models.wheeled_robot.reproduction import metrics as wr_metrics
from toolkit.codegen import generate_c
from toolkit.errors import ScenarioError, ToolkitWarning
from toolkit.models.wheeled_robot.control import blocks as wr_blocks
from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.control.elman import layout_for
from toolkit.models.wheeled_robot.model.path import segment_slots
from toolkit.models.wheeled_robot.model.scenario import SCENARIO_DIR, Obstacle, load_scenario
from toolkit.models.wheeled_robot.model.signals import METADATA_KEYS
from toolkit.result import SignalInfo
from toolkit.simulation import simulate, simulate_python

TABLE_III_KP = np.array([3000.0, 2000.0, 1000.0])
TABLE_III_KD = np.array([80.0, 60.0, 15.0])
OBSTACLE_RUNS = [(s, c) for s in ("E3", "E4") for c in ("pd", "enn_fpd")]
#: The public signal names of a Fig. 1 run (metrics, figures, report, Rerun and CSV readers use
#: them); the diagram declares them, this only checks that they stay.
PUBLIC_SIGNALS = {"Z", "Z_d", "Zdot", "Zdot_d", "F", "F_d", "tau", "S", "Phi_P", "Phi_F", "Kp_P",
                  "Kd_P", "Kp_F", "Kd_F", "q", "wheel_rates"}


@pytest.fixture(scope="module")
def full_runs():
    """The four A8 runs (E3, E4 × PD, ENN+fuzzy), 8 s each; two compiled steps in all."""
    return {key: fig1.run(*key, progress=False) for key in OBSTACLE_RUNS}


@pytest.fixture(scope="module")
def e4_build():
    build = fig1.assemble("E4", "enn_fpd")
    return build, fig1.flat_diagram("E4")


def _jacobian(phi, r=0.3, l=0.5, d=0.2):
    c = r / l
    return np.array([[r / 2 * math.cos(phi) - c * d * math.sin(phi),
                      r / 2 * math.cos(phi) + c * d * math.sin(phi)],
                     [r / 2 * math.sin(phi) + c * d * math.cos(phi),
                      r / 2 * math.sin(phi) - c * d * math.cos(phi)],
                     [c, -c]])


# ------------------------------------------------------------------------------------- A5
def test_a5_compiled_step_equals_symbolic_step_over_3000_samples(e4_build):
    build, flat = e4_build
    assert not flat.step.has_free()
    assert flat.step.n_instructions() > 1000  # the whole loop, not a fragment
    x0, p = fig1.run_vectors(build, flat)
    compiled = simulate(flat, 3000, x0=x0, p=p, progress=False)
    symbolic = simulate_python(flat, 3000, x0=x0, p=p)  # SX evaluation of flat.step
    assert compiled.metadata["engine"] == "compiled" and symbolic.metadata["engine"] == "python"
    worst = max(np.abs(compiled[n] - symbolic[n]).max() for n in compiled.names)
    x_diff = np.abs(np.subtract(compiled.metadata["x_final"], symbolic.metadata["x_final"]))
    assert worst <= 1e-12 and x_diff.max() <= 1e-12
    # the run did something worth comparing: it learned and moved
    assert np.abs(compiled["enn_position.Phi"]).max() > 1e-6
    assert np.linalg.norm(compiled["plant.Z"][-1, :2]) > 0.05


# ------------------------------------------------------------------------------------- A7
def test_a7_same_seed_bit_identical_other_seed_differs(full_runs):
    first = full_runs[("E4", "enn_fpd")]
    again = fig1.run("E4", "enn_fpd", progress=False)
    assert first.names == again.names
    for name in first.names:
        assert np.array_equal(first[name], again[name]), name
    assert first.metadata["x_final"] == again.metadata["x_final"]
    other = fig1.run("E4", "enn_fpd", progress=False, overrides={"enn_seed_position": 3})
    assert not np.array_equal(first["Phi_P"], other["Phi_P"])
    assert not np.array_equal(first["Z"], other["Z"])


def test_a7_generated_c_is_byte_identical_between_two_builds(tmp_path):
    texts = []
    for k in range(2):
        flat = fig1.assemble("E3", "pd").diagram.flatten()  # a fresh flatten, not the cache
        texts.append(generate_c([flat.step], flat.name, tmp_path / str(k)).c_file.read_bytes())
    assert texts[0] == texts[1]


# ------------------------------------------------------------------------------------- A8
@pytest.mark.parametrize("key", OBSTACLE_RUNS, ids=lambda k: f"{k[0]}-{k[1]}")
def test_a8_obstacle_avoidance_acceptance(full_runs, key):
    result = full_runs[key]
    summary = wr_metrics.summarize(result)
    assert result.time.size == 8000 and summary["duration"] == pytest.approx(8.0)
    assert not summary["collision"]
    assert summary["rho_err"] <= 0.01, summary["rho_min"]
    assert summary["e_final_xy"] <= 0.01
    assert summary["tau_max"] <= 100.0
    assert 2 <= summary["switches"] <= 10  # it did enter the zones and came out again
    # the planned path is followed: the task point ends near the goal (2, 2)
    assert np.linalg.norm(result["Z"][-1, :2] - [2.0, 2.0]) <= 0.01


# ------------------------------------------------------------------------- state and signals
def test_state_layout_is_324_for_per_axis(e4_build):
    _, flat = e4_build
    assert flat.nx == 324
    widths = {s.name: s.width for s in flat.states}
    assert widths == {"plant.x": 7, "reference.phi_r": 1, "enn_position.w": 147,
                      "enn_position.c": 8, "enn_position.phi_filt": 3, "enn_force.w": 147,
                      "enn_force.c": 8, "enn_force.phi_filt": 3}


def test_run_records_the_diagram_signals_with_their_port_declarations(full_runs):
    result = full_runs[("E4", "pd")]
    assert set(result.names) == PUBLIC_SIGNALS | {"clearance"}
    assert result.info == fig1.build_diagram("E4", "pd").recorded_info()
    # what the ports declare, as the CSV header and the FMU outputs show it
    assert result.info["Z"] == SignalInfo(
        "Z", ("x", "y", "phi"), ("m", "m", "rad"),
        "task-point pose (point P_d, or P0 with option task_point, and heading)")
    assert result.info["Kp_F"] == SignalInfo("Kp_F", ("x", "y", "phi"), ("1/s2",) * 3,
                                             "force-branch proportional gains")
    assert result.info["S"] == SignalInfo(
        "S", ("",), ("1",), "selection switch: 1 position control, 0 force control")
    assert result.info["clearance"] == SignalInfo(
        "clearance", ("o0", "o1"), ("m", "m"),
        "clearance of the task point to each obstacle surface")
    meta = result.metadata
    assert set(METADATA_KEYS) <= set(meta)
    assert meta["scenario"] == load_scenario("E4").metadata()
    assert meta["controller"] == "pd" and meta["sample_time"] == 0.001
    assert meta["robot"] == {"r": 0.3, "l": 0.5, "d": 0.2}
    path = np.array(meta["path"])
    assert path.shape[1] == 2 and len(path) > 100
    assert np.allclose(path[0], [0, 0], atol=1e-12) and np.allclose(path[-1], [2, 2], atol=1e-12)


def test_start_state_task_point_at_start_at_rest(e4_build):
    build, flat = e4_build
    x0, p = fig1.run_vectors(build, flat)
    phi0 = math.radians(15.06)  # spec §3: the first segment of the E4 path
    plant = dict(zip(("x", "y", "phi", "theta_R", "theta_L", "dtheta_R", "dtheta_L"),
                     x0[flat.states["plant.x"].start:flat.states["plant.x"].stop]))
    assert plant["phi"] == pytest.approx(phi0, abs=1e-4)
    assert x0[flat.states["reference.phi_r"].start] == plant["phi"]
    # derived plant: (x, y) is the axle midpoint, d = 0.2 m behind the task point (0, 0)
    assert plant["x"] == pytest.approx(-0.2 * math.cos(plant["phi"]), abs=1e-15)
    assert plant["y"] == pytest.approx(-0.2 * math.sin(plant["phi"]), abs=1e-15)
    assert plant["theta_R"] == plant["theta_L"] == plant["dtheta_R"] == plant["dtheta_L"] == 0
    _, _, signals = flat.evaluate(0.0, x0, p=p)
    cols, _ = flat.signal_columns("plant.Z")
    assert np.allclose(signals[cols], [0.0, 0.0, plant["phi"]], atol=1e-15)


def test_no_obstacles_no_clearance_and_no_path():
    result = fig1.run("E1", "pd", duration=0.2, progress=False)
    assert "clearance" not in result.names and set(result.names) == PUBLIC_SIGNALS
    assert result.metadata["path"] is None


def test_on_chunk_gets_the_recorded_signals_in_pieces():
    parts = []
    result = fig1.run("E4", "fpd", duration=2.5, progress=False, on_chunk=parts.append)
    assert len(parts) >= 2 and sum(len(p) for p in parts) == 2500
    assert np.array_equal(np.concatenate([p.time for p in parts]), result.time)
    assert parts[0].info == result.info and parts[0].metadata["controller"] == "fpd"
    for name in result.names:
        assert np.array_equal(np.concatenate([p[name] for p in parts]), result[name])


# ------------------------------------------------------------------- controller configurations
def test_one_compiled_step_serves_every_controller_and_rate():
    flats = {fig1._flat_of(fig1.assemble("E4", c)) for c in fig1.CONTROLLERS}
    flats.add(fig1._flat_of(fig1.assemble("E4", "enn_fpd", {"enn_learning_rate": 0.005})))
    assert len(flats) == 1
    broadcast = fig1.flat_diagram("E4", overrides={"enn_out": "broadcast"})
    assert broadcast not in flats


@pytest.mark.parametrize("controller", fig1.CONTROLLERS)
def test_configurations_set_only_block_parameters(controller):
    values = fig1.assemble("E4", controller).parameter_values()
    fuzzy, enn = fig1.CONFIGURATIONS[controller]
    for block in ("fuzzy_position", "fuzzy_force"):
        assert values[f"{block}.fuzzy_gain"] == (0.3 if fuzzy else 0.0)
    for block in ("enn_position", "enn_force"):
        assert values[f"{block}.enable"] == (1.0 if enn else 0.0)


def test_pd_has_no_compensation_and_table_iii_gains(full_runs):
    result = full_runs[("E4", "pd")]
    assert not np.any(result["Phi_P"]) and not np.any(result["Phi_F"])
    for name, gains in (("Kp_P", TABLE_III_KP), ("Kd_P", TABLE_III_KD),
                        ("Kp_F", TABLE_III_KP), ("Kd_F", TABLE_III_KD)):
        assert np.array_equal(result[name], np.tile(gains, (len(result), 1))), name


def test_enn_fpd_learns_compensation_and_schedules_gains(full_runs):
    result = full_runs[("E4", "enn_fpd")]
    assert np.abs(result["Phi_P"][-1000:]).max() > 1e-4  # learned, and still acting
    assert np.abs(result["Phi_F"]).max() > 1e-4           # force ENN learned inside the zones
    assert not np.any(result["Phi_P"][0])                  # output layer starts at zero
    for name, gains in (("Kp_P", TABLE_III_KP), ("Kd_P", TABLE_III_KD),
                        ("Kp_F", TABLE_III_KP), ("Kd_F", TABLE_III_KD)):
        ratio = result[name] / gains
        assert np.ptp(ratio, axis=0).max() > 1e-3, name    # the gains vary ...
        assert np.all(np.abs(ratio - 1) <= 0.3 + 1e-12)    # ... inside K0 (1 ± 0.3)


def test_fpd_and_enn_pd_are_the_ablations():
    fpd = fig1.run("E4", "fpd", duration=2.0, progress=False)
    enn_pd = fig1.run("E4", "enn_pd", duration=2.0, progress=False)
    assert not np.any(fpd["Phi_P"]) and np.ptp(fpd["Kp_P"], axis=0).max() > 0
    assert np.abs(enn_pd["Phi_P"]).max() > 0
    assert np.array_equal(enn_pd["Kp_P"], np.tile(TABLE_III_KP, (len(enn_pd), 1)))


# ------------------------------------------------------------------------------ options
@pytest.mark.parametrize("task_point", ["P_d", "P0"])
def test_h_ff_false_removes_exactly_the_force_feedforward(task_point):
    """The feed-forward is Jᵀĥ with J of P_d, where the load acts, whatever the task point."""
    with_ff = fig1.run("E4", "pd", duration=3.0, progress=False,
                       overrides={"task_point": task_point})
    without = fig1.run("E4", "pd", duration=3.0, progress=False,
                       overrides={"h_ff": False, "task_point": task_point})
    first_in_zone = int(np.flatnonzero(with_ff["S"][:, 0] == 0)[0])
    assert first_in_zone > 100
    # identical until the force branch takes over ...
    assert np.array_equal(with_ff["tau"][:first_in_zone], without["tau"][:first_in_zone])
    # ... where the difference is J(φ)ᵀĥ with ĥ = h = (9.2, 8.7, 2)
    phi = with_ff["Z"][first_in_zone, 2]
    expected = _jacobian(phi).T @ np.array([9.2, 8.7, 2.0])
    difference = with_ff["tau"][first_in_zone] - without["tau"][first_in_zone]
    assert difference == pytest.approx(expected, abs=1e-9)


def test_load_zero_changes_the_plant_and_the_estimate():
    build = fig1.assemble("E4", "pd", {"load": [0.0, 0.0, 0.0]})
    values = build.parameter_values()
    assert [float(values[f"plant.{n}"][0]) for n in ("f1", "f2", "u_h")] == [0.0, 0.0, 0.0]
    assert np.array_equal(values["law.h_hat"], [0.0, 0.0, 0.0])
    loaded = fig1.run("E4", "pd", duration=1.0, progress=False)
    free = fig1.run("E4", "pd", duration=1.0, progress=False, overrides={"load": [0, 0, 0]})
    assert np.abs(loaded["Z"] - free["Z"]).max() > 1e-6


def test_enn_out_broadcast_gives_129_weight_networks():
    flat = fig1.flat_diagram("E4", overrides={"enn_out": "broadcast"})
    assert flat.states["enn_position.w"].width == flat.states["enn_force.w"].width == 129
    assert flat.states["enn_position.phi_filt"].width == 1
    assert flat.nx == 324 - 2 * (147 - 129) - 2 * 2


def test_seeds_give_the_documented_start_weights():
    states = fig1.assemble("E4", "enn_fpd", {"enn_seed_position": 4,
                                              "enn_seed_force": 9}).initial_states()
    layout = layout_for("per_axis")
    assert np.array_equal(states["enn_position.w"], layout.initial_weights(4))
    assert np.array_equal(states["enn_force.w"], layout.initial_weights(9))
    default = fig1.assemble("E4", "enn_fpd").initial_states()
    assert np.array_equal(default["enn_position.w"], layout.initial_weights(0))
    assert np.array_equal(default["enn_force.w"], layout.initial_weights(1))


def test_parameter_options_reach_their_blocks():
    values = fig1.assemble("E4", "enn_fpd", {
        "Kp0": [100.0, 200.0, 300.0], "Kd0": [1.0, 2.0, 3.0], "fuzzy_range": 0.1,
        "enn_learning_rate": 0.005, "enn_phi_max": 0.2, "enn_filter_time": 0.05,
        "ctrl_model_variant": "derived", "plant_params": "consistent"}).parameter_values()
    for block in ("fuzzy_position", "fuzzy_force"):
        assert np.array_equal(values[f"{block}.K_P0"], [100.0, 200.0, 300.0])
        assert np.array_equal(values[f"{block}.K_D0"], [1.0, 2.0, 3.0])
        assert values[f"{block}.fuzzy_gain"] == 0.1
    for block in ("enn_position", "enn_force"):
        assert (values[f"{block}.eta"], values[f"{block}.phi_max"],
                values[f"{block}.tau_phi"]) == (0.005, 0.2, 0.05)
    # derived controller model with Table I values: D11 = 1.282925, D12 = -1.077075 (§1.5)
    assert values["law.D_hat"] == pytest.approx([1.282925, -1.077075, -1.077075, 1.282925],
                                                abs=1e-6)
    default = fig1.assemble("E4", "enn_fpd").parameter_values()
    assert default["law.D_hat"] == pytest.approx([1.299197, -1.093347, -1.093347, 1.299197],
                                                 abs=1e-6)
    model = fig1.assemble("E4", "pd", {"C_hat": "model"}).parameter_values()
    assert model["law.C_hat_coefficient"] == pytest.approx(0.013608, abs=1e-6)


def test_gain_options_take_effect_in_a_run():
    result = fig1.run("E4", "pd", duration=0.5, progress=False,
                      overrides={"Kp0": [1500.0, 1500.0, 800.0]})
    assert np.array_equal(result["Kp_P"], np.tile([1500.0, 1500.0, 800.0], (500, 1)))
    narrow = fig1.run("E4", "fpd", duration=2.0, progress=False, overrides={"fuzzy_range": 0.1})
    ratio = narrow["Kp_P"] / TABLE_III_KP
    assert 0 < np.abs(ratio - 1).max() <= 0.1 + 1e-12


def test_paper_plant_params_warn_and_change_the_mass():
    with pytest.warns(ToolkitWarning, match="m = 0.13 kg < m_c = 0.5 kg"):
        values = fig1.assemble("E4", "pd", {"plant_params": "paper_tableI"}).parameter_values()
    assert values["plant.m"][0] == 0.13


def test_paper_plant_variant_starts_with_the_task_point_at_the_start():
    build = fig1.assemble("E4", "pd", {"plant_variant": "paper"})
    flat = build.diagram.flatten()
    x0, p = fig1.run_vectors(build, flat)
    assert x0[0] == 0.0 and x0[1] == 0.0  # the paper plant's (x, y) is P_d itself
    _, _, signals = flat.evaluate(0.0, x0, p=p)
    z, _ = flat.signal_columns("plant.Z")
    q, _ = flat.signal_columns("plant.q")
    assert np.allclose(signals[z][:2], [0.0, 0.0], atol=1e-15)
    assert np.allclose(signals[q][:2], -0.2 * np.array([math.cos(x0[2]), math.sin(x0[2])]),
                       atol=1e-15)


def test_integrator_options_shape_the_step():
    flat = fig1.assemble("E3", "pd", {"integrator": "euler", "substeps": 2}).diagram.flatten()
    assert (flat.integrator, flat.substeps) == ("euler", 2)


def test_task_point_p0_controls_the_axle_midpoint():
    result = fig1.run("E1", "pd", duration=0.5, progress=False, overrides={"task_point": "P0"})
    assert np.array_equal(result["Z"], result["q"][:, :3])
    values = fig1.assemble("E1", "pd", {"task_point": "P0"}).parameter_values()
    assert values["errors.d"] == values["law.d"] == 0.0


# ------------------------------------------------------------------------------- errors
def test_unknown_controller_suggests_the_closest():
    with pytest.raises(ScenarioError, match=r"unknown controller 'enn_fdp' \(did you mean "
                                            r"'enn_fpd'\?\); choose one of pd, fpd"):
        fig1.run("E4", "enn_fdp")
    assert fig1.check_controller("ENN-FPD") == "enn_fpd"


@pytest.mark.parametrize("overrides, message", [
    ({"enn_lerning_rate": 0.1}, r"override 'enn_lerning_rate' is not a scenario option "
                                r"\(did you mean 'enn_learning_rate'\?\)"),
    ({"enn_out": "both"}, r"override enn_out = 'both' is not one of per_axis, broadcast"),
    ({"h_ff": 1}, r"override h_ff must be true or false, got 1"),
    ({"Kp0": [1.0, 2.0]}, r"override Kp0 must be three numbers >= 0"),
    ({"fuzzy_range": 1.5}, r"override fuzzy_range must be a number >= 0 and < 1, got 1.5"),
    ({"substeps": 0}, r"override substeps must be an integer >= 1, got 0"),
    ({"enn_learning_rate": "fast"}, r"override enn_learning_rate must be a number >= 0"),
    ({"plant_params": "paper_table1"}, r"option plant_params = 'paper_table1' \(plant\).*"
                                       r"did you mean 'paper_tableI'"),
])
def test_bad_overrides_name_the_option(overrides, message):
    with pytest.raises(ScenarioError, match=message):
        fig1.assemble("E4", "pd", overrides)


def test_bad_option_in_a_scenario_file_names_file_and_line(tmp_path):
    text = (SCENARIO_DIR / "E3.toml").read_text() + "\n[options]\nfuzzy_range = 2.0\n"
    path = tmp_path / "wide.toml"
    path.write_text(text)
    line = text.splitlines().index("fuzzy_range = 2.0") + 1
    with pytest.raises(ScenarioError, match=rf"wide.toml:{line}: option fuzzy_range must be a "
                                            r"number >= 0 and < 1, got 2.0"):
        fig1.run(path, "pd")


def test_structural_combinations_that_cannot_work_are_refused():
    with pytest.raises(ScenarioError, match=r"selection 'rc' needs mode 'hybrid', not "
                                            r"'position'"):
        fig1.assemble("E1", "pd", {"selection": "rc"})


# ------------------------------------------------------------------------------- wiring
def test_connection_table_shows_the_fig1_wiring():
    table = fig1.connection_table("E4")
    assert table.startswith("diagram fig1_E4 (sample time 0.001 s, rk4 x 1): 11 blocks, "
                            "40 connections")
    rows = {tuple(line.split()[:2]) for line in table.splitlines() if "->" in line}
    for wire in [("plant.Z", "force_field.Z"), ("plant.Z", "errors.Z"), ("plant.Z", "law.Z"),
                 ("reference.Z_d", "force_reference.Z_d"), ("force_field.delta", "switch.delta"),
                 ("switch.S", "law.S"), ("switch.learn_force", "enn_force.learn"),
                 ("errors.e_P", "fuzzy_position.e"), ("errors.e_F", "enn_force.e"),
                 ("fuzzy_force.Kd", "law.Kd_F"), ("enn_position.Phi", "law.Phi_P"),
                 ("law.tau", "plant.tau")]:
        assert wire in rows, wire
    assert ("force_field.F", "switch.F") not in rows  # scalar S needs no contact normal
    rc_rows = {tuple(line.split()[:2]) for line in fig1.connection_table("E3rc").splitlines()
               if "->" in line}
    assert ("force_field.F", "switch.F") in rc_rows
    position_only = fig1.connection_table("E1")
    assert "switch.delta" not in position_only and "clearance" not in position_only


def test_diagram_svg_draws_every_wire(tmp_path):
    svg = fig1.diagram_svg("E4", tmp_path / "fig1.svg")
    text = svg.read_text()
    assert text.startswith("<svg") or text.startswith("<?xml")
    for title in ("plant.Z -&gt; force_field.Z", "law.tau -&gt; plant.tau",
                  "switch.S -&gt; law.S"):
        assert f"<title>{title}</title>" in text
    assert text.count("<title>") >= 40 + 1


def test_axle_task_point_follows_the_path_tangent():
    """With task_point P0 (d = 0) the heading reference is the planned path's tangent."""
    result = fig1.run("E3", "pd", progress=False, overrides={"task_point": "P0"})
    z_d, zdot_d = result["Z_d"], result["Zdot_d"]
    moving = np.hypot(zdot_d[:, 0], zdot_d[:, 1]) > 1e-3
    tangent = np.arctan2(zdot_d[moving, 1], zdot_d[moving, 0])
    assert np.max(np.abs(np.angle(np.exp(1j * (z_d[moving, 2] - tangent))))) < 1e-9
    assert "phi_r" not in " ".join(fig1.flat_diagram("E3", overrides={"task_point": "P0"})
                                   .states.names())
    assert result["clearance"].min() > 0.25  # no collision, clearance near ρ_d = 0.2717 m


def test_hybrid_scenario_without_obstacles_runs_as_pure_position_control(tmp_path):
    # E3 with its obstacle deleted: a valid file; no zone, so S ≡ 1 and the path is straight.
    text = (SCENARIO_DIR / "E3.toml").read_text()
    text = text[:text.index("[[obstacle]]")].replace('name = "E3"', 'name = "E3free"')
    path = tmp_path / "E3free.toml"
    path.write_text(text)
    scenario = load_scenario(path)
    assert scenario.mode == "hybrid" and scenario.obstacles == ()
    result = fig1.run(path, "pd", duration=6.0, progress=False)
    assert "clearance" not in result
    assert np.all(result["S"] == 1.0) and wr_metrics.switch_count(result) == 0
    assert np.all(result["F"][:, :2] == 0.0)
    z = result["Z"]
    assert np.max(np.abs(z[:, 0] - z[:, 1])) < 5e-3      # along the diagonal to (2, 2)
    # PD with the uncompensated load
    assert metrics.final_position_error(result, "Z", "Z_d") < 5e-3


def test_scenario_names_with_odd_characters_make_legal_diagram_names(tmp_path):
    text = (SCENARIO_DIR / "E3.toml").read_text().replace('name = "E3"', 'name = "my  E3__copy_"')
    path = tmp_path / "odd.toml"
    path.write_text(text)
    result = fig1.run(path, "pd", duration=0.01, progress=False)
    assert result.metadata["diagram"] == "fig1_my_E3_copy"


# ------------------------------------------------------------------ path-table capacity
def _three_obstacles(third, name):
    """E4 with a third obstacle: off the route (a 5-segment path) or in the way (7 segments)."""
    e4 = load_scenario("E4")
    return replace(e4, name=name, obstacles=e4.obstacles + (Obstacle(*third),))


def test_placements_of_as_many_obstacles_share_one_compiled_step(tmp_path):
    """Two three-obstacle placements whose paths have 5 and 7 segments are one structure: one
    code name, one flattened step in the process and byte-identical C (the compile cache is
    keyed by the C source's bytes), so the second placement builds nothing."""
    aside, in_the_way = (_three_obstacles((1.5, 0.3, 0.1), "aside"),
                         _three_obstacles((1.85, 1.62, 0.05), "in_the_way"))
    builds = [fig1.assemble(s, "pd") for s in (aside, in_the_way)]
    assert [len(b.diagram.blocks["reference"].path.segments) for b in builds] == [5, 7]
    assert builds[0].structure == builds[1].structure
    assert builds[0].diagram.code_name == builds[1].diagram.code_name
    assert builds[0].diagram.blocks["reference"].path_rows == segment_slots(3) == (4, 3)
    fig1._FLAT_CACHE.clear()
    assert fig1.experiment(aside, "pd").flat.step is fig1.experiment(in_the_way, "pd").flat.step
    texts = [generate_c([b.diagram.flatten().step], b.diagram.code_name, tmp_path / str(k))
             .c_file.read_bytes() for k, b in enumerate(builds)]
    assert texts[0] == texts[1]


def test_padding_rows_of_the_path_tables_leave_a_run_unchanged(monkeypatch):
    """The 5-segment path in tables for every path around 3 obstacles (4 lines, 3 arcs) runs
    bit for bit as in tables of exactly its 3 lines and 2 arcs."""
    aside = _three_obstacles((1.5, 0.3, 0.1), "aside")
    padded = fig1.experiment(aside, "enn_fpd")
    assert padded.build.diagram.blocks["reference"].path_rows == (4, 3)
    monkeypatch.setattr(wr_blocks, "table_rows", lambda path, n: (3, 2))
    tight = fig1.experiment(replace(aside, name="aside_tight"), "enn_fpd")
    assert tight.build.diagram.blocks["reference"].path_rows == (3, 2)
    assert tight.structure != padded.structure
    runs = [simulate(exp.flat, 6000, x0=exp.x0, p=exp.p, progress=False)
            for exp in (tight, padded)]
    assert runs[0]["force_field.F"][:, :2].any()   # the run meets the obstacles' fields
    assert all(np.array_equal(runs[0][n], runs[1][n]) for n in runs[0].names)
    assert runs[0].metadata["x_final"] == runs[1].metadata["x_final"]
