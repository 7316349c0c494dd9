"""replay -> DDS (localhost) -> record: the recorded bag holds the replayed messages."""

from __future__ import annotations

import re
import time

import pytest

from orstereo_ros import make_sample_bag
from orstereo_ros.bag.reader import BagReader

from .tools import dds_env, replay, start_record

TOPICS = ['/stereo/left/image_rect', '/stereo/left/camera_info', '/stereo/right/image_rect',
          '/stereo/right/camera_info']


def test_replayed_bag_is_recorded_back_with_identical_payloads_and_timing(tmp_path):
    bag = tmp_path / 'sample'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '64x48', '--frames', '4',
                                 '--max-disparity', '8', '--rate', '5']) == 0
    out = tmp_path / 'recorded.mcap'
    env = dds_env(67)
    recorder = start_record(out, TOPICS, '--messages', '4', '--duration', '60', env=env)
    try:
        time.sleep(1.0)
        began = time.monotonic()
        played = replay(bag, '--wait-for-subscribers', '20', env=env, timeout=90)
        assert played.returncode == 0, played.stderr
        assert 'published 16 messages on 4 topics' in played.stdout
        # 4 frames at 5 Hz: the last frame goes out 0.6 s after the first.
        assert time.monotonic() - began >= 0.6
        rec_out, _ = recorder.communicate(timeout=60)
    finally:
        if recorder.poll() is None:
            recorder.terminate()
            recorder.wait(10)
    assert recorder.returncode == 0, rec_out
    with BagReader(bag) as src, BagReader(out) as rec:
        assert {t: i.message_count for t, i in rec.topics.items()} == dict.fromkeys(TOPICS, 4)
        sent = [(m.topic, m.log_time_ns, m.data) for m in src.messages()]
        got = [(m.topic, m.log_time_ns, m.data) for m in rec.messages()]
        assert rec.topics['/stereo/left/image_rect'].qos_profiles[0].reliability == 'best_effort'
    assert sorted(got) == sorted(sent)


@pytest.mark.parametrize('rate', [4.0])
def test_replay_rate_factor_shortens_playback(tmp_path, rate):
    bag = tmp_path / 'slow'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '32x24', '--frames', '3',
                                 '--max-disparity', '4', '--rate', '1']) == 0
    played = replay(bag, '--rate', str(rate), '--remap', '/stereo/left/image_rect:=/cam/left',
                    '--clock', '50', env=dds_env(68))
    assert played.returncode == 0, played.stderr
    match = re.search(r'published 12 messages on 4 topics in ([0-9.]+) s', played.stdout)
    assert match, played.stdout
    # 2 s of bag at 4x: 0.5 s of playback.
    assert 0.5 <= float(match.group(1)) < 1.0


def test_replay_plays_the_topics_it_can_and_names_those_whose_type_is_not_installed(tmp_path):
    import struct

    from mcap.writer import Writer
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    bag = tmp_path / 'mixed.mcap'
    with open(bag, 'wb') as f:  # the plain mcap writer, as a foreign recorder would
        writer = Writer(f)
        writer.start(profile='ros2', library='plain mcap writer (test)')
        string = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data\n')
        gadget = writer.register_schema('acme_msgs/msg/Gadget', 'ros2msg', b'int32 x\n')
        chatter = writer.register_channel('/chatter', 'cdr', string)
        odd = writer.register_channel('/gadget', 'cdr', gadget)
        for i in range(3):
            t = 10**18 + i * 10_000_000
            writer.add_message(chatter, log_time=t, publish_time=t,
                               data=serialize_message(String(data=f'hello {i}')))
            writer.add_message(odd, log_time=t, publish_time=t,
                               data=b'\x00\x01\x00\x00' + struct.pack('<i', i))
        writer.finish()
    played = replay(bag, env=dds_env(69))
    assert played.returncode == 0, played.stderr
    assert "replay: skipping /gadget: unknown message type 'acme_msgs/msg/Gadget'" \
        in played.stderr
    assert re.search(r'published 3 messages on 1 topics in [0-9.]+ s \(1 pass\); skipped 1 '
                     r'topics: /gadget', played.stdout), played.stdout
    only_odd = replay(bag, '--topics', '/gadget', env=dds_env(69))
    assert only_odd.returncode == 1
    assert 'no topic of' in only_odd.stderr and 'acme_msgs/msg/Gadget' in only_odd.stderr


def test_replay_of_garbage_after_the_magic_names_the_damage_and_its_offset(tmp_path):
    bag = tmp_path / 'garbage.mcap'
    bag.write_bytes(b'\x89MCAP0\r\n' + bytes([0x42]) + bytes(range(256)))
    played = replay(bag, env=dds_env(69))
    assert played.returncode == 1
    assert re.search(r'garbage\.mcap: invalid record opcode 0x42 .* at byte offset 8',
                     played.stderr), played.stderr


def test_replay_hands_rcl_only_its_ros_args_so_remaps_raise_no_deprecation_warning(tmp_path):
    bag = tmp_path / 'remapped'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '32x24', '--frames', '1',
                                 '--max-disparity', '4']) == 0
    remaps = ['--remap', '/stereo/left/image_rect:=/cam/left', '-m',
              '/stereo/right/image_rect:=/cam/right']
    for ros_args in ([], ['--ros-args', '--log-level', 'rcl:=debug']):
        played = replay(bag, *remaps, *ros_args, env=dds_env(70))
        assert played.returncode == 0, played.stderr
        assert 'published 4 messages on 4 topics' in played.stdout
        assert 'deprecated' not in played.stderr and '[WARN]' not in played.stderr, \
            played.stderr
        # The --ros-args part, and only that, reaches rcl.
        assert ('[DEBUG] [' in played.stderr) == bool(ros_args), played.stderr


@pytest.mark.parametrize('fault', ['payload', 'header'])
def test_replay_plays_past_a_corrupt_chunk_then_names_it_and_what_was_published(tmp_path, fault):
    import struct

    from mcap.reader import make_reader

    from orstereo_ros.bag.writer import BagWriter

    from ..bag.independent import PERIOD, T0, stereo_frames

    bag = tmp_path / 'flight.mcap'
    with BagWriter(bag, compression='zstd', chunk_size=1000) as writer:  # ~ a message a chunk
        for rec in stereo_frames(3):
            writer.write(rec.topic, rec.msg, rec.log_time_ns)
    with open(bag, 'rb') as f:
        summary = make_reader(f).get_summary()
    bad = next(c for c in summary.chunk_indexes if c.message_start_time == T0 + PERIOD
               and [summary.channels[i].topic for i in c.message_index_offsets] ==
               ['/cam/right/image_rect'])
    data = bytearray(bag.read_bytes())
    if fault == 'payload':
        middle = bad.chunk_start_offset + bad.chunk_length // 2
        data[middle:middle + 16] = bytes(16)
        damage = (rf'corrupt chunk \(CRCValidationError: .*\) at byte offset '
                  rf'{bad.chunk_start_offset} \(file size {len(data)}\)')
    else:  # its record's length runs past the end, in a bag without a summary: a scan
        after = min(c.chunk_start_offset for c in summary.chunk_indexes
                    if c.chunk_start_offset > bad.chunk_start_offset)
        data[bad.chunk_start_offset + 1:bad.chunk_start_offset + 9] = struct.pack('<Q', 1 << 40)
        data = data[:struct.unpack('<Q', data[-28:-20])[0] - 13]
        damage = (rf'truncated CHUNK record \(needs {1 << 40} bytes, \d+ left\) at byte offset '
                  rf'{bad.chunk_start_offset} \(file size {len(data)}\); the scan goes on at the '
                  rf'CHUNK record at byte offset {after} \({after - bad.chunk_start_offset} '
                  rf'bytes skipped\)')
    bag.write_bytes(bytes(data))
    played = replay(bag, '--rate', '10', env=dds_env(71))
    assert played.returncode == 1
    assert re.search(rf'^replay: {bag}: {damage}; 11 messages were published$', played.stderr,
                     re.MULTILINE), played.stderr
