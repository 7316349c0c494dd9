"""Canonical CDR serialisation of rclpy messages (zeroed padding, so bytes are reproducible).

rclpy's serialize_message leaves alignment padding as uninitialised memory, so the same
message gives different bytes from run to run. Bags we write use mcap_ros2's encoder (driven
by the installed .msg text) instead: padding is zero, payloads are deterministic, and a
decoded message re-serialises to identical bytes. Types it cannot encode fall back to rclpy.
"""

from __future__ import annotations

import array
import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from orstereo_ros.bag.msgdefs import full_definition_text
from orstereo_ros.errors import BagError

__all__ = ['serialize']


class _Plain:
    """Read-only view of an rclpy message with the values mcap_ros2's encoder expects."""

    __slots__ = ('_msg',)

    def __init__(self, msg: Any) -> None:
        self._msg = msg

    def __getattr__(self, name: str) -> Any:
        return _plain(getattr(self._msg, name))


def _plain(value: Any) -> Any:
    if isinstance(value, (bool, int, float, str, bytes)) or value is None:
        return value
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    if isinstance(value, array.array):
        return value.tobytes() if value.typecode == 'B' else value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, 'get_fields_and_field_types'):
        return _Plain(value)
    return value


@functools.cache
def _encoder(type_name: str) -> Callable[[Any], bytes] | None:
    from mcap_ros2._dynamic import serialize_dynamic

    try:
        return serialize_dynamic(type_name, full_definition_text(type_name))[type_name]
    except (BagError, Exception):  # noqa: BLE001  (unparsable definition: use rclpy)
        return None


def serialize(msg: Any, type_name: str) -> bytes:
    """CDR bytes (with the 4-byte encapsulation header) of an rclpy message."""
    encoder = _encoder(type_name)
    if encoder is not None:
        try:
            return bytes(encoder(_Plain(msg)))
        except (TypeError, ValueError, AttributeError, NotImplementedError):
            pass
    from rclpy.serialization import serialize_message

    return serialize_message(msg)
