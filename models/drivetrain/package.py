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


def drivetrain():
    """The drivetrain plant, compiled from its acausal components (cached per process)."""
    from .plant import drivetrain_plant
    return drivetrain_plant()


def speed_loop(experiment=None):
    """The PI speed loop around the drivetrain, set up by an experiment."""
    from .control import speed_loop as build
    return build(experiment)


def metrics(result) -> dict[str, float]:
    """Overshoot, settling, ISE, load-step drop and recovery, peak current and torsion."""
    from .control import speed_metrics
    return speed_metrics(result)


def rerun_layout():
    """The Rerun layout of a speed-loop run."""
    from .report import rerun_layout as layout
    return layout()


def report(out_dir, **options):
    """Write the drivetrain report into the folder ``out_dir``; returns the files written."""
    from .report import write_report
    return write_report(package(), out_dir, **options)


def package() -> ModelPackage:
    """The drivetrain as a model package: acausal plant, PI speed loop, experiments, report.

    Every ``toolkit`` command reads this; the plant, the controller and the report are imported
    by the functions above when a command uses them."""
    return ModelPackage(
        "drivetrain", "24 V DC motor, gear and elastic shaft from acausal components, PI speed "
        "control", models={"drivetrain": drivetrain}, diagrams={"speed_loop": speed_loop},
        experiments=EXPERIMENTS, metrics=metrics, rerun_layout=rerun_layout, report=report)
