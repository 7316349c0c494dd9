"""Training losses of eq. (3): smooth-L1 on D4, D1^(i), D; cross-entropy on O, O1^(i);
and, for a gated NLR (ours), cross-entropy of its gate against "D0 is over 1 px off".

Optionally (ours) the final D term is plain L1: EPE is an L1 metric, and smooth-L1 gives
sub-pixel errors a gradient that shrinks with them, which matters when refining an estimate
that is already close. A keep weight (ours: do no harm) weighs the pixels an estimate already
has right: the NLR's input (the D term), or the refinement's start (the D and D1 terms).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F

from orstereo_ros.model.orstereo import ORStereoOutput
from orstereo_ros.model.warp import downsample_disparity_gt

KEEP_FROM = ('rru', 'start')


@dataclass(frozen=True)
class LossWeights:
    """Constants of the paper's Table (λ and γ)."""

    d4: float = 32.0
    o: float = 2.0
    d1: float = 2.0
    o1: float = 1.0
    d: float = 2.0
    gamma_d: float = 0.8
    gamma_o: float = 0.8
    occluded_d: float = 1.0  # weight of occluded pixels in the D1 and D terms (ours)
    final_l1: bool = False  # the D term is L1 instead of smooth-L1 (ours)
    gate: float = 1.0  # a gated NLR's cross-entropy on where D0 is wrong (ours)
    gate_threshold: float = 1.0  # px: D0 further than this from GT is wrong
    keep: float = 1.0  # weight of pixels the keep_from estimate has right (ours: do no harm)
    keep_threshold: float = 1.0  # px: that estimate within this of GT is right, for `keep`
    # What `keep` protects: 'rru', D0 (the NLR's input; the D term only), or 'start', the
    # refinement's initial estimate (the D1 terms too: the whole refiner does no harm).
    keep_from: str = 'rru'

    def without_occlusion(self) -> LossWeights:
        """These weights with the occlusion terms (O, O1) off: for samples whose labels are
        not occlusion labels (real pairs: every labelled pixel is visible by construction, so
        their "visible everywhere" would teach the occlusion head a false prior)."""
        return replace(self, o=0.0, o1=0.0)

    def __post_init__(self) -> None:
        for name in ('occluded_d', 'keep', 'gate'):
            if getattr(self, name) < 0:
                raise ValueError(f'loss weight {name} must be >= 0, got {getattr(self, name)}')
        for name in ('gate_threshold', 'keep_threshold'):
            if getattr(self, name) <= 0:
                raise ValueError(f'{name} must be > 0 px, got {getattr(self, name)}')
        if self.keep_from not in KEEP_FROM:
            raise ValueError(f'keep_from must be one of {KEEP_FROM}, got {self.keep_from!r}')


def masked_smooth_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                     beta: float = 1.0) -> torch.Tensor:
    """Mean smooth-L1 over mask (B,1,H,W, bool or per-pixel weights); 0 when it is empty.
    beta=0 is plain L1."""
    m = mask.to(pred.dtype)
    loss = F.smooth_l1_loss(pred, torch.nan_to_num(target), reduction='none', beta=beta) * m
    return loss.sum() / m.sum().clamp_min(1.0)


def masked_cross_entropy(logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor
                         ) -> torch.Tensor:
    """Mean 2-class cross-entropy; logits (B,2,H,W), target (B,1,H,W) bool occluded."""
    m = mask[:, 0].to(logits.dtype)
    loss = F.cross_entropy(logits.float(), target[:, 0].long(), reduction='none') * m
    return loss.sum() / m.sum().clamp_min(1.0)


def occlusion_target(occluded: torch.Tensor, valid: torch.Tensor, factor: int
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Full-res occlusion labels -> level labels (majority vote) and valid mask."""
    if factor == 1:
        return occluded, valid
    frac = F.avg_pool2d(occluded.float(), factor)
    return frac > 0.5, F.avg_pool2d(valid.float(), factor) >= 0.5


def _occlusion_weighted(valid: torch.Tensor, occluded: torch.Tensor, weight: float
                        ) -> torch.Tensor:
    """valid as float, with occluded pixels down-weighted to `weight` (valid itself at 1)."""
    if weight == 1.0:
        return valid
    return valid.float() * torch.where(occluded, weight, 1.0)


def _keep_map(error: torch.Tensor, weights: LossWeights) -> torch.Tensor:
    """(B,1,H,W) per-pixel weight from an estimate's absolute error: `keep` within
    keep_threshold of GT, else 1 (a NaN error counts as wrong)."""
    return torch.where(error <= weights.keep_threshold, weights.keep, 1.0)


def orstereo_loss(out: ORStereoOutput, disp_gt: torch.Tensor, valid: torch.Tensor,
                  occluded: torch.Tensor, weights: LossWeights = LossWeights(),
                  d_start: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. (3). Terms whose outputs are absent (D4, O in refine mode) are left out.

    Args:
        out: network output (phase-1 forward or refine).
        disp_gt: (B,1,H,W) GT disparity, level-0 pixels (anything where ~valid).
        valid: (B,1,H,W) bool, GT defined.
        occluded: (B,1,H,W) bool, GT occlusion label (out-of-view counts as occluded).
        d_start: (B,1,H,W) the refinement's initial estimate, level-0 pixels (refine mode;
            None in phase 1): the reference of weights.keep_from 'start'.

    Returns:
        total loss and a dict of every term (floats), for the CSV log.
    """
    terms: dict[str, torch.Tensor] = {}
    keep_start = _keep_map((d_start - torch.nan_to_num(disp_gt)).abs(), weights) \
        if weights.keep != 1.0 and weights.keep_from == 'start' and d_start is not None else None
    base = disp_gt.shape[-1] // out.d4.shape[-1] if out.d4 is not None else 16  # 16 or 8
    if out.d4 is not None:
        d4_t, v4 = downsample_disparity_gt(disp_gt, valid, base)
        terms['d4'] = weights.d4 * masked_smooth_l1(out.d4, d4_t, v4)
    if out.o4 is not None:
        o4_t, ov4 = occlusion_target(occluded, valid, base)
        terms['o'] = weights.o * masked_cross_entropy(out.o4, o4_t, ov4)
    n = len(out.d1_iterations)
    if n:
        level = disp_gt.shape[-1] // out.d1_iterations[0].shape[-1]  # 2, or 4 (rru_level 2)
        d1_t, v1 = downsample_disparity_gt(disp_gt, valid, level)
        o1_t, ov1 = occlusion_target(occluded, valid, level)
        w1 = _occlusion_weighted(v1, o1_t, weights.occluded_d)
        if keep_start is not None:  # a level pixel weighs its block's mean keep weight
            w1 = w1 * F.avg_pool2d(keep_start, level)
        terms['d1'] = weights.d1 * sum(
            weights.gamma_d ** (n - i + 1) * masked_smooth_l1(d, d1_t, w1)
            for i, d in enumerate(out.d1_iterations, start=1))
        terms['o1'] = weights.o1 * sum(
            weights.gamma_o ** (n - i + 1) * masked_cross_entropy(o, o1_t, ov1)
            for i, o in enumerate(out.o1_iterations, start=1))
    # D0 (before the NLR) more than gate_threshold px off is wrong: the gate's target.
    d0_error = (out.disparity_rru.detach() - torch.nan_to_num(disp_gt)).abs()
    d0_wrong = d0_error > weights.gate_threshold
    d_weight = _occlusion_weighted(valid, occluded, weights.occluded_d)
    if keep_start is not None:  # pixels the start already has right weigh `keep`
        d_weight = d_weight * keep_start
    elif weights.keep != 1.0 and weights.keep_from == 'rru':  # ... or pixels D0 has right
        d_weight = d_weight * _keep_map(d0_error, weights)
    terms['d'] = weights.d * masked_smooth_l1(out.disparity, disp_gt, d_weight,
                                              beta=0.0 if weights.final_l1 else 1.0)
    if out.nlr_gate_logits is not None:
        m = valid.to(out.nlr_gate_logits.dtype)
        bce = F.binary_cross_entropy_with_logits(out.nlr_gate_logits.float(), d0_wrong.float(),
                                                 reduction='none') * m
        terms['gate'] = weights.gate * bce.sum() / m.sum().clamp_min(1.0)
    total = sum(terms.values())
    log = {k: float(v.detach()) for k, v in terms.items()}
    log['total'] = float(total.detach())
    with torch.no_grad():
        m = valid.float()
        log['epe'] = float(((out.disparity - torch.nan_to_num(disp_gt)).abs() * m).sum()
                           / m.sum().clamp_min(1.0))
    return total, log
