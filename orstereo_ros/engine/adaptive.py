"""Adaptive phase 2 (phase2_tiles: adaptive): which tiles to refine, from phase-1 evidence.

Rule: refine the ceil(phase2_fraction x N) tiles of highest mean phase-1 confidence (the
engine's confidence formula on the upsampled phase 1: (1 - occlusion probability) x
exp(-|last RRU update| / s_u) x exp(-photometric residual / s_p), 0 out of view); the others
keep the upsampled phase 1, blended with the same tile weights (TileBlender.result(fill)).

Why (python -m benchmarks adaptive_tiles; 6 rendered 3840x2160 pairs, seeds
100-103 of the default scene and 200-201 of the detail one, 240 tiles;
docs/eval/adaptive_tiles_cal.json): phase 2 lowers a scene's EPE by 0.56 % on average (-0.23
to 2.37 % per pair), and the gain is diffuse: the median tile gains 0.10 px (72 % of tiles
gain), and not where phase 1 is wrong (rank correlation with the tile's phase-1 EPE -0.17
to -0.13 on 3 of the 4 default-scene pairs). No phase-1 evidence predicts a tile's gain well: the
mean per-scene Spearman rho is 0.05 for confidence, 0.15 for the last update, 0.01 for
occlusion, -0.11 for the photometric residual, -0.28 for the image gradient. Refining 30 % of
the tiles costs, against all of them (mean of scenes / worst scene): 0.34 / 1.30 % by
confidence, 0.39 / 1.59 % at random, 0.45 / 1.95 % by occlusion, 0.49 / 1.95 % by least
confidence (where phase 1 is "unsure"); 0.56 / 2.37 % with none refined. Phase 2 polishes
surfaces phase 1 has matched and does not repair the ones it has not, and the cost grows
with the number of tiles left out more than with which: so the setting is that number (a
time budget), and the evidence orders the tiles.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from orstereo_ros.engine.confidence import ConfidenceScales
from orstereo_ros.engine.tiling import TilePlan

__all__ = ['confidence_map', 'refined_count', 'select_tiles', 'tile_means', 'tile_scores']


def confidence_map(left: torch.Tensor, warped: torch.Tensor, in_view: torch.Tensor,
                   occ: torch.Tensor, update: torch.Tensor) -> torch.Tensor:
    """Per-pixel confidence (1,1,H,W) in [0, 1] (engine.confidence's cues).

    Args:
        left: (1,3,H,W) float [0, 1]; warped: the right image warped by the disparity;
        in_view: (1,1,H,W) 1 where the match falls inside the right image (warp_by_disparity);
        occ: (1,1,H,W) occlusion probability; update: (1,1,H,W) last RRU update, full-res px.

    Returns:
        (1 - occ) x exp(-|update| / s_u) x exp(-residual / s_p) x in_view, where the residual
        is the 5x5 mean of |left - warped| (channel mean).
    """
    # in place where a temporary is new (the same arithmetic: -(a / s) is (-a) / s exactly)
    residual = F.avg_pool2d((left - warped).abs_().mean(dim=1, keepdim=True), 5, stride=1,
                            padding=2, count_include_pad=False)
    conf = (1.0 - occ.clamp(0.0, 1.0)) * update.abs().div_(ConfidenceScales.update_px).neg_() \
        .exp_()
    conf.mul_(residual.div_(ConfidenceScales.photometric).neg_().exp_())
    return conf.mul_(in_view.float()).clamp_(0.0, 1.0)


def tile_means(plan: TilePlan, values: torch.Tensor) -> torch.Tensor:
    """(1, 1, H, W) -> (N,) float32: the mean of `values` over each tile of `plan`."""
    return torch.stack([plan.split(values.float(), [i]).mean() for i in range(len(plan))])


def tile_scores(plan: TilePlan, left: torch.Tensor, warped: torch.Tensor,
                in_view: torch.Tensor, occ: torch.Tensor, update: torch.Tensor
                ) -> torch.Tensor:
    """(N,) each tile's mean phase-1 confidence (confidence_map of the upsampled phase 1)."""
    return tile_means(plan, confidence_map(left, warped, in_view, occ, update))


def refined_count(n: int, fraction: float) -> int:
    """How many of n tiles phase2_fraction `fraction` refines: ceil(fraction x n), at most n."""
    return min(n, math.ceil(round(fraction * n, 6)))


def select_tiles(scores: torch.Tensor, fraction: float) -> list[int]:
    """Indices (ascending) of the refined_count(N, fraction) tiles of highest score (ties:
    lower index first); 0 = none, 1 = all."""
    n = scores.numel()
    count = refined_count(n, fraction)
    order = torch.sort(-scores.float().cpu(), stable=True).indices
    return sorted(order[:count].tolist())
