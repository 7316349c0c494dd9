"""process_bag on a cluster the way users run one (issue 33): flights in an S3 bucket (moto's
server on 127.0.0.1), a `ray start --head` cluster with 2 CPUs, the command sent with `ray
job submit`. No shared disk is assumed: tasks read from and write to the bucket. Also the
commit markers, claims and store errors, without a cluster."""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from benchmarks.local_cluster import free_port, ray_head, s3_server
from orstereo_ros import process_bag
from orstereo_ros.apps import store
from orstereo_ros.apps.fleet import BagJob, FleetOptions, run_fleet
from orstereo_ros.apps.process import ProcessOptions
from test.apps.tools import kill_announced, payloads, sample_bag

ARGS = ['--backend', 'sgbm', '--max-disparity', '16', '--no-progress']
BUCKET = 'flights'


@pytest.fixture(scope='module')
def s3():
    """A real S3 API on 127.0.0.1 with one bucket; its endpoint and keys in os.environ (the
    standard variables) while the module runs."""
    with s3_server() as server:
        server.client().create_bucket(Bucket=BUCKET)
        saved = {k: os.environ.get(k) for k in server.env}
        os.environ.update(server.env)
        yield server
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture(scope='module')
def cluster(s3):
    """`ray start --head` on 127.0.0.1 (2 CPUs, its own temp dir and ports), with the S3
    endpoint and keys in its environment as a team exports them on its nodes."""
    with ray_head(num_cpus=2, env=s3.env) as head:
        yield head



def _sample(path: Path, frames: int = 3, seed: int = 0) -> Path:
    return sample_bag(path, frames, seed, size='64x48')


def _upload(s3, local: Path, key: str) -> None:
    """A local bag (file or folder) to s3://flights/<key> (a folder's files under it)."""
    client = s3.client()
    files = [local] if local.is_file() else sorted(p for p in local.iterdir() if p.is_file())
    for file in files:
        name = key if local.is_file() else f'{key}/{file.name}'
        client.upload_file(str(file), BUCKET, name)


def _objects(s3, prefix: str) -> dict[str, dict]:
    """{key: object} under the prefix."""
    pages = s3.client().get_paginator('list_objects_v2').paginate(Bucket=BUCKET, Prefix=prefix)
    return {o['Key']: o for page in pages for o in page.get('Contents', [])}


def _download(s3, prefix: str, target: Path) -> Path:
    """The objects under s3://flights/<prefix>/ into the folder `target`."""
    for key in _objects(s3, prefix + '/'):
        path = target / key[len(prefix) + 1:]
        path.parent.mkdir(parents=True, exist_ok=True)
        s3.client().download_file(BUCKET, key, str(path))
    return target



def _submit(cluster, *args: str):
    """`ray job submit -- python -m orstereo_ros.process_bag ARGS` from the repository root."""
    root = Path(__file__).resolve().parents[2]
    return cluster.submit(['bash', '-c', f'cd {root} && exec {sys.executable} -m '
                           f'orstereo_ros.process_bag ' + ' '.join(args)])


def _bags(summary: Path) -> dict[str, dict]:
    return {b['input'].rstrip('/').rsplit('/', 1)[-1]: b
            for b in json.loads(summary.read_text())['bags']}


def test_flights_in_s3_on_a_ray_cluster_match_local_processing_and_reruns_know_what_changed(
        tmp_path, s3, cluster):
    local = tmp_path / 'local'
    bags = [_sample(local / 'a', seed=1), _sample(local / 'b', seed=2),
            _sample(local / 'c.mcap', seed=3)]
    ref = tmp_path / 'ref'
    assert process_bag.main([*map(str, bags), '-o', str(ref), *ARGS]) == 0
    for bag in bags:
        _upload(s3, bag, f'run1/flights/{bag.name}')
    bad = _sample(tmp_path / 'd.mcap', seed=4)
    bad.write_bytes(bad.read_bytes()[:bad.stat().st_size // 3])
    _upload(s3, bad, 'run1/flights/d.mcap')
    summary = tmp_path / 'summary.json'
    command = ['s3://flights/run1/flights/', '-o', 's3://flights/run1/depth/', '--ray',
               '--summary', str(summary), '--max-in-flight', '2', '--memory-per-task', '256M',
               '--task-timeout', '120', *ARGS]

    job = _submit(cluster, *command)
    assert job.returncode == 1, job.logs[-3000:]  # d.mcap is truncated
    found = _bags(summary)
    assert [found[n]['status'] for n in ('a', 'b', 'c.mcap')] == ['done'] * 3
    for name in ('a_depth', 'b_depth', 'c_depth'):
        got = _download(s3, f'run1/depth/{name}', tmp_path / 'got' / name)
        assert payloads(got) == payloads(ref / name)
    assert found['d.mcap']['status'] == 'failed' and 'truncated' in found['d.mcap']['error']
    assert found['d.mcap']['attempts'] == 1
    assert 'truncated' in job.logs
    objects = _objects(s3, 'run1/depth/')
    assert 'run1/depth/a_depth.commit.json' in objects
    assert not [k for k in objects if k.startswith('run1/depth/d_depth')]  # nothing left
    assert not [k for k in objects if k.endswith('.lock') or '.incomplete-' in k]
    marker = json.loads(s3.client().get_object(
        Bucket=BUCKET, Key='run1/depth/a_depth.commit.json')['Body'].read())
    assert marker['recipe']['backend'] == 'sgbm' and marker['recipe']['version']
    assert marker['recipe']['settings']['max_disparity'] == 16
    assert {f[0] for f in marker['recipe']['input']} == {'a_0.mcap', 'metadata.yaml'}
    s3.client().delete_object(Bucket=BUCKET, Key='run1/flights/d.mcap')

    # The same command again: everything committed matches, nothing is touched.
    before = {k: o['ETag'] for k, o in _objects(s3, 'run1/depth/').items()}
    job = _submit(cluster, *command)
    assert job.returncode == 0, job.logs[-3000:]
    assert {b['status'] for b in _bags(summary).values()} == {'skipped'}
    assert job.logs.count('committed with the same input') == 3
    assert {k: o['ETag'] for k, o in _objects(s3, 'run1/depth/').items()} == before

    # Other settings: every bag is redone, and the reason said.
    job = _submit(cluster, *[a if a != '16' else '32' for a in command])
    assert job.returncode == 0, job.logs[-3000:]
    found = _bags(summary)
    assert {b['status'] for b in found.values()} == {'done'}
    assert all('max_disparity 16 -> 32' in b['reason'] for b in found.values())
    assert job.logs.count('settings changed: max_disparity 16 -> 32') == 3


def _kill_window(pid_file: Path, hold: Path, killed: list[int], times: int) -> None:
    """SIGKILL the worker that announces itself in `pid_file` (waiting in its hold) `times`
    times; before each kill the hold is put back, so that the retry waits there too."""
    def put_back_hold(kills: int) -> None:
        if kills + 1 < times:
            hold.touch()
        time.sleep(0.2)

    kill_announced(pid_file, killed, times, timeout=120, before_kill=put_back_hold)


def test_a_worker_killed_mid_window_fails_with_its_attempts_and_a_rerun_redoes_that_window(
        tmp_path, s3, cluster):
    bag = _sample(tmp_path / 'long', frames=12, seed=5)
    ref = tmp_path / 'ref_depth'
    assert process_bag.main([str(bag), '-o', str(ref), *ARGS]) == 0
    _upload(s3, bag, 'run2/long')
    pids = tmp_path / 'pids'
    pids.mkdir()
    (pids / 'bag0-w1.hold').touch()
    killed: list[int] = []
    killer = threading.Thread(target=_kill_window, daemon=True, args=(
        pids / 'bag0-w1.pid', pids / 'bag0-w1.hold', killed, 2))
    killer.start()
    summary = tmp_path / 'summary.json'
    command = ['s3://flights/run2/long', '-o', 's3://flights/run2/long_depth', '--ray',
               '--window-seconds', '0.3', '--summary', str(summary), *ARGS]
    job = _submit(cluster, *command, '--retries', '1', '--pid-dir', str(pids))
    killer.join(timeout=10)
    assert len(killed) == 2, job.logs[-3000:]
    assert job.returncode == 1
    (entry,) = json.loads(summary.read_text())['bags']
    assert entry['status'] == 'failed' and entry['attempts'] == 2
    assert 'window 1' in entry['error'] and 'WorkerCrashedError' in entry['error']
    assert 'failed after 2 attempts' in job.logs
    objects = _objects(s3, 'run2/long_depth')
    parts = {k.rsplit('/', 1)[-1]: o['ETag'] for k, o in objects.items() if k.endswith('.mcap')}
    assert sorted(parts) == ['long_depth_0.mcap', 'long_depth_2.mcap', 'long_depth_3.mcap']
    assert 'run2/long_depth/metadata.yaml' not in objects  # not a bag yet
    assert 'run2/long_depth.commit.json' not in objects

    job = _submit(cluster, *command)
    assert job.returncode == 0, job.logs[-3000:]
    (entry,) = json.loads(summary.read_text())['bags']
    assert (entry['status'], entry['windows'], entry['windows_skipped']) == ('done', 4, 3)
    assert entry['frames'] == 12 and entry['attempts'] == 1
    assert 'windows 1 of 4 (3 committed before)' in job.logs
    after = {k.rsplit('/', 1)[-1]: o['ETag'] for k, o in _objects(s3, 'run2/long_depth').items()
             if k.endswith('.mcap')}
    assert {k: after[k] for k in parts} == parts  # committed windows were not redone
    got = _download(s3, 'run2/long_depth', tmp_path / 'got')
    meta = yaml.safe_load((got / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['relative_file_paths'] == [f'long_depth_{i}.mcap' for i in range(4)]
    assert meta['custom_data']['orstereo_ros.status'] == 'complete'
    assert meta['message_count'] == sum(f['message_count'] for f in meta['files'])
    assert payloads(got) == payloads(ref)


def test_a_local_rerun_with_other_settings_reprocesses_and_says_why(tmp_path, capsys):
    bag = _sample(tmp_path / 'a', seed=6)
    out = tmp_path / 'a_depth'
    assert process_bag.main([str(bag), '-o', str(out), *ARGS]) == 0
    assert (tmp_path / 'a_depth.commit.json').is_file()
    capsys.readouterr()
    assert process_bag.main([str(bag), '-o', str(out), *ARGS]) == 0
    assert 'committed with the same input' in capsys.readouterr().err
    assert process_bag.main([str(bag), '-o', str(out), '--backend', 'sgbm',
                             '--max-disparity', '32', '--no-progress']) == 0
    assert 'settings changed: max_disparity 16 -> 32' in capsys.readouterr().err
    bag.joinpath('a_0.mcap').touch()  # the input changed (its mtime)
    assert process_bag.main([str(bag), '-o', str(out), '--backend', 'sgbm',
                             '--max-disparity', '32', '--no-progress']) == 0
    assert 'input changed (a_0.mcap' in capsys.readouterr().err


def test_an_output_claimed_by_another_driver_is_left_alone(tmp_path):
    bag = _sample(tmp_path / 'a', seed=7)
    out = tmp_path / 'a_depth'
    lock = tmp_path / 'a_depth.lock'
    lock.write_text(json.dumps({'owner': 'other-host:1:ab', 'expires': time.time() + 600}))
    options = ProcessOptions().with_params(backend='sgbm', max_disparity=16)
    (result,) = run_fleet([BagJob(bag, out)], options, FleetOptions(progress=False),
                          log=lambda text: None)
    assert result.status == 'claimed' and 'other-host:1:ab' in result.error
    assert result.failed and not out.exists()
    assert json.loads(lock.read_text())['owner'] == 'other-host:1:ab'


def test_bad_uris_missing_credentials_and_an_unreachable_store_are_named(
        tmp_path, s3, capsys, monkeypatch):
    out = ['-o', 's3://flights/errors/out', '--ray', *ARGS]
    assert process_bag.main(['gs://bucket/flights', *out]) == 2
    assert 'unsupported URI' in capsys.readouterr().err
    assert process_bag.main(['s3://A_B/flights', *out]) == 2
    assert 'bad URI' in capsys.readouterr().err
    assert process_bag.main(['s3://flights/errors/in', '-o', 's3://flights/errors/out',
                             *ARGS]) == 2
    assert 'need --ray' in capsys.readouterr().err
    assert process_bag.main(['s3://flights/errors/none', *out]) == 2
    assert 'no such bag or folder: s3://flights/errors/none' in capsys.readouterr().err
    for name in ('AWS_ACCESS_KEY_ID', 'AWS_SECRET_ACCESS_KEY', 'AWS_PROFILE'):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv('AWS_SHARED_CREDENTIALS_FILE', str(tmp_path / 'none'))
    monkeypatch.setenv('AWS_CONFIG_FILE', str(tmp_path / 'none'))
    monkeypatch.setenv('AWS_EC2_METADATA_DISABLED', 'true')
    assert process_bag.main(['s3://flights/errors/in', *out]) == 2
    assert 'no credentials found' in capsys.readouterr().err
    monkeypatch.setenv('AWS_ACCESS_KEY_ID', 'testing')
    monkeypatch.setenv('AWS_SECRET_ACCESS_KEY', 'testing')
    monkeypatch.setenv('AWS_ENDPOINT_URL', f'http://127.0.0.1:{free_port()}')
    assert process_bag.main(['s3://flights/errors/in', *out]) == 2
    assert 'cannot reach the object store at http://127.0.0.1:' in capsys.readouterr().err
    assert store.parse('s3://flights/x/').path == 'flights/x'


def test_a_task_attempt_after_one_that_uploaded_but_did_not_commit_starts_from_nothing(
        tmp_path):
    from orstereo_ros.apps.fleet_task import TaskSpec, run_task
    from orstereo_ros.apps.marker import marker_location, read_marker, recipe_for

    bag = _sample(tmp_path / 'a', seed=8)
    found = store.stored_bag(store.parse(str(bag)))
    out = store.parse(str(tmp_path / 'a_depth'))
    options = ProcessOptions(progress=False).with_params(backend='sgbm', max_disparity=16)
    spec = TaskSpec('bag0', found, out, recipe_for(found.identity(), options, None))
    first = run_task(spec, options, None, None, None, None)
    assert first['committed'] and read_marker(out) is not None
    store.remove(marker_location(out))  # as if the attempt died between upload and marker
    again = run_task(spec, options, None, None, None, None)
    assert again['committed'] and again['error'] is None and again['frames'] == 3
    assert read_marker(out).frames == 3
    assert payloads(tmp_path / 'a_depth') and not list(tmp_path.glob('*.incomplete-*'))


def test_a_claim_past_its_expiry_or_of_a_dead_local_driver_is_taken_over(tmp_path):
    import socket

    from orstereo_ros.apps.claims import claim

    out = store.parse(str(tmp_path / 'a_depth'))
    lock = tmp_path / 'a_depth.lock'
    lock.write_text(json.dumps({'owner': 'other-host:1:ab', 'expires': time.time() - 1}))
    mine = claim(out, 'me:1:cd')
    assert not isinstance(mine, str) and json.loads(lock.read_text())['owner'] == 'me:1:cd'
    assert claim(out, 'you:2:ef').startswith('me:1:cd until ')  # held: refused
    mine.release()
    assert not lock.exists()
    dead = f'{socket.gethostname()}:{2**22 + 12345}:ab'  # above any pid_max: no such process
    lock.write_text(json.dumps({'owner': dead, 'expires': time.time() + 600}))
    assert not isinstance(claim(out, 'me:1:cd'), str)


def test_an_output_claimed_by_another_run_is_left_alone_in_process_too(tmp_path, capsys):
    bag = _sample(tmp_path / 'a', seed=9)
    out = tmp_path / 'a_depth'
    lock = tmp_path / 'a_depth.lock'
    lock.write_text(json.dumps({'owner': 'other-host:1:ab', 'expires': time.time() + 600}))
    assert process_bag.main([str(bag), '-o', str(out), *ARGS]) == 1
    assert 'claimed by another run (other-host:1:ab' in capsys.readouterr().err
    assert not out.exists() and json.loads(lock.read_text())['owner'] == 'other-host:1:ab'
    # its claim expired (that run died): taken over, processed, and the claim given up
    lock.write_text(json.dumps({'owner': 'other-host:1:ab', 'expires': time.time() - 1}))
    assert process_bag.main([str(bag), '-o', str(out), *ARGS]) == 0
    assert out.is_dir() and not lock.exists()


def test_a_kept_claim_is_refreshed_while_its_run_works_and_given_up_after(tmp_path):
    from orstereo_ros.apps.claims import claim, kept

    out = store.parse(str(tmp_path / 'a_depth'))
    lock = tmp_path / 'a_depth.lock'
    held = claim(out, 'this-host:1:cd', ttl_s=0.6)
    first = json.loads(lock.read_text())['expires']
    with kept(held):
        time.sleep(0.5)  # past one refresh (every ttl / 3)
        assert json.loads(lock.read_text())['expires'] > first
        assert isinstance(claim(out, 'other-host:2:ef', ttl_s=0.6), str)
    assert not lock.exists()
