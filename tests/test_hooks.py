"""The package plugin interface, typed: one hook type per extension point with options declared
as data; the Experiment protocol; one resolution of a command's target (libraries take
objects); one meaning per option name across every command's parser (issue 19, item 2)."""

import argparse
import textwrap
from dataclasses import replace
from pathlib import Path

import pytest

import toolkit.packages
from toolkit import ToolkitWarning
from toolkit.cli import build_parser, main
from toolkit.commands._common import OPTIONS
from toolkit.errors import FmiError, PackageError
from toolkit.experiment import Experiment, ExperimentProtocol, load_experiment
from toolkit.packages import (PACKAGE_OPTIONS, ExportHook, ModelPackage, Option, ReportHook,
                              SimulateHook, add_package_options, hooks_of,
                              refuse_foreign_options, resolve, resolve_experiment, resolve_run)

HERE = Path(__file__).resolve().parent
#: test_batch's first-order loop x' = k (r - x), as FILE.py:FACTORY (a flattened diagram).
LOOP = f"{HERE / 'test_batch.py'}:first_order"
REPORT = textwrap.dedent('''
    from toolkit.packages import ModelPackage, ReportHook


    def write(args):
        print(f"report of mine written into {args.out}")
        return 3


    def package():
        return ModelPackage("mine", commands={"report": ReportHook(write=write)})
''')


def _installed(monkeypatch, *packages):
    monkeypatch.setattr(toolkit.packages, "installed_packages", lambda: list(packages))


# ----------------------------------------------------------------------------- typed hooks
def test_a_hook_of_another_type_or_for_no_command_is_refused_naming_the_package():
    export = ExportHook(target=lambda args: None)
    pkg = ModelPackage("p", commands={"simulate": export, "simulat": export}, source="here")
    with pytest.raises(PackageError, match=r"model package 'p' \(here\): commands\['simulate'\] "
                       r"is a ExportHook, expected a toolkit.packages.SimulateHook"):
        pkg.hook("simulate")
    with pytest.raises(PackageError, match=r"no generic command 'simulat' takes a hook \(did "
                       r"you mean 'simulate'\?\)"):
        pkg.hook("simulat")
    assert pkg.hook("export-fmu") is None


def test_a_package_with_a_wrong_hook_is_left_out_of_the_command_with_a_warning(monkeypatch):
    good = ModelPackage("good", commands={"simulate": SimulateHook(run=lambda args: 0)})
    bad = ModelPackage("bad", commands={"simulate": ReportHook(write=lambda args: 0)})
    _installed(monkeypatch, bad, good)
    with pytest.warns(ToolkitWarning, match=r"'bad'.*expected a toolkit.packages.SimulateHook; "
                      "it is left out of simulate"):
        assert [pkg.name for pkg, _ in hooks_of("simulate")] == ["good"]


def test_options_declared_as_data_reach_the_parser_with_their_owner_and_refusal(monkeypatch):
    options = (Option("--scale", "scale the runs", type=float, default=1.0, exclusive="len",
                      refusal="it scales mine's runs"),
               Option("--fast", "short runs", switch=True, exclusive="len"),
               Option("--tag", "a label", metavar="TEXT"))
    _installed(monkeypatch, ModelPackage("mine", commands={"report": ReportHook(
        write=lambda args: 0, options=options)}))
    parser = argparse.ArgumentParser()
    add_package_options(parser, "report")
    args = parser.parse_args(["--fast", "--tag", "x"])
    assert (args.fast, args.scale, args.tag) == (True, 1.0, "x")
    assert getattr(args, PACKAGE_OPTIONS) == {"scale": ("mine", "--scale", 1.0,
                                                        "it scales mine's runs"),
                                              "fast": ("mine", "--fast", False, None),
                                              "tag": ("mine", "--tag", None, None)}
    with pytest.raises(SystemExit):   # one of the exclusive pair only
        parser.parse_args(["--fast", "--scale", "0.5"])
    refuse_foreign_options(args, "mine", "mine's report")   # its own: fine
    with pytest.raises(PackageError, match="--fast does not apply to a toolkit call: it is an "
                       "option of model package 'mine'; remove it"):
        refuse_foreign_options(args, None, "a toolkit call")
    with pytest.raises(PackageError, match="--scale does not apply to x: it scales mine's runs"):
        refuse_foreign_options(parser.parse_args(["--scale", "2"]), None, "x")


def test_report_calls_the_report_hooks_write_and_returns_its_exit_code(capsys, tmp_path):
    (tmp_path / "mine.py").write_text(REPORT)
    assert main(["report", f"{tmp_path / 'mine.py'}:package", "--out", str(tmp_path)]) == 3
    assert capsys.readouterr().out == f"report of mine written into {tmp_path}\n"


def test_export_refuses_what_the_hooks_call_does_not_take_before_building(monkeypatch, capsys,
                                                                          tmp_path):
    built = []
    hook = ExportHook(target=lambda args: built.append(args), handles=lambda args: True,
                      takes=lambda args: ("fixed_step",),
                      options=(Option("--flavour", "mine's flavour", refusal="not here"),))
    _installed(monkeypatch, ModelPackage("mine", commands={"export-fmu": hook}))
    assert main(["export-fmu", "thing", "--params", "p.toml", "--out", str(tmp_path)]) == 1
    assert "--params does not apply to thing: it sets the parameters of a finalized model" \
        in capsys.readouterr().err
    assert main(["export-fmu", "thing", "--flavour", "x", "--out", str(tmp_path)]) == 1
    assert "--flavour does not apply to thing: not here; remove it" in capsys.readouterr().err
    assert built == []


# ------------------------------------------------------------------- the Experiment protocol
def test_the_toolkits_experiments_and_the_robots_scenarios_are_experiments(tmp_path):
    from toolkit.models.wheeled_robot.model.scenario import load_scenario

    path = tmp_path / "short.toml"
    path.write_text('description = "short"\nduration = 0.5\nsample_time = 0.01\n')
    for exp in (load_experiment(path), load_scenario("E4")):
        assert isinstance(exp, ExperimentProtocol)
        assert exp.duration > 0 and exp.sample_time > 0 and exp.name
    assert not isinstance(object(), ExperimentProtocol)


def test_a_sweep_runs_as_long_as_a_packages_own_experiment_says(tmp_path):
    """The sweep reads the duration of any experiment (the protocol), not only the toolkit's."""
    from toolkit.packages import load_file
    from toolkit.sweep.plan import build_target
    from toolkit.sweep.spec import load_sweep

    class Own:   # a package's own experiment format: the protocol's four attributes only
        name, description, duration, sample_time = "own", "its own format", 0.25, 1e-3

    sweep = tmp_path / "s.toml"
    sweep.write_text('[grid]\n"k.k" = [1.0, 3.0]\n'
                     '[metrics.x_final]\nreduce = "final"\nsignal = "x.y"\n')
    found = toolkit.packages.Found(load_file(LOOP), "diagram", "first_order")
    target = build_target(found, Own(), None, load_sweep(sweep), False, "first_order")
    assert target.n_steps == 250


# ----------------------------------------------------------------- one resolution of a target
def test_resolve_keeps_the_name_asked_and_prefers_the_first_kind():
    found = resolve(LOOP)
    assert (found.kind, found.name, found.ref) == ("diagram", "first_order", LOOP)
    both = resolve("cart_pole", ("diagram", "model"), prefer=True)
    assert (both.package.name, both.kind) == ("cart_pole", "model")
    with pytest.raises(PackageError, match="has no model 'first_order'"):
        resolve(LOOP, ("model",))


def test_resolve_run_reads_files_relative_to_a_base_and_refuses_a_missing_experiment(tmp_path):
    (tmp_path / "exp.toml").write_text("duration = 2.0\n")
    found, exp = resolve_run("test_batch.py:first_order", str(tmp_path / "exp.toml"), base=HERE)
    assert found.name == "first_order" and isinstance(exp, Experiment) and exp.duration == 2.0
    with pytest.raises(FmiError, match=r"experiment file .*nowhere.toml does not exist"):
        resolve_experiment(found, "nowhere.toml", error=FmiError)
    assert resolve_experiment(found, None) is None


def test_libraries_take_objects_not_names(tmp_path):
    from toolkit.fmi.connections import load_connections, open_setup
    from toolkit.sweep.run import SweepSettings, run_sweep
    from toolkit.sweep.spec import SweepError

    with pytest.raises(SweepError, match="SweepSettings.diagram is the name 'cart_pole:balance'"
                       ", not what toolkit.packages.resolve returns"):
        run_sweep(SweepSettings("cart_pole:balance", None, tmp_path / "s.toml", tmp_path / "o",
                                workers=0, progress=False))
    setup = tmp_path / "setup.toml"
    setup.write_text('step_size = 0.001\nstop_time = 0.01\n[[participant]]\nname = "ctrl"\n'
                     'diagram = "cart_pole:balance"\n')
    with pytest.raises(FmiError, match="participant 'ctrl' is the diagram 'cart_pole:balance': "
                       r"open the setup with a diagram finder"):
        open_setup(load_connections(setup))


# ------------------------------------------------------------ one meaning per option name
def _name(type_):
    """A type by its qualified name (a command may make its parser function per parser)."""
    return getattr(type_, "__qualname__", type_)


def _parsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser(None)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_an_option_name_has_one_meaning_in_every_command():
    """Walk every command's parser (the packages' options and commands too): a shared option
    has the table's destination, type and meaning everywhere (a command adds what it does
    there after ``; ``), and a name two commands share outside the table means one thing."""
    uses: dict[str, list[tuple[str, argparse.Action]]] = {}
    for command, parser in _parsers().items():
        for action in parser._actions:
            if action.help == argparse.SUPPRESS:   # a deprecated spelling: checked below
                continue
            for flag in action.option_strings:
                if flag not in ("-h", "--help"):
                    uses.setdefault(flag, []).append((command, action))
    assert {"--params", "--out", "--experiment", "--duration"} <= set(uses)
    wrong = []
    for flag, used in uses.items():
        meaning = OPTIONS.get(flag)
        for command, action in used:
            if meaning is not None:
                same = (action.dest == meaning.dest and action.type == meaning.type
                        and action.metavar == meaning.metavar
                        and (action.help == meaning.help
                             or action.help.startswith(meaning.help + "; ")))
            else:
                first = used[0][1]
                same = (action.dest, _name(action.type), action.help) == (
                    first.dest, _name(first.type), first.help)
            if not same:
                wrong.append(f"{command} {flag}: dest {action.dest}, type {action.type}, "
                             f"help {action.help!r}")
    assert wrong == []


def test_sensitivity_differentiates_by_wrt_and_its_old_params_still_works_with_a_note(capsys):
    argv = ["sensitivity", "loop.py:loop", "--metric", "ise(x.y)", "--params", "k.k"]
    args = build_parser(argv).parse_args(argv)
    assert args.wrt == "k.k"
    assert capsys.readouterr().err == ("toolkit: note: --params is deprecated; write --wrt "
                                       "NAME,... (--params means parameter values in every "
                                       "command)\n")
    argv = ["sensitivity", "loop.py:loop", "--metric", "ise(x.y)", "--wrt", "k.k"]
    assert build_parser(argv).parse_args(argv).wrt == "k.k"
    assert capsys.readouterr().err == ""


def test_the_experiment_is_one_option_in_every_command_that_takes_one(capsys):
    """``--experiment`` everywhere; the short form (a positional EXPERIMENT) means the same,
    and the robot's ``export-fmu --scenario`` is its old spelling."""
    for command in ("simulate", "sensitivity", "sweep", "build", "export-fmu"):
        assert "--experiment" in _parsers()[command].format_help(), command
    argv = ["simulate", "cart_pole:balance", "initial_tilt", "--experiment", "heavy_pole"]
    assert main(argv) == 1
    assert capsys.readouterr().err == ("toolkit simulate: error: the experiment is given twice "
                                       "(EXPERIMENT initial_tilt and --experiment heavy_pole); "
                                       "give it once\n")
    argv = ["export-fmu", "fig1", "--scenario", "E3"]
    assert build_parser(argv).parse_args(argv).experiment == "E3"
    assert capsys.readouterr().err.startswith("toolkit: note: --scenario is deprecated; write "
                                              "--experiment (fig1, fig1_controller: the "
                                              "scenario")


def test_the_readme_documents_each_shared_option_once_with_its_meaning():
    text = (HERE.parent / "README.md").read_text(encoding="utf-8")
    rows = [line.replace("\\|", "|") for line in text.splitlines() if line.startswith("| `--")]
    for flag, meaning in OPTIONS.items():
        usage = f"`{flag}{' ' + meaning.metavar if meaning.metavar else ''}`"
        mine = [row for row in rows if row.startswith(f"| {usage} |")]
        assert len(mine) == 1 and f"| {meaning.help} |" in mine[0], flag


def _imports(path: Path) -> set[str]:
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):   # deferred imports inside functions count too
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def test_packages_and_commands_import_no_command_module_sideways():
    """The model packages need no CLI internals; a command imports only the shared
    ``toolkit.commands._common`` of the other command modules."""
    root = HERE.parent
    for path in sorted((root / "models").rglob("*.py")):
        assert not {n for n in _imports(path) if n.startswith("toolkit.commands")}, path
    for path in sorted((root / "toolkit" / "commands").glob("*.py")):
        sideways = {n for n in _imports(path) if n.startswith("toolkit.commands.")
                    and n != "toolkit.commands._common"}
        assert not sideways, (path, sideways)


# ------------------------------------------------ the packages' metadata keys, declared by them
def _result(metadata: dict):
    import numpy as np

    from toolkit.result import SignalInfo, SimResult

    t = np.arange(100) * 0.01
    return SimResult(t, {"x.y": t[:, None]}, {"x.y": SignalInfo("x.y", ("x.y",), ("",))},
                     metadata={"sample_time": 0.01, **metadata})


def test_the_run_duration_reads_the_experiment_entry_its_caller_names():
    from toolkit.metrics import run_duration

    res = _result({"scenario": {"duration": 2.5}, "trial": {"duration": 4.0}})
    assert run_duration(res) == pytest.approx(1.0)          # no entry named: n T_s
    assert run_duration(res, "trial") == 4.0
    assert run_duration(res, "scenario") == 2.5             # the robot names its own


def test_an_unlabelled_run_is_named_by_the_entry_its_layout_declares(tmp_path):
    from toolkit.viz.rerun.layout import default_layout
    from toolkit.viz.rerun.live import _recording_name, _run_label

    res = _result({"controller": "pd", "trial": {"name": "t1"}, "variant": "b"})
    plain = default_layout(res)
    assert (plain.name_key, plain.label_key) == ("diagram", None)
    assert _run_label(res, plain) == "run" and _recording_name(res, plain) is None
    declared = replace(plain, name_key="trial", label_key="variant")
    assert _run_label(res, declared) == "b" and _recording_name(res, declared) == "t1"


# ------------------------------------------------------------- diagram options, declared as data
def test_the_robots_controller_is_an_option_of_its_diagrams():
    import numpy as np

    pkg = toolkit.packages.Registry().package("wheeled_robot")
    assert set(pkg.diagram_options) == {"fig1", "fig1_controller"}
    pd, paper = (pkg.diagram("fig1", None, options).flatten()
                 for options in ({"controller": "pd"}, None))
    # the PD configuration switches the fuzzy gains and the Elman compensators off
    assert np.count_nonzero(np.asarray(pd.p0) != np.asarray(paper.p0)) == 4
    with pytest.raises(PackageError, match=r"diagram 'fig1' of model package 'wheeled_robot' "
                       r"has no option 'controler' \(did you mean 'controller'\?\)"):
        pkg.diagram("fig1", None, {"controler": "pd"})
    with pytest.raises(PackageError, match="'wheeled_robot' is a model: it takes no diagram "
                       r"options \(controller\)"):
        resolve("wheeled_robot", ("model",)).build(options={"controller": "pd"})


def test_the_generic_commands_pass_diagram_options_through_or_refuse_them(capsys, tmp_path):
    out = ["--out", str(tmp_path)]
    assert main(["simulate", LOOP, "--duration", "0.01", "--option", "gain=2", *out]) == 1
    assert "diagram 'first_order' of model package 'test_batch' has no option 'gain'; its " \
        "options: (none)" in capsys.readouterr().err
    assert main(["simulate", "E4", "--option", "controller=pd", *out]) == 1
    assert "--option does not apply to E4: model package 'wheeled_robot' runs it with options " \
        "of its own" in capsys.readouterr().err
    assert main(["export-fmu", "fig1", "--option", "controller=pd", *out]) == 1
    assert "--option does not apply to fig1: it passes a diagram option" \
        in capsys.readouterr().err
    assert main(["simulate", LOOP, "--option", "a=1", "--option", "a=2", *out]) == 1
    assert "--option a is given twice" in capsys.readouterr().err
