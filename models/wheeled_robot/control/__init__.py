"""The controllers of the paper and the Fig. 1 diagram: the Elman compensator, the fuzzy PD,
their blocks, the assembled closed loop and its co-simulation split. Imports ``model``, never
``reproduction``."""
