"""Truncated and corrupt bags: everything before the damage is read, then a clear BagError."""

from __future__ import annotations

import re

import pytest
from mcap.reader import make_reader

from orstereo_ros.bag.reader import BagReader
from orstereo_ros.bag.writer import BagWriter
from orstereo_ros.errors import BagError

from .messages import make_image

T0 = 1_700_000_000_000_000_000


def _five_chunk_bag(path, compression='none'):
    with BagWriter(path, compression=compression, chunk_size=1000) as writer:
        for i in range(5):  # 60x40 rgb8 = 7.2 kB, so one message per chunk
            writer.write('/left/image_rect', make_image(T0 + i * 1000, 40, 60, seed=i))
    with open(path, 'rb') as f:
        return sorted(make_reader(f).get_summary().chunk_indexes,
                      key=lambda c: c.chunk_start_offset)


def test_reader_raises_on_truncated_file_after_yielding_complete_chunks(tmp_path):
    path = tmp_path / 'cut.mcap'
    chunks = _five_chunk_bag(path)
    cut = chunks[3].chunk_start_offset + 100  # in the middle of the 4th chunk
    path.write_bytes(path.read_bytes()[:cut])
    got = []
    with BagReader(path) as reader:
        assert reader.message_count == 3
        assert len(reader.damage) == 1
        with pytest.raises(BagError) as info:
            for m in reader.messages():
                got.append(m.log_time_ns)
    assert got == [T0, T0 + 1000, T0 + 2000]
    text = str(info.value)
    assert str(path) in text
    assert 'truncated CHUNK record' in text
    assert f'at byte offset {chunks[3].chunk_start_offset}' in text
    assert f'(file size {cut})' in text


def test_reader_stop_mode_records_the_truncation_and_ends_cleanly(tmp_path):
    path = tmp_path / 'cut.mcap'
    chunks = _five_chunk_bag(path, compression='zstd')
    path.write_bytes(path.read_bytes()[:chunks[1].chunk_start_offset + 5])
    with BagReader(path, on_error='stop') as reader:
        got = list(reader.messages())
        errors = list(reader.errors)
    assert [m.log_time_ns for m in got] == [T0]
    assert len(errors) == 1
    assert re.search(rf'cut.mcap: truncated .* at byte offset {chunks[1].chunk_start_offset}',
                     str(errors[0]))


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_reader_reports_corrupt_chunk_by_offset_and_can_skip_it(tmp_path, compression):
    path = tmp_path / 'bad.mcap'
    chunks = _five_chunk_bag(path, compression=compression)
    bad = chunks[1]
    data = bytearray(path.read_bytes())
    middle = bad.chunk_start_offset + bad.chunk_length // 2
    data[middle:middle + 16] = bytes(16)  # zero a run inside the chunk's payload
    path.write_bytes(bytes(data))
    with BagReader(path) as reader, pytest.raises(BagError) as info:
        got = []
        for m in reader.messages():
            got.append(m.log_time_ns)
    assert got == [T0]
    assert re.search(rf'bad.mcap: corrupt chunk .* at byte offset {bad.chunk_start_offset}',
                     str(info.value))
    with BagReader(path, on_error='skip') as reader:
        times = [m.log_time_ns for m in reader.messages()]
        assert times == [T0, T0 + 2000, T0 + 3000, T0 + 4000]
        assert len(reader.errors) == 1


def test_reader_rejects_a_file_that_is_not_mcap(tmp_path):
    path = tmp_path / 'notes.mcap'
    path.write_bytes(b'SQLite format 3\x00' + bytes(100))
    with pytest.raises(BagError, match=r'notes.mcap: not an MCAP file \(bad magic at byte'):
        BagReader(path)


def test_reader_names_missing_files_listed_in_metadata(tmp_path, stereo_messages):
    bag = tmp_path / 'flight'
    with BagWriter(bag) as writer:
        writer.write(*stereo_messages[0])
    (bag / 'flight_0.mcap').unlink()
    with pytest.raises(BagError, match=r"metadata.yaml lists 'flight_0.mcap', which does not"):
        BagReader(bag)


def test_reader_reports_an_undecodable_payload_with_topic_and_type(tmp_path):
    path = tmp_path / 'garbage.mcap'
    with BagWriter(path) as writer:
        writer.add_topic('/left/image_rect', 'sensor_msgs/msg/Image')
        writer.write_serialized('/left/image_rect', b'\x00\x01\x00\x00\xff\xff', 5)
    with BagReader(path) as reader, pytest.raises(
            BagError, match=r'cannot decode a sensor_msgs/msg/Image message on /left/image_rect'):
        list(reader.messages())
