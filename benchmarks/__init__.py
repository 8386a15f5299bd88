"""Benchmarks of jointed_motion_ros, each run from the repository root: python -m benchmarks.X."""
