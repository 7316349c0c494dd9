"""Self-supervised losses for real pairs without ground truth (Monodepth2, Godard et al.,
ICCV 2019; MADNet, Tonioni et al., CVPR 2019; left-right consistency from Monodepth,
Godard et al., CVPR 2017).

- **Reconstruction**: the left image rebuilt from the right one warped by the predicted
  disparity, SSIM + L1 (model.photometric), averaged over the pixels that can be rebuilt:
  in view, not predicted occluded, and passing the left-right check when a right-view
  disparity is given. The mask is not differentiated (the network cannot buy a lower loss
  by predicting occlusion).
- **Edge-aware smoothness**: first derivatives of the mean-normalised disparity, weighted
  by exp(-|image gradient|): disparity may jump where the image does, not elsewhere.
- **Left-right consistency**: the right-view disparity comes from the same network on the
  mirrored pair (both images flipped left-right and swapped: the right view becomes a left
  view); |D_left - D_right sampled at x - D_left|, in px.
- **Anchor** (refinement steps, ours): |D - D_start| in px. Where the images cannot tell
  (textureless, repetitive), the reconstruction is flat and the refinement keeps its start:
  the do-no-harm of phase 2.

Why these weights: the reconstruction error of a pixel is about 0.02-0.2 and its gradient
with respect to disparity is the image gradient (about 0.01-0.1 per px), while px-valued terms
have gradients of 1 per px. So every px-valued term weighs about 1/100 of the reconstruction
to leave it the lead (smoothness, left-right, anchor, SGBM proxy labels); they are the
regularisers, not the signal. Values: SelfSupervisedWeights.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

from orstereo_ros.model.orstereo import ORStereoOutput
from orstereo_ros.model.photometric import reconstruction_error
from orstereo_ros.model.warp import warp_by_disparity
from orstereo_ros.training.losses import LossWeights, orstereo_loss


@dataclass(frozen=True)
class SelfSupervisedWeights:
    """Weights and thresholds of the self-supervised terms (see the module docstring)."""

    photometric: float = 1.0  # SSIM + L1 reconstruction of the left image
    smoothness: float = 0.01  # edge-aware, on disparity / its mean (unitless)
    lr_consistency: float = 0.01  # per px of left-right disagreement
    anchor: float = 0.01  # per px away from the refinement's start (refine steps)
    proxy: float = 0.02  # the SGBM proxy-label loss (losses.orstereo_loss, no occlusion
    # terms) on phase-1 steps (the network alone)
    proxy_refine: float = 0.02  # ... and on refinement steps
    lr_threshold: float = 2.0  # px: a left-right disagreement above this fails the check
    occlusion_threshold: float = 0.5  # predicted occlusion probability above this is masked

    def __post_init__(self) -> None:
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f'self-supervised weight {f.name} must be >= 0, got '
                                 f'{getattr(self, f.name)}')
        if self.lr_threshold <= 0:
            raise ValueError(f'lr_threshold must be > 0 px, got {self.lr_threshold}')

    def with_changes(self, **changes: float) -> SelfSupervisedWeights:
        """A copy with some fields changed (names checked)."""
        return replace(self, **changes)


def mirrored(left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mirrored pair: the right view as a left view (flipped), the left as its right.
    The network's disparity on it, flipped back, is the right view's disparity."""
    return right.flip(-1), left.flip(-1)


def edge_aware_smoothness(disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Mean |dD/dx| exp(-|dI/dx|) + |dD/dy| exp(-|dI/dy|) of the mean-normalised disparity
    (B,1,H,W) against the image (B,3,H,W)."""
    d = disparity.float()
    d = d / d.mean(dim=(2, 3), keepdim=True).abs().clamp_min(1e-3)
    image = image.float()
    dx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(dim=1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(dim=1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def left_right_difference(disparity_left: torch.Tensor, disparity_right: torch.Tensor
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """(|D_left - D_right(x - D_left)| (B,1,H,W) px, in-view mask (B,1,H,W) float)."""
    right_at_match, in_view = warp_by_disparity(disparity_right, disparity_left)
    return (disparity_left - right_at_match).abs(), in_view


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(values.dtype)
    return (values * m).sum() / m.sum().clamp_min(1.0)


def self_supervised_loss(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor,
                         weights: SelfSupervisedWeights = SelfSupervisedWeights(), *,
                         occlusion_prob: torch.Tensor | None = None,
                         disparity_right: torch.Tensor | None = None,
                         d_start: torch.Tensor | None = None
                         ) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
    """The self-supervised terms of one batch.

    Args:
        left, right: (B,3,H,W) the pair, [0, 1].
        disparity: (B,1,H,W) predicted left disparity, px.
        occlusion_prob: (B,1,H,W) predicted occlusion probability (masks the reconstruction).
        disparity_right: (B,1,H,W) the right view's disparity (the mirrored pass, flipped
            back): the left-right term and check.
        d_start: (B,1,H,W) a refinement's initial estimate: the anchor term.

    Returns:
        total, a dict of every term (floats, for the log; 'photo-mask' is the share of
        pixels the reconstruction used) and the reconstruction mask (B,1,H,W) bool.
    """
    terms: dict[str, torch.Tensor] = {}
    error, in_view = reconstruction_error(left, right, disparity)
    mask = in_view > 0
    if occlusion_prob is not None:
        mask &= occlusion_prob.detach() < weights.occlusion_threshold
    if disparity_right is not None:
        diff, lr_view = left_right_difference(disparity, disparity_right)
        mask &= diff.detach() <= weights.lr_threshold
        if weights.lr_consistency:
            terms['lr-check'] = weights.lr_consistency * _masked_mean(diff, lr_view)
    terms['photo'] = weights.photometric * _masked_mean(error, mask)
    if weights.smoothness:
        terms['smooth'] = weights.smoothness * edge_aware_smoothness(disparity, left)
    if d_start is not None and weights.anchor:
        terms['anchor'] = weights.anchor * (disparity - d_start.detach()).abs().mean()
    total = sum(terms.values())
    log = {k: float(v.detach()) for k, v in terms.items()}
    log['photo-mask'] = float(mask.float().mean())
    return total, log, mask


def split_output(out: ORStereoOutput, count: int) -> tuple[ORStereoOutput, ORStereoOutput]:
    """An output of a batch of 2 x count (a pair and its mirror) -> the two halves."""
    def half(x: torch.Tensor | None, first: bool) -> torch.Tensor | None:
        if x is None:
            return None
        return x[:count] if first else x[count:]

    def part(first: bool) -> ORStereoOutput:
        return ORStereoOutput(
            disparity=half(out.disparity, first), occlusion_logits=half(out.occlusion_logits,
                                                                        first),
            disparity_rru=half(out.disparity_rru, first),
            d1_iterations=[half(d, first) for d in out.d1_iterations],
            o1_iterations=[half(o, first) for o in out.o1_iterations],
            d4=half(out.d4, first), o4=half(out.o4, first),
            nlr_gate_logits=half(out.nlr_gate_logits, first))

    return part(True), part(False)


def self_supervised_objective(model: torch.nn.Module, batch: dict[str, torch.Tensor],
                              mode: str, iters: int,
                              weights: SelfSupervisedWeights = SelfSupervisedWeights(),
                              proxy_weights: LossWeights | None = None
                              ) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one self-supervised step on a real batch (keys of data.make_sample; 'disp'
    and 'valid' are SGBM proxy labels, used when proxy_weights is given).

    mode 'full' is phase 1 on the pair and on its mirror in one batch of 2B (the mirror gives
    the right-view disparity for the left-right terms, and is itself reconstructed); any
    refine mode refines batch['d_init'] (the right image pre-warped by it: batch['warped'])
    and anchors to it. Returns the total and its terms (floats; 'epe' is the final
    disparity's mean distance to the proxy labels, NaN without labels)."""
    left, right = batch['left'], batch['right']
    count = left.shape[0]
    if mode == 'full':
        mirror_left, mirror_right = mirrored(left, right)
        out = model(torch.cat([left, mirror_left]), torch.cat([right, mirror_right]),
                    iters=iters)
        own, mirror = split_output(out, count)
        right_views = torch.cat([mirror.disparity.flip(-1), own.disparity.flip(-1)])
        total, terms, _ = self_supervised_loss(
            torch.cat([left, mirror_left]), torch.cat([right, mirror_right]), out.disparity,
            weights, occlusion_prob=out.occlusion_prob, disparity_right=right_views)
    else:
        own = model.refine(left, batch['warped'], batch['d_init'], batch['o_init'],
                           iters=iters)
        total, terms, _ = self_supervised_loss(left, right, own.disparity, weights,
                                               occlusion_prob=own.occlusion_prob,
                                               d_start=batch['d_init'])
    terms['epe'] = float('nan')
    proxy_weight = weights.proxy if mode == 'full' else weights.proxy_refine
    if proxy_weights is not None and proxy_weight and 'valid' in batch \
            and bool(batch['valid'].any()):
        proxy, proxy_terms = orstereo_loss(own, batch['disp'], batch['valid'],
                                           batch['occluded'], proxy_weights,
                                           d_start=None if mode == 'full' else batch['d_init'])
        total = total + proxy_weight * proxy
        terms['proxy'] = proxy_weight * proxy_terms['total']
        terms['epe'] = proxy_terms['epe']
    terms['total'] = float(total.detach())
    return total, terms
