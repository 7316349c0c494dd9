"""Shared test set-up: keep DDS on this machine, and locate the shared real data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Any test that starts DDS stays on localhost; each team's tests pick their own ROS_DOMAIN_ID
# (test/ros uses 11, see test/ros/conftest.py).
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO / '..' / 'shared' / 'data').resolve()
MOTORCYCLE = SHARED_DATA / 'middlebury2014_Q_motorcycle'


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope='session')
def motorcycle_dir() -> Path:
    """The Middlebury 2014 quarter-size Motorcycle pair (calib.txt, im0/im1, disp0GT.pfm)."""
    if not (MOTORCYCLE / 'calib.txt').is_file():
        pytest.skip(f'shared data not found at {MOTORCYCLE}')
    return MOTORCYCLE
