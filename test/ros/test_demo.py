"""The README's demo: the real Motorcycle pair through codecs, sync, SGBM and the builders."""

from __future__ import annotations

import numpy as np

from orstereo_ros.demo import run


def test_demo_writes_a_disparity_png_and_a_ply_cloud_with_a_low_epe(motorcycle_dir, tmp_path):
    summary = run(motorcycle_dir, tmp_path)
    assert summary.startswith('demo: Motorcycle 741x497, sgbm: EPE ')
    epe = float(summary.split('EPE ')[1].split(' px')[0])
    assert epe < 3.0  # SGBM on this pair: about 2.1 px over all GT pixels
    assert (tmp_path / 'disparity.png').stat().st_size > 10_000
    ply = (tmp_path / 'cloud.ply').read_bytes()
    head, _, body = ply.partition(b'end_header\n')
    count = int(head.split(b'element vertex ')[1].split(b'\n')[0])
    assert 200_000 < count <= 741 * 497 and len(body) == count * 15
    vertices = np.frombuffer(body, dtype=[('xyz', '<f4', 3), ('rgb', 'u1', 3)])
    z = vertices['xyz'][:, 2]
    assert np.isfinite(vertices['xyz']).all() and 1.0 < np.median(z) < 5.0  # ~2-3 m away
