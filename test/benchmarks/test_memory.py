"""PeakMemory: the one RSS sampler (evaluate and the backend benchmark)."""

from __future__ import annotations

import numpy as np

from orstereo_ros.benchmarks.memory import PeakMemory, rss_bytes


def test_peak_memory_sees_a_block_that_allocates_and_frees():
    assert rss_bytes() > 0
    with PeakMemory(interval_s=0.001) as mem:
        block = np.ones(64 * 2**20, np.uint8)  # 64 MB, touched
        block += 1
        del block
    assert mem.peak_mb > 40.0
    assert mem.peak_rss_mb >= mem.peak_mb
