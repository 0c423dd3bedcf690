"""Every foreign FMU run or refused rightly: the Reference FMUs (v0.0.39, FMI 2.0 and 3.0, Model
Exchange and Co-Simulation) through ``toolkit cosim`` against fmpy, and each feature they bring:
FMI 3 arrays, aliases, units through type definitions, Integer / Boolean / other numeric types
through connections, Scheduled Execution and clocks, outputs the master cannot record."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from reference_fmus import REFERENCE, needs_reference_fmus
from toolkit.cli import main
from toolkit.errors import FmiError
from toolkit.fmi.connections import load_connections, open_setup, run_master
from toolkit.fmi.cosim import cosimulate
from toolkit.fmi.foreign import interfaces_of, open_fmu
from toolkit.fmi.participants import kind_of_type
from toolkit.result import SimResult

pytestmark = needs_reference_fmus


def fmu(version: int, model: str) -> Path:
    return REFERENCE / f"fmi{version}" / f"{model}.fmu"


def cosim(capsys, *argv) -> tuple[int, str, str]:
    code = main(["cosim", *map(str, argv), "--no-progress"])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


#: Input values other than the Reference FMUs' zeros, by kind, so a passed-through value shows.
LIVELY = {"Real": 0.625, "Integer": 3.0, "Boolean": 1.0, "Enumeration": 2.0}


def lively_inputs(path: Path) -> dict[str, float]:
    """``input name -> value`` for every scalar input of ``path`` the master carries (arrays
    keep their own starts), as :data:`LIVELY` says."""
    from fmpy import read_model_description

    from toolkit.fmi.fmu_participant import scalars_of

    md = read_model_description(str(path), validate=False)
    return {n: LIVELY["Enumeration" if v.type == "Enumeration" else kind_of_type(v.type)]
            for n, v, _ in scalars_of(md) if v.causality == "input" and not v.shape}


def setup_file(tmp_path: Path, path: Path, interface: str, step: float, stop: float,
               validate: bool = True, inputs: dict[str, float] | None = None) -> Path:
    """A connection file running ``path`` alone through ``interface``, inputs at their starts
    or at ``inputs``."""
    from fmpy import read_model_description

    from toolkit.fmi.fmu_participant import input_starts

    starts = {**input_starts(read_model_description(str(path), validate=False)),
              **(inputs or {})}
    lines = [f"step_size = {step!r}", f"stop_time = {stop!r}", "[[participant]]",
             f'name = "p"', f'fmu = "{path.as_posix()}"', f'interface = "{interface}"',
             f"validate = {'true' if validate else 'false'}", "[participant.start]"]
    lines += [f'"{k}" = {v!r}' for k, v in starts.items()]
    out = tmp_path / f"{path.parent.name}_{path.stem}_{interface}.toml"
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def fmpy_at(rows, times: np.ndarray, name: str) -> np.ndarray:
    """fmpy's value of scalar ``name`` (``y[2]``: element 2 of array ``y``) at each of ``times``,
    the last row at that time (after any event there)."""
    base, _, index = name.partition("[")
    column = np.asarray(rows[base], dtype=float)
    if index:
        column = column.reshape(len(rows), -1)[:, int(index.rstrip("]")) - 1]
    t = rows["time"]
    picks = [np.flatnonzero(np.abs(t - s) <= 1e-9 * max(1.0, abs(s))) for s in times]
    assert all(p.size for p in picks), f"fmpy has no row at some sample time for {name}"
    return column[[p[-1] for p in picks]]


# ---------------------------------------------------------------------- every Reference FMU
CASES = [(v, m, i) for v in (2, 3)
         for m in sorted(p.stem for p in (REFERENCE / f"fmi{v}").glob("*.fmu"))
         for i in ("CS", "ME")] if REFERENCE.is_dir() else []
#: What ``toolkit cosim`` says for the FMUs it refuses (the rest run and match fmpy).
REFUSED = {"Clocks": "offers FMI 3.0 Scheduled Execution only"}
#: Largest difference to fmpy relative to max |signal|: a Co-Simulation FMU steps itself in both
#: (the same calls: equal); a Model Exchange one is RK4 at H here and CVode (rtol 1e-10) there.
TOLERANCE = {"CS": 0.0, "ME": 2e-6}


@pytest.mark.parametrize("version,model,interface", CASES,
                         ids=[f"fmi{v}-{m}-{i}" for v, m, i in CASES])
def test_every_reference_fmu_runs_like_fmpy_or_is_refused_in_one_line(version, model,
                                                                      interface, tmp_path,
                                                                      capsys):
    from fmpy import read_model_description, simulate_fmu

    path = fmu(version, model)
    if model in REFUSED:
        code, out, err = cosim(capsys, path, "--out", tmp_path)
        assert code == 1 and len(err.strip().splitlines()) == 1 and REFUSED[model] in err, err
        with capsys.disabled():
            print(f"\nfmi{version} {model} {interface}: refused: {err.strip()}")
        return
    assert interface in interfaces_of(path)   # every other Reference FMU offers both
    md = read_model_description(str(path), validate=False)
    exp = md.defaultExperiment
    step = float(exp.stepSize) if exp and exp.stepSize else 0.01
    step = min(step, 0.01)
    stop = min(float(exp.stopTime), 10.0) if exp and exp.stopTime else 1.0
    validate = not (model == "Feedthrough" and version == 2)
    if not validate:   # its modelDescription is inconsistent: refused unless asked
        code, _, err = cosim(capsys, path, "--out", tmp_path)
        assert code == 1 and "fails fmpy's validator" in err and len(err.strip().splitlines()) == 1
    inputs = lively_inputs(path)
    toml = setup_file(tmp_path, path, interface, step, stop, validate, inputs)
    code, out, err = cosim(capsys, toml, "--out", tmp_path, "--no-container")
    assert code == 0, err
    assert "Traceback" not in out + err
    res = SimResult.load(tmp_path / f"{toml.stem}_cosim.npz")
    names = [n for n in res.names if n.startswith("p.")]
    assert names, f"{model}: nothing recorded"
    kwargs = dict(relative_tolerance=1e-10) if interface == "ME" else {}
    md_types = {v.name: v.type for v in md.modelVariables}
    rows = simulate_fmu(str(path), fmi_type="CoSimulation" if interface == "CS" else
                        "ModelExchange", stop_time=stop, output_interval=step,
                        step_size=step if interface == "ME" else None, validate=False,
                        output=sorted({n[2:].partition("[")[0] for n in names}),
                        start_values={n: bool(x) if md_types[n] == "Boolean" else
                                      int(x) if kind_of_type(md_types[n]) == "Integer" else x
                                      for n, x in inputs.items()}, **kwargs)
    # fmpy's ME loop stops before it samples the values after a request to terminate.
    times = res.time[res.time <= rows["time"][-1] + 1e-9]
    if "terminated" in res.metadata and interface == "ME":
        times = times[times < res.metadata["terminated"]["time"] - 1e-9]
    worst = 0.0
    for n in names:
        ours = res[n][:len(times), 0]
        theirs = fmpy_at(rows, times, n[2:])
        scale = max(float(np.max(np.abs(theirs))), 1e-300)
        worst = max(worst, float(np.max(np.abs(ours - theirs))) / scale)
    if model == "Feedthrough":   # every value passed through (a zero would hide a lost one)
        for n in names:
            given = inputs.get(n[2:].replace("_output", "_input"))
            if given is not None:
                assert np.all(res[n][:, 0] == given), n
    with capsys.disabled():
        print(f"\nfmi{version} {model} {interface}: {len(names)} signals over {len(times)} "
              f"samples, max |toolkit - fmpy| / max |signal| = {worst:.2g}")
    assert worst <= TOLERANCE[interface]


# ------------------------------------------------------------------------------ the features
def test_state_space_arrays_are_recorded_element_by_element_and_connect_whole(tmp_path, capsys):
    """Before: ``ValueError: could not convert string to float: '1 2 3'``."""
    code, out, err = cosim(capsys, fmu(3, "StateSpace"), "--out", tmp_path, "--duration", "1")
    assert code == 0, err
    res = SimResult.load(tmp_path / "StateSpace_cosim.npz")
    assert [n for n in res.names] == ["StateSpace.y[1]", "StateSpace.y[2]", "StateSpace.y[3]"]
    # y = C x + D u, x' = A x + B u, identities, x(0) = 0, u = (1, 2, 3): y(0) = u
    np.testing.assert_array_equal([res[f"StateSpace.y[{i}]"][0, 0] for i in (1, 2, 3)],
                                  [1.0, 2.0, 3.0])
    assert "array" in out   # the container says why it does not run it
    # Two of them in a chain, the vector y of one feeding the vector u of the other as a whole.
    toml = tmp_path / "chain.toml"
    toml.write_text(f'step_size = 0.01\nstop_time = 0.5\n'
                    f'[[participant]]\nname = "a"\nfmu = "{fmu(3, "StateSpace").as_posix()}"\n'
                    '[participant.start]\n"u[1]" = 1.0\n"u[2]" = 2.0\n"u[3]" = 3.0\n'
                    f'[[participant]]\nname = "b"\nfmu = "{fmu(3, "StateSpace").as_posix()}"\n'
                    '[[connection]]\nfrom = "a:y"\nto = "b:u"\n', encoding="utf-8")
    opened = open_setup(load_connections(toml))
    assert opened.connections == [(f"a.y[{i}]", f"b.u[{i}]") for i in (1, 2, 3)]
    res = run_master(opened, progress=False)
    # b sees a's output: b.y(0) = a.y(0) = u
    np.testing.assert_array_equal(res["b.y[2]"][0], [2.0])
    assert res["b.y[3]"][-1, 0] > res["a.y[3]"][-1, 0] > 3.0


def test_state_space_model_exchange_has_its_array_states_element_by_element():
    p = open_fmu("ss", fmu(3, "StateSpace"), interface="ME", start={"u[1]": 1.0}, substeps=4)
    assert p.state_names == ("x[1]", "x[2]", "x[3]") and p.nx == 3
    res = cosimulate([p], step_size=0.1, duration=1.0, progress=False,
                     record={"x": ("ss", "x")})
    # x' = x + u from 0: x(t) = u (e^t - 1); u[2], u[3] keep their starts (2, 3); RK4 error
    # at h = 0.025 s about 5e-9
    np.testing.assert_allclose(res["x"][-1], [np.expm1(0.9), 2 * np.expm1(0.9),
                                              3 * np.expm1(0.9)], rtol=1e-7)


def test_an_array_start_value_by_its_whole_name_is_refused_naming_the_variable():
    with pytest.raises(FmiError, match=r"start value for 'x0': it is an array of shape \(3,\); "
                                       r"name its elements, e\.g\. x0\[1\]"):
        open_fmu("ss", fmu(3, "StateSpace"), start={"x0": 1.0})


def test_an_fmi3_alias_is_its_variable_with_its_own_name_and_display_unit(tmp_path, capsys):
    """Before: h_ft was a second output, "Position in feet" holding metres, and the container
    check failed with "Port 'BouncingBall.fmu/h_ft' does not exist"."""
    ball = open_fmu("ball", fmu(3, "BouncingBall"))
    assert ball.outputs == ("h", "v") and ball.aliases == {"h_ft": "h"}
    cols_h, info_h = ball.locate("h")
    cols_ft, info_ft = ball.locate("h_ft")
    assert list(cols_h) == list(cols_ft)          # one value, read once
    assert info_h.units == info_ft.units == ("m",)
    rule = "display unit ft (x[ft] = 3.28084 * x[m])"   # from its UnitDefinitions
    assert f"alias h_ft (Position in feet, {rule})" in info_h.description
    assert info_ft.description == f"Position in feet; alias of h, {rule}"
    code, out, err = cosim(capsys, fmu(3, "BouncingBall"), "--out", tmp_path)
    assert code == 0, err
    assert "does not exist" not in out + err and "max |master - fmucontainer|" in out
    assert "BouncingBall.h_ft" not in out
    csv = (tmp_path / "BouncingBall_cosim.csv").read_text()
    assert "# BouncingBall.h: Position of the ball; alias h_ft (Position in feet, display unit " \
           "ft (x[ft] = 3.28084 * x[m])) [m]" in csv and "h_ft," not in csv


def test_a_connection_may_name_an_alias():
    ball = open_fmu("ball", fmu(3, "BouncingBall"))
    assert "h_ft" not in ball.outputs   # not an output of its own, still a name of h
    sink = open_fmu("sink", fmu(3, "Feedthrough"))
    res = cosimulate([ball, sink], [("ball.h_ft", "sink.Float64_continuous_input")],
                     step_size=0.01, n_steps=5, progress=False,
                     record={"h": ("ball", "h"), "echo": ("sink", "Float64_continuous_output")})
    np.testing.assert_array_equal(res["h"], res["echo"])


@pytest.mark.parametrize("version", [2, 3])
def test_units_declared_through_type_definitions_reach_the_csv(version, tmp_path, capsys):
    """Before: the FMI 2 BouncingBall's CSV had no units (they are in its TypeDefinitions)."""
    code, _, err = cosim(capsys, fmu(version, "BouncingBall"), "--out", tmp_path,
                         "--no-container")
    assert code == 0, err
    csv = (tmp_path / "BouncingBall_cosim.csv").read_text()
    assert "# BouncingBall.v: Velocity of the ball [m/s]" in csv
    assert "# BouncingBall.h: Position of the ball" in csv and "[m]" in csv


@pytest.mark.parametrize("version", [2, 3])
def test_integer_outputs_are_recorded_and_say_so(version, tmp_path, capsys):
    """Before: Resource (Int32 outputs only) ran and recorded nothing, silently."""
    code, out, err = cosim(capsys, fmu(version, "Resource"), "--out", tmp_path)
    assert code == 0, err
    res = SimResult.load(tmp_path / "Resource_cosim.npz")
    assert res.names == ["Resource.y"]
    assert np.all(res["Resource.y"] == ord("a"))   # its resources/y.txt starts with "a"
    assert "Resource.y" in (tmp_path / "Resource_cosim.csv").read_text()
    if version == 3:   # fmucontainer's FMI 3 resource path lacks its separator: said, not run
        assert "fmucontainer: not run: Resource.fmu reads files from its resources folder" in out


@pytest.mark.parametrize("version", [2, 3])
def test_integer_boolean_and_numeric_types_are_carried_with_their_types_checked(version):
    kinds = (["Int32", "Boolean", "Enumeration"] if version == 2 else
             ["Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
              "Boolean", "Enumeration"])
    start = {f"{k}_input": (1.0 if k == "Boolean" else 2.0 if k == "Enumeration" else 7.0 + i)
             for i, k in enumerate(kinds)}
    start["Float64_continuous_input"] = 0.25
    a = open_fmu("a", fmu(version, "Feedthrough"), start=start, validate=False)
    b = open_fmu("b", fmu(version, "Feedthrough"), validate=False,
                 start={"Float64_discrete_input": 0.0})
    assert a.type_of("Int8_output" if version == 3 else "Int32_output") == \
        ("Int8" if version == 3 else "Integer")
    wires = [(f"a.{k}_output", f"b.{k}_input") for k in kinds]
    wires.append(("a.Float64_continuous_output", "b.Float64_continuous_input"))
    if version == 3:   # Float32 and Float64 are both Real: converted
        wires.append(("a.Float64_continuous_output", "b.Float32_continuous_input"))
    res = cosimulate([a, b], wires, step_size=0.1, n_steps=3, progress=False,
                     record={k: ("b", f"{k}_output") for k in kinds})
    for k in kinds:
        np.testing.assert_array_equal(res[k][:, 0], start[f"{k}_input"], err_msg=k)
    # A Real into an Integer and an Integer into a Boolean are refused naming both ends.
    real, integer = ("Real", "Integer") if version == 2 else (r"Float64 \(a Real\)",
                                                               r"Int32 \(an Integer\)")
    with pytest.raises(FmiError, match=r"type mismatch: output 'a.Float64_continuous_output' is "
                                       rf"{real} but input 'b.Int32_input' is {integer}"):
        cosimulate([a, b], [("a.Float64_continuous_output", "b.Int32_input")], step_size=0.1,
                   n_steps=1, progress=False)
    with pytest.raises(FmiError, match=r"output 'a.Int32_output' .* input 'b.Boolean_input' is "
                                       r"Boolean"):
        cosimulate([a, b], [("a.Int32_output", "b.Boolean_input")], step_size=0.1, n_steps=1,
                   progress=False)


def test_a_string_connection_is_refused_and_string_outputs_are_said_unrecorded(tmp_path,
                                                                             capsys):
    code, out, err = cosim(capsys, fmu(3, "Feedthrough"), "--out", tmp_path, "--duration", "0.1")
    assert code == 0, err
    lines = [line for line in out.splitlines() if "not recorded" in line]
    assert lines == ["participant 'Feedthrough': output(s) String_output (String), Binary_output "
                     "(Binary) not recorded (the master carries Real, Integer and Boolean values "
                     "only); its other 14 output(s) are recorded"]
    a = open_fmu("a", fmu(3, "Feedthrough"))
    b = open_fmu("b", fmu(3, "Feedthrough"))
    with pytest.raises(FmiError, match=r"output 'String_output' of participant 'a' is of type "
                                       r"String"):
        cosimulate([a, b], [("a.String_output", "b.String_input")], step_size=0.1, n_steps=1,
                   progress=False)


def test_scheduled_execution_is_refused_by_name(tmp_path, capsys):
    """Before: "has no Model Exchange interface; it offers neither"."""
    code, _, err = cosim(capsys, fmu(3, "Clocks"), "--out", tmp_path)
    assert code == 1
    assert len(err.strip().splitlines()) == 1
    assert "Clocks.fmu offers FMI 3.0 Scheduled Execution only" in err and "neither" not in err
    assert interfaces_of(fmu(3, "Clocks")) == ("SE",)


def edited(source: Path, out: Path, edit) -> Path:
    """A copy of the FMU ``source`` at ``out`` with ``edit(text)`` applied to its model
    description (our own small FMUs for features the Reference FMUs lack)."""
    import zipfile

    with zipfile.ZipFile(source) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            dst.writestr(item, data)
    return out


def test_a_co_simulation_fmu_with_clocks_is_refused_naming_the_clock(tmp_path):
    """No Reference FMU has clocks besides Scheduled Execution: the FMI 3 Dahlquist with a
    Clock input and a variable it ticks added to its model description."""
    def add_clock(text: str) -> str:
        text = text.replace("</ModelVariables>",
                            '<Clock name="tick" valueReference="900" causality="input" '
                            'intervalVariability="triggered"/>\n'
                            '<Int32 name="count" valueReference="901" causality="output" '
                            'variability="discrete" clocks="900"/>\n</ModelVariables>')
        return text.replace("<ModelStructure>", '<ModelStructure>\n<Output valueReference="901"/>')

    clocked = edited(fmu(3, "Dahlquist"), tmp_path / "ClockedDahlquist.fmu", add_clock)
    with pytest.raises(FmiError, match=r"ClockedDahlquist.fmu has the clocked variable 'tick'; "
                                       r"this fixed-step master does not activate FMI 3\.0 clocks"):
        open_fmu("d", clocked, validate=False)


def test_an_fmu_without_outputs_says_it_records_nothing(tmp_path, capsys):
    """The FMI 2 Dahlquist with its output x made a local variable."""
    def silence(text: str) -> str:
        head, _, rest = text.partition('name="x"')
        text = head + 'name="x"' + rest.replace('causality="output"', 'causality="local"', 1)
        start, end = text.index("<Outputs>"), text.index("</Outputs>") + len("</Outputs>")
        return text[:start] + text[end:]

    silent = edited(fmu(2, "Dahlquist"), tmp_path / "Silent.fmu", silence)
    code, out, err = cosim(capsys, silent, "--out", tmp_path, "--no-validate", "--duration",
                           "0.1", "--no-container")
    assert code == 0, err
    assert "participant 'Silent': Silent.fmu declares no outputs; nothing of it is recorded" in out


def test_an_fmi2_alias_on_the_value_reference_of_an_output_is_that_output(tmp_path):
    """FMI 2 aliases are variables sharing a value reference: the BouncingBall with a local
    ``pos`` on the value reference of its output ``h``."""
    def add_alias(text: str) -> str:
        return text.replace("</ModelVariables>",
                            '<ScalarVariable name="pos" valueReference="1" causality="local" '
                            'variability="continuous" initial="calculated" description="Height">'
                            '<Real declaredType="Position"/></ScalarVariable>\n</ModelVariables>')

    path = edited(fmu(2, "BouncingBall"), tmp_path / "AliasBall.fmu", add_alias)
    ball = open_fmu("ball", path, validate=False)
    assert ball.outputs == ("h", "v") and ball.aliases == {"pos": "h"}
    assert ball.locate("pos")[1].units == ("m",)
    assert "alias pos (Height)" in ball.locate("h")[1].description
    res = cosimulate([ball], step_size=0.1, n_steps=5, progress=False,
                     record={"h": ("ball", "h"), "pos": ("ball", "pos")})
    np.testing.assert_array_equal(res["h"], res["pos"])
    assert res["h"][-1, 0] < 1.0
