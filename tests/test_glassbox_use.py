"""Glass-box FMUs taken by every command: ``toolkit.packages.resolve`` loads ``FILE.fmu`` back
as the model or diagram it was exported from, and ``toolkit cosim`` runs a glass-box FMU of a
diagram as that diagram (``glassbox = false``: its binary)."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from fmu_cases import pendulum_model, servo_diagram
from toolkit.cli import main
from toolkit.diagram import FlatDiagram
from toolkit.errors import FmiError
from toolkit.fmi.connections import load_connections, open_setup, run_master
from toolkit.fmi.cosim import DiagramParticipant, FmuParticipant
from toolkit.fmi.export import build_fmu
from toolkit.fmi.glassbox import load_glassbox
from toolkit.packages import resolve
from toolkit.result import SimResult



@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """FMI 2 and 3 FMUs of the pendulum model and of the servo diagram, and a Python file
    whose factories return the originals."""
    out = tmp_path_factory.mktemp("glassuse")
    source = out / "originals.py"
    source.write_text("from fmu_cases import pendulum_model, servo_diagram\n\n\n"
                      "def pendulum():\n    return pendulum_model()\n\n\n"
                      "def servo():\n    return servo_diagram()\n")
    built = {(kind, v): build_fmu(make(), v, out / f"{kind}{v}").path
             for kind, make in (("model", pendulum_model), ("diagram", servo_diagram))
             for v in (2, 3)}
    return out, source, built


def _simulate(target: str, out: Path, *extra: str) -> SimResult:
    assert main(["simulate", target, "--duration", "0.5", "--no-progress", "--out", str(out),
                 *extra]) == 0
    (npz,) = out.glob("*.npz")
    return SimResult.load(npz)


def _same_runs(a: SimResult, b: SimResult) -> None:
    assert np.array_equal(a.time, b.time)
    assert sorted(a.data) == sorted(b.data)
    for name in a.data:
        assert np.array_equal(a.data[name], b.data[name]), name


@pytest.mark.parametrize("kind,factory,extra", [
    ("model", "pendulum", ("--set", "tau=0.2")), ("diagram", "servo", ())])
@pytest.mark.parametrize("version", [2, 3])
def test_simulate_of_a_glassbox_fmu_equals_simulating_the_original(fmus, tmp_path, kind,
                                                                   factory, extra, version):
    out, source, built = fmus
    original = _simulate(f"{source}:{factory}", tmp_path / "original", *extra)
    loaded = _simulate(str(built[kind, version]), tmp_path / "loaded", *extra)
    _same_runs(original, loaded)


def test_resolve_names_the_thing_inside_and_refuses_a_kind_it_is_not(fmus):
    _, _, built = fmus
    found = resolve(str(built["diagram", 3]))
    assert (found.kind, found.name, found.ref) == ("diagram", "servo", str(built["diagram", 3]))
    assert resolve(str(built["model", 2]), ("model",)).build().name == "Pendulum"
    with pytest.raises(Exception, match="has no diagram 'Pendulum'"):
        resolve(str(built["model", 2]), ("diagram",))


def test_a_plain_fmu_is_refused_in_one_line_naming_toolkit_cosim(fmus, tmp_path, capsys):
    plain = tmp_path / "plain.fmu"
    with zipfile.ZipFile(fmus[2]["model", 2]) as src, zipfile.ZipFile(plain, "w") as dst:
        for item in src.infolist():
            if "org.toolkit.glassbox" not in item.filename:
                dst.writestr(item, src.read(item.filename))
    with pytest.raises(FmiError, match=r"ordinary FMU.*toolkit cosim .*plain\.fmu"):
        resolve(str(plain))
    for command in (["simulate", str(plain), "--duration", "0.1"], ["linearize", str(plain)],
                    ["sensitivity", str(plain), "--metric", "ise(theta)", "--wrt", "L",
                     "--duration", "0.1"]):
        assert main(command) == 1, command
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "ordinary FMU" in err[0] and \
            f"toolkit cosim {plain}" in err[0], err


def test_an_fmu_of_an_fmusystem_is_refused_naming_what_to_give(tmp_path, capsys):
    from toolkit.fmi.description import system_from_diagram

    path = build_fmu(system_from_diagram(servo_diagram()), 2, tmp_path).path
    with pytest.raises(FmiError, match=r"exported from an FmuSystem .*toolkit cosim"):
        resolve(str(path))
    assert main(["simulate", str(path), "--duration", "0.1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "give the command what it was built from" in err[0]


def test_sweep_of_a_glassbox_diagram_fmu_runs(fmus, tmp_path):
    _, _, built = fmus
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('duration = 0.5\n[grid]\n"kp.k" = [2.0, 4.0]\n[metrics.final]\n'
                     'reduce = "final"\nsignal = "angle"\n')
    out = tmp_path / "out"
    assert main(["sweep", str(built["diagram", 2]), str(sweep), "--workers", "0", "--out",
                 str(out)]) == 0
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [r["kp.k"] for r in rows] == [2.0, 4.0]
    finals = [r["final"] for r in rows]
    assert all(np.isfinite(finals)) and finals[0] != finals[1]


@pytest.mark.parametrize("kind", ["model", "diagram"])
def test_export_fmu_of_a_glassbox_fmu_gives_the_same_fmu(fmus, tmp_path, kind):
    _, _, built = fmus
    original = built[kind, 3]
    assert main(["export-fmu", str(original), "--fmi", "3", "--out",
                 str(tmp_path)]) == 0
    (again,) = tmp_path.glob("*.fmu")
    with zipfile.ZipFile(original) as a, zipfile.ZipFile(again) as b:
        assert a.read("modelDescription.xml") == b.read("modelDescription.xml")


def test_a_loaded_model_describes_as_the_original(fmus):
    """What ``toolkit list --check`` and ``Model.summary`` say: names, units, parameter values,
    start values, bounds and descriptions, equal to the original's."""
    _, _, built = fmus
    want = pendulum_model()
    for version in (2, 3):
        got = resolve(str(built["model", version])).build()
        assert got.summary() == want.summary()
        for table in ("parameters", "states", "inputs", "outputs"):
            assert _described(getattr(got, table)) == _described(getattr(want, table)), table


def _described(table) -> list[tuple]:
    rows = table.values() if isinstance(table, dict) else table
    return [(v.name, v.unit, v.description, v.start, v.value, v.min, v.max) for v in rows]


# ------------------------------------------------------------------ cosim: glass-box participants
def _loop(folder: Path, participant: str, name: str) -> Path:
    path = folder / name
    path.write_text('step_size = 0.01\nstop_time = 1.0\n\n[[participant]]\nname = "servo"\n'
                    + participant, encoding="utf-8")
    return path


def _cosim(path: Path) -> tuple[list, SimResult]:
    from toolkit.packages import build_diagram

    opened = open_setup(load_connections(path), build_diagram)
    return opened.participants, run_master(opened, progress=False)


@pytest.mark.parametrize("version", [2, 3])
def test_cosim_runs_a_glassbox_fmu_of_a_diagram_as_that_diagram(fmus, tmp_path, version):
    _, source, built = fmus
    fmu = built["diagram", version]
    held = '[participant.{}]\nsetpoint = 0.4\n'
    glass, got = _cosim(_loop(tmp_path, f'fmu = "{fmu}"\n' + held.format("start"), "glass.toml"))
    original, want = _cosim(_loop(tmp_path, f'diagram = "{source}:servo"\n'
                                  + held.format("inputs"), "original.toml"))
    binary, stepped = _cosim(_loop(tmp_path, f'fmu = "{fmu}"\nglassbox = false\n'
                                   + held.format("start"), "bin.toml"))
    assert isinstance(glass[0], DiagramParticipant) and glass[0].glassbox
    assert isinstance(original[0], DiagramParticipant)
    assert isinstance(binary[0], FmuParticipant)
    _same_runs(got, want)
    assert np.ptp(got.data["servo.angle"]) > 0.1
    assert sorted(stepped.data) == sorted(got.data)
    worst = max(float(np.max(np.abs(stepped.data[k] - got.data[k]))) for k in got.data)
    print(f"FMI {version}: max |binary FMU - glass-box| = {worst:.1e}")
    assert worst < 1e-12


def test_cosim_of_a_glassbox_fmu_alone_takes_its_start_values(fmus, tmp_path):
    from toolkit.fmi.connections import fmu_setup

    _, source, built = fmus
    alone = open_setup(fmu_setup(built["diagram", 3]))
    assert isinstance(alone.participants[0], DiagramParticipant)
    start = ('[participant.start]\n"setpoint" = 0.5\n"kp.k" = 2.0\n"hold.x" = 0.1\n')
    glass, got = _cosim(_loop(tmp_path, f'fmu = "{built["diagram", 3]}"\n' + start, "g.toml"))
    p = glass[0]
    assert p.u0.tolist() == [0.5] and 2.0 in p.p.tolist() and 0.1 in p.x0.tolist()
    _, stepped = _cosim(_loop(tmp_path, f'fmu = "{built["diagram", 3]}"\nglassbox = false\n'
                              + start, "b.toml"))
    assert max(float(np.max(np.abs(stepped.data[k] - got.data[k]))) for k in got.data) < 1e-12


def test_glassbox_is_a_key_of_fmu_participants_only(fmus, tmp_path):
    _, source, _ = fmus
    with pytest.raises(FmiError, match="glassbox applies to FMU participants"):
        _cosim(_loop(tmp_path, f'diagram = "{source}:servo"\nglassbox = false\n', "d.toml"))


@pytest.mark.parametrize("version", [2, 3])
def test_cosim_runs_a_glassbox_fmu_of_a_model_as_that_model(fmus, tmp_path, version):
    """The model in the diagram that steps it as its FMU does (RK4 steps of fixed_step = 1 ms
    per 10 ms macro step; Model Exchange: ``substeps``), start values by the FMU's names."""
    _, source, built = fmus
    fmu = built["model", version]
    (tmp_path / "wrapped.py").write_text(
        "from fmu_cases import pendulum_model\nfrom toolkit.fmi.glassbox import model_diagram"
        "\n\n\ndef pendulum():\n    return model_diagram(pendulum_model(), 0.01, 10)\n")
    start = '[participant.start]\ntau = 0.3\nL = 1.3\ntheta = 0.2\n'
    glass, got = _cosim(_loop(tmp_path, f'fmu = "{fmu}"\n' + start, "glass.toml"))
    original, want = _cosim(_loop(
        tmp_path, f'diagram = "{tmp_path / "wrapped.py"}:pendulum"\n[participant.inputs]\n'
        'tau = 0.3\n[participant.parameters]\n"model.L" = 1.3\n[participant.start]\n'
        '"model.x.theta" = 0.2\n', "original.toml"))
    binary, stepped = _cosim(_loop(tmp_path, f'fmu = "{fmu}"\nglassbox = false\n' + start,
                                   "bin.toml"))
    assert isinstance(glass[0], DiagramParticipant) and isinstance(binary[0], FmuParticipant)
    _same_runs(got, want)
    assert np.ptp(got.data["servo.theta_deg"]) > 1.0
    worst = max(float(np.max(np.abs(stepped.data[k] - got.data[k]))) for k in got.data)
    print(f"FMI {version} model, CS: max |binary FMU - glass-box| = {worst:.1e}")
    assert worst < 1e-9
    me = 'interface = "ME"\nsubsteps = 4\n'
    _, glass_me = _cosim(_loop(tmp_path, f'fmu = "{fmu}"\n{me}' + start, "gme.toml"))
    _, binary_me = _cosim(_loop(tmp_path, f'fmu = "{fmu}"\nglassbox = false\n{me}' + start,
                                "bme.toml"))
    worst = max(float(np.max(np.abs(binary_me.data[k] - glass_me.data[k]))) for k in glass_me.data)
    print(f"FMI {version} model, ME: max |binary FMU - glass-box| = {worst:.1e}")
    assert worst < 1e-9 and not np.array_equal(glass_me.data["servo.theta_deg"],
                                                got.data["servo.theta_deg"])


def test_toolkit_cosim_of_a_glassbox_fmu_says_how_it_ran(fmus, tmp_path, capsys):
    _, _, built = fmus
    fmu = built["diagram", 2]
    assert main(["cosim", str(fmu), "--duration", "0.5", "--no-progress", "--out",
                 str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"{fmu.stem} (fmu)" in out   # listed as any FMU participant
    assert "fmucontainer: not run: input 'setpoint'" in out   # held, as for its binary
    (npz,) = tmp_path.glob("*.npz")
    result = SimResult.load(npz)
    angle = result.data[f"{fmu.stem}.angle"]
    assert np.ptp(angle) > 0.1   # the loop moves the pendulum towards its set-point


def test_build_of_a_glassbox_model_fmu_generates_the_originals_c(fmus, tmp_path, capsys):
    _, source, built = fmus
    assert main(["build", f"{source}:pendulum", "--out", str(tmp_path / "original")]) == 0
    assert main(["build", str(built["model", 3]), "--out", str(tmp_path / "loaded")]) == 0
    (c,) = (tmp_path / "original").glob("*.c")
    assert (tmp_path / "loaded" / c.name).read_bytes() == c.read_bytes()
    capsys.readouterr()
    assert main(["build", str(built["diagram", 2])]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a diagram, not a model" in err[0]


CONTROLLER = """from toolkit.blocks.library import Gain, Inport, Outport
from toolkit.diagram import Diagram


def ctrl():
    d = Diagram("ctrl", sample_time=0.01)
    d.add(Inport("y", unit="deg"), Gain("k", -0.05), Outport("u", unit="N*m"))
    d.connect("y.y", "k.u")
    d.connect("k.y", "u.u")
    return d
"""


def test_fmucontainer_packs_a_glassbox_participants_fmu_and_agrees(fmus, tmp_path):
    from toolkit.fmi.connections import agreement, run_container
    from toolkit.packages import build_diagram

    _, _, built = fmus
    (tmp_path / "ctrl.py").write_text(CONTROLLER)
    results = {}
    for glassbox in ("true", "false"):
        path = tmp_path / f"loop_{glassbox}.toml"
        path.write_text(
            'step_size = 0.01\nstop_time = 1.0\n\n[[participant]]\nname = "ctrl"\n'
            f'diagram = "{tmp_path / "ctrl.py"}:ctrl"\n\n[[participant]]\nname = "plant"\n'
            f'fmu = "{built["model", 2]}"\nglassbox = {glassbox}\n[participant.start]\n'
            'theta = 0.5\n\n[[connection]]\nfrom = "plant:theta_deg"\nto = "ctrl:y"\n'
            '[[connection]]\nfrom = "ctrl:u"\nto = "plant:tau"\n', encoding="utf-8")
        opened = open_setup(load_connections(path), build_diagram)
        master = run_master(opened, progress=False)
        container = run_container(open_setup(load_connections(path), build_diagram),
                                  tmp_path / glassbox)
        results[glassbox] = master, container
        worst = max(agreement(master, container).values())
        print(f"glassbox = {glassbox}: max |master - fmucontainer| = {worst:.1e}")
        assert worst < 1e-9
    _same_runs(results["true"][1], results["false"][1])
    theta = results["true"][0].data["plant.theta_deg"]
    assert abs(theta[-1]) < abs(theta[0])   # the loop pulls the pendulum in


def test_gradients_of_a_glassbox_plant_agree_as_a_diagram_and_through_its_functions(tmp_path):
    """A glass-box ME plant FMU under a PI controller: run as the model it came from (a diagram
    participant) and, with glassbox = false, through the FMU's own CasADi J·v products; the
    gradient of the ISE by the gains is the same."""
    from foreign_fmus import controller_file, loop_file
    from test_cosim_gradients import GAINS, METRIC, WIRING, msd_plant
    from toolkit.fmi.export import export_fmu
    from toolkit.fmi.gradients import cosim_sensitivity
    from toolkit.packages import build_diagram

    controller_file(tmp_path)
    fmu = export_fmu(msd_plant(), fmi_version=3, out_dir=tmp_path)
    grads, costs = {}, {}
    for glassbox in ("true", "false"):
        loop = loop_file(tmp_path, fmu, extra=f'interface = "ME"\nsubsteps = 2\n'
                         f'glassbox = {glassbox}\n', name=f"loop_{glassbox}.toml",
                         stop_time=1.0, connections=WIRING)
        opened = open_setup(load_connections(loop), build_diagram)
        sens = cosim_sensitivity(opened, [METRIC], list(GAINS))
        grads[glassbox], costs[glassbox] = sens.gradient, sens.cost
    assert costs["true"].casadi_products == 0 and costs["false"].casadi_products > 0
    print(f"gradient as a diagram {grads['true']}, through the FMU's Functions {grads['false']}")
    np.testing.assert_allclose(grads["true"], grads["false"], rtol=1e-10)


def test_a_glassbox_fmu_of_a_model_with_events_is_refused_not_run_without_them(tmp_path):
    """Its glass-box Functions hold the continuous part only: running them would drop the
    events silently."""
    from toolkit import Model

    m = Model("thermo")
    T = m.state("T", start=15.0)
    on = m.discrete("on", start=1.0)
    m.der(T, 5.0 * on - 0.1 * (T - 10.0))
    m.when(T - 21.0, direction="rising", reinit={on: 0.0}, name="off")
    fmu = build_fmu(m.finalize(), 3, tmp_path).path
    with pytest.raises(FmiError, match=r"model thermo has events \(off\), which its glass-box "
                                       r"Functions do not carry"):
        load_glassbox(fmu)
    assert main(["simulate", str(fmu), "--solver", "dopri5"]) == 1


def test_the_cli_exports_a_diagram_fmu_that_loads_back_as_the_diagram(tmp_path, capsys):
    """``toolkit export-fmu`` hands the flattened diagram to the export, so the FMU's glass-box
    files hold the diagram (not only the FmuSystem made from it)."""
    script = tmp_path / "loop.py"
    script.write_text("from fmu_cases import servo_diagram\n\ndef loop():\n"
                      "    return servo_diagram()\n")
    assert main(["export-fmu", f"{script}:loop", "--fmi", "2", "--out", str(tmp_path)]) == 0
    (fmu,) = tmp_path.glob("*_fmi2.fmu")
    assert isinstance(load_glassbox(fmu), FlatDiagram)
