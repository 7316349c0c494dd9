"""rosbag2 bag metadata (metadata.yaml and the MCAP 'rosbag2' record): read v4..v9, write v9."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from orstereo_ros.bag.qos import QosProfile, parse_profiles
from orstereo_ros.errors import BagError

__all__ = ['METADATA_FILE', 'BagMetadata', 'FileInfo', 'TopicMetadata']

METADATA_FILE = 'metadata.yaml'
VERSION = 9  # Jazzy


@dataclass
class TopicMetadata:
    """One topic of a bag, with its message count."""

    name: str
    type: str
    serialization_format: str = 'cdr'
    offered_qos_profiles: list[QosProfile] = field(default_factory=list)
    type_description_hash: str = ''
    message_count: int = 0


@dataclass
class FileInfo:
    """One storage file of a bag (path relative to the bag folder)."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass
class BagMetadata:
    """Contents of rosbag2_bagfile_information. Times in ns since the epoch."""

    topics: list[TopicMetadata]
    relative_file_paths: list[str]
    files: list[FileInfo]
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0
    version: int = VERSION
    storage_identifier: str = 'mcap'
    compression_format: str = ''
    compression_mode: str = ''
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = 'jazzy'

    def to_dict(self) -> dict[str, Any]:
        """The v9 mapping (offered_qos_profiles as a YAML list)."""
        return {'rosbag2_bagfile_information': {
            'version': VERSION,
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': self.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': t.name,
                    'type': t.type,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': [p.to_dict() for p in t.offered_qos_profiles],
                    'type_description_hash': t.type_description_hash,
                }, 'message_count': t.message_count}
                for t in self.topics],
            'compression_format': self.compression_format,
            'compression_mode': self.compression_mode,
            'relative_file_paths': list(self.relative_file_paths),
            'files': [
                {'path': f.path,
                 'starting_time': {'nanoseconds_since_epoch': f.starting_time_ns},
                 'duration': {'nanoseconds': f.duration_ns},
                 'message_count': f.message_count}
                for f in self.files],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }}

    def to_yaml(self) -> str:
        """metadata.yaml text (version 9)."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    @classmethod
    def from_yaml(cls, text: str, source: str = '<string>') -> BagMetadata:
        """Parse metadata.yaml text of any version from 4 to 9.

        Raises:
            BagError: not YAML, or required keys missing.
        """
        try:
            root = yaml.safe_load(text)
            info = root['rosbag2_bagfile_information']
            version = int(info['version'])
            topics = [
                TopicMetadata(
                    name=t['topic_metadata']['name'],
                    type=t['topic_metadata']['type'],
                    serialization_format=t['topic_metadata'].get('serialization_format', 'cdr'),
                    offered_qos_profiles=parse_profiles(
                        t['topic_metadata'].get('offered_qos_profiles')),
                    type_description_hash=t['topic_metadata'].get('type_description_hash') or '',
                    message_count=int(t.get('message_count', 0)))
                for t in info.get('topics_with_message_count') or []]
            files = [
                FileInfo(path=f['path'],
                         starting_time_ns=int(f['starting_time']['nanoseconds_since_epoch']),
                         duration_ns=int(f['duration']['nanoseconds']),
                         message_count=int(f['message_count']))
                for f in info.get('files') or []]
            return cls(
                topics=topics,
                relative_file_paths=[str(p).strip() for p in info['relative_file_paths']],
                files=files,
                starting_time_ns=int(info['starting_time']['nanoseconds_since_epoch']),
                duration_ns=int(info['duration']['nanoseconds']),
                message_count=int(info['message_count']),
                version=version,
                storage_identifier=info.get('storage_identifier', 'mcap'),
                compression_format=info.get('compression_format') or '',
                compression_mode=info.get('compression_mode') or '',
                custom_data={str(k): str(v) for k, v in (info.get('custom_data') or {}).items()},
                ros_distro=info.get('ros_distro') or '',
            )
        except BagError as err:
            raise BagError(f'{source}: {err}') from err
        except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as err:
            raise BagError(f'{source}: not a valid rosbag2 metadata file: {err!r}') from err

    @classmethod
    def load(cls, path: str | Path) -> BagMetadata:
        """Read a metadata.yaml file.

        Raises:
            BagError: unreadable, not UTF-8 text (a binary or damaged file), or not valid.
        """
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as err:
            raise BagError(f'cannot read {path}: {err}') from err
        try:
            text = data.decode('utf-8')
        except UnicodeDecodeError as err:
            msg = (f'{path}: not a valid rosbag2 metadata file: not UTF-8 text (byte '
                   f'{data[err.start]:#04x} at byte offset {err.start}); a binary or damaged '
                   f'file')
            raise BagError(msg) from None
        return cls.from_yaml(text, str(path))
