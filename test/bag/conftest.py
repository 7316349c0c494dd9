"""Fixtures for the bag tests: a small recording of the stereo types (builders: messages.py)."""

from __future__ import annotations

import pytest

from .messages import make_camera_info, make_cloud, make_disparity, make_image


@pytest.fixture
def stereo_messages():
    """(topic, message) pairs of a 3-frame stereo recording, 100 ms apart."""
    out = []
    for i in range(3):
        t = 1_700_000_000_000_000_000 + i * 100_000_000
        out += [('/left/image_rect', make_image(t, seed=i)),
                ('/left/camera_info', make_camera_info(t)),
                ('/right/image_rect', make_image(t, seed=10 + i)),
                ('/right/camera_info', make_camera_info(t, tx=-10.0)),
                ('/disparity', make_disparity(t)),
                ('/points2', make_cloud(t))]
    return out
