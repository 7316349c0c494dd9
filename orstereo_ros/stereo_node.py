"""`ros2 run orstereo_ros stereo_node` / `python -m orstereo_ros.stereo_node`: the live node.

ROS arguments as usual, e.g. `--ros-args -p backend:=sgbm -r __ns:=/stereo
--params-file config/orstereo.yaml`. SIGINT / SIGTERM stop the spin; the set in flight is
finished and published, then the process exits 0. A second signal exits 0 at once, without
that set. An invalid start-up parameter exits 1 with the reason.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from orstereo_ros.errors import ConfigError
from orstereo_ros.ros.node import StereoNode
from orstereo_ros.ros.shutdown import ShutdownSignals

SPIN_PERIOD_S = 0.1  # the spin looks at the shutdown signals this often


def main(argv: list[str] | None = None,
         node_factory: Callable[[], StereoNode] = StereoNode) -> int:
    """Spin a StereoNode (or what `node_factory` builds, e.g. the lifecycle node) until
    SIGINT / SIGTERM, then finish the set in flight and exit.

    rclpy gets no signal handlers: it would shut the context down at once, under the worker
    that is still publishing. Returns 0 after a signal, 1 when a start-up parameter is invalid.
    """
    signals = ShutdownSignals()
    signals.interruptible = True  # nothing to finish yet: a second signal leaves start-up
    rclpy.init(args=sys.argv if argv is None else argv,
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    status = 0
    try:
        node = node_factory()
        signals.interruptible = False
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not signals.stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        rclpy.logging.get_logger('stereo_node').fatal(f'invalid configuration: {err}')
        status = 1
    finally:
        signals.interruptible = False
        if node is not None:
            if signals.received:
                node.get_logger().info(
                    f'{signals.received[0]}: finishing the stereo set in flight (a second '
                    f'signal exits without it)')
            if not rclpy.ok():
                signals.hasten.set()  # the context is gone: nothing can be published
            node.finish(hasten=signals.hasten)
            node.destroy_node()
        rclpy.try_shutdown()
    if node is not None and node.worker.alive:
        # The engine is still computing the abandoned set in the worker thread: leave without
        # running interpreter and C++ library teardown under it (that aborts the process).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    if signals.received:
        # Python's finalization puts SIGINT/SIGTERM back to their default action (exit by the
        # signal, -2); a late second signal while the process exits must not turn exit 0 into
        # that. It is already leaving, so further signals are ignored.
        signals.ignore_further()
    return status


if __name__ == '__main__':
    sys.exit(main())
