"""SSP 1.0 in and out: ``toolkit export-ssp`` writes a connection file as a standard .ssp
(schema-valid, read by FMPy and pyssp-standard), ``toolkit cosim SYSTEM.ssp`` runs one (ours, or
one written by hand), with the results of the connection file."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from foreign_fmus import SAMPLE_TIME, controller_file, line_of
from toolkit.cli import main
from toolkit.errors import FmiError
from toolkit.fmi.connections import load_connections, open_setup, run_master
from toolkit.fmi.ssp import load_ssp, ssp_diagrams
from toolkit.packages import build_diagram

DATA = Path(__file__).parent / "data"
#: The values the loop file sets: one FMU parameter, one diagram parameter.
STIFFNESS, KP = 5.0, 12.0


def loop_toml(folder: Path, plant: Path, name: str = "loop.toml") -> Path:
    text = (f'description = "our plant FMU under the PI diagram"\n'
            f"step_size = {SAMPLE_TIME!r}\nstop_time = 1.0\n\n"
            f'[[participant]]\nname = "plant"\nfmu = "{plant.name}"\n'
            f"[participant.start]\nk = {STIFFNESS!r}\n\n"
            f'[[participant]]\nname = "ctrl"\ndiagram = "pi.py:pi_controller"\n'
            f'[participant.parameters]\n"kp.k" = {KP!r}\n\n'
            '[[connection]]\nfrom = "plant:x"\nto = "ctrl:x"\n\n'
            '[[connection]]\nfrom = "plant:v"\nto = "ctrl:v"\n\n'
            '[[connection]]\nfrom = "ctrl:F"\nto = "plant:F"\n')
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


PLANT_FILE = '''
from toolkit.model import Model


def msd():
    """The mass-spring-damper with its position and velocity as outputs."""
    m = Model("MsdOutputs")
    mass = m.parameter("m", 1.0, unit="kg", min=0.0)
    k = m.parameter("k", 4.0, unit="N/m")
    c = m.parameter("c", 0.5, unit="N.s/m")
    x, v = m.state("x_state", start=0.2, unit="m"), m.state("v_state", unit="m/s")
    F = m.input("F", unit="N")
    m.der(x, v)
    m.der(v, (F - k * x - c * v) / mass)
    m.output("x", x, unit="m")
    m.output("v", v, unit="m/s")
    return m.finalize()
'''


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("ssp")
    controller_file(path)
    (path / "plant.py").write_text(PLANT_FILE, encoding="utf-8")
    assert main(["export-fmu", f"{path / 'plant.py'}:msd", "--fmi", "2", "--out", str(path),
                 "--fixed-step", repr(SAMPLE_TIME)]) == 0
    plant = next(path.glob("*_fmi2.fmu"))
    loop_toml(path, plant)
    return path


@pytest.fixture(scope="module")
def exported(folder):
    assert main(["export-ssp", str(folder / "loop.toml"), "--out", str(folder)]) == 0
    return folder / "loop.ssp"


def run_of(setup, finder):
    return run_master(open_setup(setup, finder), progress=False)


def test_round_trip_equals_the_connection_file(folder, exported):
    direct = run_of(load_connections(folder / "loop.toml"), build_diagram)
    setup = load_ssp(exported)
    via_ssp = run_of(setup, ssp_diagrams(setup))
    assert direct.names == via_ssp.names
    for name in direct.names:
        assert np.array_equal(direct[name], via_ssp[name]), name
    assert np.array_equal(direct.time, via_ssp.time)


def _schema(name: str):
    from lxml import etree
    import pyssp_standard

    return etree.XMLSchema(etree.parse(str(Path(pyssp_standard.__file__).parent / "resources"
                                           / name)))


def test_the_ssd_and_ssv_validate_against_the_ssp_1_0_schemas(exported):
    from lxml import etree

    with zipfile.ZipFile(exported) as zf:
        assert sorted(zf.namelist()) == ["SystemStructure.ssd", "resources/ctrl.fmu",
                                         "resources/parameters.ssv", "resources/plant.fmu"]
        for member, xsd in (("SystemStructure.ssd", "SystemStructureDescription.xsd"),
                            ("resources/parameters.ssv", "SystemStructureParameterValues.xsd")):
            schema = _schema(xsd)
            document = etree.fromstring(zf.read(member))
            assert schema.validate(document), (member, str(schema.error_log))


def test_pyssp_standard_parses_it(exported):
    from pyssp_standard.ssp import SSP

    with SSP(exported, mode="r") as ssp:
        ssd = ssp.system_structure
        with ssd:
            names = sorted(c.name for c in ssd.system.elements)
            connections = sorted((c.start_element, c.start_connector, c.end_element,
                                  c.end_connector) for c in ssd.system.connections)
            assert ssd.default_experiment.stop_time == 1.0
        parameters = {}
        for ssv in ssp.ssv:
            with ssv:
                parameters.update({p["name"]: p["type_name"] for p in ssv.parameters})
    assert names == ["ctrl", "plant"]
    assert connections == [("ctrl", "F", "plant", "F"), ("plant", "v", "ctrl", "v"),
                           ("plant", "x", "ctrl", "x")]
    assert parameters == {"ctrl.kp.k": "Real", "plant.k": "Real"}


#: FMPy's SSP master against ours on the loop, measured: FMPy steps every FMU and then copies
#: the outputs (Jacobi: the controller sees the plant one macro step late) and starts every
#: connector at 0 (its first controller step sees x = 0); ours orders by feedthrough
#: (the controller sees x_k). Max |FMPy - ours|: x 7.1e-4 m (of 0.46), v 2.0e-3 m/s (of 0.41),
#: F 9.6e-3 N (of 3.6) after the first 5 samples, 2.4 N at t = 0 (the zero start).
FMPY_TOLERANCE = {"plant.x": 2e-3, "plant.v": 5e-3, "ctrl.F": 3e-2}


def test_fmpy_simulates_it_like_our_master_once_given_the_parameter_set(exported):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd, read_ssv

    setup = load_ssp(exported)
    ours = run_of(setup, ssp_diagrams(setup))
    # FMPy reads the binding of resources/parameters.ssv ...
    bindings = read_ssd(str(exported)).system.parameterBindings
    assert [b.source for b in bindings] == ["resources/parameters.ssv"]
    # ... but its simulate_ssp applies only the parameter_set it is given: without it the run
    # has the FMUs' defaults (k = 4, kp = 20), far from ours.
    ignored = simulate_ssp(str(exported), stop_time=1.0, step_size=SAMPLE_TIME)
    assert np.abs(ignored["plant.x"][:1000] - ours["plant.x"].ravel()).max() > 0.05
    given = simulate_ssp(str(exported), stop_time=1.0, step_size=SAMPLE_TIME,
                         parameter_set=read_ssv(str(exported), resource="resources/parameters.ssv"))
    assert len(given) == len(ours.time)
    for name, tolerance in FMPY_TOLERANCE.items():
        difference = np.abs(given[name] - ours[name].ravel())[5:]
        assert difference.max() < tolerance, (name, difference.max())


def pack(folder: Path, fixture: Path, fmus: dict[str, Path], name: str) -> Path:
    """An .ssp of the files of ``fixture`` (an SSD written by hand, .ssv, .ssm) and ``fmus``
    (archive member -> file)."""
    path = folder / name
    with zipfile.ZipFile(path, "w") as zf:
        for f in sorted(fixture.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(fixture).as_posix())
        for member, f in fmus.items():
            zf.write(f, member)
    return path


@pytest.fixture(scope="module")
def handwritten(folder):
    assert main(["export-fmu", f"{folder / 'pi.py'}:pi_controller", "--fmi", "2", "--out",
                 str(folder), "--identifier", "pi"]) == 0
    plant = next(folder.glob("MsdOutputs_fmi2.fmu"))
    return pack(folder, DATA / "ssp_handwritten", {"resources/plant.fmu": plant,
                                                   "resources/pi.fmu": folder / "pi_fmi2.fmu"},
                "handwritten.ssp")


def test_an_ssp_written_by_hand_runs_with_the_connection_files_results(folder, handwritten):
    setup = load_ssp(handwritten)
    # the nested system is flattened, the .ssv mapped by the .ssm (0.005 kN/m -> 5 N/m), the
    # inline binding's prefix applied, the macro step taken from the FMUs
    assert [p.name for p in setup.participants] == ["plant", "control_pi"]
    assert dict(setup.participants[0].start) == {"k": pytest.approx(STIFFNESS)}
    assert dict(setup.participants[1].start) == {"kp.k": KP}
    assert (setup.step_size, setup.stop_time) == (SAMPLE_TIME, 1.0)
    assert [(c.source, c.target) for c in setup.connections] == [
        (("plant", "x"), ("control_pi", "x")), (("plant", "v"), ("control_pi", "v")),
        (("control_pi", "F"), ("plant", "F"))]
    hand = run_of(setup, ssp_diagrams(setup))
    direct = run_of(load_connections(folder / "loop.toml"), build_diagram)
    for ours, theirs in (("plant.x", "plant.x"), ("plant.v", "plant.v"),
                         ("ctrl.F", "control_pi.F")):
        # the controller as its FMU, not as the diagram: the same operations in C compiled
        # apart, measured equal to round-off
        assert np.abs(direct[ours] - hand[theirs]).max() < 1e-12, ours


def test_cosim_runs_an_ssp_from_the_command_line(folder, exported, capsys, tmp_path):
    assert main(["cosim", str(exported), "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "loop.ssp: plant (" in out and "ctrl (compiled)" in out
    assert "fmucontainer: not run" in out
    assert (tmp_path / "loop_cosim.csv").is_file()


PLANT_X = '<ssd:Connector name="x" kind="output"><ssc:Real unit="m"/></ssd:Connector>'
X_LINK = ('<ssd:Connection startElement="plant" startConnector="x" endElement="control" '
          'endConnector="x"/>')


@pytest.mark.parametrize("old, new, needle, pattern", [
    ('source="resources/pi.fmu"', 'source="resources/pi.ssp" type="application/x-ssp-definition"',
     'name="pi"', r"component 'pi' is of type 'application/x-ssp-definition'; only FMUs "
                  r"\(application/x-fmu-sharedlibrary\) are supported, not nested SSPs"),
    (PLANT_X, PLANT_X.replace('<ssc:Real unit="m"/>', "<ssc:Integer/>"), PLANT_X[:30],
     r"connector 'x' is of type Integer; the master exchanges Real values only"),
    ('<ssd:Connector name="x" kind="input"><ssc:Real unit="m"/>',
     '<ssd:Connector name="x" kind="input"><ssc:Real unit="mm"/>', 'startConnector="x" endElement="pi"',
     r"connection x -> pi\.x joins unit 'mm' to unit 'm'; the master does not convert units"),
    ('source="resources/plant.fmu"', 'source="../plant.fmu"', 'name="plant"',
     r"<Component name='plant'> source='\.\./plant\.fmu' leaves the archive"),
    ('source="resources/plant.fmu"', 'source="https://example.org/plant.fmu"', 'name="plant"',
     r"only files inside the archive"),
    (X_LINK, X_LINK[:-2] + '><ssc:LinearTransformation factor="2.0"/></ssd:Connection>',
     X_LINK[:40], r"connection plant\.x -> control\.x has a transformation; the master copies "
                  r"values unchanged"),
    (X_LINK, X_LINK.replace('endConnector="x"', 'endConnector="xx"'), X_LINK[:40],
     r"connection plant\.x -> control\.xx: control\.xx is not a declared connector"),
    (X_LINK, X_LINK.replace('startConnector="x"', 'startConnector="F"'), X_LINK[:40],
     r"connector 'F' is of kind 'input'; a connection goes from an output to an input"),
    ('source="resources/plant.ssv"', 'source="resources/nothing.ssv"', "nothing.ssv",
     r"names 'resources/nothing\.ssv', which the archive does not contain"),
    ('<ssv:Real value="12.0"/>', '<ssv:String value="twelve"/>', 'name="kp.k"',
     r"parameter 'kp\.k' is of type String; the master takes Real, Integer and Boolean"),
    ('<ssd:Component name="pi"', '<ssd:SignalDictionaryReference name="bus" dictionary="d"/>\n'
     '          <ssd:Component name="pi"', 'name="bus"',
     r"<SignalDictionaryReference name='bus'>: a SignalDictionaryReference is not supported in "
     r"a co-simulation \(components and systems only\)"),
], ids=["nested-ssp", "integer-connector", "unit-mismatch", "outside-archive", "url-source",
        "transformation", "unknown-connector", "input-as-source", "missing-ssv",
        "string-parameter", "signal-dictionary"])
def test_what_we_do_not_support_is_refused_in_one_line(folder, handwritten, tmp_path, old, new,
                                                       needle, pattern):
    path = variant(tmp_path, handwritten, {"SystemStructure.ssd": {old: new}})
    ssd = tmp_path / "fixture" / "SystemStructure.ssd"
    with pytest.raises(FmiError, match=pattern) as info:
        setup = load_ssp(path)
        open_setup(setup, ssp_diagrams(setup))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}:SystemStructure.ssd:{line_of(ssd, needle)}: "), message


def test_an_archive_without_an_ssd_and_the_cli_say_so_in_one_line(tmp_path, capsys):
    path = tmp_path / "empty.ssp"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("resources/readme.txt", "no system here")
    assert main(["cosim", str(path), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"{path}: the archive has no SystemStructure.ssd at its top level")
    assert "\n" not in err and "Traceback" not in err
    (tmp_path / "text.ssp").write_text("not a zip")
    with pytest.raises(FmiError, match=r"text\.ssp is not an SSP \(not a zip archive\)"):
        load_ssp(tmp_path / "text.ssp")


def variant(tmp_path: Path, handwritten: Path, edits: dict[str, dict[str, str]]) -> Path:
    """The hand-written SSP with ``edits`` ({file of the fixture: {old: new}}) applied."""
    fixture = tmp_path / "fixture"
    shutil.copytree(DATA / "ssp_handwritten", fixture)
    for name, replacements in edits.items():
        text = (fixture / name).read_text(encoding="utf-8")
        for old, new in replacements.items():
            assert old in text, old
            text = text.replace(old, new, 1)
        (fixture / name).write_text(text, encoding="utf-8")
    with zipfile.ZipFile(handwritten) as zf:
        fmus = {m: tmp_path / Path(m).name for m in zf.namelist() if m.endswith(".fmu")}
        for member, f in fmus.items():
            f.write_bytes(zf.read(member))
    return pack(tmp_path, fixture, fmus, "variant.ssp")


UNITS = {"SystemStructure.ssd": {'<ssd:ParameterMapping source="resources/plant.ssm"/>': "",
                                 'implementation="CoSimulation"': 'implementation="ModelExchange"'},
         "resources/plant.ssv": {'name="stiffness_kN"><ssv:Real value="0.005"/>':
                                 'name="k"><ssv:Real value="0.005" unit="kN/m"/>'}}


def test_a_value_in_another_unit_is_converted_to_the_connectors(handwritten, tmp_path):
    setup = load_ssp(variant(tmp_path, handwritten, UNITS))
    plant = setup.participants[0]
    assert plant.start == {"k": pytest.approx(STIFFNESS, rel=1e-15)}
    assert plant.interface == "ME"


def test_a_value_in_a_unit_that_does_not_convert_is_refused(handwritten, tmp_path):
    edits = {**UNITS, "resources/plant.ssv": {'name="stiffness_kN"><ssv:Real value="0.005"/>':
                                              'name="k"><ssv:Real value="0.005" unit="kg"/>'}}
    path = variant(tmp_path, handwritten, edits)
    with pytest.raises(FmiError, match=r"^.*variant\.ssp:resources/plant\.ssv:\d+: parameter "
                                       r"'k' is given in 'kg', which does not "
                                       r"convert to the connector's unit 'N/m'$"):
        load_ssp(path)


def test_export_is_deterministic_and_takes_connection_files_only(folder, exported, tmp_path,
                                                                 capsys):
    again = tmp_path / "again"
    assert main(["export-ssp", str(folder / "loop.toml"), "--out", str(again)]) == 0
    assert (again / "loop.ssp").read_bytes() == exported.read_bytes()
    assert main(["export-ssp", str(exported)]) == 1
    err = capsys.readouterr().err
    assert err.strip().endswith(f"{exported}: export-ssp takes a connection file (.toml with "
                                "[[participant]] tables)")


def test_an_input_nothing_drives_keeps_its_start_value(handwritten, tmp_path):
    inner_v = '<ssd:Connection startConnector="v" endElement="pi" endConnector="v"/>'
    setup = load_ssp(variant(tmp_path, handwritten, {"SystemStructure.ssd": {inner_v: ""}}))
    assert setup.participants[1].start == {"kp.k": KP, "v": 0.0}   # the FMU's start value
    held = run_of(setup, ssp_diagrams(setup))
    full = load_ssp(handwritten)
    wired = run_of(full, ssp_diagrams(full))
    # without the velocity feedback kd·v the controller pushes harder: the runs part
    assert np.isfinite(held["plant.x"]).all() and len(held.time) == 1000
    assert np.abs(held["plant.x"] - wired["plant.x"]).max() > 1e-3


def test_start_values_of_states_go_through_the_ssv_too(folder, tmp_path):
    from lxml import etree

    text = (folder / "loop.toml").read_text(encoding="utf-8")
    text = text.replace("[participant.start]\nk = ", "[participant.start]\nx_state = 0.3\nk = ")
    text = text.replace('[participant.parameters]\n', '[participant.start]\n"z.x" = 0.25\n'
                        '[participant.parameters]\n')
    toml = folder / "states.toml"
    toml.write_text(text, encoding="utf-8")
    assert main(["export-ssp", str(toml), "--out", str(tmp_path)]) == 0
    path = tmp_path / "states.ssp"
    with zipfile.ZipFile(path) as zf:
        ssd = zf.read("SystemStructure.ssd").decode()
        ssv = zf.read("resources/parameters.ssv").decode()
    assert _schema("SystemStructureDescription.xsd").validate(etree.fromstring(ssd.encode()))
    # bound by the variable's name, without a connector of kind parameter
    assert 'name="plant.x_state"' in ssv and 'name="ctrl.z.x"' in ssv
    assert 'Connector name="x_state"' not in ssd and 'Connector name="z.x"' not in ssd
    setup = load_ssp(path)
    assert setup.participants[1].start == {"z.x": 0.25}
    direct = run_of(load_connections(toml), build_diagram)
    via_ssp = run_of(setup, ssp_diagrams(setup))
    assert all(np.array_equal(direct[n], via_ssp[n]) for n in direct.names)
    assert direct["plant.x"][0, 0] == 0.3


def test_fmpy_reads_an_inline_binding_but_does_not_apply_it(handwritten):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    setup = load_ssp(handwritten)
    ours = run_of(setup, ssp_diagrams(setup))
    (binding,) = read_ssd(str(handwritten)).system.parameterBindings
    assert binding.prefix == "control.pi."
    assert [(p.name, p.value) for p in binding.parameterValues[0].parameters] == [("kp.k", "12.0")]
    # simulate_ssp leaves the inline value (and the plant's .ssv through its .ssm) unapplied
    ignored = simulate_ssp(str(handwritten), stop_time=1.0, step_size=SAMPLE_TIME)
    assert np.abs(ignored["plant.x"] - ours["plant.x"].ravel()).max() > 0.05
    # the same values handed to it as its parameter_set: agreement to the masters' difference
    given = simulate_ssp(str(handwritten), stop_time=1.0, step_size=SAMPLE_TIME,
                         parameter_set=ParameterSet(parameters=[
                             Parameter(name="control.pi.kp.k", value=repr(KP)),
                             Parameter(name="plant.k", value=repr(STIFFNESS))]))
    for theirs, name in (("plant.x", "plant.x"), ("plant.v", "plant.v"),
                         ("control.pi.F", "control_pi.F")):
        difference = np.abs(given[theirs] - ours[name].ravel())[5:]
        assert difference.max() < FMPY_TOLERANCE.get(name, FMPY_TOLERANCE["ctrl.F"]), name


def test_a_glassbox_model_fmu_participant_exports_as_an_fmu_component(tmp_path):
    """A connection file's glass-box FMU of a model runs as a diagram in the master; in the
    SSP it stays the FMU component it was, and the SSP runs like the file."""
    from fmu_cases import pendulum_model
    from toolkit.fmi.export import build_fmu

    fmu = build_fmu(pendulum_model(), 2, tmp_path).path
    loop = tmp_path / "alone.toml"
    loop.write_text(f'step_size = 0.01\nstop_time = 0.5\n\n[[participant]]\nname = "plant"\n'
                    f'fmu = "{fmu.name}"\ninterface = "CS"\n\n[participant.start]\ntau = 0.2\n')
    assert main(["export-ssp", str(loop), "--out", str(tmp_path / "ssp")]) == 0
    assert main(["cosim", str(tmp_path / "ssp" / "alone.ssp"), "--out",
                 str(tmp_path / "runs")]) == 0
