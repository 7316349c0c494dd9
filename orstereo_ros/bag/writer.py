"""rosbag2-compatible MCAP writer: ros2 profile, ros2msg schemas, QoS metadata, CDR payloads."""

from __future__ import annotations

import enum
import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.writer import CompressionType, Writer

from orstereo_ros.bag.cdr import serialize
from orstereo_ros.bag.metadata import METADATA_FILE, BagMetadata, FileInfo, TopicMetadata
from orstereo_ros.bag.msgdefs import full_definition_text, normalize_type_name, type_hash
from orstereo_ros.bag.msgdefs import type_name_of as _type_name_of
from orstereo_ros.bag.qos import RELIABLE, QosProfile, dump_profiles
from orstereo_ros.errors import BagError

__all__ = ['BagWriter', 'Compression', 'stamp_ns']

LIBRARY = 'orstereo_ros bag writer (python mcap)'


class Compression(enum.Enum):
    """MCAP chunk compression. rosbag2's default is none; zstd suits rendered images."""

    NONE = 'none'
    ZSTD = 'zstd'
    LZ4 = 'lz4'


_MCAP_COMPRESSION = {Compression.NONE: CompressionType.NONE, Compression.ZSTD: CompressionType.ZSTD,
                     Compression.LZ4: CompressionType.LZ4}


def stamp_ns(msg: Any) -> int:
    """header.stamp of a message in integer ns since the epoch.

    Raises:
        BagError: the message has no std_msgs/Header.
    """
    header = getattr(msg, 'header', None)
    stamp = getattr(header, 'stamp', None)
    if stamp is None:
        raise BagError(f'{type(msg).__name__} has no header.stamp; pass log_time_ns explicitly')
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass
class _Topic:
    channel_id: int
    meta: TopicMetadata
    first_ns: int | None = None
    last_ns: int | None = None


class BagWriter:
    """Write a bag that `ros2 bag play` (and any MCAP ros2 reader) accepts.

    `path` ending in '.mcap' gives a bare MCAP file. Any other path gives a bag folder holding
    `<name>_0.mcap` and a version-9 `metadata.yaml`. Either way the MCAP file carries a
    'rosbag2' metadata record, so `ros2 bag info/play` works on the file alone.

    Use as a context manager: the file is finished (summary, indexes, metadata) on exit, also
    when the block raises, so a crash part way still leaves a valid bag of what was written.

    Args:
        path: output file ('x.mcap') or folder; must not exist.
        compression: chunk compression (Compression or 'none' | 'zstd' | 'lz4').
        chunk_size: target uncompressed chunk size in bytes.
        metadata_yaml: write metadata.yaml in folder mode (default True).

    Raises:
        BagError: the path exists, or cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], *,
                 compression: Compression | str = Compression.NONE,
                 chunk_size: int = 4 * 1024 * 1024, metadata_yaml: bool = True) -> None:
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            msg = f'refusing to overwrite {self.path}: it already exists'
            raise BagError(msg)
        try:
            self.compression = Compression(compression)
        except ValueError:
            msg = (f'unknown compression {compression!r}; expected one of '
                   f'{[c.value for c in Compression]}')
            raise BagError(msg) from None
        self.is_folder = self.path.suffix != '.mcap'
        self._metadata_yaml = metadata_yaml and self.is_folder
        try:
            if self.is_folder:
                self.path.mkdir(parents=True)
                self.mcap_path = self.path / f'{self.path.name}_0.mcap'
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.mcap_path = self.path
            self._file = open(self.mcap_path, 'xb')  # noqa: SIM115  (closed in close())
        except OSError as err:
            raise BagError(f'cannot create bag {self.path}: {err}') from err
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=_MCAP_COMPRESSION[self.compression])
        self._writer.start(profile='ros2', library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self.message_count = 0
        self.closed = False

    # -- topics --------------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str,
                  qos: QosProfile | list[QosProfile] | None = None, *,
                  definition: str | None = None, encoding: str = 'ros2msg',
                  topic_type_hash: str | None = None) -> None:
        """Register a topic (schema + channel). Called automatically by write() if needed.

        Args:
            topic: topic name; a leading '/' is added if missing.
            type_name: 'pkg/msg/Type' (or 'pkg/Type').
            qos: offered QoS profile(s) stored as offered_qos_profiles (default: reliable,
                keep_last 10, which every subscriber accepts).
            definition: schema text; default the installed .msg files, concatenated as
                rosbag2 does. Pass the source schema when copying topics between bags.
            encoding: schema encoding of `definition` ('ros2msg' or 'ros2idl').
            topic_type_hash: RIHS01 hash; default from the installed type description.
        """
        self._check_open()
        topic = _qualify(topic)
        if topic in self._topics:
            if self._topics[topic].meta.type != normalize_type_name(type_name):
                msg = (f'topic {topic} already registered with type '
                       f'{self._topics[topic].meta.type}, got {type_name}')
                raise BagError(msg)
            return
        type_name = normalize_type_name(type_name)
        profiles = [RELIABLE] if qos is None else [qos] if isinstance(qos, QosProfile) \
            else list(qos)
        type_hash_value = type_hash(type_name) if topic_type_hash is None else topic_type_hash
        schema_key = f'{type_name}\0{encoding}\0{definition}'
        if schema_key not in self._schemas:
            text = full_definition_text(type_name) if definition is None else definition
            self._schemas[schema_key] = self._writer.register_schema(
                name=type_name, encoding=encoding, data=text.encode('utf-8'))
        metadata = {'offered_qos_profiles': dump_profiles(profiles)}
        if type_hash_value:
            metadata['topic_type_hash'] = type_hash_value
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[schema_key],
            metadata=metadata)
        self._topics[topic] = _Topic(channel_id, TopicMetadata(
            name=topic, type=type_name, offered_qos_profiles=profiles,
            type_description_hash=type_hash_value))

    # -- messages ------------------------------------------------------------------------------
    def write(self, topic: str, msg: Any, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        """Serialise an rclpy message to canonical CDR (zeroed padding) and write it.

        log_time_ns (what `ros2 bag play` schedules by) defaults to header.stamp, and
        publish_time_ns to log_time_ns.
        """
        self._check_open()
        topic = _qualify(topic)
        type_name = _type_name_of(msg)
        if topic not in self._topics:
            self.add_topic(topic, type_name)
        elif self._topics[topic].meta.type != type_name:
            msg_text = (f'topic {topic} already registered with type '
                        f'{self._topics[topic].meta.type}, got a {type_name} message')
            raise BagError(msg_text)
        if log_time_ns is None:
            log_time_ns = stamp_ns(msg)
        data = serialize(msg, type_name)
        self.write_serialized(topic, data, log_time_ns, publish_time_ns)

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int,
                         publish_time_ns: int | None = None) -> None:
        """Write an already-serialised CDR payload on a registered topic."""
        self._check_open()
        topic = _qualify(topic)
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f'topic {topic} is not registered; call add_topic() first')
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f'negative log time {log_time_ns} on {topic}')
        self._writer.add_message(
            channel_id=entry.channel_id, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=0)
        entry.meta.message_count += 1
        entry.first_ns = log_time_ns if entry.first_ns is None else min(entry.first_ns,
                                                                        log_time_ns)
        entry.last_ns = log_time_ns if entry.last_ns is None else max(entry.last_ns, log_time_ns)
        self.message_count += 1

    # -- finishing -----------------------------------------------------------------------------
    def metadata(self) -> BagMetadata:
        """Bag metadata for what has been written so far."""
        firsts = [t.first_ns for t in self._topics.values() if t.first_ns is not None]
        lasts = [t.last_ns for t in self._topics.values() if t.last_ns is not None]
        start = min(firsts) if firsts else 0
        duration = max(lasts) - start if lasts else 0
        name = self.mcap_path.name
        return BagMetadata(
            topics=[t.meta for t in self._topics.values()],
            relative_file_paths=[name],
            files=[FileInfo(name, start, duration, self.message_count)],
            starting_time_ns=start, duration_ns=duration, message_count=self.message_count)

    def close(self) -> None:
        """Finish the MCAP file (summary, indexes) and write metadata.yaml. Idempotent."""
        if self.closed:
            return
        self.closed = True
        meta = self.metadata()
        try:
            inner = meta.to_dict()['rosbag2_bagfile_information']
            self._writer.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
                inner, sort_keys=False, default_flow_style=False)})
            self._writer.finish()
        finally:
            self._file.close()
        if self._metadata_yaml:
            (self.path / METADATA_FILE).write_text(meta.to_yaml(), encoding='utf-8')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f'bag {self.path} is closed')


def _qualify(topic: str) -> str:
    if not topic:
        raise BagError('empty topic name')
    return topic if topic.startswith('/') else '/' + topic
