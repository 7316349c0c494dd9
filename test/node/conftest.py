"""stereo_node tests over real DDS on localhost: each module names its own ROS_DOMAIN_ID
(41..60 and 81..90 belong to these tests) and gets one context, executor thread and peer node."""

from __future__ import annotations

import os

import pytest

from test.node.harness import RosHarness


@pytest.fixture(scope='module')
def ros(request: pytest.FixtureRequest) -> RosHarness:
    domain = int(request.module.ROS_DOMAIN_ID)
    assert 41 <= domain <= 60 or 81 <= domain <= 90
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    harness = RosHarness(domain)
    yield harness
    harness.shutdown()
