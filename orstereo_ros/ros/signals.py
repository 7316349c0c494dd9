"""Signal handling for the command-line ROS tools: SIGINT/SIGTERM set an event, and rclpy is
initialised without its own handlers so the tools can finish their bags cleanly."""

from __future__ import annotations

import signal
import threading
from typing import Any


def stop_event_on_signals() -> threading.Event:
    """An event that SIGINT and SIGTERM set (instead of raising KeyboardInterrupt)."""
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def init_rclpy_without_signal_handlers() -> None:
    """rclpy.init that leaves SIGINT/SIGTERM to the caller."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
