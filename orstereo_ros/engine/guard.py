"""The photometric guards: keep phase 2's disparity only where it explains the pair better
than the upsampled phase 1 does (phase2_guard: photometric), and the refinement of SGBM only
where it explains the pair better than SGBM's disparity or SGBM has no match (sgbm_guard:
photometric, guard_sgbm: the same rule).

Rule, per pixel: e1 and e2 are the photometric reconstruction errors
(model.photometric.photometric_error: alpha x (1 - SSIM) / 2 + (1 - alpha) x L1, as
reconstruction_error, with the row warp below) of the luminance (Rec. 601
weights: a third of the cost of RGB, and on the rendered sets below the same EPE and harm to
0.001 px) under the phase-1 disparity (upsampled) and under phase 2's, each averaged over a
WINDOW x WINDOW box, each pixel of the box weighted by (1 - phase 1's occlusion probability)
x in view (its match inside the right image). Phase 2's weight is
w = clamp((e1 - e2 - m) / m, 0, 1) with the margin m = phase2_guard_margin x (1 + |d2 - d1| /
phase2_guard_change) per pixel: 0 while phase 2 is not better by m, 1 once it is better by
2 m, a ramp between (m = 0: 1 where e2 < e1, else 0). The result is d1 + w (d2 - d1); the last
RRU update follows the same weight, so the confidence sees the update of the disparity it
gets. A margin that grows with the change: a sub-pixel correction needs little evidence, a
jump to another match (a repeated texture, an occluder's background) much more, since such a
match can explain a 7x7 window as well as the true one does (the periodic-texture test of
test/engine/test_phase2_guard.py). The sgbm guard keeps a constant margin (guard_sgbm;
a growing one was not measured there).

Where the photometric evidence is unusable:
- either match (phase 1's or phase 2's) falls outside the right image, or within 1 px of its
  border (the 3x3 SSIM there sees the warp's zeros): phase 1 is kept (w = 0), and these
  pixels are left out of the window means. Phase 2 has to show that it is better; where
  nobody can tell, phase 1 stays (as where the images are flat: e1 = e2, so w = 0);
- occluded pixels (phase 1's occlusion probability p): an occluded pixel has no true match,
  so its own error says nothing; it is left out of the window means (weight 1 - p), so an
  occluded pixel is judged by the visible pixels around it, and a window with none keeps
  phase 1. Without that weight a shifted disparity that "explains" an occluded band (it
  samples the background beside the occluder) spills into the visible pixels next to it.
  Keeping phase 1 wherever p >= 0.5 instead gives back a third of the guard's gain on the
  detail set at the same harm (most such pixels are visible by GT: phase 1's occlusion is
  wrong there, at thin structures and edges SGBM missed); keeping phase 2 there raises the
  harm (+0.005 px on the default set).
The occlusion probability itself stays phase 2's (the guard judges disparities only).

Why these values (harm = the mean change of the error over the non-occluded pixels phase 1
has within 1 px, python -m orstereo_ros.evaluate with orstereo and orstereo_phase1;
phase2_tiles all). 6 rendered 960x544 pairs of the default scene (out/guardval,
phase1_width 320): without the guard phase 2 adds 0.020 px there (0.053 on the worst pair)
and 0.4 % to the EPE; with window 7 and margin 0.005, -0.001 px (at most 0.0002) and the
EPE is 0.08 % below phase 1's. 4 pairs of the detail scene: 0.018 px (0.039) and -0.7 % EPE
without; at most 0.0005 px and -0.23 % with. 12 192x320 pairs (phase1_width 160): 0.033 px
(0.130) and +0.25 % without; at most 0.011 px and -0.11 % with. A smaller margin keeps more
of phase 2's gains at more harm (margin 0: -0.46 % EPE on the detail set, -0.25 % on the
small pairs, harm up to 0.034 px); 0.01 keeps almost none of them. Those were the weights of
session 5, whose refiner was the identity. With the weights of session 21 (two-phase EPE
against phase 1 only; harm on the mean / worst pair), phase2_tiles all: on out/guardval and 6
detail pairs 640x480 (phase1_width 320), margin 0.005 0.963x, -0.042 / -0.002 px; 0.001
0.950x, -0.079 / -0.033; 0 0.936x, -0.091 / -0.039. On 12 192x320 pairs (phase1_width 160,
mild photometric): 0.005 0.990x, -0.021 / -0.016; 0.001 0.961x, -0.039 / -0.007; 0 0.930x
but +0.087 on one pair. With the defaults (adaptive) on the rendered 4K set (the model
card's, full photometric differences): 0.005 +0.024 / +0.128, 0.001 +0.062 / +0.406 at the
same EPE (54.48 and 54.43 px). 0.005 stayed: the smaller margin gains on the mild pairs and
harms at 4K. Session 23 found why: on the 4K set's worst pair (synth_000007, +0.128 px) the
harm is 100 pixels that phase 2 moves by more than 4 px (by 338 px for some) onto another
match, with a mean window gain of 0.043, far above any margin; its other 75 changed pixels
add almost nothing. Hence the margin that grows
with the change, chosen by sweeping the rule over the engine's captured phase-2 outputs
(two-phase / phase 1 only, harm mean / worst pair; phase2_tiles all but at 4K). Margin 0.0025
with phase2_guard_change 1 px (the default) against the constant 0.005: guardval 0.966x
(0.964x), 8 mild 640x480 pairs 0.996x (0.996x; worst +0.011, +0.014), 6 detail pairs 0.974x
(0.973x), 8 full-photometric pairs 0.977x (0.970x; worst -0.002, +0.005), 12 small pairs
0.990x (0.988x); on the 4K set harm +0.004 / +0.021 (+0.024 / +0.128) at 1.000x (0.998x:
its large corrections of grossly wrong phase-1 regions are the ones given up); on 22 pairs of
1248x384 with phase1_width 256 (phase 1 4.9 times narrower, as on KITTI): worst pair +0.099
(+0.119; phase 1 is within 1 px on 398 of its pixels), every other pair at most +0.024
(+0.086). Margin 0.0015 with 1 px gains 0.1-0.8 % more EPE on every set but harms a
1248x384 pair by +0.072 (smooth shaded surfaces: 1-4 px moves with window gains near 0.015),
0.001 with 1 px the 4K worst pair by +0.052. A margin following the pair's photometric noise
(0.1-0.3 x the median phase-1 error) or the window's own error (0.05-0.2 x) traded EPE for
harm no better than a constant; an 11x11 window no better than 7x7. Session 23 in
docs/TRAINING_LOG.md has the tables, docs/eval/session23_*.json the `evaluate` runs.

Cost: two SSIM + L1 maps (the left image's statistics shared), one warp and a few box means;
on the tiles refined only (`boxes`: each box with its halo, and the right image on the columns
its matches reach; boxes of one crop shape in one batch), the whole image when every tile is.
At 1920x1080 on 2 (busy) CPU cores, before the crops were narrowed and batched: 1.0 s for the
whole image, 2.3 % of phase 2 on every tile (42 s); 0.4 s for the 3 of 12 tiles adaptive
phase 2 refines, 5 % of its 7.7 s. At 3840x2160 (10 of 40 tiles, shared 2 cores, load 4-6):
5.0 s before, 2.5 s after (docs/BENCHMARKS.md, issue 32).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F

from orstereo_ros.model.photometric import _C1, _C2, SSIM_ALPHA, _pool3

__all__ = ['WINDOW', 'Box', 'blend', 'guard_sgbm', 'guard_weight', 'window_error']

WINDOW = 7  # box side of the error means (px, odd)
_EPS = 1e-6
_LUMA = (0.299, 0.587, 0.114)
# (y0, y1, x0, x1): a region of the image, e.g. a refined tile clipped to the image.
Box = tuple[int, int, int, int]


def _luma(rgb: torch.Tensor | None) -> torch.Tensor | None:
    """(B,3,H,W) -> (B,1,H,W) luminance (any other channel count: its mean)."""
    if rgb is None:
        return None
    if rgb.shape[1] != 3:
        return rgb.float().mean(dim=1, keepdim=True)
    r, g, b = rgb.float().unbind(dim=1)
    return (_LUMA[0] * r + _LUMA[1] * g + _LUMA[2] * b)[:, None]


def _row_warp(right: torch.Tensor, disp: torch.Tensor, x0: int | torch.Tensor = 0,
              width: int | None = None, rx0: int | torch.Tensor | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """warp_by_disparity of the columns [x0, x0 + w) of an image `width` wide (default: w,
    disp's width): right sampled at x - d on each row (linear), zero and out of view where
    x - d leaves the image or `right`, a crop of the right image whose columns start at `rx0`
    (default x0: the same columns as disp). The sample positions are computed in the image's
    own column frame, so a crop gives exactly the values of the whole image (grid_sample's
    normalised coordinates move with the crop's size by ~1e-4 px, which the margin's 1 / m
    ramp would turn into weight differences of ~1e-3)."""
    b, c, h, rw = right.shape
    w = disp.shape[-1]
    width = w if width is None else width
    rx0 = x0 if rx0 is None else rx0
    if isinstance(x0, torch.Tensor):  # (B,1,1,1) origins: the same integers as arange's
        cols = torch.arange(w, device=disp.device, dtype=disp.dtype).view(1, 1, 1, w) + x0
    else:
        cols = torch.arange(x0, x0 + w, device=disp.device, dtype=disp.dtype).view(1, 1, 1, w)
    u = cols - disp
    in_view = (u >= 0) & (u <= width - 1) & (u >= rx0) & (u <= rx0 + rw - 1)
    u0 = torch.floor(u)
    frac = torch.where(in_view, u - u0, torch.zeros_like(u)).to(right.dtype)
    i0 = torch.where(in_view, u0 - rx0, torch.zeros_like(u0)).long()
    i1 = (i0 + 1).clamp(max=rw - 1)
    g0 = right.gather(3, i0.expand(b, c, h, w))
    g1 = right.gather(3, i1.expand(b, c, h, w))
    warped = torch.where(in_view, g0 + frac * (g1 - g0), torch.zeros_like(g0))
    return warped, in_view.to(right.dtype)


def _erode3(mask: torch.Tensor) -> torch.Tensor:
    """(B,1,H,W) 0/1 in-view mask -> 1 only where its whole 3x3 neighbourhood is in view: the
    3x3 SSIM of a pixel next to an out-of-view one compares with the warp's zeros."""
    return -F.max_pool2d(-mask.float(), 3, stride=1, padding=1)


def _box_sum(x: torch.Tensor, window: int) -> torch.Tensor:
    """window x window box mean (zero padded), separable: two 1-D pools."""
    pad = window // 2
    x = F.avg_pool2d(x, (1, window), stride=1, padding=(0, pad))
    return F.avg_pool2d(x, (window, 1), stride=1, padding=(pad, 0))


def window_error(error: torch.Tensor, weight: torch.Tensor, window: int = WINDOW
                 ) -> torch.Tensor:
    """(B,C,H,W) per-pixel errors -> their `weight`ed means over each window x window box (0
    where a box has no weight)."""
    c = error.shape[1]
    sums = _box_sum(torch.cat([error.float() * weight, weight.float()], dim=1), window)
    return sums[:, :c] / sums[:, c:].clamp_min(_EPS)


def _errors(left: torch.Tensor, warped_init: torch.Tensor, warped: torch.Tensor
            ) -> torch.Tensor:
    """(B,1,H,W) luminances -> (B,2,H,W): photometric_error(left, warped_init) and
    photometric_error(left, warped), with the same arithmetic (model.photometric) in fewer
    passes: the five 3x3 means in one pool, the left image's statistics and each square
    and product computed once (2 x (a x b) is (2 x a) x b exactly)."""
    x = left.float()
    y = torch.cat([warped_init.float(), warped.float()], dim=1)
    pooled = _pool3(torch.cat([x, y, x * x, y * y, x * y], dim=1))
    mu_x, mu_y, xx, yy, xy = pooled[:, :1], pooled[:, 1:3], pooled[:, 3:4], pooled[:, 4:6], \
        pooled[:, 6:]
    mu_x2, mu_y2, mu_xy = mu_x ** 2, mu_y ** 2, mu_x * mu_y
    sigma_x = xx - mu_x2
    sigma_y = yy - mu_y2
    sigma_xy = xy - mu_xy
    num = (2 * mu_xy + _C1) * (2 * sigma_xy + _C2)
    den = (mu_x2 + mu_y2 + _C1) * (sigma_x + sigma_y + _C2)
    ssim = ((1 - num / den) / 2).clamp(0.0, 1.0)
    l1 = (x - y).abs()
    return SSIM_ALPHA * ssim + (1 - SSIM_ALPHA) * l1


def _weight(left: torch.Tensor, right: torch.Tensor, d_init: torch.Tensor,
            d_refined: torch.Tensor, margin: float, occ_init: torch.Tensor | None,
            warped_init: torch.Tensor | None, in_view_init: torch.Tensor | None, window: int,
            change_scale: float, x0: int | torch.Tensor = 0, width: int | None = None,
            rx0: int | torch.Tensor | None = None) -> torch.Tensor:
    """guard_weight over the whole of the given images (columns [x0, ...) of an image
    `width` wide; `right`'s columns start at rx0, default x0; x0 and rx0 may be (B,1,1,1)
    tensors, one origin per sample)."""
    left, right, warped_init = _luma(left), _luma(right), _luma(warped_init)
    if warped_init is None or in_view_init is None:
        warped_init, in_view_init = _row_warp(right, d_init, x0, width, rx0)
    v1 = in_view_init.float()
    warped, v2 = _row_warp(right, d_refined, x0, width, rx0)
    errors = _errors(left, warped_init, warped)
    views = _erode3(torch.cat([v1, v2], dim=1))
    visible = 1.0 if occ_init is None else 1.0 - occ_init.float().clamp(0.0, 1.0)
    means = window_error(errors, views * visible, window)
    if margin > 0 and change_scale > 0:  # a larger change needs more evidence
        m: float | torch.Tensor = margin * (1.0 + (d_refined.float() - d_init.float()).abs()
                                            / change_scale)
    else:
        m = margin
    gain = means[:, :1] - means[:, 1:] - m
    weight = (gain / m).clamp(0.0, 1.0) if margin > 0 else (gain > 0).float()
    usable = views.amin(dim=1, keepdim=True) > 0
    return torch.where(usable, weight, torch.zeros_like(weight))


class _Crop(NamedTuple):
    """A box (y0, y1, x0, x1), its crop with the halo (ya, yb, xa, xb) and the columns
    [ca, cb) of the right image its matches reach."""

    box: Box
    ya: int
    yb: int
    xa: int
    xb: int
    ca: int
    cb: int


def _crop_of(box: Box, d_init: torch.Tensor, d_refined: torch.Tensor, halo: int) -> _Crop:
    h, w = d_init.shape[-2:]
    y0, y1, x0, x1 = box
    ya, yb, xa, xb = max(0, y0 - halo), min(h, y1 + halo), max(0, x0 - halo), \
        min(w, x1 + halo)
    ends = [float(v) for d in (d_init, d_refined) for v in torch.aminmax(d[..., ya:yb, xa:xb])]
    if all(math.isfinite(v) for v in ends):
        lo, hi = min(ends), max(ends)
    else:
        lo, hi = -w, w  # NaN or inf: every column
    # the right image's columns: every match of [xa, xb) inside the image, in the image's
    # x frame; the other maps need only [xa, xb)
    ca = max(0, min(xa, math.floor(xa - hi) - 2))
    cb = min(w, max(xb, math.ceil(xb - lo) + 2))
    return _Crop(box, ya, yb, xa, xb, ca, cb)


def guard_weight(left: torch.Tensor, right: torch.Tensor, d_init: torch.Tensor,
                 d_refined: torch.Tensor, margin: float, occ_init: torch.Tensor | None = None,
                 warped_init: torch.Tensor | None = None,
                 in_view_init: torch.Tensor | None = None, window: int = WINDOW,
                 boxes: Sequence[Box] | None = None, change_scale: float = 0.0
                 ) -> torch.Tensor:
    """Phase 2's weight (B,1,H,W) in [0, 1] (the module's rule).

    Args:
        left, right: (B,3,H,W) float images in [0, 1].
        d_init: (B,1,H,W) the upsampled phase-1 disparity (level-0 px).
        d_refined: (B,1,H,W) phase 2's disparity.
        margin: how much lower (photometric error units) phase 2's window error must be.
        change_scale: with a margin, the margin grows with the size of the change:
            margin x (1 + |d_refined - d_init| / change_scale) per pixel (px; 0: constant).
        occ_init: (B,1,H,W) phase 1's occlusion probability (None: nothing occluded).
        warped_init, in_view_init: right warped by d_init and its in-view mask
            (warp_by_disparity), when the caller has them already.
        window: box side of the error means.
        boxes: compute only inside these regions (the rest of the weight is 0), each on a
            crop with a margin around it (the right image: the columns its matches reach),
            so the cost follows the area refined; the values inside are those of the whole
            image. With B = 1, crops of one shape run as one batch (each sample's ops are
            its own: the same values).
    """
    if boxes is None:
        return _weight(left, right, d_init, d_refined, margin, occ_init, warped_init,
                       in_view_init, window, change_scale)
    w = left.shape[-1]
    halo = window // 2 + 2  # the window, the 3x3 SSIM and the 3x3 erosion
    out = torch.zeros_like(d_init, dtype=torch.float32)
    crops = [_crop_of(box, d_init, d_refined, halo) for box in boxes]
    groups: dict[tuple[int, ...], list[_Crop]] = {}
    for c in crops:
        key = (c.yb - c.ya, c.xb - c.xa) if left.shape[0] == 1 else (len(groups),)
        groups.setdefault(key, []).append(c)
    for group in groups.values():
        # one width of right columns for the group, each crop's shifted to stay inside
        rw = max(c.cb - c.ca for c in group)
        starts = [min(c.ca, w - rw) for c in group]

        def stack(x: torch.Tensor | None, group: list[_Crop] = group) -> torch.Tensor | None:
            return None if x is None else torch.cat([x[..., c.ya:c.yb, c.xa:c.xb]
                                                     for c in group])

        right_c = torch.cat([right[..., c.ya:c.yb, r:r + rw]
                             for c, r in zip(group, starts, strict=True)])
        if len(group) == 1:
            x0s, r0s = group[0].xa, starts[0]
        else:
            x0s, r0s = (torch.tensor(v, device=d_init.device, dtype=torch.float32
                                     ).view(-1, 1, 1, 1)
                        for v in ([c.xa for c in group], starts))
        part = _weight(stack(left), right_c, stack(d_init), stack(d_refined), margin,
                       stack(occ_init), stack(warped_init), stack(in_view_init), window,
                       change_scale, x0s, w, r0s)
        for i, c in enumerate(group):
            y0, y1, x0, x1 = c.box
            out[..., y0:y1, x0:x1] = part[i:i + 1, :, y0 - c.ya:y1 - c.ya, x0 - c.xa:x1 - c.xa]
    return out


def blend(weight: torch.Tensor, init: torch.Tensor, refined: torch.Tensor) -> torch.Tensor:
    """init + weight x (refined - init): phase 2 where weight is 1, phase 1 where it is 0."""
    return torch.lerp(init.float(), refined.float(), weight)


def guard_sgbm(left: torch.Tensor, right: torch.Tensor, d_sgbm: torch.Tensor,
               o_sgbm: torch.Tensor, d: torch.Tensor, u: torch.Tensor, margin: float,
               warped: torch.Tensor, in_view: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """sgbm_guard photometric: the refined disparity d (and its last update u) per pixel
    where it explains the pair better than SGBM's (engine.guard's rule, SGBM's failed
    left-right checks left out of the window means), and wherever SGBM has no match (o_sgbm
    is 1 there: its value is a fill, not a measurement); SGBM's elsewhere, with no update."""
    weight = guard_weight(left, right, d_sgbm, d, margin, o_sgbm, warped_init=warped,
                          in_view_init=in_view)
    weight = torch.maximum(weight, o_sgbm.float())
    return blend(weight, d_sgbm, d), blend(weight, torch.zeros_like(u), u)
