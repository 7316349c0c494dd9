"""process_bag --ray on a local Ray with 2 CPUs: the in-process outputs, windows merged in time
order, a killed worker retried, and a rerun that resumes."""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest

from orstereo_ros import process_bag
from orstereo_ros.apps.fleet import start_local_ray
from orstereo_ros.apps.process import OUTPUT_KEY, STATUS_KEY, OutputState, output_state
from orstereo_ros.bag.reader import BagReader
from orstereo_ros.bag.writer import TEMPORARY_MARK, BagWriter
from orstereo_ros.stamps import stamp_ns
from test.apps.tools import kill_announced, payloads, sample_bag

ARGS = ['--backend', 'sgbm', '--max-disparity', '16', '--no-progress']


@pytest.fixture(scope='module', autouse=True)
def local_ray():
    """One local Ray with 2 CPUs for the module (process_bag uses it and leaves it running)."""
    ray = start_local_ray(num_cpus=2)
    assert {node['NodeManagerAddress'] for node in ray.nodes()} == {'127.0.0.1'}
    yield
    ray.shutdown()




def _stamps(bag: Path, topic: str) -> list[int]:
    with BagReader(bag) as reader:
        return [stamp_ns(m.msg) for m in reader.messages(topic)]


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if TEMPORARY_MARK in p.name)


def test_two_good_bags_match_the_in_process_outputs_and_a_truncated_one_is_reported(tmp_path):
    flights = tmp_path / 'flights'
    sample_bag(flights / 'a', seed=1)
    sample_bag(flights / 'b', seed=2)
    bad = sample_bag(flights / 'c.mcap', seed=3)
    bad.write_bytes(bad.read_bytes()[:bad.stat().st_size // 3])
    ref = tmp_path / 'ref'
    assert process_bag.main(['--backend', 'sgbm',
                             str(flights / 'a'), str(flights / 'b'), '-o', str(ref), *ARGS]) == 0
    out, summary = tmp_path / 'out', tmp_path / 'summary.json'
    status = process_bag.main(['--backend', 'sgbm',
                               str(flights), '--out', str(out), '--ray', '--summary',
                               str(summary), *ARGS])
    assert status == 1
    for name in ('a_depth', 'b_depth'):
        got, want = payloads(out / name), payloads(ref / name)
        assert sorted(got) == sorted(want)
        assert '/stereo/disparity' in got and len(got['/stereo/disparity']) == 3
        for topic in want:
            assert got[topic] == want[topic], topic
        assert output_state(out / name) is OutputState.COMPLETE
    bags = {Path(b['input']).name: b for b in json.loads(summary.read_text())['bags']}
    assert bags['a']['status'] == bags['b']['status'] == 'done'
    assert bags['a']['frames'] == 3 and bags['a']['error'] is None and bags['a']['epe'] > 0
    assert bags['c.mcap']['status'] == 'failed'
    assert f'{bad}: truncated' in bags['c.mcap']['error']
    assert 'byte offset' in bags['c.mcap']['error']
    assert output_state(out / 'c_depth.mcap') is OutputState.MISSING
    # Each worker built its engine once and reused it for the bags after.
    workers = {pid for b in bags.values() for pid in b['workers']}
    assert sum(b['engine_builds'] for b in bags.values()) <= len(workers) <= 2
    assert _leftovers(out) == []


def test_a_long_bag_split_into_windows_comes_back_in_order_without_gaps_or_repeats(tmp_path):
    bag = sample_bag(tmp_path / 'long', frames=12, seed=4)
    ref = tmp_path / 'ref_depth'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(ref), *ARGS]) == 0
    out, summary = tmp_path / 'out_depth', tmp_path / 'summary.json'
    assert process_bag.main(['--backend', 'sgbm',
                             str(bag), '--out', str(out), '--ray', '--window-seconds', '0.3',
                             '--summary', str(summary), *ARGS]) == 0
    (entry,) = json.loads(summary.read_text())['bags']
    assert entry['windows'] == 4 and entry['frames'] == 12
    left = _stamps(bag, '/stereo/left/image_rect')
    for topic in ('/stereo/disparity', '/stereo/points2', '/stereo/depth/image_rect'):
        assert _stamps(out, topic) == left, topic
    assert payloads(out) == payloads(ref)
    assert output_state(out) is OutputState.COMPLETE
    assert _leftovers(tmp_path) == []


def test_a_worker_killed_mid_task_is_retried_and_the_output_is_complete(tmp_path):
    bag = sample_bag(tmp_path / 'k', frames=3, seed=5)
    ref = tmp_path / 'ref_depth'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(ref), *ARGS]) == 0
    pids = tmp_path / 'pids'
    pids.mkdir()
    (pids / 'bag0.hold').touch()  # the first attempt waits at its first frame
    killed: list[int] = []
    killer = threading.Thread(target=kill_announced, args=(pids / 'bag0.pid', killed),
                              daemon=True)
    killer.start()
    out = tmp_path / 'out_depth'
    status = process_bag.main(['--backend', 'sgbm',
                               str(bag), '--out', str(out), '--ray', '--retries', '2',
                               '--pid-dir', str(pids), *ARGS])
    killer.join(timeout=5)
    assert killed, 'the task never announced its worker'
    assert status == 0
    assert int((pids / 'bag0.pid').read_text()) != killed[0]  # a new worker ran the retry
    assert output_state(out) is OutputState.COMPLETE
    assert payloads(out) == payloads(ref)
    assert _leftovers(tmp_path) == []


def test_a_rerun_skips_finished_bags_and_completes_unfinished_ones(tmp_path, capsys):
    flights = tmp_path / 'flights'
    for i, name in enumerate('abc'):
        sample_bag(flights / name, seed=10 + i)
    out, summary = tmp_path / 'out', tmp_path / 'summary.json'
    assert process_bag.main(['--backend', 'sgbm',
                             str(flights), '--out', str(out), '--ray', *ARGS]) == 0
    kept = (out / 'a_depth' / 'a_depth_0.mcap').stat()
    reference = {name: payloads(out / f'{name}_depth') for name in 'bc'}
    # b's output is lost; c's is an unfinished one (marked partial, no frames).
    shutil.rmtree(out / 'b_depth')
    shutil.rmtree(out / 'c_depth')
    with BagWriter(out / 'c_depth', custom_data={OUTPUT_KEY: 'process_bag',
                                                STATUS_KEY: 'partial'}):
        pass
    assert output_state(out / 'c_depth') is OutputState.INCOMPLETE
    capsys.readouterr()
    assert process_bag.main(['--backend', 'sgbm',
                             str(flights), '--out', str(out), '--ray', '--summary',
                             str(summary), *ARGS]) == 0
    assert 'skipping' in capsys.readouterr().err
    bags = {Path(b['input']).name: b for b in json.loads(summary.read_text())['bags']}
    assert [bags[n]['status'] for n in 'abc'] == ['skipped', 'done', 'done']
    again = (out / 'a_depth' / 'a_depth_0.mcap').stat()
    assert (again.st_ino, again.st_mtime_ns) == (kept.st_ino, kept.st_mtime_ns)
    for name in 'bc':
        assert output_state(out / f'{name}_depth') is OutputState.COMPLETE
        assert payloads(out / f'{name}_depth') == reference[name]
    # The in-process path resumes the same way: everything is complete now.
    assert process_bag.main(['--backend', 'sgbm',
                             str(flights), '--out', str(out), '--summary', str(summary),
                             *ARGS]) == 0
    bags = json.loads(summary.read_text())['bags']
    assert [b['status'] for b in bags] == ['skipped'] * 3


def test_the_learned_backend_on_ray_gives_the_in_process_outputs_with_as_many_threads(tmp_path):
    # Ray gives a task's worker --cpus-per-task threads (OMP_NUM_THREADS); torch's float sums
    # depend on the thread count, so the in-process run gets the same 2 threads here.
    bag = sample_bag(tmp_path / 'learned', frames=2, seed=6)
    args = ['--backend', 'orstereo', '--max-disparity', '16', '--no-progress']
    ref, out = tmp_path / 'ref_depth', tmp_path / 'out_depth'
    assert process_bag.main(['--backend', 'sgbm', str(bag), '-o', str(ref), *args]) == 0
    assert process_bag.main(['--backend', 'sgbm',
                             str(bag), '--out', str(out), '--ray', '--cpus-per-task', '2',
                             *args]) == 0
    assert payloads(out) == payloads(ref)


def test_a_task_that_dies_on_every_attempt_is_reported_and_the_other_bags_complete(tmp_path):
    flights = tmp_path / 'flights'
    sample_bag(flights / 'a', seed=7)
    sample_bag(flights / 'b', seed=8)
    pids = tmp_path / 'pids'
    pids.mkdir()
    (pids / 'bag0.hold').touch()
    killed: list[int] = []
    killer = threading.Thread(target=kill_announced, args=(pids / 'bag0.pid', killed),
                              daemon=True)
    killer.start()
    out, summary = tmp_path / 'out', tmp_path / 'summary.json'
    status = process_bag.main(['--backend', 'sgbm',
                               str(flights), '--out', str(out), '--ray', '--retries', '0',
                               '--pid-dir', str(pids), '--summary', str(summary), *ARGS])
    killer.join(timeout=5)
    assert status == 1 and len(killed) == 1
    bags = {Path(b['input']).name: b for b in json.loads(summary.read_text())['bags']}
    assert bags['a']['status'] == 'failed' and 'WorkerCrashedError' in bags['a']['error']
    assert bags['b']['status'] == 'done' and bags['b']['frames'] == 3
    assert output_state(out / 'a_depth') is OutputState.MISSING  # nothing left behind
    assert output_state(out / 'b_depth') is OutputState.COMPLETE
    assert _leftovers(out) == []


def test_a_task_past_its_timeout_is_cancelled_and_its_bag_reported_with_its_attempts(tmp_path):
    bag = sample_bag(tmp_path / 't', frames=3, seed=9)
    pids = tmp_path / 'pids'
    pids.mkdir()
    (pids / 'bag0.hold').touch()  # the task waits at its first frame: past the timeout
    out, summary = tmp_path / 'out_depth', tmp_path / 'summary.json'
    start = time.monotonic()
    status = process_bag.main(['--backend', 'sgbm', str(bag), '--out', str(out), '--ray',
                               '--task-timeout', '4', '--max-in-flight', '1', '--pid-dir',
                               str(pids), '--summary', str(summary), *ARGS])
    assert status == 1 and time.monotonic() - start < 40
    (entry,) = json.loads(summary.read_text())['bags']
    assert entry['status'] == 'failed' and entry['attempts'] == 1
    assert 'timed out: attempt 1 ran past 4 s and was cancelled' in entry['error']
    assert output_state(out) is OutputState.MISSING
    assert not (tmp_path / 'out_depth.lock').exists()
