"""Synchronization modes through the node: approximate stamps within the tolerance, the
strict four-topic mode (cache_camera_info false) with and without camera_info, and stamps that
jump back (a 60 s jump, a looped replay)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus

from orstereo_ros import make_sample_bag
from orstereo_ros.apps.sample import T0_NS
from test.node.harness import (
    STAMP0,
    fresh_namespace,
    output_for,
    pair_messages,
    rendered,
    wait_until,
)

ROS_DOMAIN_ID = 52
H, W = 96, 128


def test_approximate_sync_pairs_images_within_the_tolerance_and_counts_the_rest(ros):
    node, peer = ros.start(backend='sgbm', max_disparity=32, approximate_sync=True,
                           approximate_sync_tolerance_seconds=0.01)
    peer.listen('disparity')
    peer.wait_matched(node)
    msgs = pair_messages(rendered(6, H, W), info=False)
    stamp = peer.next_stamp()
    msgs.stamped(stamp)
    msgs.right.header.stamp.nanosec += 4_000_000  # right 4 ms later
    peer.inputs['left'].publish(msgs.left)
    peer.inputs['right'].publish(msgs.right)
    assert output_for(peer, 'disparity', stamp).image.width == W  # the left image's stamp
    far = peer.next_stamp()
    msgs.stamped(far)
    msgs.right.header.stamp.nanosec += 30_000_000  # 30 ms: no partner within 10 ms
    peer.inputs['left'].publish(msgs.left)
    peer.inputs['right'].publish(msgs.right)
    peer.send(msgs)  # a newer exact set pushes the unmatched ones out
    wait_until(lambda: node.sync_failures >= 1, what='unmatched image counted')
    assert node.stats.snapshot()['processed'] <= 2
    ros.stop(node, peer)


def test_strict_mode_synchronizes_camera_info_by_stamp_like_stereo_image_proc(ros):
    node, peer = ros.start(backend='sgbm', max_disparity=32, cache_camera_info=False)
    peer.listen('disparity')
    peer.wait_matched(node)
    msgs = pair_messages(rendered(6, H, W))
    stamp = peer.send(msgs)
    msg = output_for(peer, 'disparity', stamp)
    assert msg.f == 200.0 and msg.header.frame_id == 'left_optical'
    ros.stop(node, peer)


def test_strict_mode_without_camera_info_publishes_nothing_and_warns(ros):
    node, peer = ros.start(backend='sgbm', max_disparity=32, cache_camera_info=False)
    peer.listen('disparity')
    peer.wait_matched(node)
    peer.send(pair_messages(rendered(6, H, W), info=False))
    wait_until(lambda: node.stats.snapshot()['images_received'] == 2, what='images received')
    wait_until(lambda: any(r == 'no_match' for r, _ in node.warnings), 3.0, 'no_match warning')
    assert 'cache_camera_info:=true runs without camera_info' in node.warnings[-1][1]
    assert node.stats.snapshot()['processed'] == 0 and not peer.outputs['disparity'].msgs
    ros.stop(node, peer)


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_stamps_that_jump_back_60_s_still_produce_output_warned_once_and_counted(ros):
    node, peer = ros.start(backend='sgbm', max_disparity=32)
    peer.listen('disparity')
    peer.wait_matched(node)
    msgs = pair_messages(rendered(6, H, W))
    for k in range(3):
        output_for(peer, 'disparity', peer.send(msgs, STAMP0 + k * 50_000_000))
    back = STAMP0 - 60_000_000_000
    for k in range(3):  # every set after the jump comes out, the first one included
        assert output_for(peer, 'disparity', peer.send(msgs, back + k * 50_000_000)).image.width \
            == W
    assert node.sync.stats['time_jumps'] == 1
    assert [r for r, _ in node.warnings] == ['time_jump'] and node.warnings_logged['time_jump'] == 1
    assert node.warnings[0][1].startswith(
        f'stamps jumped back 60.100 s on left_image ({STAMP0 + 100_000_000} -> {back} ns;')
    assert node.sync_failures == 0
    # /diagnostics over DDS: WARN with the jump, then the counter stays.
    name = f'{node.get_fully_qualified_name()}: stereo'

    def jump_reported() -> bool:
        statuses = [st for array in peer.diagnostics.msgs for st in array.status
                    if st.name == name]
        return bool(statuses) and _values(statuses[-1]).get('time jumps back') == '1'

    wait_until(jump_reported, 5.0, 'time jump on /diagnostics')
    status = [st for array in peer.diagnostics.msgs for st in array.status if st.name == name][-1]
    assert status.level == DiagnosticStatus.WARN
    assert 'stamps jumped back 60.100 s on left_image' in status.message
    assert _values(status)['last time jump back (s)'] == '60.100'
    ros.stop(node, peer)


def test_a_looped_replay_is_processed_on_every_pass(ros, tmp_path: Path):
    """`python -m orstereo_ros.replay BAG --loop --loops 3`, a real replay process."""
    ns = fresh_namespace()
    bag = tmp_path / 'loop'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', f'{W}x{H}', '--frames', '4',
                                 '--rate', '2', '--max-disparity', '16', '--namespace', ns]) == 0
    node, peer = ros.start(backend='sgbm', max_disparity=32, ns=ns)
    peer.listen('disparity')
    wait_until(lambda: node.subscribed, what='lazy node subscribed')
    env = dict(os.environ, ROS_DOMAIN_ID=str(ROS_DOMAIN_ID),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    replay = subprocess.run(
        [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--loop', '--loops', '3',
         '--wait-for-subscribers', '20', '--delay', '1', '--no-progress'],
        env=env, capture_output=True, text=True, timeout=120, check=False)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert '(3 passes)' in replay.stdout
    # All 12 sets are matched. The worker takes the newest (latest wins): the last set of a pass
    # and the first of the next arrive together, so the older may be replaced (counted).
    wait_until(lambda: node.sync.stats['matched'] == 12 and node.stats.snapshot()['processed']
               + node.sync.stats['replaced'] == 12, 10.0, '12 sets matched and handled')
    stamps = [_stamp(m) for m in peer.outputs['disparity'].msgs]
    passes = [[stamps[0]]]
    for prev, stamp in zip(stamps, stamps[1:], strict=False):
        if stamp < prev:
            passes.append([])
        passes[-1].append(stamp)
    bag_stamps = [T0_NS + k * 500_000_000 for k in range(4)]  # 2 Hz
    assert len(passes) == 3 and all(len(p) >= 3 for p in passes), passes
    assert all(p == [s for s in bag_stamps if s in p] for p in passes), passes
    assert passes[2][0] == bag_stamps[0]  # a new pass starts with its first set
    assert node.sync.stats['time_jumps'] == 2
    assert node.warnings_logged['time_jump'] == 2  # passes 1.5 s apart: each jump is logged
    ros.stop(node, peer)
