"""Message types by name: installed classes, rosbag2-style definition text and type hashes."""

from __future__ import annotations

import functools
import importlib
import importlib.util
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

from orstereo_ros.errors import BagError

__all__ = [
    'full_definition_text', 'interface_file', 'message_class', 'normalize_type_name',
    'share_dirs', 'type_hash', 'type_name_of',
]

DELIMITER = '=' * 80 + '\n'
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'})
# Same as rosbag2's MSG_FIELD_TYPE_REGEX: the first word of a line (optionally with [..]).
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_RE = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')


def normalize_type_name(name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type' (raise BagError if not a type name)."""
    match = _TYPE_RE.match(name)
    if not match:
        raise BagError(f'not a ROS type name: {name!r}; expected pkg/msg/Type')
    pkg, ns, typ = match.groups()
    return f'{pkg}/{ns or "msg"}/{typ}'


def type_name_of(msg_or_class: Any) -> str:
    """The 'pkg/msg/Type' name of an rclpy message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split('.')
    if len(parts) < 2 or parts[1] not in ('msg', 'srv', 'action'):
        raise BagError(f'{cls.__qualname__} is not a ROS message class (module {cls.__module__})')
    return f'{parts[0]}/{parts[1]}/{cls.__name__}'


@functools.cache
def message_class(type_name: str) -> type:
    """Installed rclpy class for 'pkg/msg/Type' (also 'pkg/srv/X_Event' and friends).

    Raises:
        BagError: the package or type is not installed.
    """
    pkg, ns, typ = normalize_type_name(type_name).split('/')
    try:
        module = importlib.import_module(f'{pkg}.{ns}')
        return getattr(module, typ)
    except (ImportError, AttributeError):
        msg = (f'unknown message type {type_name!r}: package {pkg!r} does not provide it here '
               f'(install the {pkg} Python interfaces)')
        raise BagError(msg) from None


def share_dirs() -> list[Path]:
    """Folders that may hold '<pkg>/msg/*.msg': AMENT_PREFIX_PATH, the venv, the site-packages'."""
    dirs: list[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share')
    dirs.append(Path(sys.prefix) / 'share')
    # Wheels install share/ at the prefix that holds lib/pythonX.Y/site-packages.
    std_msgs = importlib.util.find_spec('std_msgs')
    if std_msgs is not None and std_msgs.origin:
        dirs.append(Path(std_msgs.origin).parents[4] / 'share')
    unique: list[Path] = []
    for d in dirs:
        if d.is_dir() and d not in unique:
            unique.append(d)
    return unique


@functools.cache
def interface_file(type_name: str, ext: str = '.msg') -> Path | None:
    """Installed interface file for a type ('sensor_msgs/msg/Image' -> .../Image.msg), or None."""
    pkg, ns, typ = normalize_type_name(type_name).split('/')
    for share in share_dirs():
        path = share / pkg / ns / f'{typ}{ext}'
        if path.is_file():
            return path
    return None


def _dependencies(text: str, package: str) -> list[str]:
    """Field types of a .msg text, sorted by name (rosbag2's std::set), package-qualified."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVES:
            continue
        deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


@functools.cache
def full_definition_text(type_name: str) -> str:
    """The complete ros2msg definition, exactly as rosbag2 stores it in an MCAP Schema.

    The root .msg verbatim, then depth-first each dependency once (sorted by name within a
    level), each after '\\n' + 80 '=' + '\\n' + 'MSG: pkg/Type\\n'.

    Raises:
        BagError: a .msg file (the root or a dependency) is not installed.
    """
    seen: set[str] = set()

    def load(name: str) -> str:
        path = interface_file(name)
        if path is None:
            msg = (f'no .msg definition installed for {name!r} (needed by {type_name!r}); '
                   f'searched {[str(d) for d in share_dirs()]}')
            raise BagError(msg)
        return path.read_text(encoding='utf-8')

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'definition of {type_name!r} is recursive beyond 50 levels')
        text = load(name)
        out = text
        package = normalize_type_name(name).split('/')[0]
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + DELIMITER + f'MSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(normalize_type_name(type_name), 50)


@functools.cache
def type_hash(type_name: str) -> str:
    """The RIHS01 type description hash from the installed .json, or '' when unknown."""
    name = normalize_type_name(type_name)
    path = interface_file(name, '.json')
    if path is None:
        return ''
    try:
        hashes = json.loads(path.read_text(encoding='utf-8')).get('type_hashes', [])
    except (OSError, ValueError):
        return ''
    for entry in hashes:
        if entry.get('type_name') == name:
            return str(entry.get('hash_string', ''))
    return ''
