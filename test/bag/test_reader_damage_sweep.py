"""A sweep of damage over small bags: every read ends in a BagError or in messages of the
original, and a read that gives fewer messages than were written names damage."""

from __future__ import annotations

import struct

import pytest

from orstereo_ros.bag.reader import BagReader
from orstereo_ros.bag.writer import BagWriter
from orstereo_ros.errors import BagError

from .messages import make_camera_info, make_image

T0 = 1_700_000_000_000_000_000


def _bag(path, compression, cut):
    """Two topics, three frames, a chunk a frame or so (CRCs on); cut: without its summary."""
    with BagWriter(path, compression=compression, chunk_size=600) as writer:
        for i in range(3):
            writer.write('/left/image_rect', make_image(T0 + i * 1000, 12, 16, seed=i))
            writer.write('/left/camera_info', make_camera_info(T0 + i * 1000 + 1))
    data = path.read_bytes()
    if cut:
        data = data[:struct.unpack('<Q', data[-28:-20])[0] - 13]  # at DATA_END
        path.write_bytes(data)
    return data


def _read(path):
    """(topic, log time, payload) of what a skip-mode read gives, and its errors."""
    with BagReader(path, on_error='skip') as reader:
        got = [(m.topic, m.log_time_ns, bytes(m.data)) for m in reader.messages(decode=False)]
        return got, list(reader.errors)


def _damaged(data):
    """Truncations, byte flips and zeroed runs at offsets spread over the file."""
    for cut in range(8, len(data), 61):
        yield f'cut at {cut}', data[:cut]
    for offset in range(8, len(data) - 8, 23):
        flipped = bytearray(data)
        flipped[offset] ^= 0x5A
        yield f'flip at {offset}', bytes(flipped)
    for offset in range(8, len(data) - 24, 97):
        zeroed = bytearray(data)
        zeroed[offset:offset + 16] = bytes(16)
        yield f'zeros at {offset}', bytes(zeroed)


@pytest.mark.parametrize('compression', ['none', 'zstd'])
@pytest.mark.parametrize('cut', [False, True], ids=['indexed', 'scanned'])
def test_damage_anywhere_gives_originals_or_a_named_loss(tmp_path, compression, cut):
    source = tmp_path / 'source.mcap'
    data = _bag(source, compression, cut)
    original, errors = _read(source)
    assert len(original) == 6 and len(errors) == int(cut)  # a cut file ends in a truncation
    payloads = {(t, d) for _, t, d in original}
    path = tmp_path / 'damaged.mcap'
    reads = 0
    for what, damaged in _damaged(data):
        path.write_bytes(damaged)
        try:
            got, errors = _read(path)
        except BagError:
            continue  # not openable (its magic or the only copy of its header): named
        reads += 1
        # The chunks carry CRCs: what comes out is what was written (a salvaged channel
        # definition may name a damaged topic; its damage is then named).
        assert all((t, d) in payloads for _, t, d in got), what
        assert len({t for _, t, _ in got}) == len(got), what  # no message twice
        assert [t for _, t, _ in got] == sorted(t for _, t, _ in got), what
        if len(got) < len(original):
            assert errors, what
    assert reads > 100
