"""process_bag --ray against the in-process path over a fleet of small rendered bags.

    python -m benchmarks.fleet [--bags 8] [--frames 8] [--size 320x240]
        [--backend sgbm] [--cpus N] [--json out/fleet.json]
    python -m benchmarks fleet --s3 [--workers 1 2] ...   # flights in S3 (fleet_s3.py)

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

__all__ = ['markdown', 'run']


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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; `--s3` runs benchmarks/fleet_s3.py (flights in S3 on a Ray cluster)."""
    if argv is None:
        argv = sys.argv[1:]
    if '--s3' in argv:
        from benchmarks import fleet_s3

        return fleet_s3.main(argv)
    p = argparse.ArgumentParser(prog='python -m benchmarks.fleet', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--bags', type=int, default=8)
    p.add_argument('--frames', type=int, default=8)
    p.add_argument('--size', default='320x240')
    p.add_argument('--backend', default='sgbm')
    p.add_argument('--cpus', type=int, help='CPUs of the local Ray (default: all)')
    p.add_argument('--json', type=Path, help='also write the numbers here')
    args = p.parse_args(argv)
    result = run(args.bags, args.frames, args.size, args.backend, args.cpus)
    print(markdown(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
