"""Co-simulation: a fixed-step master that steps FMUs (through fmpy) and compiled in-process steps.

The pieces live in modules of their own, re-exported here:

* :mod:`toolkit.fmi.participants`: :class:`Participant` (what the master needs of one),
  :class:`SampledSource` (a table) and :class:`DiagramParticipant` (a sampled diagram in C);
* :mod:`toolkit.fmi.fmu_participant`: :class:`FmuParticipant` (a Co-Simulation FMU);
* :mod:`toolkit.fmi.master`: :func:`cosimulate` (the ordering of a macro step is documented
  there), :func:`evaluation_order`, :func:`compare_results`;
* :mod:`toolkit.fmi.container`: :func:`pack_container` (fmucontainer);
* :mod:`toolkit.fmi.fmpy_run`: :func:`simulate_with_fmpy` (fmpy's own driver).
"""

from __future__ import annotations

from toolkit.fmi.container import ContainerBuild, pack_container
from toolkit.fmi.fmpy_run import simulate_with_fmpy
from toolkit.fmi.fmu_participant import FmuParticipant
from toolkit.fmi.master import (DEFAULT_CHUNK, ORDERING, CosimSettings, compare_results, cosimulate,
                                evaluation_order, stop_line)
from toolkit.fmi.participants import DiagramParticipant, Participant, SampledSource, StopRequest


__all__ = ["Participant", "FmuParticipant", "DiagramParticipant", "SampledSource",
           "cosimulate", "evaluation_order", "compare_results", "pack_container",
           "ContainerBuild", "simulate_with_fmpy", "ORDERING", "DEFAULT_CHUNK", "CosimSettings",
           "StopRequest", "stop_line"]
