"""ROS-layer tests: DDS (if any test starts it) on domain 11, localhost only."""

from __future__ import annotations

import pytest

ROS_DOMAIN_ID = '11'


@pytest.fixture(autouse=True)
def _ros_domain(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_DOMAIN_ID', ROS_DOMAIN_ID)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
