"""rosbag2 QoS profiles: parse any recorded form (int or named enums), write Jazzy's (v9)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import yaml

from orstereo_ros.errors import BagError

__all__ = [
    'INFINITE_NS', 'QosProfile', 'SENSOR_DATA', 'RELIABLE', 'dump_profiles', 'parse_profiles',
    'playback_profile',
]

INFINITE_NS = 9223372036854775807  # RMW_DURATION_INFINITE (sec 9223372036, nsec 854775807)
# rmw enum values (rmw/types.h), used by metadata <= v8 and the MCAP channel metadata of old bags.
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
               4: 'unknown', 5: 'best_available'}
# "Infinite" durations recorded before RMW_DURATION_INFINITE existed (Foxy-era Fast DDS and
# Connext), see rosbag2_storage/qos.cpp.
_LEGACY_INFINITE = {(2147483647, 4294967295), (2147483647, 2147483647)}


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile as rosbag2 records it. Durations in ns (0 = unspecified)."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The v9 YAML mapping (named enums, {sec, nsec} durations)."""
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': _duration_dict(self.deadline_ns),
            'lifespan': _duration_dict(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': _duration_dict(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, node: dict[str, Any]) -> QosProfile:
        """Parse one profile mapping; enums may be ints (<= v8) or names (v9)."""
        try:
            return cls(
                history=_enum(node.get('history', 'keep_last'), _HISTORY),
                depth=int(node.get('depth', 0)),
                reliability=_enum(node.get('reliability', 'reliable'), _RELIABILITY),
                durability=_enum(node.get('durability', 'volatile'), _DURABILITY),
                deadline_ns=_duration_ns(node.get('deadline')),
                lifespan_ns=_duration_ns(node.get('lifespan')),
                liveliness=_enum(node.get('liveliness', 'automatic'), _LIVELINESS),
                liveliness_lease_duration_ns=_duration_ns(node.get('liveliness_lease_duration')),
                avoid_ros_namespace_conventions=bool(
                    node.get('avoid_ros_namespace_conventions', False)),
            )
        except (TypeError, ValueError, AttributeError) as err:
            raise BagError(f'bad QoS profile {node!r}: {err}') from err

    def to_rclpy(self) -> Any:
        """An rclpy.qos.QoSProfile (imports rclpy)."""
        from rclpy.duration import Duration
        from rclpy.qos import (
            DurabilityPolicy,
            HistoryPolicy,
            LivelinessPolicy,
            QoSProfile,
            ReliabilityPolicy,
        )

        def dur(ns: int) -> Duration:
            return Duration(nanoseconds=0 if ns >= INFINITE_NS else ns)

        def policy(enum: Any, name: str, default: str) -> Any:
            name = default if name in ('unknown', 'manual_by_node') else name
            return enum[name.upper()]

        history = policy(HistoryPolicy, self.history, 'keep_last')
        return QoSProfile(
            history=history,
            depth=max(self.depth, 1),
            reliability=policy(ReliabilityPolicy, self.reliability, 'reliable'),
            durability=policy(DurabilityPolicy, self.durability, 'volatile'),
            deadline=dur(self.deadline_ns),
            lifespan=dur(self.lifespan_ns),
            liveliness=policy(LivelinessPolicy, self.liveliness, 'automatic'),
            liveliness_lease_duration=dur(self.liveliness_lease_duration_ns),
            avoid_ros_namespace_conventions=self.avoid_ros_namespace_conventions,
        )


# What our writer offers for camera topics (SensorData-like) and for everything else.
SENSOR_DATA = QosProfile(history='keep_last', depth=5, reliability='best_effort')
RELIABLE = QosProfile(history='keep_last', depth=10, reliability='reliable')


def _enum(value: Any, table: dict[int, str]) -> str:
    if isinstance(value, bool):
        raise ValueError(f'expected an enum, got {value!r}')
    if isinstance(value, int):
        if value not in table:
            raise ValueError(f'unknown enum value {value}')
        return table[value]
    name = str(value).strip().lower()
    if name not in table.values():
        raise ValueError(f'unknown enum name {value!r}')
    return name


def _duration_ns(node: Any) -> int:
    if node is None:
        return INFINITE_NS
    sec, nsec = int(node.get('sec', 0)), int(node.get('nsec', 0))
    if (sec, nsec) in _LEGACY_INFINITE or sec * 1_000_000_000 + nsec >= INFINITE_NS:
        return INFINITE_NS
    return sec * 1_000_000_000 + nsec


def _duration_dict(ns: int) -> dict[str, int]:
    if ns >= INFINITE_NS:
        return {'sec': 9223372036, 'nsec': 854775807}
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def parse_profiles(value: Any) -> list[QosProfile]:
    """offered_qos_profiles in any recorded form -> profiles.

    Accepts a YAML string (MCAP channel metadata, metadata.yaml <= v8), an already-parsed list
    (metadata.yaml v9), '' or None (no profiles).
    """
    if value is None:
        return []
    if isinstance(value, str):
        if not value.strip():
            return []
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as err:
            raise BagError(f'offered_qos_profiles is not YAML: {err}') from err
    if value is None:
        return []
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list):
        raise BagError(f'offered_qos_profiles: expected a list, got {type(value).__name__}')
    return [QosProfile.from_dict(node) for node in value]


def dump_profiles(profiles: list[QosProfile]) -> str:
    """Profiles -> the YAML string rosbag2 (Jazzy) stores in MCAP channel metadata."""
    return yaml.safe_dump([p.to_dict() for p in profiles], sort_keys=False,
                          default_flow_style=False)


def playback_profile(profiles: list[QosProfile]) -> QosProfile:
    """The profile `ros2 bag play` offers for recorded offers (Rosbag2QoS rules).

    All offers effectively equal: the first, with default history (keep_last 10);
    none or mixed: keep_last 10, reliable, volatile.
    """
    if not profiles:
        return RELIABLE
    ref = profiles[0]
    keys = ('reliability', 'durability', 'deadline_ns', 'liveliness',
            'liveliness_lease_duration_ns')
    if all(all(getattr(p, k) == getattr(ref, k) for k in keys) for p in profiles[1:]):
        return replace(ref, history='keep_last', depth=10)
    return RELIABLE
