"""Hold SIGINT/SIGTERM over a critical section (an MCAP record, a bag's closing, a decode)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ['signals_held']

_HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Hold SIGINT/SIGTERM while the block runs, then deliver them (once each) to the handlers
    that were installed before, so that no signal handler (KeyboardInterrupt) can cut an MCAP
    record, the summary, the rename, or a caller's group of writes in half. Held over a decode
    too: a KeyboardInterrupt raised in Python code that rclpy's C deserialiser calls back comes
    out as a TypeError, which would read as a bad message. Outside the main thread Python runs
    no signal handlers, so there is nothing to hold."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def note(signum: int, frame: Any) -> None:
        if signum not in caught:
            caught.append(signum)

    previous = {}
    try:
        for signum in _HELD:
            previous[signum] = signal.signal(signum, note)
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        for signum in caught:
            signal.raise_signal(signum)
