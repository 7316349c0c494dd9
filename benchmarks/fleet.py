"""process_bag --ray against the in-process path over a fleet of small rendered bags.

    python -m benchmarks.fleet [--bags 8] [--frames 8] [--size 320x240]
        [--backend sgbm] [--cpus N] [--json out/fleet.json]
    python -m benchmarks fleet --s3 [--workers 1 2] [--bags 8] [--frames 16]  # flights in S3

One process, one run: the bags are rendered into a temporary folder, processed in-process
(one engine, one bag after the other), then on a local Ray started here (each bag a task),
both without progress bars. Ray's own cost is reported beside: its start-up, an empty task's
round trip (one at a time, after a warm-up) and the first task on a fresh worker process.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ['markdown', 'markdown_s3', 'run', 'run_s3']


def _noop() -> int:
    return os.getpid()


def _frames_in(summary: Path) -> int:
    return sum(b['frames'] for b in json.loads(summary.read_text())['bags'])


def run(bags: int = 8, frames: int = 8, size: str = '320x240', backend: str = 'sgbm',
        cpus: int | None = None, round_trips: int = 50) -> dict[str, Any]:
    """Time both paths on the same bags; returns the numbers (seconds, frames per second)."""
    from orstereo_ros import make_sample_bag, process_bag
    from orstereo_ros.apps.fleet import start_local_ray

    args = ['--backend', backend, '--max-disparity', '32', '--no-progress']
    out: dict[str, Any] = {'bags': bags, 'frames_per_bag': frames, 'size': size,
                           'backend': backend, 'cpus': cpus or os.cpu_count(),
                           'machine': f'{platform.machine()}, {os.cpu_count()} CPUs'}
    with tempfile.TemporaryDirectory(prefix='orstereo-fleet-') as tmp:
        root = Path(tmp)
        for i in range(bags):
            status = make_sample_bag.main([str(root / 'in' / f'flight{i}'), '--synthetic',
                                           '--size', size, '--frames', str(frames),
                                           '--max-disparity', '24', '--seed', str(i)])
            if status != 0:
                raise RuntimeError(f'make_sample_bag failed for bag {i}')
        start = time.perf_counter()
        assert process_bag.main([str(root / 'in'), '-o', str(root / 'local'), '--summary',
                                 str(root / 'local.json'), *args]) == 0
        out['in_process_s'] = time.perf_counter() - start
        out['in_process_frames'] = _frames_in(root / 'local.json')

        start = time.perf_counter()
        ray = start_local_ray(cpus)
        out['ray_init_s'] = time.perf_counter() - start
        try:
            noop = ray.remote(_noop)
            start = time.perf_counter()
            ray.get(noop.remote())
            out['first_task_s'] = time.perf_counter() - start  # a worker process starts
            for _ in range(5):
                ray.get(noop.remote())
            start = time.perf_counter()
            for _ in range(round_trips):
                ray.get(noop.remote())
            out['empty_task_round_trip_ms'] = (time.perf_counter() - start) / round_trips * 1e3
            start = time.perf_counter()
            assert process_bag.main([str(root / 'in'), '--out', str(root / 'ray'), '--ray',
                                     '--summary', str(root / 'ray.json'), *args]) == 0
            out['ray_s'] = time.perf_counter() - start
            out['ray_frames'] = _frames_in(root / 'ray.json')
        finally:
            start = time.perf_counter()
            ray.shutdown()
            out['ray_shutdown_s'] = time.perf_counter() - start
    out['in_process_fps'] = out['in_process_frames'] / out['in_process_s']
    out['ray_fps'] = out['ray_frames'] / out['ray_s']
    out['ray_fps_with_start'] = out['ray_frames'] / (out['ray_s'] + out['ray_init_s'] +
                                                     out['ray_shutdown_s'])
    out['ratio'] = out['ray_fps'] / out['in_process_fps']
    return out


def markdown(r: dict[str, Any]) -> str:
    """The BENCHMARKS.md table of one run."""
    return '\n'.join([
        f'{r["bags"]} bags x {r["frames_per_bag"]} frames, {r["size"]}, backend '
        f'{r["backend"]}; machine {r["machine"]}; local Ray with {r["cpus"]} CPUs',
        '',
        '| path | frames | wall s | frames/s | x in-process |',
        '|---|---|---|---|---|',
        f'| in-process (one engine, bag after bag) | {r["in_process_frames"]} | '
        f'{r["in_process_s"]:.2f} | {r["in_process_fps"]:.2f} | 1.00 |',
        f'| --ray (Ray already running) | {r["ray_frames"]} | {r["ray_s"]:.2f} | '
        f'{r["ray_fps"]:.2f} | {r["ratio"]:.2f} |',
        f'| --ray with Ray start-up and shutdown | {r["ray_frames"]} | '
        f'{r["ray_s"] + r["ray_init_s"] + r["ray_shutdown_s"]:.2f} | '
        f'{r["ray_fps_with_start"]:.2f} | {r["ray_fps_with_start"] / r["in_process_fps"]:.2f} |',
        '',
        '| Ray overhead | value |',
        '|---|---|',
        f'| ray.init (local, no dashboard) | {r["ray_init_s"]:.2f} s |',
        f'| first task (a worker process starts) | {r["first_task_s"]:.2f} s |',
        f'| empty task round trip (warm worker) | {r["empty_task_round_trip_ms"]:.2f} ms |',
        f'| ray.shutdown | {r["ray_shutdown_s"]:.2f} s |',
    ])


BUCKET = 'bench'


def _job(head: Any, root: Path, args: Sequence[str]) -> tuple[float, dict[str, Any], str]:
    summary = root / f'summary-{time.monotonic_ns()}.json'
    repo = Path(__file__).resolve().parents[1]
    start = time.perf_counter()
    job = head.submit(['bash', '-c', f'cd {repo} && exec {sys.executable} -m '
                       f'orstereo_ros.process_bag {" ".join(args)} --summary {summary}'],
                      timeout=1800)
    wall = time.perf_counter() - start
    if job.returncode != 0:
        raise RuntimeError(f'the job failed ({job.returncode}): {job.logs[-3000:]}')
    return wall, json.loads(summary.read_text()), job.logs


def run_s3(bags: int = 8, frames: int = 16, size: str = '320x240', backend: str = 'sgbm',
        workers: Sequence[int] = (1, 2)) -> dict[str, Any]:
    """--s3: flights in S3 on a `ray start --head` cluster, jobs sent with `ray job submit`.

    The bags are rendered, uploaded to a moto S3 server on 127.0.0.1
    (benchmarks/local_cluster.py), then for each worker count a fresh `ray start --head
    --num-cpus W` runs `ray job submit -- python -m orstereo_ros.process_bag
    s3://bench/flights/ -o s3://bench/depth-W/ --ray`. Reported: the job's wall time (job
    start-up included) and the fleet's own (the driver's, from its --summary), bags/hour from
    each, and the share of the tasks' time spent downloading inputs and uploading outputs
    (with their markers); the in-process run over the same bags on local disk is the
    reference.
    """
    from benchmarks.local_cluster import ray_head, s3_server
    from orstereo_ros import make_sample_bag, process_bag

    args = ['--backend', backend, '--max-disparity', '32', '--no-progress']
    out: dict[str, Any] = {'bags': bags, 'frames_per_bag': frames, 'size': size,
                           'backend': backend, 'runs': [],
                           'machine': f'{platform.machine()}, {os.cpu_count()} CPUs'}
    with tempfile.TemporaryDirectory(prefix='orstereo-fleet-s3-') as tmp, \
            s3_server() as s3:
        root = Path(tmp)
        client = s3.client()
        client.create_bucket(Bucket=BUCKET)
        size_in = 0
        for i in range(bags):
            bag = root / 'in' / f'flight{i}'
            if make_sample_bag.main([str(bag), '--synthetic', '--size', size, '--frames',
                                     str(frames), '--max-disparity', '24', '--seed',
                                     str(i)]) != 0:
                raise RuntimeError(f'make_sample_bag failed for bag {i}')
            for file in sorted(bag.iterdir()):
                if file.suffix in ('.mcap', '.yaml'):
                    client.upload_file(str(file), BUCKET, f'flights/{bag.name}/{file.name}')
                    size_in += file.stat().st_size
        out['input_mb'] = size_in / 1e6
        start = time.perf_counter()
        if process_bag.main([str(root / 'in'), '-o', str(root / 'local'), *args]) != 0:
            raise RuntimeError('the in-process reference failed')
        out['in_process_s'] = time.perf_counter() - start
        for count in workers:
            with ray_head(num_cpus=count, env=s3.env) as head:
                wall, summary, _ = _job(head, root, [
                    f's3://{BUCKET}/flights/', '-o', f's3://{BUCKET}/depth-{count}/', '--ray',
                    *args])
            done = [b for b in summary['bags'] if b['status'] == 'done']
            pages = client.get_paginator('list_objects_v2').paginate(
                Bucket=BUCKET, Prefix=f'depth-{count}/')
            size_out = sum(o['Size'] for page in pages for o in page.get('Contents', []))
            task_s = sum(b['task_s'] for b in done)
            moved = sum(b['download_s'] + b['upload_s'] for b in done)
            out['runs'].append({
                'workers': count, 'job_s': wall, 'fleet_s': summary['wall_s'],
                'output_mb': size_out / 1e6,
                'bags_done': len(done), 'bags_per_hour_job': len(done) / wall * 3600,
                'bags_per_hour_fleet': len(done) / summary['wall_s'] * 3600,
                'task_s_per_bag': task_s / max(len(done), 1),
                'download_s': sum(b['download_s'] for b in done),
                'upload_s': sum(b['upload_s'] for b in done),
                'transfer_share': moved / task_s if task_s else 0.0})
    return out


def markdown_s3(r: dict[str, Any]) -> str:
    """The BENCHMARKS.md table of one --s3 run."""
    rows = [f'{r["bags"]} bags x {r["frames_per_bag"]} frames, {r["size"]}, backend '
            f'{r["backend"]}, {r["input_mb"]:.1f} MB of input; machine {r["machine"]}; moto S3 '
            f'and `ray start --head --num-cpus W` on 127.0.0.1, `ray job submit`',
            '',
            '| workers | job s (with job start) | fleet s | bags/hour (job) | bags/hour (fleet) '
            '| task s per bag | download s | upload s | share in transfer |',
            '|---|---|---|---|---|---|---|---|---|']
    for run in r['runs']:
        rows.append(f'| {run["workers"]} | {run["job_s"]:.1f} | {run["fleet_s"]:.1f} | '
                    f'{run["bags_per_hour_job"]:.0f} | {run["bags_per_hour_fleet"]:.0f} | '
                    f'{run["task_s_per_bag"]:.2f} | {run["download_s"]:.2f} | '
                    f'{run["upload_s"]:.2f} | {100 * run["transfer_share"]:.1f} % |')
    rows += ['', f'Output: {r["runs"][0]["output_mb"]:.1f} MB (markers included). '
             f'In-process on local disk, same bags: {r["in_process_s"]:.1f} s '
             f'({r["bags"] / r["in_process_s"] * 3600:.0f} bags/hour).']
    return '\n'.join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(prog='python -m benchmarks.fleet', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--s3', action='store_true',
                   help='flights in S3 (moto) on a ray start --head cluster, ray job submit, '
                   'for each of --workers (default frames: 16)')
    p.add_argument('--workers', type=int, nargs='+', default=[1, 2],
                   help='--s3: the task slots of each run (default 1 2)')
    p.add_argument('--bags', type=int, default=8)
    p.add_argument('--frames', type=int)
    p.add_argument('--size', default='320x240')
    p.add_argument('--backend', default='sgbm')
    p.add_argument('--cpus', type=int, help='CPUs of the local Ray (default: all)')
    p.add_argument('--json', type=Path, help='also write the numbers here')
    args = p.parse_args(argv)
    if args.s3:
        result = run_s3(args.bags, args.frames or 16, args.size, args.backend, args.workers)
        print(markdown_s3(result))
    else:
        result = run(args.bags, args.frames or 8, args.size, args.backend, args.cpus)
        print(markdown(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
