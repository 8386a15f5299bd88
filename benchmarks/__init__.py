"""Benchmarks of jointed_motion_ros: run each as ``python -m benchmarks.NAME``."""
