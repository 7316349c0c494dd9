"""The arms of the training throughput comparison (`python -m
orstereo_ros.training.throughput`): one arm in a child process, the interleaved rounds and
the table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ARMS: dict[str, dict[str, object]] = {
    'before: live loader, NCHW, spinning threads': dict(passive=False, channels_last=False,
                                                         cache=False),
    '+ passive OpenMP wait': dict(passive=True, channels_last=False, cache=False),
    '+ channels_last': dict(passive=True, channels_last=True, cache=False),
    'after: + pre-rendered cache, no loader process': dict(passive=True, channels_last=True,
                                                          cache=True),
}


def child(run_dir: str, cache: str, minutes: float, channels_last: bool) -> None:
    """One arm, in this (child) process: train from run_dir's weights, print JSON."""
    from dataclasses import replace

    from orstereo_ros.training.data import SampleConfig
    from orstereo_ros.training.loop import TrainConfig, Trainer

    saved = json.loads((Path(run_dir) / 'train_config.json').read_text())
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(run_dir=tmp, profile=saved['profile'],
                          sample=SampleConfig(**saved['sample']),
                          batch_size=saved['batch_size'], iters=saved['iters'], lr=1e-5,
                          warmup_steps=1, refine_fraction=saved['refine_fraction'],
                          init_from=str(Path(run_dir) / 'last.safetensors'),
                          validate_every=10**9, checkpoint_minutes=10**6, device='cpu',
                          minutes=minutes, workers=1)
        cfg = replace(cfg, channels_last=channels_last, cache_dir=cache)
        trainer = Trainer(cfg)
        trainer.run()
        sample = cfg.sample
        print(json.dumps({'steps': trainer.step, 'wall': trainer.loop_seconds,
                          'pixels': cfg.batch_size * sample.height * sample.width,
                          'batch': cfg.batch_size}))


def run_arm(run_dir: str, cache: str, minutes: float, passive: bool, channels_last: bool,
            use_cache: bool) -> dict[str, float]:
    """Run one arm in a child process; its CPU time comes from the reaped child's rusage."""
    env = {k: v for k, v in os.environ.items() if k != 'OMP_WAIT_POLICY'}
    if passive:
        env['OMP_WAIT_POLICY'] = 'PASSIVE'
    before = os.times()
    out = subprocess.run([sys.executable, '-m', 'orstereo_ros.training.throughput', '--child',
                          '--run-dir', run_dir, '--cache', cache if use_cache else '',
                          '--minutes', str(minutes)]
                         + ([] if channels_last else ['--no-channels-last']),
                         env=env, check=True, capture_output=True, text=True).stdout
    after = os.times()
    result = json.loads(out.strip().splitlines()[-1])
    result['cpu'] = (after.children_user + after.children_system
                     - before.children_user - before.children_system)
    return result


def compare(run_dir: str, cache: str, minutes: float, rounds: int) -> None:
    """Run every arm `rounds` times, interleaved, and print the table (Markdown)."""
    totals = {name: {'steps': 0, 'wall': 0.0, 'cpu': 0.0} for name in ARMS}
    info: dict[str, float] = {}
    for r in range(rounds):
        for name, arm in ARMS.items():
            res = run_arm(run_dir, cache, minutes, bool(arm['passive']),
                          bool(arm['channels_last']), bool(arm['cache']))
            for k in totals[name]:
                totals[name][k] += res[k]
            info = res
            print(f'round {r + 1}, {name}: {res["steps"]} steps, {res["wall"]:.0f} s wall, '
                  f'{res["cpu"]:.0f} s CPU', file=sys.stderr, flush=True)
    print(f'\nbatch {info["batch"]:.0f}, {info["pixels"] / info["batch"]:.0f} pixels per '
          f'sample, {rounds} x {minutes:g} min per arm, interleaved, {os.cpu_count()} '
          'cores\n')
    print('| arm | steps | wall s/step | CPU s/step | steps per CPU-h | samples per CPU-h | '
          'Mpixels per CPU-h | ratio |')
    print('|---|---:|---:|---:|---:|---:|---:|---:|')
    first = None
    for name, t in totals.items():
        per_hour = t['steps'] / t['cpu'] * 3600
        first = first or per_hour
        print(f'| {name} | {t["steps"]} | {t["wall"] / t["steps"]:.2f} | '
              f'{t["cpu"] / t["steps"]:.2f} | {per_hour:.0f} | {per_hour * info["batch"]:.0f} | '
              f'{per_hour * info["pixels"] / 1e6:.0f} | {per_hour / first:.2f}x |')
