"""A compute-fixed ablation: `python -m orstereo_ros.training.ablation --minutes 30`.

Every arm trains a fresh network from the same seed on the same stream of rendered samples
(the same seeds; an arm that changes the sample recipe changes what is drawn from them) for
the same budget, one arm after the other, each in its own run folder under --out.
The arms keep the paper's structure (FE, BDE, BME, RRU with eq. (1)/(2), NLR): they change
one setting of the model or of the sample recipe against `baseline`, the main run's recipe.

Each arm is then scored on one fixed rendered validation set, the same for every arm (seeds
from training.data.VALIDATION_SEED, never trained on): EPE and bad-2 on non-occluded pixels
with GT for the network alone (phase 1, 'full' mode) and for the refinement of SGBM's
estimate ('refine' mode, SGBM initial estimate). Checkpoints and arms are chosen on this
table only; real scenes are not touched. Prints a Markdown table and writes results.json.
Re-running resumes unfinished arms (a finished arm is only scored again).

The budget is CPU time of the training process (`--budget cpu`, the default: fair when the
machine is shared, as it is here) or wall time (`--budget wall`, for a dedicated GPU). With a
CPU budget, keep `--workers 0`: samples are then rendered inside the budget too.
The arms, training, scoring and the table live in training.arms.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from orstereo_ros.synth.render import SCENE_PRESETS
from orstereo_ros.training.arms import ARMS, BASE_SAMPLE, run_ablation


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--out', default='out/ablation', help='one run folder per arm goes here')
    p.add_argument('--arms', nargs='+', default=list(ARMS), choices=sorted(ARMS))
    p.add_argument('--minutes', type=float, default=30.0, help='budget per arm')
    p.add_argument('--budget', choices=('cpu', 'wall'), default='cpu',
                   help='minutes of CPU time (default) or of wall time per arm')
    p.add_argument('--val-count', type=int, default=16, help='validation pairs')
    p.add_argument('--batch-size', type=int, default=2)
    p.add_argument('--device', default='cpu')
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--workers', type=int, default=0)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--height', type=int, default=BASE_SAMPLE.height, help='crop height')
    p.add_argument('--width', type=int, default=BASE_SAMPLE.width, help='crop width')
    p.add_argument('--max-disparity', type=float, default=BASE_SAMPLE.max_disparity)
    p.add_argument('--val-scene', default='default', choices=sorted(SCENE_PRESETS),
                   help='scene preset of the validation pairs (the arms train on their own)')
    a = p.parse_args(argv)
    base = replace(BASE_SAMPLE, height=a.height, width=a.width, max_disparity=a.max_disparity)
    run_ablation(Path(a.out), a.arms, base, a.minutes, a.budget, a.val_count, a.device,
                 a.batch_size, a.threads, a.workers, a.seed, a.val_scene)


if __name__ == '__main__':
    main()
