"""PFM (portable float map) read and write: Middlebury / Scene Flow disparity files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from orstereo_ros.errors import InputError


def read_pfm(path: str | Path) -> np.ndarray:
    """Read a PFM file.

    Returns:
        (H, W) float32 for 'Pf' or (H, W, 3) float32 for 'PF', top row first (PFM stores rows
        bottom-to-top; this flips them). inf / NaN values are kept as stored.

    Raises:
        InputError: the file is missing, not a PFM file, or truncated.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputError(f'cannot read PFM file {path}: {err}') from err
    match = re.match(rb'(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s', data)
    if match is None:
        raise InputError(f'not a PFM file (bad header {data[:20]!r}): {path}')
    kind, width, height, scale = match.groups()
    channels = 3 if kind == b'PF' else 1
    w, h, s = int(width), int(height), float(scale)
    dtype = '<f4' if s < 0 else '>f4'
    count = w * h * channels
    body = data[match.end():]
    if len(body) < 4 * count:
        msg = f'truncated PFM file: expected {4 * count} data bytes, got {len(body)} ({path})'
        raise InputError(msg)
    arr = np.frombuffer(body, dtype=dtype, count=count).astype(np.float32)
    shape = (h, w, 3) if channels == 3 else (h, w)
    return np.ascontiguousarray(arr.reshape(shape)[::-1])


def write_pfm(path: str | Path, array: np.ndarray) -> None:
    """Write (H, W) or (H, W, 3) float data as little-endian PFM (top row first in `array`)."""
    arr = np.asarray(array, dtype=np.float32)
    if arr.ndim == 2:
        kind = 'Pf'
    elif arr.ndim == 3 and arr.shape[2] == 3:
        kind = 'PF'
    else:
        raise InputError(f'PFM data must be (H, W) or (H, W, 3), got {arr.shape} ({path})')
    header = f'{kind}\n{arr.shape[1]} {arr.shape[0]}\n-1\n'.encode('ascii')
    body = np.ascontiguousarray(arr[::-1]).astype('<f4').tobytes()
    Path(path).write_bytes(header + body)
