"""Names: what a legal name is, the names of a vector's components, and the did-you-mean hint
every error message about a name ends with.

A bottom module: it imports nothing from the toolkit but :mod:`toolkit.errors`, so every layer
(models, blocks, diagrams, results, FMI, commands, model packages) can use it without reaching
sideways into a higher module.
"""

from __future__ import annotations

import difflib
import keyword
import re
from typing import Iterable, Sequence

from toolkit.errors import ModelError

#: A legal name: a letter, then letters, digits and underscores (usable in C, Python and FMI).
IDENTIFIER = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """A ``" (did you mean 'x'?)"`` suffix for error messages, or ``""`` when nothing is close."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def check_name(name: str, what: str) -> None:
    """Raise :class:`ModelError` unless ``name`` is a legal identifier (letter, then [A-Za-z0-9_])."""
    if not isinstance(name, str) or not IDENTIFIER.match(name) or keyword.iskeyword(name):
        raise ModelError(
            f"{what} name {name!r} is not a legal identifier: use a letter followed by letters, "
            "digits or underscores (no spaces, dots or brackets; not a Python keyword)"
        )


def check_variable_name(name: str, what: str) -> None:
    """:func:`check_name` for each dot-separated part: a model variable may carry a
    hierarchical name (``motor.inertia.w``), as in a Modelica result file."""
    if not isinstance(name, str) or not all(
            IDENTIFIER.match(part) and not keyword.iskeyword(part) for part in name.split(".")):
        raise ModelError(
            f"{what} name {name!r} is not a legal identifier: use a letter followed by letters, "
            "digits or underscores (no spaces or brackets; not a Python keyword), or such names "
            "joined by single dots for a hierarchical name (motor.inertia.w)")


def check_prefix_name(name: str, what: str, error: type[Exception] = ModelError) -> None:
    """:func:`check_name`, plus what CasADi demands of a name that generated Function names
    start with (``NAME_ode``, ``NAME_fmu_step``): no ``__`` and no trailing ``_``."""
    try:
        check_name(name, what)
    except ModelError as exc:
        raise error(str(exc)) from None
    if "__" in name or name.endswith("_"):
        raise error(f"{what} name {name!r} has a double or trailing underscore, which CasADi "
                    "refuses in the names of the generated functions; use single underscores "
                    "between letters and digits, e.g. " + repr(re.sub("_+", "_", name).strip("_")))


def component_labels(labels: Sequence[str], width: int) -> tuple[str, ...]:
    """Component names: the labels, else ``""`` for a scalar and ``"0".."n-1"`` for a vector."""
    if labels:
        return tuple(labels)
    return ("",) if width == 1 else tuple(str(i) for i in range(width))


__all__ = ["IDENTIFIER", "did_you_mean", "check_name", "check_variable_name",
           "check_prefix_name", "component_labels"]
