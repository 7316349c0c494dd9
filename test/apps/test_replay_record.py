"""replay -> DDS (localhost) -> record: the recorded bag holds the replayed messages."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest

from orstereo_ros import make_sample_bag
from orstereo_ros.bag.reader import BagReader
from orstereo_ros.ros.signals import split_ros_args

TOPICS = ['/stereo/left/image_rect', '/stereo/left/camera_info', '/stereo/right/image_rect',
          '/stereo/right/camera_info']


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    return env


def test_replayed_bag_is_recorded_back_with_identical_payloads_and_timing(tmp_path):
    bag = tmp_path / 'sample'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '64x48', '--frames', '4',
                                 '--max-disparity', '8', '--rate', '5']) == 0
    out = tmp_path / 'recorded.mcap'
    env = _env(67)
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'orstereo_ros.record', str(out), '--topics', *TOPICS,
         '--messages', '4', '--duration', '60'], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(1.0)
        began = time.monotonic()
        replay = subprocess.run(
            [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress',
             '--wait-for-subscribers', '20'], env=env, capture_output=True, text=True,
            timeout=90)
        assert replay.returncode == 0, replay.stderr
        assert 'published 16 messages on 4 topics' in replay.stdout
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
    replay = subprocess.run(
        [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress', '--rate',
         str(rate), '--remap', '/stereo/left/image_rect:=/cam/left', '--clock', '50'],
        env=_env(68), capture_output=True, text=True, timeout=60)
    assert replay.returncode == 0, replay.stderr
    match = re.search(r'published 12 messages on 4 topics in ([0-9.]+) s', replay.stdout)
    assert match, replay.stdout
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
    replay = subprocess.run(
        [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress'],
        env=_env(69), capture_output=True, text=True, timeout=60)
    assert replay.returncode == 0, replay.stderr
    assert "replay: skipping /gadget: unknown message type 'acme_msgs/msg/Gadget'" \
        in replay.stderr
    assert re.search(r'published 3 messages on 1 topics in [0-9.]+ s \(1 pass\); skipped 1 '
                     r'topics: /gadget', replay.stdout), replay.stdout
    only_odd = subprocess.run(
        [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress', '--topics',
         '/gadget'], env=_env(69), capture_output=True, text=True, timeout=60)
    assert only_odd.returncode == 1
    assert 'no topic of' in only_odd.stderr and 'acme_msgs/msg/Gadget' in only_odd.stderr


def test_replay_of_garbage_after_the_magic_names_the_damage_and_its_offset(tmp_path):
    bag = tmp_path / 'garbage.mcap'
    bag.write_bytes(b'\x89MCAP0\r\n' + bytes([0x42]) + bytes(range(256)))
    replay = subprocess.run(
        [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress'],
        env=_env(69), capture_output=True, text=True, timeout=60)
    assert replay.returncode == 1
    assert re.search(r'garbage\.mcap: invalid record opcode 0x42 .* at byte offset 8',
                     replay.stderr), replay.stderr


def test_replay_hands_rcl_only_its_ros_args_so_remaps_raise_no_deprecation_warning(tmp_path):
    bag = tmp_path / 'remapped'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '32x24', '--frames', '1',
                                 '--max-disparity', '4']) == 0
    remaps = ['--remap', '/stereo/left/image_rect:=/cam/left', '-m',
              '/stereo/right/image_rect:=/cam/right']
    for ros_args in ([], ['--ros-args', '--log-level', 'rcl:=debug']):
        replay = subprocess.run(
            [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress', *remaps,
             *ros_args], env=_env(70), capture_output=True, text=True, timeout=60)
        assert replay.returncode == 0, replay.stderr
        assert 'published 4 messages on 4 topics' in replay.stdout
        assert 'deprecated' not in replay.stderr and '[WARN]' not in replay.stderr, \
            replay.stderr
        # The --ros-args part, and only that, reaches rcl.
        assert ('[DEBUG] [' in replay.stderr) == bool(ros_args), replay.stderr


def test_split_ros_args_keeps_the_tools_options_and_every_ros_args_block():
    argv = ['bag', '--remap', 'a:=b', '--ros-args', '-r', '__node:=x', '--', '--loop',
            '--ros-args', '-p', 'use_sim_time:=true']
    assert split_ros_args(argv) == (
        ['bag', '--remap', 'a:=b', '--loop'],
        ['--ros-args', '-r', '__node:=x', '--ros-args', '-p', 'use_sim_time:=true'])
    assert split_ros_args(['bag', '-m', 'a:=b']) == (['bag', '-m', 'a:=b'], [])
