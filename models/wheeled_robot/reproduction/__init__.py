"""What is written about the robot: the paper reproduction (runs, checks, prose, figures, the
report), the robot's metrics, figures and Rerun layout, the robustness Monte Carlo and the
tuning section. Imports ``model`` and ``control``; nothing below imports it."""
