"""Adapt the network to a user's own stereo data without ground truth: `python -m
orstereo_ros.adapt INPUT... --out W.safetensors [--weights W0] [--minutes M]`.

INPUT: rosbag2 MCAP bags (a .mcap file or a bag folder; stereo topics found as process_bag
finds them, `--frames-per-bag` pairs sampled evenly across each flight), folders of bags,
and scene folders or dataset roots in any layout `evaluate` reads, with or without ground
truth (`im0.png`/`im1.png`, `left.png`/`right.png`, KITTI's `image_2`/`image_3`, ...). Only
the images are read: ground truth beside them is never opened.

The adaptation itself (views, steps, losses, the guard) is training.adaptation. Its state
(checkpoint, optimizer, progress, loss log) lives in `--state` (default `<out>.adapt/`): an
interrupted run resumes there with the same inputs and settings. At the end the guard scores
the start and the result on rendered validation and on held-back real pairs; a result worse
by more than `--tolerance` on any score is rejected: exit status 1, a message saying where,
and nothing written to `--out` (the candidate stays in the state folder). Exit status 2: bad
input or options (an existing `--out` without `--overwrite`, no stereo pair found).
"""

from __future__ import annotations

import os

os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')  # as train: before torch loads

import argparse  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from orstereo_ros.apps.flight_frames import pick_evenly, sample_flight_frames  # noqa: E402
from orstereo_ros.apps.process import is_output_bag  # noqa: E402
from orstereo_ros.apps.process_bag import is_bag  # noqa: E402
from orstereo_ros.engine.config import EngineConfig  # noqa: E402
from orstereo_ros.errors import OrstereoError  # noqa: E402
from orstereo_ros.evaluation.scenes import find_scenes, scene_images  # noqa: E402
from orstereo_ros.training.adaptation import (  # noqa: E402
    LABELS,
    LR_SCHEDULES,
    TRAINS,
    Adaptation,
    AdaptConfig,
    AdaptMix,
)
from orstereo_ros.training.self_supervised import SelfSupervisedWeights  # noqa: E402

Frame = tuple[str, np.ndarray, np.ndarray]


def collect_inputs(inputs: Sequence[str]) -> tuple[list[Path], list[Path]]:
    """(bags, scenes) named by the inputs, in order: a bag; a folder's bags (one level down,
    process_bag's outputs left out) and its scenes (format sniffing); a scene file.

    Raises:
        OrstereoError: an input does not exist or holds neither a bag nor a scene.
    """
    bags: list[Path] = []
    scenes: list[Path] = []
    for name in inputs:
        path = Path(name)
        if not path.exists():
            raise OrstereoError(f'no such input: {path}')
        if is_bag(path):
            bags.append(path)
            continue
        inner = sorted(p for p in path.iterdir() if is_bag(p) and not is_output_bag(p)) \
            if path.is_dir() else []
        found = [s for s in find_scenes(path) if s not in scenes]
        if not inner and not found:
            raise OrstereoError(f'{path} holds no bag and no stereo scene')
        bags.extend(b for b in inner if b not in bags)
        scenes.extend(found)
    return bags, scenes


def load_frames(bags: Sequence[Path], scenes: Sequence[Path], frames_per_bag: int,
                max_frames: int, log: Callable[[str], None] = print) -> list[Frame]:
    """The pairs to adapt on: each scene's images, `frames_per_bag` of each bag; at most
    `max_frames` in all (picked evenly)."""
    frames: list[Frame] = []
    for bag in bags:
        frames.extend((f.name, f.left, f.right)
                      for f in sample_flight_frames(bag, frames_per_bag, log=log))
    for scene in scenes:
        left, right, name = scene_images(scene)
        frames.append((name, left, right))
    if not frames:
        raise OrstereoError('the inputs hold no usable stereo pair')
    if len(frames) > max_frames:
        log(f'{len(frames)} pairs found; adapting on {max_frames} of them, picked evenly')
        frames = [frames[i] for i in pick_evenly(len(frames), max_frames)]
    return frames


def loss_weights(changes: Sequence[str]) -> SelfSupervisedWeights:
    """SelfSupervisedWeights with `NAME=VALUE` changes applied.

    Raises:
        OrstereoError: a change is malformed, names no weight, or has a bad value.
    """
    values: dict[str, float] = {}
    known = asdict(SelfSupervisedWeights())
    for change in changes:
        name, sep, text = change.partition('=')
        name = name.strip().replace('-', '_')
        if not sep or name not in known:
            raise OrstereoError(f'--loss-weight {change!r}: expected NAME=VALUE with NAME one '
                                f'of {", ".join(known)}')
        try:
            values[name] = float(text)
        except ValueError:
            raise OrstereoError(f'--loss-weight {change!r}: {text!r} is not a number') from None
    try:
        return SelfSupervisedWeights(**{**known, **values})
    except ValueError as err:
        raise OrstereoError(f'--loss-weight: {err}') from None


def build_parser() -> argparse.ArgumentParser:
    d = AdaptConfig()
    p = argparse.ArgumentParser(prog='adapt', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('inputs', nargs='+', metavar='INPUT', help='bags, folders, scenes')
    p.add_argument('--out', '-o', required=True, help='the adapted weights (.safetensors)')
    p.add_argument('--weights', default='', help='weights to start from (default: shipped)')
    p.add_argument('--minutes', type=float, default=d.minutes,
                   help='training time in all (a resumed run counts what it did before)')
    p.add_argument('--max-steps', type=int, default=d.max_steps, help='0: no step limit')
    p.add_argument('--state', default='', help='state folder (default: <out>.adapt)')
    p.add_argument('--overwrite', action='store_true', help='replace an existing --out')
    p.add_argument('--frames-per-bag', type=int, default=16)
    p.add_argument('--max-frames', type=int, default=64)
    p.add_argument('--batch-size', type=int, default=d.batch_size)
    p.add_argument('--crop', type=int, nargs=2, default=(d.crop_height, d.crop_width),
                   metavar=('H', 'W'), help='training crop (multiples of 32)')
    p.add_argument('--lr', type=float, default=d.lr)
    p.add_argument('--lr-schedule', choices=LR_SCHEDULES, default=d.lr_schedule,
                   help='after the warm-up: cosine decay to a tenth of --lr over the budget, '
                        'or a constant lr')
    p.add_argument('--phase1-width', type=int, default=d.phase1_width,
                   help="the engine's phase1_width the adapted weights will run with")
    p.add_argument('--phase2-factor', type=float, default=d.phase2_factor,
                   help='phase-2 steps refine a phase 1 this many times narrower')
    p.add_argument('--max-disparity', type=int, default=d.max_disparity,
                   help='disparity range at full resolution (px)')
    p.add_argument('--trains', choices=TRAINS, default=d.trains,
                   help='what adaptation updates: all parameters, or only the base '
                        'disparity/occlusion estimators of the network alone (the refinement, '
                        'so the default pipeline and phase 2, stays as it was)')
    p.add_argument('--mix', type=float, nargs=4, default=(d.mix.phase1, d.mix.refine,
                                                         d.mix.phase2, d.mix.rendered),
                   metavar=('PHASE1', 'REFINE', 'PHASE2', 'RENDERED'),
                   help='shares of the step kinds')
    p.add_argument('--labels', choices=LABELS, default=d.labels,
                   help="proxy labels of the network alone's steps: SGBM's confident matches, "
                        "or the default pipeline's disparity where it sees no occlusion")
    p.add_argument('--average-decay', type=float, default=d.average_decay,
                   help='score and write a moving average of the weights with this decay per '
                        "step (0: the last step's weights)")
    p.add_argument('--validation-pairs', type=int, default=d.validation_pairs,
                   help='rendered validation pairs the guard scores')
    p.add_argument('--rendered-pool', type=int, default=d.rendered_pool,
                   help='rendered training pairs (exact ground truth) mixed in')
    p.add_argument('--score-minutes', type=float, default=d.score_minutes,
                   help='the guard scores the weights this often (0: at the end only)')
    p.add_argument('--tolerance', type=float, default=d.tolerance,
                   help='the guard: the most a score may worsen (relative)')
    p.add_argument('--threads', type=int, default=d.threads)
    p.add_argument('--device', default=d.device, help='torch device: auto, cpu, cuda, cuda:N')
    p.add_argument('--seed', type=int, default=d.seed)
    p.add_argument('--loss-weight', action='append', default=[], metavar='NAME=VALUE',
                   help='change one self-supervised weight or threshold (repeatable); '
                        'names and defaults: ' + ', '.join(
                            f'{k}={v:g}' for k, v in asdict(d.weights).items()))
    return p


def run_cli(args: argparse.Namespace) -> int:
    """Adapt as the options say; returns the exit status."""
    from orstereo_ros.engine.engine import default_weights_path

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        print(f'adapt: {out} exists; give --overwrite to replace it', file=sys.stderr)
        return 2
    try:
        cfg = AdaptConfig(minutes=args.minutes, max_steps=args.max_steps,
                          batch_size=args.batch_size, crop_height=args.crop[0],
                          crop_width=args.crop[1], lr=args.lr,
                          lr_schedule=args.lr_schedule, phase1_width=args.phase1_width,
                          phase2_factor=args.phase2_factor, max_disparity=args.max_disparity,
                          trains=args.trains, labels=args.labels,
                          average_decay=args.average_decay,
                          mix=AdaptMix(*args.mix), tolerance=args.tolerance,
                          validation_pairs=args.validation_pairs,
                          score_minutes=args.score_minutes,
                          rendered_pool=args.rendered_pool,
                          threads=args.threads, device=args.device, seed=args.seed,
                          weights=loss_weights(args.loss_weight))
        EngineConfig(phase1_width=args.phase1_width, max_disparity=args.max_disparity)
        bags, scenes = collect_inputs(args.inputs)
        frames = load_frames(bags, scenes, args.frames_per_bag, args.max_frames)
        state = Path(args.state) if args.state else out.with_name(out.name + '.adapt')
        adaptation = Adaptation(args.weights or default_weights_path(), frames, cfg, state,
                                log=lambda text: print(text, flush=True))
    except OrstereoError as err:
        print(f'adapt: {err}', file=sys.stderr)
        return 2
    outcome = adaptation.run()
    rows = [f'  {k:34s} {v:9.4f} -> {outcome.result_scores[k]:9.4f}'
            for k, v in outcome.start_scores.items()]
    trained = outcome.info['adapted']['steps_trained']
    print(f'adapt: {trained} steps in {outcome.seconds / 60:.1f} min on '
          f'{len(outcome.frames)} pairs; the weights of step {outcome.steps}; scores (lower '
          f'is better), start -> result:')
    print('\n'.join(rows))
    if outcome.worse:
        print(f'adapt: REJECTED, no scored checkpoint passes the guard; the last one is worse '
              f'than the start by more than {100 * cfg.tolerance:g} % on: '
              f'{"; ".join(outcome.worse)}. {out} was not written; the candidate is '
              f'{state / "last.safetensors"}', file=sys.stderr)
        return 1
    adaptation.write(out, outcome)
    print(f'adapt: wrote {out} (use it with weights:={out})')
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    return run_cli(build_parser().parse_args(argv))
