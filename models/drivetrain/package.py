"""What the drivetrain package offers the toolkit (its entry point in ``pyproject.toml``)::

    [project.entry-points."toolkit.model_packages"]
    drivetrain = "toolkit.models.drivetrain.package:package"
"""

from __future__ import annotations

from pathlib import Path

from toolkit.packages import ModelPackage

HERE = Path(__file__).resolve().parent
EXPERIMENTS = HERE / "experiments"
#: The tuning spec of the PI gains (``toolkit tune``) and the robustness sweep (``toolkit sweep
#: drivetrain:speed_loop SWEEP``).
TUNING = HERE / "tuning" / "pi_gains.toml"
SWEEP = HERE / "sweeps" / "load_variation.toml"


def package() -> ModelPackage:
    """The drivetrain as a model package: acausal plant, PI speed loop, experiments, report."""
    from toolkit.models.drivetrain.control import speed_loop, speed_metrics
    from toolkit.models.drivetrain.plant import drivetrain_plant
    from toolkit.models.drivetrain.report import rerun_layout, write_report

    return ModelPackage(
        "drivetrain", "24 V DC motor, gear and elastic shaft from acausal components, PI speed "
        "control", models={"drivetrain": drivetrain_plant}, diagrams={"speed_loop": speed_loop},
        experiments=EXPERIMENTS, metrics=speed_metrics, rerun_layout=rerun_layout,
        report=write_report)
