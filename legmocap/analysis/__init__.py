"""Comparison with reference kinematics, plots and reports."""
