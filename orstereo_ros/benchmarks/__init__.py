"""The benchmarks, each `python -m orstereo_ros.benchmark <name>` (orstereo_ros/benchmark.py
lists them), and the peak-memory sampler they and evaluate share (memory.py)."""
