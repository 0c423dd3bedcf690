"""The drivetrain's calibration example: synthetic test-bench data and its fit spec."""
