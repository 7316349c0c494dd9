"""make_sample_bag -> replay -> stereo_node -> record -> accuracy against GT, over localhost DDS.

Skipped until orstereo_ros.stereo_node exists; the evaluation half runs on process_bag output.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time

import pytest

from orstereo_ros import make_sample_bag, process_bag
from orstereo_ros.bag.evaluate import evaluate_output_bag

OUTPUTS = ['/stereo/disparity', '/stereo/points2']


def test_evaluation_of_an_output_bag_reports_epe_against_the_sample_gt(tmp_path):
    bag = tmp_path / 'sample'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '96x64', '--frames', '2',
                                 '--max-disparity', '16', '--seed', '3']) == 0
    out = tmp_path / 'depth'
    assert process_bag.main([str(bag), '-o', str(out), '--no-progress',
                             '--max-disparity', '32']) == 0
    acc = evaluate_output_bag(out, bag, previews=tmp_path / 'png')
    assert (acc.frames, acc.frames_with_gt) == (2, 2)
    assert 0.0 < acc.mean('epe_noc') < 3.0
    assert acc.line().startswith('2 frames, EPE ')
    assert [p.name for p in acc.previews] == ['frame_0000.png', 'frame_0001.png']
    assert all(p.stat().st_size > 1000 for p in acc.previews)


@pytest.mark.skipif(importlib.util.find_spec('orstereo_ros.stereo_node') is None,
                    reason='orstereo_ros.stereo_node is not written yet')
def test_sample_bag_replayed_through_the_live_node_is_accurate(tmp_path):
    bag = tmp_path / 'sample'
    assert make_sample_bag.main([str(bag), '--synthetic', '--size', '96x64', '--frames', '3',
                                 '--max-disparity', '16', '--seed', '3', '--rate', '1']) == 0
    out = tmp_path / 'recorded'
    env = dict(os.environ, ROS_DOMAIN_ID='71', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    node = subprocess.Popen(
        [sys.executable, '-m', 'orstereo_ros.stereo_node', '--ros-args', '-r', '__ns:=/stereo',
         '-p', 'backend:=sgbm', '-p', 'max_disparity:=32'], env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'orstereo_ros.record', str(out), '--topics', *OUTPUTS,
         '--messages', '3', '--duration', '90'], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(2.0)
        # The delay after the inputs are matched lets the recorder's subscriptions to every
        # output reach the (lazy) node before the first frame, also on a loaded machine.
        replay = subprocess.run(
            [sys.executable, '-m', 'orstereo_ros.replay', str(bag), '--no-progress',
             '--wait-for-subscribers', '30', '--delay', '3'], env=env, capture_output=True,
            text=True, timeout=120)
        assert replay.returncode == 0, replay.stderr
        rec_out, _ = recorder.communicate(timeout=90)
        assert recorder.returncode == 0, rec_out
    finally:
        for proc in (recorder, node):
            if proc.poll() is None:
                proc.terminate()
                proc.wait(10)
    acc = evaluate_output_bag(out, bag)
    assert acc.frames == acc.frames_with_gt == 3
    assert acc.mean('epe_noc') < 3.0
