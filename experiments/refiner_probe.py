"""Does the refiner correct a start it is given? `python -m experiments.refiner_probe WEIGHTS...`

Per checkpoint, on rendered pairs with exact GT: the refine pass (RRU from zero residual, then
NLR) started from the GT itself and from the GT shifted by a constant (+3, -3, +1.5 px), the
non-occluded EPE after each RRU iteration, of D0 (before the NLR) and of D. A refiner that
works takes a shifted start most of the way to the GT in a few iterations; one that is the
identity leaves it where it was (session 21 found the weights shipped before it so).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.model.orstereo import ORStereo
from orstereo_ros.model.warp import warp_by_disparity
from orstereo_ros.synth.photometric import MILD_PHOTOMETRIC
from orstereo_ros.synth.render import RenderConfig, render_pair

SHIFTS = (0.0, 3.0, -3.0, 1.5)
SEED = 950_000_000  # not a training or validation seed of train.py


def probe(model: ORStereo, pairs: Sequence, shifts: Sequence[float] = SHIFTS, iters: int = 4
          ) -> dict[float, list[float]]:
    """{shift: [EPE of the start, after RRU iteration 1..iters, of D0, of D]}, means over the
    pairs (render_pair results), non-occluded GT pixels."""
    model.eval()
    rows: dict[float, list[list[float]]] = {s: [] for s in shifts}
    for pair in pairs:
        left, right = (torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))).float()
                       [None] / 255.0 for x in (pair.left, pair.right))
        gt = torch.from_numpy(np.ascontiguousarray(pair.disp_left, np.float32))[None, None]
        mask = torch.from_numpy(pair.valid & ~pair.occlusion)[None, None]

        def epe(d: torch.Tensor, gt: torch.Tensor = gt, mask: torch.Tensor = mask) -> float:
            return float((d - gt).abs()[mask].mean())

        for shift in shifts:
            start = gt + shift
            warped, _ = warp_by_disparity(right, start)
            with torch.inference_mode():
                out = model.refine(left, warped, start, torch.zeros_like(start), iters)
            f = left.shape[-1] // out.d1_iterations[0].shape[-1]
            its = [epe(F.interpolate(d, size=gt.shape[-2:], mode='bilinear',
                                     align_corners=False) * f) for d in out.d1_iterations]
            rows[shift].append([epe(start), *its, epe(out.disparity_rru), epe(out.disparity)])
    return {s: list(np.mean(v, axis=0)) for s, v in rows.items()}


def rendered_pairs(count: int, height: int, width: int, max_disparity: float) -> list:
    """`count` rendered pairs from SEED, mild photometric differences."""
    config = RenderConfig(photometric=MILD_PHOTOMETRIC)
    return [render_pair(SEED + i, height, width, max_disparity, config) for i in range(count)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('weights', nargs='+')
    p.add_argument('--count', type=int, default=3)
    p.add_argument('--size', type=int, nargs=2, default=(480, 640), metavar=('H', 'W'))
    p.add_argument('--max-disparity', type=float, default=96.0)
    p.add_argument('--iters', type=int, default=4)
    a = p.parse_args(argv)
    torch.manual_seed(0)
    pairs = rendered_pairs(a.count, *a.size, a.max_disparity)
    its = ' | '.join(f'iter {i}' for i in range(1, a.iters + 1))
    print(f'| weights | start | {its} | D0 | D |')
    print('|---|---' + '|---:' * (a.iters + 2) + '|')
    for path in a.weights:
        model, _ = load_checkpoint(path)
        for shift, row in probe(model, pairs, iters=a.iters).items():
            cells = ' | '.join(f'{v:.2f}' for v in row[1:])
            print(f'| {path} | GT {shift:+g} px ({row[0]:.2f}) | {cells} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
