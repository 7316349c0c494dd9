"""ROS time stamps as integer nanoseconds since the epoch: the one conversion of the package."""

from __future__ import annotations

from typing import Any

from orstereo_ros.errors import InputError

__all__ = ['NS_PER_S', 'stamp_ns']

NS_PER_S = 1_000_000_000


def stamp_ns(obj: Any) -> int:
    """Integer nanoseconds of a Header, a message with a header, or a Time (sec, nanosec).

    Raises:
        InputError: `obj` is none of these.
    """
    header = getattr(obj, 'header', obj)
    stamp = getattr(header, 'stamp', header)
    try:
        return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)
    except AttributeError:
        msg = f'stamp: expected a Header or Time with sec/nanosec, got {type(obj).__name__}'
        raise InputError(msg) from None
