"""The wheeled mobile robot of the flagship paper, in three layers, each importing only those
before it: ``model/`` (the robot: plant, kinematics, body, paths, obstacles, scenarios),
``control/`` (the controller blocks, the Fig. 1 diagram, its co-simulation split) and
``reproduction/`` (what is written about it: metrics, figures, Rerun layout, the paper
reproduction report, robustness and tuning sections). ``package`` registers it with the
toolkit; ``commands`` is its part in the generic commands."""
