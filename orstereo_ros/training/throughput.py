"""Training throughput before and after: `python -m orstereo_ros.training.throughput`.

Runs the real training loop for a fixed wall time per arm, from the same weights, arms
interleaved (A B A B) so that drift in the machine's load hits both alike. Arms:
- live: samples rendered on the fly by one loader process (SGBM inside it), NCHW convolutions
  (the recipe before the cache existed);
- cache: samples read from a pre-rendered cache (training.cache) in the training process,
  NHWC (channels_last) convolutions.
Prints steps/hour, samples/hour and pixels/hour of each arm and their ratio (Markdown).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

from orstereo_ros.training.data import SampleConfig
from orstereo_ros.training.loop import TrainConfig, Trainer


def run_arm(base: TrainConfig, minutes: float, **changes) -> tuple[int, float]:
    """(steps, wall seconds of the loop) of one fresh run initialised from base.init_from."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = replace(base, run_dir=tmp, minutes=minutes, **changes)
        trainer = Trainer(cfg)
        trainer.run()
        return trainer.step, trainer.loop_seconds


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--run-dir', default='runs/orstereo_small',
                   help='the run whose weights and sample recipe are used')
    p.add_argument('--cache', required=True, help='cache rendered for that recipe')
    p.add_argument('--minutes', type=float, default=3.0, help='wall time per arm and round')
    p.add_argument('--rounds', type=int, default=2)
    a = p.parse_args(argv)
    saved = json.loads((Path(a.run_dir) / 'train_config.json').read_text())
    sample = SampleConfig(**saved['sample'])
    base = TrainConfig(profile=saved['profile'], sample=sample,
                       batch_size=saved['batch_size'], iters=saved['iters'], lr=1e-5,
                       warmup_steps=1, refine_fraction=saved['refine_fraction'],
                       init_from=str(Path(a.run_dir) / 'last.safetensors'),
                       validate_every=10**9, checkpoint_minutes=10**6, device='cpu')
    arms = {'live, 1 loader process, NCHW': dict(cache_dir='', workers=1, channels_last=False),
            'cache, no loader process, NHWC': dict(cache_dir=a.cache, channels_last=True)}
    totals = {name: [0, 0.0] for name in arms}
    for _ in range(a.rounds):
        for name, changes in arms.items():
            steps, seconds = run_arm(base, a.minutes, **changes)
            totals[name][0] += steps
            totals[name][1] += seconds
    pixels = base.batch_size * sample.height * sample.width
    print(f'\ncrop {sample.height}x{sample.width}, batch {base.batch_size}, '
          f'{a.rounds} x {a.minutes:g} min per arm, interleaved\n')
    print('| arm | steps | s/step | steps/h | samples/h | Mpixels/h | ratio |')
    print('|---|---:|---:|---:|---:|---:|---:|')
    first = None
    for name, (steps, seconds) in totals.items():
        per_hour = steps / seconds * 3600
        first = first or per_hour
        print(f'| {name} | {steps} | {seconds / steps:.2f} | {per_hour:.0f} | '
              f'{per_hour * base.batch_size:.0f} | {per_hour * pixels / 1e6:.0f} | '
              f'{per_hour / first:.2f}x |')


if __name__ == '__main__':
    main()
