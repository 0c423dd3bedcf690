"""What the cart–pole package offers the toolkit (its entry point in ``pyproject.toml``)::

    [project.entry-points."toolkit.model_packages"]
    cart_pole = "toolkit.models.cart_pole.package:package"

Every ``toolkit`` command (``--help`` and ``list`` too) reads this; the plant, the controller
and the report are imported by the functions below when a command uses them.
"""

from __future__ import annotations

from pathlib import Path

from toolkit.packages import ModelPackage

EXPERIMENTS = Path(__file__).resolve().parent / "experiments"


def cart_pole():
    """The cart–pole plant, finalized, with the default parameters (m_pole = 0.1 kg)."""
    from .plant import cart_pole_plant

    return cart_pole_plant()


def balance(experiment=None):
    """The cart–pole balanced by LQR state feedback, set up by an experiment."""
    from .control import balance_diagram

    return balance_diagram(experiment)


def metrics(result) -> dict[str, float]:
    """Peak |θ| [rad], peak |x| [m], peak |F| [N] and final |θ| [rad] of a balance run."""
    from .control import balance_metrics

    return balance_metrics(result)


def report(out_dir, **options):
    """Write the cart–pole report into the folder ``out_dir``; returns the files written."""
    from .report import write_report

    return write_report(package(), out_dir, **options)


def package() -> ModelPackage:
    """The cart–pole as a model package: plant, balance loop, three experiments, report."""
    return ModelPackage(
        "cart_pole", "inverted pendulum on a cart, balanced by LQR state feedback",
        models={"cart_pole": cart_pole}, diagrams={"balance": balance},
        experiments=EXPERIMENTS, metrics=metrics, report=report)
