"""Signal handling for the command-line ROS tools: SIGINT/SIGTERM set an event, and rclpy is
initialised without its own handlers so the tools can finish their bags cleanly."""

from __future__ import annotations

import signal
import threading
from collections.abc import Sequence
from typing import Any

ROS_ARGS = '--ros-args'


def stop_event_on_signals() -> threading.Event:
    """An event that SIGINT and SIGTERM set (instead of raising KeyboardInterrupt)."""
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split a command line into (the tool's own arguments, the ROS arguments).

    The ROS arguments are every `--ros-args ...` block (up to a `--` or the end), flags
    included, as rcl parses them. Everything else is the tool's.
    """
    own: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in argv:
        if arg == ROS_ARGS:
            inside = True
            ros.append(arg)
        elif inside and arg == '--':
            inside = False
        else:
            (ros if inside else own).append(arg)
    return own, ros


def init_rclpy_without_signal_handlers(ros_args: Sequence[str] = (), program: str = 'orstereo'
                                       ) -> None:
    """rclpy.init that leaves SIGINT/SIGTERM to the caller.

    rcl sees only `ros_args` (`--ros-args ...` blocks, see split_ros_args), never the tool's
    own options: given those (rclpy's default is sys.argv) it warns that each `FROM:=TO` is a
    deprecated remap rule, and applies it.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=[program, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
