"""process_bag on the faults of issue 18: sparse camera_info, folders of bare files, bad
messages, binary metadata.yaml, garbage after the magic, reruns over earlier outputs.

Several bags here are written with the plain mcap / mcap_ros2 writers (see independent.py).
"""

from __future__ import annotations

import re

import pytest

from orstereo_ros import make_sample_bag, process_bag
from orstereo_ros.apps.process import OUTPUT_KEY, STATUS_KEY, ProcessOptions, is_output_bag
from orstereo_ros.bag.metadata import BagMetadata
from orstereo_ros.bag.reader import MAGIC, BagReader, read_custom_data
from orstereo_ros.bag.writer import BagWriter
from orstereo_ros.errors import BagError
from orstereo_ros.ros.pipeline.sync import StereoSynchronizer

from ..bag.independent import (
    CAMERA_INFO,
    IMAGE,
    LEFT_FRAME,
    PERIOD,
    T0,
    camera_infos,
    image,
    stereo_frames,
    write_with_mcap,
    write_with_mcap_ros2,
)

ARGS = ['--no-progress', '--max-disparity', '16']
OUTPUTS = ('/cam/disparity', '/cam/occlusion', '/cam/points2')


def _write_ours(path, records) -> None:
    with BagWriter(path) as writer:
        for rec in records:
            writer.write(rec.topic, rec.msg, rec.log_time_ns)


def _headers(bag, topic):
    with BagReader(bag) as reader:
        return [(m.log_time_ns, m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec,
                 m.msg.header.frame_id) for m in reader.messages(topic)]


# -- 1. outputs carry the left image's header --------------------------------------------------
@pytest.mark.parametrize('recorded', ['once', 'sparse'])
def test_outputs_carry_the_left_image_header_when_camera_info_is_recorded_once_or_sparsely(
        tmp_path, capsys, recorded):
    records = []
    if recorded == 'once':  # latched camera_info, recorded once before the first image
        records += camera_infos(T0 - 500_000_000)
    for i in range(6):
        t = T0 + i * PERIOD
        if recorded == 'sparse' and i % 3 == 0:
            records += camera_infos(t + 7)  # its own stamp, a little after the image's
        records += [image('left', t), image('right', t)]
    bag = tmp_path / 'flight.mcap'
    write_with_mcap_ros2(bag, records)
    out = tmp_path / 'depth.mcap'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(out), *ARGS]) == 0
    assert '6 frames, 0 failures' in capsys.readouterr().out
    expected = [(T0 + i * PERIOD, T0 + i * PERIOD, LEFT_FRAME) for i in range(6)]
    for topic in OUTPUTS:
        assert _headers(out, topic) == expected, topic
    with BagReader(out) as reader:
        disparity = next(reader.messages('/cam/disparity')).msg
    assert disparity.image.header.stamp == disparity.header.stamp


def test_offline_sync_does_not_hold_every_frame_back_for_a_camera_info_recorded_once():
    # process_bag's synchronizer: the node's (its default settings), fed in log order.
    sync_settings = ProcessOptions().settings().sync
    assert sync_settings.cache_camera_info
    sync = StereoSynchronizer(queue_size=sync_settings.queue_size, cache_camera_info=True)
    streams = {'/cam/left/image_rect': 'left_image', '/cam/right/image_rect': 'right_image',
               '/cam/left/camera_info': 'left_info', '/cam/right/camera_info': 'right_info'}
    done = []
    for rec in camera_infos(T0 - 1) + stereo_frames(10, infos=False):
        done += sync.feed(streams[rec.topic], rec.msg, rec.log_time_ns, rec.log_time_ns)
    # The first frame waits info_wait s of log time for a camera_info of its own stamp, then
    # takes the newest one; the sides are given up, so no later frame waits.
    assert sync.info_wait < 10 * PERIOD * 1e-9
    assert [f.stamp_ns for f in done] == [T0 + i * PERIOD for i in range(10)]
    rest = sync.drain()
    assert len(done) + len(rest) == 10
    assert all(f.left_info.header.stamp.nanosec == (T0 - 1) % 10**9 for f in done + rest)


# -- 2. bare .mcap files in a folder are separate bags ------------------------------------------
def test_bare_mcap_files_in_a_folder_are_separate_bags_and_a_bad_one_stops_none(tmp_path,
                                                                             capsys):
    flights = tmp_path / 'flights'
    flights.mkdir()
    # Two flights recorded at the same clock times: read as one bag they would mix.
    _write_ours(flights / 'a.mcap', stereo_frames(3))
    write_with_mcap(flights / 'b.mcap', stereo_frames(2))
    (flights / 'broken.mcap').write_bytes(MAGIC + b'\x42' * 64)
    assert process_bag.main(['--backend', 'sgbm', str(flights), *ARGS]) == 1
    captured = capsys.readouterr()
    assert re.search(r'broken\.mcap: .*broken\.mcap: invalid record opcode 0x42 .*at byte '
                     r'offset 8', captured.err), captured.err
    assert 'total: 2/3 bags, 5 frames, 0 failures' in captured.out
    for name, frames in (('a', 3), ('b', 2)):
        with BagReader(flights / f'{name}_depth.mcap') as reader:
            assert reader.topics['/cam/disparity'].message_count == frames
            assert reader.topics['/cam/left/image_rect'].message_count == frames


def test_reader_refuses_a_folder_of_unrelated_mcap_files_and_reads_rosbag2_split_names(
        tmp_path):
    loose = tmp_path / 'loose'
    loose.mkdir()
    write_with_mcap(loose / 'a.mcap', stereo_frames(1))
    write_with_mcap(loose / 'b.mcap', stereo_frames(1))
    with pytest.raises(BagError, match=r'loose is not one bag: it holds 2 .mcap files \(a.mcap, '
                                       r'b.mcap\) and no metadata.yaml, so they are separate'):
        BagReader(loose)
    # What `ros2 bag record` leaves when killed before it writes metadata.yaml: one split bag.
    split = tmp_path / 'rec'
    split.mkdir()
    records = stereo_frames(12)
    write_with_mcap(split / 'rec_0.mcap', records[:16])
    write_with_mcap(split / 'rec_1.mcap', records[16:40])
    write_with_mcap(split / 'rec_10.mcap', [])
    with pytest.raises(BagError, match='is not one bag'):  # indexes 0, 1, 10: not contiguous
        BagReader(split)
    (split / 'rec_10.mcap').unlink()
    write_with_mcap(split / 'rec_2.mcap', records[40:])
    with BagReader(split) as reader:
        assert [p.name for p in reader.files] == ['rec_0.mcap', 'rec_1.mcap', 'rec_2.mcap']
        times = [m.log_time_ns for m in reader.messages('/cam/left/image_rect')]
    assert times == [T0 + i * PERIOD for i in range(12)]


# -- 3. one undecodable message is one counted failure -----------------------------------------
def test_a_left_image_cut_short_is_a_counted_failure_and_later_frames_are_processed(tmp_path,
                                                                                  capsys):
    from rclpy.serialization import serialize_message

    records = stereo_frames(40)
    bad = next(i for i, r in enumerate(records)
               if r.topic == '/cam/left/image_rect' and r.log_time_ns == T0 + 19 * PERIOD)
    payload = serialize_message(records[bad].msg)
    bag = tmp_path / 'cut.mcap'
    write_with_mcap(bag, records, payloads={bad: payload[:len(payload) // 2]})
    out = tmp_path / 'cut_depth.mcap'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(out), *ARGS]) == 1
    captured = capsys.readouterr()
    assert '39 frames, 2 failures' in captured.out
    assert (f'cannot decode a sensor_msgs/msg/Image message on /cam/left/image_rect at log '
            f'time {T0 + 19 * PERIOD} ns ({len(payload) // 2} bytes)') in captured.err
    assert f'1 right images had no partner with a matching stamp (first at ' \
           f'{T0 + 19 * PERIOD} ns)' in captured.err
    stamps = [h[0] for h in _headers(out, '/cam/disparity')]
    assert stamps == [T0 + i * PERIOD for i in range(40) if i != 19]


# -- 6. a binary metadata.yaml is a named failure of that bag -----------------------------------
def test_a_binary_metadata_yaml_is_a_named_failure_and_the_other_bags_are_processed(tmp_path,
                                                                                   capsys):
    flights = tmp_path / 'flights'
    _write_ours(flights / 'a', stereo_frames(2))
    _write_ours(flights / 'b', stereo_frames(2))
    (flights / 'b' / 'metadata.yaml').write_bytes(b'\x89PNG\r\n\x1a\n' + bytes(range(256)))
    write_with_mcap(flights / 'c.mcap', stereo_frames(3))
    assert process_bag.main(['--backend', 'sgbm',
                             str(flights), '-o', str(tmp_path / 'out'), *ARGS]) == 1
    captured = capsys.readouterr()
    assert 'b/metadata.yaml: not a valid rosbag2 metadata file: not UTF-8 text (byte 0x89 at ' \
           'byte offset 0)' in captured.err
    assert 'Traceback' not in captured.err
    assert 'total: 2/3 bags, 5 frames, 0 failures' in captured.out
    assert sorted(p.name for p in (tmp_path / 'out').iterdir()
                  if not p.name.endswith('.commit.json')) == ['a_depth', 'c_depth']
    with pytest.raises(BagError, match=r'not UTF-8 text \(byte 0x89 at byte offset 0\)'):
        BagMetadata.load(flights / 'b' / 'metadata.yaml')


# -- 12. garbage after a valid magic names the damage and its offset ----------------------------
def test_garbage_after_the_magic_is_named_with_its_byte_offset(tmp_path, capsys):
    bag = tmp_path / 'garbage.mcap'
    bag.write_bytes(MAGIC + bytes([0x42]) + bytes(range(256)) * 8)
    assert process_bag.main(['--backend', 'sgbm',
                             str(bag), '-o', str(tmp_path / 'o.mcap'), *ARGS]) == 1
    err = capsys.readouterr().err
    assert 'no stereo pair found' not in err
    assert re.search(r'garbage\.mcap: invalid record opcode 0x42 \(not an MCAP record: garbage '
                     r'or overwritten data\) at byte offset 8 \(file size 2057\); the part before '
                     r'the damage holds no usable stereo pair', err), err
    assert not (tmp_path / 'o.mcap').exists()


def test_garbage_after_the_header_record_is_named_with_its_byte_offset(tmp_path):
    good = tmp_path / 'good.mcap'
    write_with_mcap(good, stereo_frames(1))
    data = good.read_bytes()
    header_end = len(MAGIC) + 9 + int.from_bytes(data[len(MAGIC) + 1:len(MAGIC) + 9], 'little')
    bag = tmp_path / 'garbage.mcap'
    bag.write_bytes(data[:header_end] + bytes(300))
    with BagReader(bag) as reader:
        assert reader.topics == {}
        assert re.search(rf'invalid record opcode 0x00 .* at byte offset {header_end} ',
                         str(reader.damage[0]))
    bag.write_bytes(MAGIC + data[header_end:])  # a valid record, but no header first
    with BagReader(bag) as reader:
        assert re.search(r'expected the HEADER record after the magic, found a CHUNK record at '
                         r'byte offset 8', str(reader.damage[0]))


# -- 13. a rerun skips the outputs of the earlier run -------------------------------------------
def test_a_rerun_with_default_outputs_skips_its_own_earlier_outputs(tmp_path, capsys):
    flights = tmp_path / 'flights'
    assert make_sample_bag.main([str(flights / 'a'), '--synthetic', '--size', '64x48',
                                 '--frames', '2', '--max-disparity', '8']) == 0
    write_with_mcap(flights / 'b.mcap', stereo_frames(2))
    assert process_bag.main(['--backend', 'sgbm', str(flights), *ARGS]) == 0
    assert sorted(p.name for p in flights.iterdir()
                  if not p.name.endswith('.commit.json')) == ['a', 'a_depth', 'b.mcap',
                                                         'b_depth.mcap']
    capsys.readouterr()
    meta = BagMetadata.load(flights / 'a_depth' / 'metadata.yaml')
    assert meta.custom_data[OUTPUT_KEY] == 'process_bag'
    assert meta.custom_data[STATUS_KEY] == 'complete'
    assert read_custom_data(flights / 'b_depth.mcap')[OUTPUT_KEY] == 'process_bag'
    assert is_output_bag(flights / 'a_depth') and not is_output_bag(flights / 'a')
    assert not is_output_bag(flights / 'b.mcap')
    status = process_bag.main(['--backend', 'sgbm', str(flights), *ARGS])
    captured = capsys.readouterr()
    assert f'skipping {flights / "a_depth"}: it is an output of process_bag' in captured.err
    assert f'skipping {flights / "b_depth.mcap"}: it is an output of process_bag' in captured.err
    # The complete outputs are not redone (README "Bags", resume); they stay as they were.
    assert status == 0 and f'skipping {flights / "a"}: {flights / "a_depth"} is complete' in \
        captured.err
    assert sorted(p.name for p in flights.iterdir()
                  if not p.name.endswith('.commit.json')) == ['a', 'a_depth', 'b.mcap',
                                                         'b_depth.mcap']
    # Only earlier outputs: nothing to do.
    (flights / 'a').rename(tmp_path / 'a')
    (flights / 'b.mcap').unlink()
    assert process_bag.main(['--backend', 'sgbm', str(flights), *ARGS]) == 2
    assert 'nothing to process' in capsys.readouterr().err


def test_independent_bags_have_the_types_the_tests_expect(tmp_path):
    path = tmp_path / 'x.mcap'
    write_with_mcap_ros2(path, stereo_frames(1))
    with BagReader(path) as reader:
        assert {t: i.type for t, i in reader.topics.items()} == {
            '/cam/left/image_rect': IMAGE, '/cam/right/image_rect': IMAGE,
            '/cam/left/camera_info': CAMERA_INFO, '/cam/right/camera_info': CAMERA_INFO}
