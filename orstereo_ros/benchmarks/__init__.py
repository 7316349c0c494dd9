"""Benchmarks runnable as `python -m orstereo_ros.benchmarks.<name>`."""
