"""process_bag --ray on flights in S3, as a cluster runs it: bags/hour for 1 and 2 workers.

    python -m benchmarks fleet --s3 [--bags 8] [--frames 16] [--size 320x240]
        [--workers 1 2] [--backend sgbm] [--json out/fleet_s3.json]

The bags are rendered, uploaded to a moto S3 server on 127.0.0.1 (benchmarks/local_cluster.py),
then for each worker count a fresh `ray start --head --num-cpus W` runs
`ray job submit -- python -m orstereo_ros.process_bag s3://bench/flights/ -o s3://bench/depth-W/
--ray`. Reported: the job's wall time (job start-up included) and the fleet's own (the
driver's run_fleet, from its --summary), bags/hour from each, and the share of the tasks' time
spent downloading inputs and uploading outputs (with their markers). The in-process run over
the same bags on local disk is the reference.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ['markdown', 'run']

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


def run(bags: int = 8, frames: int = 16, size: str = '320x240', backend: str = 'sgbm',
        workers: Sequence[int] = (1, 2)) -> dict[str, Any]:
    """Render, upload and process the bags once per worker count; returns the numbers."""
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


def markdown(r: dict[str, Any]) -> str:
    """The BENCHMARKS.md table of one run."""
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
    """Entry point (`python -m benchmarks fleet --s3 ...`)."""
    import argparse

    p = argparse.ArgumentParser(prog='python -m benchmarks fleet --s3', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--s3', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--bags', type=int, default=8)
    p.add_argument('--frames', type=int, default=16)
    p.add_argument('--size', default='320x240')
    p.add_argument('--backend', default='sgbm')
    p.add_argument('--workers', type=int, nargs='+', default=[1, 2])
    p.add_argument('--json', type=Path, help='also write the numbers here')
    args = p.parse_args(argv)
    result = run(args.bags, args.frames, args.size, args.backend, args.workers)
    print(markdown(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
