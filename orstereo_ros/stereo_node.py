"""`ros2 run orstereo_ros stereo_node` / `python -m orstereo_ros.stereo_node`: the live node.

ROS arguments as usual, e.g. `--ros-args -p backend:=sgbm -r __ns:=/stereo
--params-file config/orstereo.yaml`. SIGINT / SIGTERM stop the worker and exit 0; an invalid
start-up parameter exits 1 with the reason.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from orstereo_ros.errors import ConfigError
from orstereo_ros.ros.node import StereoNode


def main(argv: list[str] | None = None) -> int:
    """Spin a StereoNode until shutdown; the worker thread is joined in `finally`.

    Returns 0 after SIGINT / SIGTERM, 1 when a start-up parameter is invalid.
    """
    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    status = 0
    try:
        executor = SingleThreadedExecutor()
        node = StereoNode()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        rclpy.logging.get_logger('stereo_node').fatal(f'invalid configuration: {err}')
        status = 1
    except Exception:
        if rclpy.ok():
            raise
        # A signal during start-up shut the context down under rclpy (an RCLError): a clean stop.
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
