"""A Co-Simulation FMU simulated by fmpy's own driver (``simulate_fmu``), as a SimResult to compare
the master's runs with: :func:`simulate_with_fmpy`."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from toolkit.errors import FmiError
from toolkit.fmi.master import _macro_steps
from toolkit.result import SignalInfo, SimResult


def simulate_with_fmpy(path: Path | str, *, step_size: float, n_steps: int | None = None,
                       duration: float | None = None, outputs: Sequence[str],
                       start_values: Mapping[str, float] | None = None, t0: float = 0.0
                       ) -> SimResult:
    """Simulate a Co-Simulation FMU with fmpy's ``simulate_fmu`` (its own master loop).

    Communication step and output interval are ``step_size`` [s]; the result holds one scalar
    signal per name in ``outputs`` at t0, t0 + H, ..., t0 + n·H (n + 1 samples: fmpy records
    the initial values and every step).
    """
    from fmpy import read_model_description, simulate_fmu

    n = _macro_steps(step_size, n_steps, duration)
    try:
        version = read_model_description(str(path), validate=False).fmiMajorVersion
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable archives
        raise FmiError(f"{path}: cannot read the model description: {exc}") from None
    messages: list[str] = []

    def collect(*args) -> None:
        # FMI 2.0 loggers get (component, instance, status, category, message), FMI 3.0
        # (environment, status, category, message): the status is third from the end.
        status, message = args[-3], args[-1]
        if status >= 2:
            messages.append(message.decode("utf-8", "replace")
                            if isinstance(message, bytes) else str(message))

    try:
        rows = simulate_fmu(str(path), start_time=t0, stop_time=t0 + n * step_size,
                            step_size=step_size, output_interval=step_size,
                            fmi_type="CoSimulation", output=list(outputs),
                            start_values=dict(start_values or {}),
                            logger=collect if version in (2, 3) else None)
    except Exception as exc:  # fmpy raises plain Exceptions (validation, failed calls)
        why = "; ".join(messages[-5:])
        raise FmiError(f"fmpy could not simulate {path}: {exc}"
                       + (f" (the FMU says: {why})" if why else "")) from None
    data = {o: np.asarray(rows[o], dtype=float) for o in outputs}
    info = {o: SignalInfo(o, ("",), ("",)) for o in outputs}
    return SimResult(np.asarray(rows["time"], dtype=float), data, info,
                     {"engine": "fmpy.simulate_fmu", "fmu": str(path), "sample_time": step_size})


__all__ = ["simulate_with_fmpy"]
