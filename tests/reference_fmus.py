"""Where the Reference FMUs (third-party FMUs for interoperability tests) are: ``../shared/fmus/``
beside the checkout, which CI and every developer have and a user's clone may not. One path
and one skip marker, naming the folder, for every test that reads them."""

from pathlib import Path

import pytest

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "fmus" / "reference-fmus-v0.0.39"

#: Skip where the folder is absent, naming it.
needs_reference_fmus = pytest.mark.skipif(
    not REFERENCE.is_dir(),
    reason=f"the Reference FMUs are not at {REFERENCE} (../shared/fmus/ beside the checkout)")


def reference_fmu(version: int, model: str) -> Path:
    """The Reference FMU ``model`` for FMI ``version`` (2 or 3)."""
    return REFERENCE / f"fmi{version}" / f"{model}.fmu"
