"""What the wheeled-robot package offers the toolkit (its entry point in ``pyproject.toml``).

Registered exactly like a user's package::

    [project.entry-points."toolkit.model_packages"]
    wheeled_robot = "toolkit.models.wheeled_robot.package:package"

Its experiments are the scenario files of ``scenarios/`` in the robot's own format (read by
:func:`~toolkit.models.wheeled_robot.model.scenario.load_scenario`); its diagrams take a scenario.
Its own spellings of the generic commands (``toolkit simulate E4 --controller enn-fpd``,
``toolkit cosim E4 --controller enn-fpd``, ``toolkit report``,
``toolkit export-fmu fig1 --experiment E3``) and its ``build-plant`` command
are in :mod:`~toolkit.models.wheeled_robot.commands`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

from toolkit.packages import ModelPackage

#: The scenario the diagrams are built for when none is given.
DEFAULT_SCENARIO = "E4"
#: The configuration of Fig. 1 the package's diagrams use (the paper's full controller).
DEFAULT_CONTROLLER = "enn_fpd"


def wheeled_robot():
    """The plant, derived variant ((x, y) = axle midpoint), consistent parameter set."""
    from toolkit.models.wheeled_robot.model.plant import wheeled_robot_plant

    return wheeled_robot_plant("derived")


def wheeled_robot_paper():
    """The plant, paper variant ((x, y) = point P_d, eq. 11), consistent parameter set."""
    from toolkit.models.wheeled_robot.model.plant import wheeled_robot_plant

    return wheeled_robot_plant("paper")


def fig1(scenario=None, controller: str = DEFAULT_CONTROLLER):
    """Fig. 1: the closed loop of a scenario under the Elman-fuzzy hybrid controller."""
    from toolkit.models.wheeled_robot.control.fig1 import build_diagram

    return build_diagram(scenario or DEFAULT_SCENARIO, controller)


def fig1_controller(scenario=None, controller: str = DEFAULT_CONTROLLER):
    """Fig. 1 without its plant: inputs Z and wheel_rates, output tau (for co-simulation)."""
    from toolkit.models.wheeled_robot.control.cosim import controller_diagram
    from toolkit.models.wheeled_robot.control.fig1 import assemble

    return controller_diagram(assemble(scenario or DEFAULT_SCENARIO, controller))


#: The diagrams' option: the controller configuration of Fig. 1 (``--option controller=pd``).
CONTROLLER_OPTION = {"controller": "pd, fpd, enn-pd or enn-fpd (default: the paper's enn-fpd)"}


def package() -> ModelPackage:
    """The wheeled robot as a model package."""
    from toolkit.models.wheeled_robot.model.scenario import SCENARIO_DIR, load_scenario

    return ModelPackage(
        "wheeled_robot",
        "differential-drive robot under Elman-fuzzy hybrid force/position control (the paper)",
        models={"wheeled_robot": wheeled_robot, "wheeled_robot_paper": wheeled_robot_paper},
        diagrams={"fig1": fig1, "fig1_controller": fig1_controller},
        experiments=SCENARIO_DIR, load_experiment=load_scenario,
        commands=_Commands("hooks"), subcommands=_Commands("subcommands"),
        rerun_layout=rerun_layout, metrics=run_metrics,
        diagram_options={"fig1": CONTROLLER_OPTION, "fig1_controller": CONTROLLER_OPTION})


class _Commands(Mapping):
    """The package's command hooks or its own commands, from :mod:`.commands`: imported when a
    command asks for them (``toolkit list`` never does)."""

    def __init__(self, which: str):
        self.which = which

    @functools.cached_property
    def _table(self) -> dict:
        from toolkit.models.wheeled_robot import commands

        if self.which == "subcommands":
            return {"build-plant": commands.register_build_plant}
        return commands.command_hooks()

    def __getitem__(self, name: str):
        return self._table[name]

    def __iter__(self):
        return iter(self._table)

    def __len__(self) -> int:
        return len(self._table)


def run_metrics(result):
    """Per-run metrics of a Fig. 1 sweep run (:func:`.robustness.run_metrics`)."""
    from toolkit.models.wheeled_robot.reproduction.robustness import run_metrics as metrics

    return metrics(result)


def rerun_layout():
    """The robot's Rerun layout (map and Figs. 2–9 panels); imported when a recording is made."""
    from toolkit.models.wheeled_robot.reproduction.rerun_layout import LAYOUT

    return LAYOUT
