"""`ros2 run orstereo_ros stereo_node` / `python -m orstereo_ros.stereo_node`: the live node.

ROS arguments as usual, e.g. `--ros-args -p backend:=sgbm -r __ns:=/stereo
--params-file config/orstereo.yaml`. SIGINT / SIGTERM stop the worker and exit 0.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from orstereo_ros.ros.node import StereoNode


def main(argv: list[str] | None = None) -> int:
    """Spin a StereoNode until shutdown; the worker thread is joined in `finally`."""
    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    try:
        node = StereoNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
