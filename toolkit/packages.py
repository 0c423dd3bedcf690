"""Model packages: what a package offers, and how the toolkit finds it without knowing it.

A model package is any Python package that declares, in its ``pyproject.toml``::

    [project.entry-points."toolkit.model_packages"]
    my_plants = "my_plants.package:package"

where ``package`` is a :class:`ModelPackage` or a function of no arguments returning one::

    def package() -> ModelPackage:
        return ModelPackage(
            "my_plants", "servo plants of the test rig",
            models={"servo": servo_plant},                 # () -> FinalizedModel
            diagrams={"servo_pi": servo_pi_loop},          # (Experiment | None) -> Diagram
            experiments=Path(__file__).parent / "experiments")   # folder of *.toml, or a mapping

``pip install``-ing it makes its models appear in ``toolkit list`` and every command that takes a
MODEL. A package takes part in a generic command through one typed hook per extension point
(the pytest hookspec pattern), its options declared as data::

    commands={"simulate": SimulateHook(run=my_run, handles=my_names,      # run(args) -> int
                                       options=(Option("--tank", "which tank"),)),
              "export-fmu": ExportHook(target=my_model),                  # target(args) -> Model
              "report": ReportHook(write=my_report)}                      # write(args) -> int

and a diagram's own keyword arguments (``diagram_options``) reach its factory from every
command that builds it (``--option NAME=VALUE``). Commands resolve names with :func:`resolve`
(and :func:`resolve_experiment`, :func:`resolve_run`); libraries take what it returns. A single
file works too: ``FILE.py:FACTORY`` names a function of no arguments returning a FinalizedModel,
a Diagram / FlatDiagram or a ModelPackage. The shipped packages (the wheeled
robot, the cart–pole) are registered the same way, in the toolkit's own ``pyproject.toml``.

Names: ``NAME`` finds a model or diagram in whichever package offers it (it must be unique),
``PACKAGE:NAME`` in one package, ``FILE.py:FACTORY`` in a file. Loading failures name the
package, the entry point or file, the line and the name at fault.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import sys
import traceback
import warnings
import zipfile
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping

from toolkit.errors import PackageError, ToolkitError, ToolkitWarning
from toolkit.experiment import Experiment, load_experiment
from toolkit.model import FinalizedModel
from toolkit.names import did_you_mean

#: The entry-point group a model package registers itself in.
ENTRY_POINT_GROUP = "toolkit.model_packages"
#: Sample time [s] of a model run alone without an experiment (as ``toolkit simulate``'s).
MODEL_SAMPLE_TIME = 1e-3


def _where_defined(obj) -> str:
    """``file:line`` where a function (or a class) is defined, or its repr."""
    target = inspect.unwrap(obj)
    try:
        return f"{inspect.getsourcefile(target)}:{inspect.getsourcelines(target)[1]}"
    except (TypeError, OSError):
        return repr(obj)


def _first_doc_line(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def _failure_site(exc: BaseException) -> str:
    """``file:line`` where an exception was raised, skipping the import machinery."""
    if isinstance(exc, SyntaxError) and exc.filename:
        return f"{exc.filename}:{exc.lineno}"
    frames = [f for f in traceback.extract_tb(exc.__traceback__)
              if "importlib" not in f.filename and not f.filename.endswith(__file__)]
    return f"{frames[-1].filename}:{frames[-1].lineno}" if frames else "?"


@dataclass
class ModelPackage:
    """What a model package offers (see the module doc); every mapping is by name.

    * ``models``: ``name -> factory()`` returning a :class:`FinalizedModel` (built on demand);
    * ``diagrams``: ``name -> factory(experiment)`` returning a ``Diagram`` (or ``FlatDiagram``);
      ``experiment`` is one of the package's experiments or None for the diagram's default;
    * ``experiments``: a folder of ``*.toml`` files or ``name -> path``; read with
      ``load_experiment`` (default :func:`toolkit.experiment.load_experiment`, a package with
      its own experiment format passes its reader, ``path -> object``);
    * optional hooks the generic commands call when present: ``metrics(result) -> {name:
      value}``, ``figures(result, out_dir) -> [paths]``, ``rerun_layout``, ``report(out_dir)``
      (``toolkit report PACKAGE``: writes the package's report into ``out_dir`` [a folder],
      returns the path or paths written);
    * ``diagram_options``: ``diagram name -> {option: what it selects}``, the keyword arguments
      its factory takes beyond the experiment (e.g. a controller choice); every generic command
      that builds the diagram passes ``--option NAME=VALUE`` through to it;
    * ``commands``: the package's own part in generic commands, ``command name ->`` the hook
      type of that command (:data:`HOOK_TYPES`: :class:`SimulateHook`, :class:`CosimHook`,
      :class:`ExportHook`, :class:`ReportHook`; its own spellings and options, e.g. ``simulate
      SCENARIO --controller ...``); ``subcommands``: commands of its own,
      ``name -> register(subparsers)``
      (argparse, like the toolkit's ``toolkit/commands/*.py``).
    """

    name: str
    description: str = ""
    models: Mapping[str, Callable[[], FinalizedModel]] = field(default_factory=dict)
    diagrams: Mapping[str, Callable[[Any], Any]] = field(default_factory=dict)
    experiments: Mapping[str, Path] | Path | str = field(default_factory=dict)
    load_experiment: Callable[[Path], Any] | None = None
    metrics: Callable | None = None
    figures: Callable | None = None
    rerun_layout: Any = None
    report: Callable | None = None
    commands: Mapping[str, "Hook"] = field(default_factory=dict)
    subcommands: Mapping[str, Callable[[Any], None]] = field(default_factory=dict)
    #: where the package came from (set by discovery): entry point or file, for messages
    source: str = ""
    diagram_options: Mapping[str, Mapping[str, str]] = field(default_factory=dict)

    # ------------------------------------------------------------------------------ contents
    def hook(self, command: str) -> "Hook | None":
        """The package's hook of ``command`` (e.g. ``"simulate"``: a :class:`SimulateHook`), or
        None; a hook of another type, or for a command that takes none, is a PackageError."""
        hook = self.commands.get(command)
        if hook is None:
            return None
        expected = HOOK_TYPES.get(command)
        if expected is None:
            raise PackageError(f"model package {self.name!r} ({self.source}): commands"
                               f"[{command!r}]: no generic command {command!r} takes a hook"
                               + did_you_mean(command, HOOK_TYPES)
                               + f"; hooks: {', '.join(HOOK_TYPES)}")
        if not isinstance(hook, expected):
            raise PackageError(f"model package {self.name!r} ({self.source}): commands"
                               f"[{command!r}] is a {type(hook).__name__}, expected a "
                               f"toolkit.packages.{expected.__name__}")
        return hook

    def experiment_files(self) -> dict[str, Path]:
        """Experiment name -> TOML file, in name order."""
        if isinstance(self.experiments, (str, Path)):
            folder = Path(self.experiments)
            if not folder.is_dir():
                raise PackageError(f"model package {self.name!r} ({self.source}): experiments "
                                   f"folder {folder} does not exist")
            return {p.stem: p for p in sorted(folder.glob("*.toml"))}
        return {n: Path(p) for n, p in sorted(self.experiments.items())}

    def _factory(self, kind: str, name: str) -> Callable:
        table = self.models if kind == "model" else self.diagrams
        if name not in table:
            raise PackageError(f"model package {self.name!r} has no {kind} {name!r}"
                               + did_you_mean(name, table)
                               + f"; its {kind}s: {', '.join(table) or '(none)'}")
        factory = table[name]
        if not callable(factory):
            raise PackageError(f"model package {self.name!r} ({self.source}): {kind} {name!r} "
                               f"is a {type(factory).__name__}, not a factory function")
        return factory

    def _call(self, kind: str, name: str, *args, **options):
        factory = self._factory(kind, name)
        try:
            return factory(*args, **options)
        except ToolkitError:
            raise
        except Exception as exc:  # the package's code: say where it failed, not our traceback
            label = f"{kind} {name!r} factory {getattr(factory, '__qualname__', factory)}"
            site = _failure_site(exc)
            if site == "?":  # failed in the call itself: most likely the wrong signature
                takes = "no arguments" if kind == "model" else "one argument, the experiment " \
                    "(None for its default)"
                raise PackageError(f"model package {self.name!r}: calling {label} "
                                   f"({_where_defined(factory)}) failed: {type(exc).__name__}: "
                                   f"{exc}; a {kind} factory takes {takes}") from exc
            raise PackageError(f"model package {self.name!r}: {label} failed at {site}: "
                               f"{type(exc).__name__}: {exc}") from exc

    def model(self, name: str) -> FinalizedModel:
        """Build the model ``name`` (a :class:`FinalizedModel`, checked)."""
        model = self._call("model", name)
        if not isinstance(model, FinalizedModel):
            factory = self._factory("model", name)
            raise PackageError(
                f"model package {self.name!r}: model {name!r} factory "
                f"{getattr(factory, '__qualname__', factory)} ({_where_defined(factory)}) "
                f"returned a {type(model).__name__}, expected a FinalizedModel "
                "(Model(...).finalize())")
        return model

    def diagram(self, name: str, experiment=None, options: Mapping[str, Any] | None = None):
        """Build the diagram ``name`` for ``experiment`` (a Diagram or FlatDiagram) with the
        diagram ``options`` it declares (:attr:`diagram_options`), passed to its factory as
        keyword arguments; an option it does not declare is a PackageError naming them."""
        from toolkit.diagram import Diagram, FlatDiagram

        declared = self.diagram_options.get(name, {})
        for key in options or {}:
            if key not in declared:
                raise PackageError(
                    f"diagram {name!r} of model package {self.name!r} has no option {key!r}"
                    + did_you_mean(key, declared) + "; its options: "
                    + (", ".join(f"{k} ({why})" for k, why in declared.items()) or "(none)"))
        diagram = self._call("diagram", name, experiment, **dict(options or {}))
        if not isinstance(diagram, (Diagram, FlatDiagram)):
            factory = self._factory("diagram", name)
            raise PackageError(
                f"model package {self.name!r}: diagram {name!r} factory "
                f"{getattr(factory, '__qualname__', factory)} ({_where_defined(factory)}) "
                f"returned a {type(diagram).__name__}, expected a Diagram or FlatDiagram")
        return diagram

    def experiment(self, name: str):
        """Read the experiment ``name`` (with the package's reader, if it has one)."""
        files = self.experiment_files()
        if name not in files:
            raise PackageError(f"model package {self.name!r} has no experiment {name!r}"
                               + did_you_mean(name, files)
                               + f"; its experiments: {', '.join(files) or '(none)'}")
        if self.load_experiment is not None:
            return self.load_experiment(files[name])
        return load_experiment(files[name], package=self.name, name=name)

    def check_experiment(self, name: str):
        """Read experiment ``name`` and check it against the model it names (toolkit format
        only; a package's own reader checks its own files). Returns the experiment."""
        exp = self.experiment(name)
        if isinstance(exp, Experiment) and exp.model is not None:
            if exp.model not in self.models:
                raise PackageError(f"{exp.where('model')}: experiment {name!r} of package "
                                   f"{self.name!r} names the model {exp.model!r}, which the "
                                   "package does not offer" + did_you_mean(exp.model, self.models)
                                   + f"; its models: {', '.join(self.models) or '(none)'}")
            exp.check(self.model(exp.model))
        if isinstance(exp, Experiment) and exp.diagram is not None \
                and exp.diagram not in self.diagrams:
            raise PackageError(f"{exp.where('diagram')}: experiment {name!r} of package "
                               f"{self.name!r} names the diagram {exp.diagram!r}, which the "
                               "package does not offer" + did_you_mean(exp.diagram, self.diagrams))
        return exp

    def describe(self, kind: str, name: str) -> str:
        """One line about a model, diagram or experiment, without building it."""
        if kind == "experiment":
            try:
                return getattr(self.experiment(name), "description", "")
            except ToolkitError as exc:
                return f"(unreadable: {exc})"
        return _first_doc_line(self._factory(kind, name))


class DeprecatedAlias(argparse.Action):
    """An option's old spelling: stores into the new option's destination and says on stderr,
    in one line, what to write instead."""

    def __init__(self, option_strings, dest, instead: str = "", **kwargs):
        self.instead = instead
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"toolkit: note: {option_string} is deprecated; write {self.instead}",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


@dataclass(frozen=True)
class Option:
    """One option a package adds to a generic command, declared as data (no argparse calls).

    ``flag`` (``--controller``) is stored in ``args.<dest>`` (``controller``); ``type`` converts
    the text (None: kept as text; it may raise ``argparse.ArgumentTypeError``); ``switch``: a
    flag without a value (``store_true``; ``default`` then False); ``exclusive``: options of one
    hook sharing this name may not be given together; ``refusal``: why the option does not
    apply to a call the package does not handle (default: whose option it is); ``alias_of``:
    the flag is an old spelling of the command's own option ``alias_of`` (e.g. ``--experiment``),
    hidden from the help, storing into that option and saying so on stderr.
    """

    flag: str
    help: str
    default: Any = None
    type: Callable[[str], Any] | None = None
    metavar: str | None = None
    choices: tuple[str, ...] | None = None
    switch: bool = False
    exclusive: str | None = None
    refusal: str | None = None
    alias_of: str | None = None

    @property
    def dest(self) -> str:
        """The attribute of the parsed arguments that holds the option's value."""
        return (self.alias_of or self.flag).lstrip("-").replace("-", "_")

    def add_to(self, group) -> None:
        """Add the option to an argparse parser or argument group."""
        if self.alias_of is not None:
            group.add_argument(self.flag, dest=self.dest, action=DeprecatedAlias,
                               instead=f"{self.alias_of} ({self.help})", help=argparse.SUPPRESS,
                               metavar=self.metavar)
            return
        if self.switch:
            group.add_argument(self.flag, action="store_true", help=self.help)
            return
        extra = {k: v for k, v in (("type", self.type), ("metavar", self.metavar),
                                   ("choices", self.choices)) if v is not None}
        group.add_argument(self.flag, default=self.default, help=self.help, **extra)


@dataclass(frozen=True, kw_only=True)
class Hook:
    """What every hook says besides its call (the base of the hook types below).

    * ``handles(args) -> bool``: whether a call is the package's own (e.g. its scenario names);
      None: only the calls that name the package (``report PACKAGE``);
    * ``options``: the package's extra :class:`Option` s of the command; one given (not at its
      default) to a call the package does not handle is refused with its ``refusal``;
    * ``names``: what the package answers to in this command, for help and did-you-mean.
    """

    #: the generic command the hook type belongs to
    command: ClassVar[str] = ""
    handles: Callable[[argparse.Namespace], bool] | None = None
    options: tuple[Option, ...] = ()
    names: tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True)
class SimulateHook(Hook):
    """``toolkit simulate``: ``run(args) -> int`` runs a call the package handles (its files,
    its printout) and returns the exit code."""

    command: ClassVar[str] = "simulate"
    run: Callable[[argparse.Namespace], int]


@dataclass(frozen=True, kw_only=True)
class CosimHook(Hook):
    """``toolkit cosim``: ``run(args) -> int`` runs a call the package handles and returns the
    exit code."""

    command: ClassVar[str] = "cosim"
    run: Callable[[argparse.Namespace], int]


@dataclass(frozen=True, kw_only=True)
class ExportHook(Hook):
    """``toolkit export-fmu``: ``target(args) -> FinalizedModel | Diagram | FlatDiagram`` is what
    to export for a call the package handles, its options applied (the command exports it);
    ``takes(args)`` which options that call takes."""

    command: ClassVar[str] = "export-fmu"
    target: Callable[[argparse.Namespace], Any]
    #: the options (the command's and the hook's, by dest) a call takes; the command refuses
    #: any other given, naming it, before ``target`` runs (None: every option applies)
    takes: Callable[[argparse.Namespace], tuple[str, ...]] | None = None


@dataclass(frozen=True, kw_only=True)
class ReportHook(Hook):
    """``toolkit report``: ``write(args) -> int`` writes the package's report and returns the
    exit code; ``default``: the package whose report ``toolkit report`` writes when no PACKAGE
    is given (at most one installed package may say so)."""

    command: ClassVar[str] = "report"
    write: Callable[[argparse.Namespace], int]
    default: bool = False


#: The hook type of each generic command a package may take part in.
HOOK_TYPES: dict[str, type[Hook]] = {t.command: t for t in (SimulateHook, CosimHook, ExportHook,
                                                             ReportHook)}


def installed_packages() -> list[ModelPackage]:
    """Every installed package that loads (those that do not are left to ``toolkit list`` and
    to the command that names them, which report their errors)."""
    return Registry().packages()


def hooks_of(command: str) -> list[tuple[ModelPackage, Hook]]:
    """(package, hook) of every installed package with a hook for ``command``, by name."""
    found = []
    for pkg in installed_packages():
        try:
            hook = pkg.hook(command)
        except PackageError as exc:   # one package's wrong hook must not break the command
            warnings.warn(f"{exc}; it is left out of {command}", ToolkitWarning, stacklevel=2)
            continue
        if hook is not None:
            found.append((pkg, hook))
    return found


#: The attribute of the parsed arguments that records whose options they hold.
PACKAGE_OPTIONS = "package_options"


def add_package_options(parser, command: str) -> None:
    """Add every installed package's :class:`Option` s of ``command`` to ``parser`` (an
    argument group per package) and record, in ``args.package_options``, which package each
    belongs to. An option that clashes with one already there (the command's, another
    package's) is left out with the package's later ones, with a :class:`ToolkitWarning`."""
    owned: dict[str, tuple[str, str, Any, str | None]] = {}
    for pkg, hook in hooks_of(command):
        if not hook.options:
            continue
        group = parser.add_argument_group(f"options of model package {pkg.name}")
        exclusive: dict[str, Any] = {}
        for option in hook.options:
            if option.exclusive is not None and option.exclusive not in exclusive:
                exclusive[option.exclusive] = group.add_mutually_exclusive_group()
            where = group if option.exclusive is None else exclusive[option.exclusive]
            try:
                option.add_to(where)
            except argparse.ArgumentError as exc:  # one package must not break the command
                warnings.warn(f"model package {pkg.name!r} ({pkg.source}): its {command} "
                              f"options are left out: {exc}", ToolkitWarning, stacklevel=2)
                break
            if option.alias_of is None:   # an old spelling of the command's own: not the package's
                owned[option.dest] = (pkg.name, option.flag, False if option.switch
                                      else option.default, option.refusal)
    parser.set_defaults(**{PACKAGE_OPTIONS: owned})


def refuse_foreign_options(args, handled_by: str | None, what: str,
                           error: type[ToolkitError] = PackageError) -> None:
    """``error`` for the first package option given on the command line (not at its default)
    that the package handling the call (``handled_by``; None: the toolkit itself) does not
    own."""
    for dest, (owner, flag, default, why) in getattr(args, PACKAGE_OPTIONS, {}).items():
        if owner == handled_by or getattr(args, dest, default) == default:
            continue
        raise error(f"{flag} does not apply to {what}: "
                    f"{why or f'it is an option of model package {owner!r}'}; remove it")


def forwarding_getattr(module: str, targets: Callable[[list[ModelPackage]], list[Callable]]):
    """A module ``__getattr__`` that finds a missing name in the modules defining the hooks
    ``targets(packages)`` picks from the installed packages: code that imported a package's
    command helpers from a toolkit command module, before the commands moved into their
    packages, keeps working. Imports resolve against the installed distributions, so this reads
    their entry points directly (not through a substituted :func:`entry_points`)."""
    def __getattr__(name: str):
        if not name.startswith("__"):
            installed = sorted(metadata.entry_points(group=ENTRY_POINT_GROUP),
                               key=lambda ep: ep.name)
            for target in targets(Registry(installed).packages()):
                owner = sys.modules.get(getattr(target, "__module__", None) or "")
                if owner is not None and hasattr(owner, name):
                    return getattr(owner, name)
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    return __getattr__


def handler_of(command: str, args) -> tuple[ModelPackage, Hook] | None:
    """The first installed package (by name) whose hook of ``command`` handles ``args``."""
    for pkg, hook in hooks_of(command):
        if hook.handles is not None and hook.handles(args):
            return pkg, hook
    return None


# ------------------------------------------------------------------------------ discovery
def _as_package(obj, label: str, site: str) -> ModelPackage:
    """``obj`` (a ModelPackage or a factory of one) as a ModelPackage."""
    if callable(obj) and not isinstance(obj, ModelPackage):
        try:
            obj = obj()
        except ToolkitError:
            raise
        except Exception as exc:
            raise PackageError(f"{label}: calling {site} failed at {_failure_site(exc)}: "
                               f"{type(exc).__name__}: {exc}") from exc
    if not isinstance(obj, ModelPackage):
        raise PackageError(f"{label}: {site} gave a {type(obj).__name__}, expected a "
                           "toolkit.packages.ModelPackage (or a function returning one)")
    return obj


def entry_points() -> list[metadata.EntryPoint]:
    """The installed entry points of :data:`ENTRY_POINT_GROUP`, by name (not loaded)."""
    found = {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    return [found[n] for n in sorted(found)]


def load_entry_point(ep: metadata.EntryPoint) -> ModelPackage:
    """Import one entry point and return its package; failures raise :class:`PackageError`
    naming the package, the entry point, the distribution and the file and line."""
    dist = getattr(ep, "dist", None)
    dist_text = f", distribution {dist.name} {dist.version}" if dist is not None else ""
    label = f"model package {ep.name!r} (entry point {ep.name} = {ep.value}{dist_text})"
    try:
        obj = ep.load()
    except Exception as exc:
        remedy = f"fix it or uninstall it (pip uninstall {dist.name})" if dist is not None \
            else "fix it"
        raise PackageError(f"{label}: importing {ep.value} failed at {_failure_site(exc)}: "
                           f"{type(exc).__name__}: {exc}; {remedy}") from exc
    package = _as_package(obj, label, ep.value)
    package.source = package.source or f"entry point {ep.name} = {ep.value}{dist_text}"
    if package.name != ep.name:
        raise PackageError(f"{label}: the package calls itself {package.name!r}; name the entry "
                           f"point after the package ({package.name} = {ep.value})")
    return package


def run_factory(spec: str) -> tuple[Path, str, Callable, object]:
    """Import ``FILE.py`` of ``FILE.py:FACTORY`` and call ``FACTORY()``: (path, factory name,
    factory, what it returned). Every failure is a :class:`PackageError` naming the file and,
    for an exception in the user's code, the file:line it was raised at."""
    file_part, _, factory_name = spec.rpartition(":")
    path = Path(file_part)
    if not file_part.endswith(".py") or not factory_name:
        raise PackageError(f"{spec!r} is not FILE.py:FACTORY")
    if not path.is_file():
        raise PackageError(f"file {path} does not exist")
    module_name = f"toolkit_user_file_{abs(hash(str(path.resolve())))}"
    module_spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(module_spec)
    try:
        module_spec.loader.exec_module(module)
    except Exception as exc:  # the user's file: where it failed, not our traceback
        raise PackageError(f"importing {path} failed at {_failure_site(exc)}: "
                           f"{type(exc).__name__}: {exc}") from exc
    factory = getattr(module, factory_name, None)
    if not callable(factory):
        names = [n for n, v in vars(module).items() if callable(v) and not n.startswith("_")]
        raise PackageError(f"{path} has no function {factory_name!r}"
                           + did_you_mean(factory_name, names))
    try:
        made = factory()
    except ToolkitError:
        raise
    except Exception as exc:
        raise PackageError(f"{path}: {factory_name}() failed at {_failure_site(exc)}: "
                           f"{type(exc).__name__}: {exc}") from exc
    return path, factory_name, factory, made


def load_file(spec: str) -> ModelPackage:
    """The package of ``FILE.py:FACTORY``: the factory's model, diagram or whole package.

    A FinalizedModel becomes model ``FACTORY``, a Diagram / FlatDiagram diagram ``FACTORY``
    (built once, whatever the experiment) of a package named after the file.
    """
    from toolkit.diagram import Diagram, FlatDiagram

    path, factory_name, factory, made = run_factory(spec)
    label = f"file {path}"
    source = f"{path}:{factory_name}"
    if isinstance(made, ModelPackage):
        made.source = made.source or source
        return made
    if isinstance(made, FinalizedModel):
        return ModelPackage(path.stem, f"{source}", models={factory_name: lambda: made},
                            source=source)
    if isinstance(made, (Diagram, FlatDiagram)):
        return ModelPackage(path.stem, f"{source}",
                            diagrams={factory_name: lambda experiment=None: made}, source=source)
    raise PackageError(f"{label}: {factory_name}() ({_where_defined(factory)}) returned a "
                       f"{type(made).__name__}, expected a FinalizedModel, a Diagram or a "
                       "ModelPackage")


def load_fmu(spec: str) -> ModelPackage:
    """The package of a glass-box ``FILE.fmu`` the toolkit exported: the model or diagram it
    came from (:func:`toolkit.fmi.glassbox.load_glassbox`, its exact casadi Functions), named
    as the model or diagram was, in a package named after the file. An FMU without the
    glass-box files (another tool's), of an FmuSystem, or damaged is an :class:`FmiError` in
    one line saying what to do."""
    from toolkit.diagram import FlatDiagram
    from toolkit.errors import FmiError
    from toolkit.fmi.glassbox import is_glassbox, load_glassbox

    path = Path(spec)
    if path.is_file() and zipfile.is_zipfile(path) and not is_glassbox(path):
        raise FmiError(f"{spec} is an ordinary FMU, not a glass-box FMU the toolkit exported: "
                       "it holds no model or diagram to load; co-simulate it with `toolkit "
                       f"cosim {spec}` (or name it in a connection file)")
    made = load_glassbox(path)
    source = str(path)
    if isinstance(made, FinalizedModel):
        return ModelPackage(path.stem, f"glass-box FMU {source}",
                            models={made.name: lambda: made}, source=source)
    if isinstance(made, FlatDiagram):
        return ModelPackage(path.stem, f"glass-box FMU {source}",
                            diagrams={made.name: lambda experiment=None: made}, source=source)
    raise FmiError(f"{spec} was exported from an FmuSystem (sampled, or of MX Functions), not "
                   "from a model or a diagram: no command takes it as one; give the command "
                   f"what it was built from, or co-simulate it with `toolkit cosim {spec}`")


@dataclass(frozen=True)
class Found:
    """A model or diagram found by name: its package, kind (``model``/``diagram``) and name;
    ``ref`` is the name it was asked by (``NAME``, ``PACKAGE:NAME`` or ``FILE.py:FACTORY``)."""

    package: ModelPackage
    kind: str
    name: str
    ref: str = field(default="", compare=False)

    def build(self, experiment=None, options: Mapping[str, Any] | None = None):
        """The FinalizedModel, or the diagram for ``experiment`` with its diagram ``options``
        (a model has none: options given are a PackageError)."""
        if self.kind == "model":
            self._no_options(options)
            return self.package.model(self.name)
        return self.package.diagram(self.name, experiment, options)

    def _no_options(self, options) -> None:
        if options:
            raise PackageError(f"{self.ref or self.name!r} is a model: it takes no diagram "
                               f"options ({', '.join(options)}); they belong to a package's "
                               "diagrams (toolkit list)")

    def runnable(self, experiment=None, options: Mapping[str, Any] | None = None):
        """A diagram that runs what was found: the diagram built for ``experiment``, or the
        model alone in its open-loop diagram (:func:`toolkit.open_loop.open_loop_diagram`, see
        :meth:`model_note`) with the experiment's sample time, parameters, start values and
        inputs (without an experiment: every start value, a sample time of
        :data:`MODEL_SAMPLE_TIME`)."""
        if self.kind == "diagram":
            return self.package.diagram(self.name, experiment, options)
        self._no_options(options)
        from toolkit.open_loop import open_loop_diagram

        model = self.package.model(self.name)
        if not isinstance(experiment, Experiment):
            return open_loop_diagram(model, MODEL_SAMPLE_TIME)
        experiment.check(model)
        if experiment.parameters:
            model = model.with_parameters(experiment.parameters)
        return open_loop_diagram(model, experiment.sample_time, inputs=experiment.inputs,
                                 start=experiment.start)

    def model_note(self) -> str:
        """For a model, one line saying how its open-loop diagram names it ('' for a diagram)."""
        if self.kind != "model":
            return ""
        return (f"note: {self.name!r} is a model: it runs alone, driven by its inputs, as block "
                "'plant' of an open-loop diagram: its parameters are plant.NAME, its start "
                "values plant.x, its states and outputs the signals plant.out_NAME, its inputs "
                "the constants input_NAME.value")


class Registry:
    """Every installed model package, loaded on first use (one registry per command run)."""

    def __init__(self, eps: list[metadata.EntryPoint] | None = None):
        self._eps = entry_points() if eps is None else eps
        self._loaded: dict[str, ModelPackage] = {}
        self.errors: dict[str, PackageError] = {}

    def names(self) -> list[str]:
        """Names of the installed packages (entry-point names)."""
        return [ep.name for ep in self._eps]

    def package(self, name: str) -> ModelPackage:
        """The installed package ``name`` (loading it raises on failure)."""
        if name not in self._loaded:
            eps = {ep.name: ep for ep in self._eps}
            if name not in eps:
                raise PackageError(f"no model package {name!r} is installed"
                                   + did_you_mean(name, eps)
                                   + f"; installed: {', '.join(eps) or '(none)'}")
            self._loaded[name] = load_entry_point(eps[name])
        return self._loaded[name]

    def packages(self) -> list[ModelPackage]:
        """Every package that loads; the others' errors are kept in :attr:`errors`."""
        good = []
        for name in self.names():
            try:
                good.append(self.package(name))
            except PackageError as exc:
                self.errors[name] = exc
        return good

    def find(self, ref: str, kinds: tuple[str, ...] = ("model", "diagram")) -> Found:
        """The model or diagram ``ref`` names: ``NAME``, ``PACKAGE:NAME`` or ``FILE.py:FACTORY``.

        ``NAME`` must be offered by exactly one installed package. A package that fails to
        load is warned about (:class:`ToolkitWarning`) when the name is found elsewhere, and
        its error raised when it is not.
        """
        head, sep, tail = ref.rpartition(":")
        if sep and head.endswith(".py"):
            return self._one(load_file(ref), tail, kinds, ref)
        if sep:
            return self._one(self.package(head), tail, kinds, ref)
        hits = [Found(pkg, kind, ref) for pkg in self.packages() for kind in kinds
                if ref in (pkg.models if kind == "model" else pkg.diagrams)]
        if len(hits) > 1:
            raise PackageError(f"{ref!r} is offered by several packages ("
                               + ", ".join(f"{h.package.name}:{ref} ({h.kind})" for h in hits)
                               + "); name one as PACKAGE:NAME")
        if hits:
            for name, exc in self.errors.items():
                warnings.warn(f"skipped model package {name!r}: {exc}", ToolkitWarning,
                              stacklevel=2)
            return hits[0]
        if self.errors:
            raise next(iter(self.errors.values()))
        offered = [n for pkg in self._loaded.values() for kind in kinds
                   for n in (pkg.models if kind == "model" else pkg.diagrams)]
        what = " or ".join(kinds)
        raise PackageError(f"no installed package offers a {what} {ref!r}"
                           + did_you_mean(ref, offered)
                           + f"; known: {', '.join(sorted(offered)) or '(none)'} (see toolkit "
                           "list), or give FILE.py:FACTORY")

    @staticmethod
    def _one(package: ModelPackage, name: str, kinds: tuple[str, ...], ref: str) -> Found:
        for kind in kinds:
            if name in (package.models if kind == "model" else package.diagrams):
                return Found(package, kind, name)
        offered = [n for kind in kinds
                   for n in (package.models if kind == "model" else package.diagrams)]
        raise PackageError(f"{ref!r}: model package {package.name!r} has no "
                           f"{' or '.join(kinds)} {name!r}" + did_you_mean(name, offered)
                           + f"; it offers: {', '.join(offered) or '(none)'}")


def resolve(ref: str, kinds: tuple[str, ...] = ("model", "diagram"), *,
            prefer: bool = False, registry: Registry | None = None) -> Found:
    """The model or diagram ``ref`` names: the one resolution of a command's target.

    ``ref`` is ``NAME`` (offered by exactly one installed package), ``PACKAGE:NAME``,
    ``FILE.py:FACTORY`` or ``FILE.fmu``, a glass-box FMU (:func:`load_fmu`: the model or
    diagram it was exported from); ``kinds`` what it may name. With ``prefer`` the first of ``kinds``
    that offers ``ref`` wins (``("diagram", "model")``: a package's diagram before a model of
    the same name), else ``ref`` must name one thing of any of them. A name that names nothing
    is refused naming every kind. Libraries take what this returns, never a name.
    """
    head, sep, tail = ref.rpartition(":")
    if ref.lower().endswith(".fmu"):   # a glass-box FMU: the one thing it holds
        package = load_fmu(ref)
        found = Registry._one(package, next(iter({**package.models, **package.diagrams})),
                              kinds, ref)
    elif sep and head.endswith(".py"):   # the file runs once
        found = Registry._one(load_file(ref), tail, kinds, ref)
    else:
        registry = registry or Registry()
        found = None
        for group in ([(k,) for k in kinds] if prefer and len(kinds) > 1 else []):
            try:
                found = registry.find(ref, group)
                break
            except PackageError:
                pass
        found = found or registry.find(ref, kinds)   # raises, naming every kind
    return replace(found, ref=ref)


def resolve_experiment(found: Found, ref: str | None, *, base: Path | str | None = None,
                       error: type[ToolkitError] = PackageError):
    """The experiment ``ref`` names for ``found`` (an :class:`ExperimentProtocol`, or None for
    None): one of its package's experiments, or an experiment TOML file (relative to ``base``
    when given and not absolute); a file that does not exist is an ``error``."""
    if ref is None:
        return None
    if ref.endswith(".toml") and ref not in found.package.experiment_files():
        path = Path(ref)
        if base is not None and not path.is_absolute():
            path = Path(base) / path
        if not path.is_file():
            raise error(f"experiment file {path} does not exist")
        return load_experiment(path)
    return found.package.experiment(ref)


def resolve_run(ref: str, experiment: str | None = None, *, base: Path | str | None = None,
                error: type[ToolkitError] = PackageError) -> tuple[Found, Any]:
    """(what runs, its experiment or None) for ``DIAGRAM_OR_MODEL [EXPERIMENT]``: the diagram
    ``ref`` names or, when there is none, the model (run alone by :meth:`Found.runnable`), and
    :func:`resolve_experiment` of ``experiment``; a ``FILE.py:FACTORY`` relative to ``base``
    (when given) is read from there."""
    head, sep, tail = ref.rpartition(":")
    if sep and head.endswith(".py") and base is not None and not Path(head).is_absolute():
        ref = f"{Path(base) / head}:{tail}"
    elif ref.lower().endswith(".fmu") and base is not None and not Path(ref).is_absolute():
        ref = str(Path(base) / ref)
    found = resolve(ref, ("diagram", "model"), prefer=True)
    return found, resolve_experiment(found, experiment, base=base, error=error)


def package_run(diagram: str, experiment: str | None = None, duration: float | None = None,
                base=None, note=None):
    """``(label, Run, diagram)`` of a registered diagram or model (``NAME``,
    ``PACKAGE:NAME`` or ``FILE.py:FACTORY``) for ``experiment`` (one of the package's, or a
    ``.toml`` file; None: the diagram's default), ``duration`` [s] overriding the
    experiment's; relative files are taken relative to ``base``. A model runs alone in its
    open-loop diagram; ``note(text)`` is then told how that diagram names the model's
    parameters and signals. The names are resolved here (:func:`resolve_run`); the run is made
    of the objects by :func:`toolkit.sensitivity.experiment_run`."""
    from toolkit.errors import SensitivityError
    from toolkit.sensitivity import experiment_run

    found, exp = resolve_run(diagram, experiment, base=base, error=SensitivityError)
    if found.kind == "model" and note is not None:
        note(found.model_note())
    built = found.runnable(exp)
    return (*experiment_run(built, exp, duration, owner=f"{found.kind} {found.name!r}"), built)


def build_diagram(ref: str, experiment: str | None = None):
    """The diagram ``ref`` names (:func:`resolve`), built for its package's experiment
    ``experiment`` (None: its default): what a library that takes diagrams by the names written
    in a file (a co-simulation's connection file) is handed by the command."""
    found = resolve(ref, ("diagram",))
    return found.build(resolve_experiment(found, experiment))


def find(ref: str, kinds: tuple[str, ...] = ("model", "diagram")) -> Found:
    """:func:`resolve` of ``ref`` among ``kinds``."""
    return resolve(ref, kinds)


def find_runnable(ref: str, registry: Registry | None = None) -> Found:
    """:func:`resolve` of a diagram or, when there is none, the model (which
    :meth:`Found.runnable` runs alone)."""
    return resolve(ref, ("diagram", "model"), prefer=True, registry=registry)


def find_model(ref: str) -> FinalizedModel:
    """The FinalizedModel ``ref`` names (``NAME``, ``PACKAGE:NAME`` or ``FILE.py:FACTORY``)."""
    return resolve(ref, ("model",)).build()


__all__ = ["package_run", "ENTRY_POINT_GROUP", "ModelPackage", "Option", "DeprecatedAlias", "Hook",
           "SimulateHook", "CosimHook",
           "ExportHook", "ReportHook", "HOOK_TYPES", "hooks_of", "handler_of",
           "add_package_options", "refuse_foreign_options", "installed_packages",
           "forwarding_getattr", "Registry", "Found", "entry_points",
           "load_entry_point", "load_file", "load_fmu", "resolve", "resolve_experiment", "resolve_run",
           "build_diagram",
           "find", "find_model", "find_runnable",
           "MODEL_SAMPLE_TIME"]
