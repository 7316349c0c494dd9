"""Synchronization modes through the node: approximate stamps within the tolerance, and the
strict four-topic mode (cache_camera_info false) with and without camera_info."""

from __future__ import annotations

from test.node.harness import output_for, pair_messages, rendered, wait_until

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
