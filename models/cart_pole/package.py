"""What the cart–pole package offers the toolkit (its entry point in ``pyproject.toml``)::

    [project.entry-points."toolkit.model_packages"]
    cart_pole = "toolkit.models.cart_pole.package:package"
"""

from __future__ import annotations

from pathlib import Path

from toolkit.packages import ModelPackage

EXPERIMENTS = Path(__file__).resolve().parent / "experiments"


def package() -> ModelPackage:
    """The cart–pole as a model package: plant, balance loop, three experiments, report."""
    from toolkit.models.cart_pole.control import balance_diagram, balance_metrics
    from toolkit.models.cart_pole.plant import cart_pole_plant
    from toolkit.models.cart_pole.report import write_report

    return ModelPackage(
        "cart_pole", "inverted pendulum on a cart, balanced by LQR state feedback",
        models={"cart_pole": cart_pole_plant}, diagrams={"balance": balance_diagram},
        experiments=EXPERIMENTS, metrics=balance_metrics, report=write_report)
