"""process_bag on the faults of the offline fault audit: a corrupt chunk in the middle of a bag
(indexed or not), a frame stamped before 1970, a topic whose type changes between the files of
a split bag, a file of a split bag missing, images recorded twice, input topics that cannot be
copied or are named like an output, and command lines that would lose the input or end in a
traceback.

Frames are the 64x48 rendered pair of independent.py, so each test runs in about a second.
"""

from __future__ import annotations

import hashlib
import json
import re
import struct

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from orstereo_ros import process_bag
from orstereo_ros.apps.process import DAMAGE_KEY, FAILURES_KEY, STATUS_KEY
from orstereo_ros.bag.metadata import BagMetadata
from orstereo_ros.bag.msgdefs import full_definition_text
from orstereo_ros.bag.reader import BagReader, read_custom_data
from orstereo_ros.bag.writer import BagWriter

from ..bag.independent import PERIOD, T0, Record, stereo_frames, write_with_mcap

ARGS = ['--no-progress', '--max-disparity', '16']


def _stamps(bag, topic='/cam/disparity'):
    with BagReader(bag) as reader:
        return [m.log_time_ns for m in reader.messages(topic)]


def _decodes_whole(bag) -> int:
    """Messages in `bag`, every one read back by the plain mcap reader (summary, index) and
    decoded by ours; a folder's metadata.yaml counts as many."""
    file = bag / f'{bag.name}_0.mcap' if bag.is_dir() else bag
    with open(file, 'rb') as f:
        mcap = make_reader(f)
        summary = mcap.get_summary()
        assert summary is not None and summary.chunk_indexes
        count = sum(1 for _ in mcap.iter_messages())
    assert count == summary.statistics.message_count
    if bag.is_dir():
        assert BagMetadata.load(bag / 'metadata.yaml').message_count == count
    with BagReader(bag) as reader:
        assert reader.damage == []
        assert sum(1 for _ in reader.messages()) == count
    return count


# -- a corrupt chunk costs its own messages ------------------------------------------------------
@pytest.mark.parametrize(('indexed', 'fault'), [(True, 'payload'), (False, 'payload'),
                                                (False, 'length'), (False, 'opcode')],
                         ids=['indexed', 'unindexed', 'unindexed-length', 'unindexed-opcode'])
def test_a_corrupt_chunk_costs_its_own_frame_and_the_frames_after_it_are_processed(
        tmp_path, capsys, indexed, fault):
    bag = tmp_path / 'flight.mcap'
    with BagWriter(bag, compression='zstd', chunk_size=1000) as writer:  # ~ a message a chunk
        for rec in stereo_frames(6):
            writer.write(rec.topic, rec.msg, rec.log_time_ns)
    data = bytearray(bag.read_bytes())
    with open(bag, 'rb') as f:
        summary = make_reader(f).get_summary()
    right = next(c for c in summary.chunk_indexes if c.message_start_time == T0 + 2 * PERIOD
                 and [summary.channels[i].topic for i in c.message_index_offsets] ==
                 ['/cam/right/image_rect'])
    after = min(c.chunk_start_offset for c in summary.chunk_indexes
                if c.chunk_start_offset > right.chunk_start_offset)
    middle = right.chunk_start_offset + right.chunk_length // 2
    if fault == 'payload':
        data[middle:middle + 16] = bytes(16)  # the chunk of frame 2's right image only
        damage = (rf'corrupt chunk \(CRCValidationError: .*\) at byte offset '
                  rf'{right.chunk_start_offset} ')
    elif fault == 'length':  # its record runs past the end of the file: the scan resyncs
        data[right.chunk_start_offset + 1:right.chunk_start_offset + 9] = bytes(7) + b'\x01'
        damage = (rf'truncated CHUNK record \(needs {1 << 56} bytes, \d+ left\) at byte offset '
                  rf'{right.chunk_start_offset} \(file size \d+\); the scan goes on at the CHUNK '
                  rf'record at byte offset {after} \(\d+ bytes skipped\)')
    else:  # only its opcode: the chunk is read, and the damage named
        data[right.chunk_start_offset] = 0x42
        damage = (rf'invalid record opcode 0x42 .* at byte offset {right.chunk_start_offset} '
                  rf'\(file size \d+\); the record is an intact chunk otherwise, and is read')
    if not indexed:  # what a killed recorder leaves: no summary, no footer
        data = data[:struct.unpack('<Q', data[-28:-20])[0] - 13]
    bag.write_bytes(bytes(data))
    before = hashlib.sha256(data).hexdigest()
    out = tmp_path / 'depth'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(out), *ARGS]) == 1
    captured = capsys.readouterr()
    frames = range(6) if fault == 'opcode' else (0, 1, 3, 4, 5)
    assert f'{bag}: {len(frames)} frames, {6 - len(frames)} failures' in captured.out
    if fault != 'opcode':
        assert f'1 left images had no partner with a matching stamp (first at ' \
               f'{T0 + 2 * PERIOD} ns)' in captured.err
    assert re.search(rf'{bag}: {damage}', captured.err), captured.err
    assert _stamps(out) == [T0 + i * PERIOD for i in frames]
    assert read_custom_data(out)[STATUS_KEY] == 'input_damaged'
    assert _decodes_whole(out) > 0
    assert hashlib.sha256(bag.read_bytes()).hexdigest() == before


# -- a frame stamped before 1970 -----------------------------------------------------------------
def test_a_frame_stamped_before_1970_is_a_counted_failure_and_later_frames_are_processed(
        tmp_path, capsys):
    records = stereo_frames(5)
    for rec in records:
        if rec.log_time_ns == T0 + 2 * PERIOD:
            rec.msg.header.stamp.sec, rec.msg.header.stamp.nanosec = -1, 0
    bag = tmp_path / 'flight.mcap'
    write_with_mcap(bag, records)
    out = tmp_path / 'depth.mcap'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(out), *ARGS]) == 1
    captured = capsys.readouterr()
    assert f'{bag}: 4 frames, 1 failures' in captured.out
    assert 'frame at stamp -1000000000 ns failed: a stamp before 1970 cannot be the log time ' \
           'of its outputs' in captured.err
    assert _stamps(out) == [T0 + i * PERIOD for i in (0, 1, 3, 4)]
    assert read_custom_data(out)[STATUS_KEY] == 'complete'


# -- a topic whose type changes between the files of a split bag ---------------------------------
@pytest.mark.parametrize('mistyped', [0, 1], ids=['first-file', 'middle-file'])
def test_messages_of_another_type_on_a_stereo_topic_are_counted_and_never_copied(tmp_path,
                                                                                capsys, mistyped):
    records = stereo_frames(6)
    split = tmp_path / 'rec'  # rosbag2 names, no metadata.yaml: one bag of three files
    split.mkdir()
    per_file = len(records) // 3
    for i in range(3):
        part = records[i * per_file:(i + 1) * per_file]
        if i == mistyped:  # another recorder put strings on the left image topic
            part = [Record(r.topic, 'std_msgs/msg/String', String(data='not an image'),
                           r.log_time_ns) if r.topic == '/cam/left/image_rect' else r
                    for r in part]
        write_with_mcap(split / f'rec_{i}.mcap', part)
    with BagReader(split) as reader:  # the type of most messages, whichever file comes first
        assert reader.topics['/cam/left/image_rect'].type == 'sensor_msgs/msg/Image'
        assert reader.topics['/cam/left/image_rect'].message_count == 6
    out = tmp_path / 'depth'
    assert process_bag.main(['--backend', 'sgbm', str(split), '-o', str(out), *ARGS]) == 1
    captured = capsys.readouterr()
    assert f'{split}: 4 frames, 4 failures' in captured.out
    lost = (2 * mistyped, 2 * mistyped + 1)
    for k in lost:
        assert f'{split}: a std_msgs/msg/String message on /cam/left/image_rect at log time ' \
               f'{T0 + k * PERIOD} ns, a sensor_msgs/msg/Image topic' in captured.err
    assert f'2 right images had no partner with a matching stamp (first at ' \
           f'{T0 + lost[0] * PERIOD} ns)' in captured.err
    kept = [T0 + i * PERIOD for i in range(6) if i not in lost]
    assert _stamps(out) == kept
    assert _stamps(out, '/cam/left/image_rect') == kept
    # copied: 4 left images, 6 of each other input; written: 6 outputs of each of the 4 frames
    assert _decodes_whole(out) == 4 + 6 * 3 + 4 * 6


# -- a split bag with a file listed in metadata.yaml missing -----------------------------------
def _split_with_metadata(folder, files: int, frames_per_file: int) -> list[str]:
    """A bag folder: frames_per_file frames in each '<folder>_<i>.mcap', listed in a
    metadata.yaml (as rosbag2 writes a split recording)."""
    folder.mkdir()
    records = stereo_frames(files * frames_per_file)
    per_file = len(records) // files
    names = [f'{folder.name}_{i}.mcap' for i in range(files)]
    for i, name in enumerate(names):
        write_with_mcap(folder / name, records[i * per_file:(i + 1) * per_file])
    meta = BagMetadata(topics=[], relative_file_paths=names, files=[])
    (folder / 'metadata.yaml').write_text(meta.to_yaml())
    return names


def test_a_missing_file_of_a_split_bag_is_damage_and_the_frames_of_the_others_are_processed(
        tmp_path, capsys):
    split = tmp_path / 'rec'
    _split_with_metadata(split, files=3, frames_per_file=2)
    (split / 'rec_1.mcap').unlink()  # frames 2 and 3
    out = tmp_path / 'depth'
    assert process_bag.main(['--backend', 'sgbm', str(split), '-o', str(out), *ARGS]) == 1
    captured = capsys.readouterr()
    missing = (f"{split / 'metadata.yaml'} lists 'rec_1.mcap', which does not exist in "
               f"{split}: its messages are lost; the other 2 files are read")
    assert f'{split}: 4 frames, 0 failures' in captured.out
    assert f'process_bag: {split}: {missing}\n' in captured.err
    assert 'had no partner' not in captured.err
    assert _stamps(out) == [T0 + i * PERIOD for i in (0, 1, 4, 5)]
    marker = read_custom_data(out)
    assert (marker[STATUS_KEY], marker[DAMAGE_KEY]) == ('input_damaged', missing)
    assert _decodes_whole(out) == 4 * 4 + 4 * 6  # copied: 4 frames of 4 inputs; 6 outputs each


def test_a_split_bag_whose_listed_files_are_all_missing_is_a_clear_error(tmp_path, capsys):
    split = tmp_path / 'rec'
    for name in _split_with_metadata(split, files=2, frames_per_file=1):
        (split / name).unlink()
    out = tmp_path / 'depth'
    assert process_bag.main(['--backend', 'sgbm', str(split), '-o', str(out), *ARGS]) == 1
    assert capsys.readouterr().err == (
        f"process_bag: {split}: {split / 'metadata.yaml'} lists 'rec_0.mcap', 'rec_1.mcap', "
        f"none of which exists in {split}\n")
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['rec']


# -- images recorded twice -----------------------------------------------------------------------
def test_duplicate_images_are_processed_once_and_named_without_counting_failures(tmp_path,
                                                                                 capsys):
    records = stereo_frames(6)  # per frame: left, right, left info, right info
    # frame 2's left image twice in a row (its set still waiting for the right image); frame
    # 4's right image again after its set was processed
    left2 = next(i for i, r in enumerate(records)
                 if r.topic == '/cam/left/image_rect' and r.log_time_ns == T0 + 2 * PERIOD)
    right4 = next(i for i, r in enumerate(records)
                  if r.topic == '/cam/right/image_rect' and r.log_time_ns == T0 + 4 * PERIOD)
    records = (records[:left2 + 1] + [records[left2]] + records[left2 + 1:right4 + 3]
               + [records[right4]] + records[right4 + 3:])
    bag = tmp_path / 'flight.mcap'
    write_with_mcap(bag, records)
    out = tmp_path / 'depth.mcap'
    report = tmp_path / 'summary.json'
    assert process_bag.main(['--backend', 'sgbm',
                             str(bag), '-o', str(out), '--summary', str(report), *ARGS]) == 1
    captured = capsys.readouterr()
    assert f'{bag}: 6 frames, 0 failures, 2 duplicate images ignored, ' in captured.out
    assert f'process_bag: {bag}: 1 duplicate left images (same stamp) ignored (first at ' \
           f'{T0 + 2 * PERIOD} ns): each frame was processed once\n' in captured.err
    assert f'process_bag: {bag}: 1 duplicate right images (same stamp) ignored (first at ' \
           f'{T0 + 4 * PERIOD} ns): each frame was processed once\n' in captured.err
    assert 'had no partner' not in captured.err
    assert _stamps(out) == [T0 + i * PERIOD for i in range(6)]
    marker = read_custom_data(out)
    assert (marker[STATUS_KEY], marker[FAILURES_KEY]) == ('complete', '0')
    bag_report = json.loads(report.read_text())['bags'][0]
    assert (bag_report['status'], bag_report['frames'], bag_report['failures']) == ('done', 6, 0)
    assert 'duplicate left images' in bag_report['error']
    with BagReader(out) as reader:  # the inputs are copied as recorded, duplicates included
        assert reader.topics['/cam/left/image_rect'].message_count == 7
        assert reader.topics['/cam/right/image_rect'].message_count == 7


# -- input topics that cannot be copied, or are named like an output -----------------------------
def test_uncopyable_and_shadowed_input_topics_are_left_out_and_every_frame_is_processed(
        tmp_path, capsys):
    bag = tmp_path / 'flight.mcap'
    with open(bag, 'wb') as f:
        writer = Writer(f)
        writer.start(profile='ros2', library='plain mcap writer (test)')
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        blob = writer.register_channel('/blob', 'cdr', 0)  # schemaless: no message type
        string = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data\n')
        old = writer.register_channel('/cam/disparity', 'cdr', string)  # an earlier 'output'
        for rec in stereo_frames(3):
            if rec.type not in schemas:
                schemas[rec.type] = writer.register_schema(
                    rec.type, 'ros2msg', full_definition_text(rec.type).encode())
            if rec.topic not in channels:
                channels[rec.topic] = writer.register_channel(rec.topic, 'cdr',
                                                              schemas[rec.type])
            writer.add_message(channels[rec.topic], log_time=rec.log_time_ns,
                               publish_time=rec.log_time_ns, data=serialize_message(rec.msg))
        for channel in (blob, old):
            writer.add_message(channel, log_time=T0, publish_time=T0,
                               data=serialize_message(String(data='x')))
        writer.finish()
    out = tmp_path / 'depth.mcap'
    assert process_bag.main(['--backend', 'sgbm',
                             str(bag), '-o', str(out), '--inputs-copied', 'all', *ARGS]) == 1
    captured = capsys.readouterr()
    assert f'{bag}: 3 frames, 0 failures' in captured.out
    assert 'warning: input topic /cam/disparity is not copied: process_bag writes its own ' \
           '/cam/disparity' in captured.err
    assert f"process_bag: {bag}: input topic /blob (1 messages) not copied: not a ROS type " \
           f"name: ''" in captured.err
    with BagReader(out) as reader:
        assert '/blob' not in reader.topics
        assert reader.topics['/cam/disparity'].type == 'stereo_msgs/msg/DisparityImage'
        assert reader.topics['/cam/disparity'].message_count == 3
        assert reader.topics['/cam/left/camera_info'].message_count == 3
    assert _decodes_whole(out) > 0


# -- command lines that would lose the input or end in a traceback -------------------------------
@pytest.mark.parametrize('via_link', [False, True])
def test_an_output_that_is_the_input_is_refused_and_the_input_stays(tmp_path, capsys, via_link):
    bag = tmp_path / 'flight.mcap'
    write_with_mcap(bag, stereo_frames(2))
    first = tmp_path / 'first.mcap'  # an output of process_bag, processed again
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(first), *ARGS]) == 0
    before = first.read_bytes()
    out = first
    if via_link:
        out = tmp_path / 'link.mcap'
        out.symlink_to(first)
    capsys.readouterr()
    assert process_bag.main(['--backend', 'sgbm',
                             str(first), '-o', str(out), '--overwrite', *ARGS]) == 2
    assert capsys.readouterr().err == (
        f'process_bag: the output {out} is the input {first} or holds it (writing or '
        f'--overwrite would replace the input); choose another --output\n')
    assert first.read_bytes() == before
    # A folder above the input is refused too: it would be written over or removed.
    assert process_bag.main(['--backend', 'sgbm',
                             str(first), '-o', str(tmp_path), '--overwrite', *ARGS]) == 2
    assert first.read_bytes() == before


@pytest.mark.parametrize(('flag', 'value', 'message'), [
    ('--slop', 'nan', '--slop: expected seconds >= 0, got nan'),
    ('--slop', 'inf', '--slop: expected seconds >= 0, got inf'),
    ('--slop', '-1', '--slop: expected seconds >= 0, got -1.0'),
    ('--max-disparity', 'nan', '--max-disparity: expected a finite number of pixels, got nan'),
    ('--max-disparity', 'inf', '--max-disparity: expected a finite number of pixels, got inf'),
])
def test_a_non_finite_or_negative_slop_or_search_range_is_a_bad_argument(tmp_path, capsys, flag,
                                                                         value, message):
    bag = tmp_path / 'flight.mcap'
    write_with_mcap(bag, stereo_frames(1))
    out = tmp_path / 'depth.mcap'
    assert process_bag.main(['--backend', 'sgbm',
                             str(bag), '-o', str(out), '--no-progress', f'{flag}={value}']) == 2
    assert capsys.readouterr().err == f'process_bag: {message}\n'
    assert not out.exists()


def test_a_summary_that_cannot_be_written_is_named_and_the_outputs_stay(tmp_path, capsys):
    bag = tmp_path / 'flight.mcap'
    write_with_mcap(bag, stereo_frames(2))
    out = tmp_path / 'depth.mcap'
    target = tmp_path / 'reports'
    target.mkdir()  # a folder where the JSON file should go
    assert process_bag.main(['--backend', 'sgbm',
                             str(bag), '-o', str(out), '--summary', str(target), *ARGS]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f'process_bag: cannot write the summary {target}: [Errno 21] Is a '
                          f'directory: ')
    assert 'Traceback' not in err
    assert read_custom_data(out)[STATUS_KEY] == 'complete'
    assert sorted(p.name for p in tmp_path.iterdir()
                  if not p.name.endswith('.commit.json')) == ['depth.mcap', 'flight.mcap',
                                                         'reports']
