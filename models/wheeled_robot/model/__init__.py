"""The robot itself: kinematics, the plant and its body, planned paths, the obstacles' force
field, scenarios and the metadata a run carries. Imports nothing of ``control`` or
``reproduction``."""
