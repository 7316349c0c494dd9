"""rosbag2-compatible MCAP writer: ros2 profile, ros2msg schemas, QoS metadata, CDR payloads."""

from __future__ import annotations

import contextlib
import enum
import errno
import os
import secrets
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

import yaml
from mcap.writer import CompressionType, Writer

from orstereo_ros.bag.cdr import serialize
from orstereo_ros.bag.metadata import METADATA_FILE, BagMetadata, FileInfo, TopicMetadata
from orstereo_ros.bag.msgdefs import full_definition_text, normalize_type_name, type_hash
from orstereo_ros.bag.msgdefs import type_name_of as _type_name_of
from orstereo_ros.bag.qos import RELIABLE, QosProfile, dump_profiles
from orstereo_ros.errors import BagError, InputError
from orstereo_ros.signals import held
from orstereo_ros.stamps import stamp_ns

__all__ = [
    'TEMPORARY_MARK', 'BagWriter', 'Compression', 'is_temporary', 'stamp_ns',
]

LIBRARY = 'orstereo_ros bag writer (python mcap)'
# A bag is written as '<name>.incomplete-<pid>-<hex>' beside its final path and renamed when
# finished; a leftover of that name is what a killed (SIGKILL, power loss) writer leaves.
TEMPORARY_MARK = '.incomplete-'
_T = TypeVar('_T')


def is_temporary(path: str | os.PathLike[str]) -> bool:
    """True for the temporary name of a bag still being written (or left by a killed writer)."""
    return TEMPORARY_MARK in Path(path).name


class Compression(enum.Enum):
    """MCAP chunk compression. rosbag2's default is none; zstd suits rendered images."""

    NONE = 'none'
    ZSTD = 'zstd'
    LZ4 = 'lz4'


_MCAP_COMPRESSION = {Compression.NONE: CompressionType.NONE, Compression.ZSTD: CompressionType.ZSTD,
                     Compression.LZ4: CompressionType.LZ4}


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

    The bag is written under a temporary name beside `path` (`<name>.incomplete-<pid>-<hex>`,
    see `is_temporary`) and renamed to `path` once finished: the MCAP summary first, then
    metadata.yaml, then the rename. So `path` either does not exist or holds a complete bag
    whose metadata.yaml matches its MCAP file. SIGINT/SIGTERM are held while the bag closes
    (delivered right after, orstereo_ros.signals.held), so a finished bag is never half-renamed.
    The tools' handlers (orstereo_ros.signals) never raise into a write: they set the event
    their loop checks between frames; a handler that raises (Python's default for SIGINT) can
    cut the record being written.

    Use as a context manager: the file is finished on exit, also when the block raises, so an
    exception or Ctrl-C part way still leaves a valid bag of what was written (set
    `custom_data` before the block ends to mark it, e.g. as partial). A failed write (disk
    full, I/O error) removes the temporary output and raises BagError naming the path.

    Args:
        path: output file ('x.mcap') or folder; must not exist.
        compression: chunk compression (Compression or 'none' | 'zstd' | 'lz4').
        chunk_size: target uncompressed chunk size in bytes.
        metadata_yaml: write metadata.yaml in folder mode (default True).
        custom_data: rosbag2 custom_data (str -> str) stored in metadata.yaml and in the MCAP
            'rosbag2' record; `writer.custom_data` can still be changed until close().

    Raises:
        BagError: the path exists, or cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], *,
                 compression: Compression | str = Compression.NONE,
                 chunk_size: int = 4 * 1024 * 1024, metadata_yaml: bool = True,
                 custom_data: dict[str, str] | None = None) -> None:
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
        self.custom_data: dict[str, str] = dict(custom_data or {})
        self.closed = False
        self.message_count = 0
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._created = False  # True once the temporary output is ours to remove
        self.temporary_path = self.path.with_name(
            f'{self.path.name}{TEMPORARY_MARK}{os.getpid()}-{secrets.token_hex(3)}')
        if self.is_folder:
            self.mcap_path = self.path / f'{self.path.name}_0.mcap'
            self._file_path = self.temporary_path / self.mcap_path.name
        else:
            self.mcap_path = self.path
            self._file_path = self.temporary_path
        try:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                if self.is_folder:
                    self.temporary_path.mkdir()
                    self._created = True
                self._file = open(self._file_path, 'xb')  # noqa: SIM115  (see close())
                self._created = True
            except OSError as err:
                self._remove_temporary()
                raise BagError(f'cannot create bag {self.path}: {err}') from err
            self._writer = Writer(self._file, chunk_size=chunk_size,
                                  compression=_MCAP_COMPRESSION[self.compression])
            self._guarded(lambda: self._writer.start(profile='ros2', library=LIBRARY))
        except KeyboardInterrupt:
            # A signal's KeyboardInterrupt during the set-up: no one will close this writer.
            self.closed = True
            if hasattr(self, '_file'):
                with contextlib.suppress(OSError):
                    self._file.close()
            self._remove_temporary()
            raise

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
                rosbag2 does. Pass the source schema when copying topics between bags. Used
                by the first topic of a type only: a type has one schema (as in rosbag2).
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
        # One schema per type, as rosbag2 registers them: the first topic of a type gives it
        # its definition (a copied topic's, or the installed one), later topics share it.
        text = None
        if type_name not in self._schemas:
            text = full_definition_text(type_name) if definition is None else definition
        metadata = {'offered_qos_profiles': dump_profiles(profiles)}
        if type_hash_value:
            metadata['topic_type_hash'] = type_hash_value

        def register() -> int:
            if text is not None:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding=encoding, data=text.encode('utf-8'))
            return self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
                metadata=metadata)

        channel_id = self._guarded(register)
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
            try:
                log_time_ns = stamp_ns(msg)
            except InputError:
                msg_text = f'{type(msg).__name__} has no header.stamp; pass log_time_ns explicitly'
                raise BagError(msg_text) from None
        data = serialize(msg, type_name)
        self.write_serialized(topic, data, log_time_ns, publish_time_ns)

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int,
                         publish_time_ns: int | None = None) -> None:
        """Write an already-serialised CDR payload on a registered topic.

        Raises:
            BagError: unknown topic, negative time, or a failed write (the output is removed).
        """
        self._check_open()
        topic = _qualify(topic)
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f'topic {topic} is not registered; call add_topic() first')
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f'negative log time {log_time_ns} on {topic}')
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        self._guarded(lambda: self._writer.add_message(
            channel_id=entry.channel_id, log_time=log_time_ns, data=data,
            publish_time=publish, sequence=0))
        entry.meta.message_count += 1
        entry.first_ns = log_time_ns if entry.first_ns is None else min(entry.first_ns,
                                                                        log_time_ns)
        entry.last_ns = log_time_ns if entry.last_ns is None else max(entry.last_ns,
                                                                      log_time_ns)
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
            starting_time_ns=start, duration_ns=duration, message_count=self.message_count,
            custom_data=dict(self.custom_data))

    def close(self) -> None:
        """Finish the bag and give it its final name. Idempotent.

        In this order, with SIGINT/SIGTERM held: the MCAP summary and indexes, flushed to disk;
        metadata.yaml (folder mode); the rename of the temporary output to `path`.

        Raises:
            BagError: the bag could not be finished (disk full, ...); nothing is left at
                `path` and the temporary output is removed.
        """
        if self.closed:
            return
        with held():  # a finished bag is never half-renamed (orstereo_ros.signals)
            self._check_open()
            meta = self.metadata()
            inner = meta.to_dict()['rosbag2_bagfile_information']
            self._guarded(lambda: self._finish(meta, inner))
            self.closed = True

    def _finish(self, meta: BagMetadata, inner: dict[str, Any]) -> None:
        self._writer.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
            inner, sort_keys=False, default_flow_style=False)})
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        if self._metadata_yaml:
            target = self.temporary_path / METADATA_FILE
            with open(target, 'x', encoding='utf-8') as f:
                f.write(meta.to_yaml())
                f.flush()
                os.fsync(f.fileno())
        if self.path.exists() or self.path.is_symlink():
            msg = f'{self.path} appeared while the bag was written; it is left as it was'
            raise FileExistsError(errno.EEXIST, msg)
        os.rename(self.temporary_path, self.path)
        _fsync_dir(self.path.parent)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # close() holds SIGINT/SIGTERM, but a handler that raises can still cut in between
        # the block's end and the hold (a Ctrl-C as the last message is written): then the
        # bag is finished all the same, and the KeyboardInterrupt raised after it
        interrupted: KeyboardInterrupt | None = None
        while True:
            try:
                self.close()
                break
            except KeyboardInterrupt as err:
                if self.closed:  # delivered after the close, when the hold ended
                    raise
                interrupted = err
        if interrupted is not None:
            raise interrupted

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f'bag {self.path} is closed')

    def _guarded(self, operation: Callable[[], _T]) -> _T:
        """Run a file operation; on OSError remove the output, raise BagError."""
        try:
            return operation()
        except OSError as err:
            self.closed = True
            with contextlib.suppress(OSError):
                self._file.close()
            self._remove_temporary()
            why = err.strerror or str(err)
            code = f'{errno.errorcode[err.errno]}, ' if err.errno in errno.errorcode else ''
            msg = (f'cannot write bag {self.path}: {why} ({code}while writing '
                   f'{self._file_path}); the unfinished output was removed')
            raise BagError(msg) from err

    def _remove_temporary(self) -> None:
        if not self._created:
            return
        if self.temporary_path.is_dir() and not self.temporary_path.is_symlink():
            shutil.rmtree(self.temporary_path, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                self.temporary_path.unlink()


def _fsync_dir(path: Path) -> None:
    """Make a rename in `path` durable (best effort: not every filesystem allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _qualify(topic: str) -> str:
    if not topic:
        raise BagError('empty topic name')
    return topic if topic.startswith('/') else '/' + topic
