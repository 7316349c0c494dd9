"""Load: a burst faster than the engine (latest wins, drops counted, executor responsive,
memory flat) and a soak of 300 small frames (RSS and thread count stable)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from orstereo_ros.engine import create_backend
from test.node.harness import SlowBackend, output_for, pair_messages, rendered, wait_until

ROS_DOMAIN_ID = 50


def rss_mb() -> float:
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError('no VmRSS in /proc/self/status')


def os_threads() -> int:
    return len(list(Path('/proc/self/task').iterdir()))


def test_burst_of_twenty_sets_processes_the_newest_and_counts_the_drops(ros, record_property):
    pair = rendered(6, 96, 128)
    slow = SlowBackend(create_backend('sgbm', max_disparity=32), delay=0.25)
    node, peer = ros.start(engine=slow)
    peer.listen('disparity', 'occlusion')
    peer.wait_matched(node)
    msgs = pair_messages(pair)
    peer.prime_camera_info(node, msgs)
    rss = []
    for _ in range(3):
        processed_before = node.stats.snapshot()['processed']
        images_before = node.stats.snapshot()['images_received']
        t0 = time.monotonic()
        stamps = []
        for _ in range(20):
            stamps.append(peer.send(msgs))
            time.sleep(0.01)
        # The executor keeps taking messages while the worker sleeps in the engine.
        wait_until(lambda b=images_before: node.stats.snapshot()['images_received'] - b >= 36,
                   5.0, 'images received during the burst')
        received_s = time.monotonic() - t0
        assert node.worker.busy or received_s < 0.5
        last = output_for(peer, 'disparity', stamps[-1], timeout=10)
        assert last.image.width == 128
        wait_until(lambda p=processed_before: node.stats.snapshot()['processed'] > p + 1,
                   what='newest set recorded')
        processed = node.stats.snapshot()['processed'] - processed_before
        # 20 sets in ~0.3 s against 0.25 s per set: the first, one or two in between, the last
        assert 2 <= processed <= 5
        rss.append(rss_mb())
    sync = node.sync.stats
    assert sync['matched'] == sync['taken'] + sync['replaced']
    assert sync['replaced'] >= 3 * 14
    assert node.stats.snapshot()['processed'] == sync['taken'] == slow.calls
    values = {kv.key: kv.value for kv in node.diagnostic_status().values}
    assert values['dropped sets'] == str(sync['replaced'])
    assert rss[-1] - rss[0] < 20.0
    record_property('burst_rss_mb', rss)
    print(f'\nburst: processed {sync["taken"]} of {sync["matched"]} sets, dropped '
          f'{sync["replaced"]}; RSS after bursts {[round(r, 1) for r in rss]} MB')
    ros.stop(node, peer)


def test_soak_of_300_small_frames_keeps_rss_and_threads_flat(ros, record_property):
    pair = rendered(8, 64, 96)
    node, peer = ros.start(backend='sgbm', max_disparity=32)
    peer.listen('disparity', 'depth', 'occlusion', 'points2')
    for collector in peer.outputs.values():
        collector.keep = 4  # the test itself must not hold 300 clouds
    peer.wait_matched(node)
    msgs = pair_messages(pair)
    peer.prime_camera_info(node, msgs)
    figures = {}
    t0 = time.monotonic()
    for i in range(300):
        stamp = peer.send(msgs)
        output_for(peer, 'points2', stamp, timeout=10)  # lockstep: every frame is processed
        if i == 49:
            figures['start'] = (rss_mb(), os_threads(), threading.active_count())
    output_for(peer, 'disparity', stamp, timeout=10)
    elapsed = time.monotonic() - t0
    figures['end'] = (rss_mb(), os_threads(), threading.active_count())
    snap = node.stats.snapshot()
    latency = node.stats.latency_summary()
    print(f'\nsoak: 300 frames 96x64 in {elapsed:.1f} s, processed {snap["processed"]}, '
          f'dropped {node.sync.stats["replaced"]}; RSS {figures["start"][0]:.1f} -> '
          f'{figures["end"][0]:.1f} MB; OS threads {figures["start"][1]} -> '
          f'{figures["end"][1]}; Python threads {figures["start"][2]} -> {figures["end"][2]}; '
          f'latency mean {latency["mean"]:.1f} ms, max {latency["max"]:.1f} ms')
    record_property('soak', figures)
    assert snap['processed'] >= 299 and snap['bad_input'] == snap['engine_failures'] == 0
    assert figures['end'][0] - figures['start'][0] < 15.0
    assert figures['end'][1:] == figures['start'][1:]
    ros.stop(node, peer)


def test_destroying_the_node_joins_the_worker_and_leaves_no_thread(ros):
    before = {t.name for t in threading.enumerate()}
    node, peer = ros.start(backend='sgbm', always_process=True)
    assert node.worker.alive
    ros.stop(node, peer)
    assert not node.worker.alive
    assert {t.name for t in threading.enumerate()} == before
