"""What the toolkit's commands share on the command line: one meaning per option name
(:data:`OPTIONS`, added with :func:`add_option`), the options of a command that runs something,
the argparse types, and the reading of a diagram's parameter file.

Every command adds a shared option through :func:`add_option`, so that ``--params`` (say)
has one destination, one type and one meaning everywhere; a command may add what the option
does for it, after the meaning (``MEANING; DETAIL``), and its own default.
``tests/test_hooks.py`` walks every command's parser and checks it. An option's old
spelling stays working for a while (:func:`add_deprecated`): it says on stderr, in one line,
what to write instead.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from toolkit.errors import LinearizationError, SimulationError, ToolkitError
from toolkit.packages import DeprecatedAlias
from toolkit.parameters import key_line, read_toml


# ------------------------------------------------------------------------------ argparse types
def parse_setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` -> (key, value); VALUE is read as TOML (``0.005``, ``false``, ``[0, 0, 0]``),
    anything that is not a TOML value is a string (``plant_variant=paper``)."""
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key or not raw:
        raise argparse.ArgumentTypeError(
            f"--set {text!r}: expected KEY=VALUE, e.g. --set enn_learning_rate=0.005")
    try:
        value = tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def positive_seconds(text: str) -> float:
    """argparse type of ``--duration``: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: the duration must be a finite number of "
                                         "seconds > 0")
    return value


# ------------------------------------------------------------------------------ the option table
@dataclass(frozen=True)
class Meaning:
    """What a shared option means in every command: its flag, help (the meaning), the type
    its text is read with, its metavar and argparse action (None: store a value)."""

    flag: str
    help: str
    type: Callable[[str], Any] | None = None
    metavar: str | None = None
    action: str | None = None
    choices: tuple[str, ...] | None = None

    @property
    def dest(self) -> str:
        return self.flag.lstrip("-").replace("-", "_")


#: The options more than one command takes, each with its one meaning.
OPTIONS: dict[str, Meaning] = {m.flag: m for m in (
    Meaning("--out", "output folder", type=Path, metavar="DIR"),
    Meaning("--params", "parameter values: a parameter set name or a TOML parameter file",
            metavar="NAME|FILE.toml"),
    Meaning("--experiment", "the experiment: one of the package's (toolkit list) or an "
            "experiment .toml file", metavar="NAME|FILE.toml"),
    Meaning("--duration", "simulated time [s]", type=positive_seconds, metavar="S"),
    Meaning("--set", "override one setting, KEY=VALUE (repeatable)", type=parse_setting,
            metavar="KEY=VALUE", action="append"),
    Meaning("--no-progress", "do not show the progress line on stderr", action="store_true"),
    Meaning("--cc", "C compiler command (default: $CC, else cc)", metavar="CC"),
    Meaning("--fmi", "FMI version", metavar="2|3", choices=("2", "3")),
    Meaning("--values", "parameter values to apply before the runs: a TOML file with a "
            "[parameters] table", type=Path, metavar="FILE.toml"),
    Meaning("--option", "a diagram option its package declares, NAME=VALUE (repeatable), "
            "e.g. controller=pd", type=parse_setting, metavar="NAME=VALUE", action="append"),
    Meaning("--solver", "how the continuous states are integrated: rk4 (fixed step), dopri5 "
            "(adaptive) or rodas4 (stiff), see docs/solvers.md"),
    Meaning("--rtol", "relative tolerance of a variable-step solver", type=float,
            metavar="TOL"),
    Meaning("--atol", "absolute tolerance of a variable-step solver", type=float,
            metavar="TOL"),
)}


def diagram_options(args: argparse.Namespace, error: type[ToolkitError]) -> dict[str, object]:
    """``{name: value}`` of the ``--option NAME=VALUE`` given (a name given twice: ``error``)."""
    from toolkit.runs import overrides_from

    return overrides_from(getattr(args, "option", None), error, "--option")


def option_help(flag: str, detail: str = "") -> str:
    """The help of a shared option: its meaning, then what it does in this command."""
    meaning = OPTIONS[flag].help
    return f"{meaning}; {detail}" if detail else meaning


def add_option(p, flag: str, detail: str = "", *, default=None, action: str | None = None,
               choices: tuple[str, ...] | None = None):
    """Add the shared option ``flag`` (:data:`OPTIONS`) to ``p`` with its one meaning;
    ``detail`` says what it does in this command (its default, where it applies); ``action``
    may make a value option repeatable (``append``); ``choices`` narrows the values this
    command takes."""
    m = OPTIONS[flag]
    kwargs: dict[str, Any] = {"help": option_help(flag, detail)}
    action = action or m.action
    if action is not None:
        kwargs["action"] = action
    if action != "store_true":
        kwargs.update(default=default, metavar=m.metavar)
        if m.type is not None:
            kwargs["type"] = m.type
        if (choices or m.choices) is not None:
            kwargs["choices"] = choices or m.choices
    return p.add_argument(flag, **kwargs)


def add_deprecated(p, old: str, dest: str, instead: str, **kwargs) -> None:
    """Keep ``old`` working as a hidden alias storing into ``dest``, with a one-line note on
    stderr naming ``instead``."""
    p.add_argument(old, dest=dest, action=DeprecatedAlias, instead=instead,
                   help=argparse.SUPPRESS, **kwargs)


#: The destination of the short form of the experiment, a positional EXPERIMENT.
EXPERIMENT_ARG = "experiment_arg"


def add_experiment(p, detail: str = "", positional: bool = True) -> None:
    """``--experiment NAME|FILE.toml``, and (``positional``) its short form, an optional
    EXPERIMENT after the command's target; :func:`merge_experiment` makes them one."""
    if positional:
        p.add_argument(EXPERIMENT_ARG, metavar="EXPERIMENT", nargs="?", default=None,
                       help="the experiment, the short form of --experiment")
    add_option(p, "--experiment", detail)


def merge_experiment(args: argparse.Namespace, error: type[ToolkitError],
                     short: str | None = None) -> None:
    """``args.experiment``: ``--experiment`` or the short form (``short``, default the
    positional EXPERIMENT); both, naming different experiments, is an ``error``."""
    given = short if short is not None else getattr(args, EXPERIMENT_ARG, None)
    if given is None:
        return
    if args.experiment is not None and args.experiment != given:
        raise error(f"the experiment is given twice (EXPERIMENT {given} and --experiment "
                    f"{args.experiment}); give it once")
    args.experiment = given


def add_run_arguments(p: argparse.ArgumentParser, set_help: str) -> None:
    """The options of a command that runs something: ``--duration``, ``--out``, ``--set`` and
    ``--no-progress``."""
    add_option(p, "--duration", "default: the experiment's duration")
    add_option(p, "--out", "default: build/runs")
    add_option(p, "--set", set_help)
    add_option(p, "--no-progress")


#: What ``--params`` is for a model and for a diagram, in the commands that take both.
PARAMS_DETAIL = ("a model's set or parameter file; for a diagram a TOML file with a "
                 "[parameters] table of \"block.param\" = value lines")


def add_params_argument(p: argparse.ArgumentParser, detail: str = PARAMS_DETAIL) -> None:
    """``--params NAME|FILE.toml``, with one meaning in every command that runs a model."""
    add_option(p, "--params", detail)


# ----------------------------------------------------------------------- a diagram's parameters
def _flat_keys(table: dict, prefix: str = "") -> dict:
    """TOML tables to dotted keys: ``k = {k = 2}`` and ``"k.k" = 2`` both give ``{"k.k": 2}``."""
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flat_keys(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def diagram_parameters(path: Path, flat,
                       error: type[ToolkitError] = LinearizationError) -> dict:
    """``{"block.param": value}`` from the ``[parameters]`` table of ``path``, checked against the
    diagram ``flat``; errors (``error``) name the file (and line)."""
    data, text = read_toml(path, error)
    table = data.get("parameters")
    if not isinstance(table, dict):
        raise error(f"{path}: missing [parameters] table with \"block.param\" = "
                                 "value lines")
    values = _flat_keys(table)
    for key, value in values.items():
        line = key_line(text, key, "parameters") or key_line(text, key.rsplit(".", 1)[-1],
                                                             "parameters")
        where = f"{path}:{line}" if line else str(path)
        try:
            flat.parameter_vector({key: value})
        except (SimulationError, ValueError, TypeError) as exc:  # names the parameter at fault
            raise error(f"{where}: {exc}") from None
    return values


def diagram_parameter_file(params: str, flat, error: type[ToolkitError]) -> dict:
    """``{"block.param": value}`` of ``--params FILE.toml`` for the diagram ``flat``; a name
    (a model's parameter set) is an ``error``: a diagram has none of its own."""
    if not str(params).endswith(".toml"):
        raise error(f"--params {params}: diagram {flat.name} has no named parameter sets; give a "
                    "TOML file with a [parameters] table of \"block.param\" = value lines")
    if not Path(params).is_file():
        raise error(f"--params {params}: no such file")
    return diagram_parameters(Path(params), flat, error)


def apply_values(run, path: Path):
    """``run`` with the parameter values of the TOML file ``path`` applied (checked)."""
    import numpy as np

    from toolkit.errors import SensitivityError

    try:
        values = diagram_parameters(path, run.flat)
    except LinearizationError as exc:
        raise SensitivityError(str(exc)) from None
    for key, value in values.items():
        bad = ~np.isfinite(np.asarray(value, dtype=float))
        if bad.any():
            line = key_line(path.read_text(), key, "parameters") or key_line(
                path.read_text(), key.rsplit(".", 1)[-1], "parameters")
            what = "not a number (NaN)" if np.isnan(np.asarray(value, dtype=float)).any() \
                else "not finite"
            raise SensitivityError(f"{path}:{line or '?'}: parameter {key!r} = {value} is "
                                   f"{what}; give a finite value")
    return run.with_parameters(run.flat.params.vector(run.p, values))


__all__ = ["apply_values", "diagram_options", "OPTIONS", "Meaning", "add_option",
           "option_help", "add_deprecated",
           "add_experiment", "merge_experiment", "EXPERIMENT_ARG", "PARAMS_DETAIL",
           "add_run_arguments", "add_params_argument", "parse_setting", "positive_seconds",
           "diagram_parameters", "diagram_parameter_file"]
