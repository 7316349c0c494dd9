"""The phase-2 guard (phase2_guard: photometric): keep phase 2's disparity only where it
explains the pair better than the upsampled phase 1 does.

Rule, per pixel: e1 and e2 are the photometric reconstruction errors
(model.photometric: alpha x (1 - SSIM) / 2 + (1 - alpha) x L1) of the phase-1 disparity
(upsampled) and of phase 2's, each the mean over a WINDOW x WINDOW box of the pixels whose
match is in view. Phase 2's weight is w = clamp((e1 - e2 - m) / m, 0, 1) with the margin
m = phase2_guard_margin: 0 while phase 2 is not better by m, 1 once it is better by 2 m, a
ramp between (m = 0: 1 where e2 < e1, else 0). The result is d1 + w (d2 - d1); the last RRU
update follows the same weight, so the confidence sees the update of the disparity it gets.

Where either match (phase 1's or phase 2's) falls outside the right image there is no
photometric evidence, and phase 1 is kept (w = 0): phase 2 has to show that it is better;
where nobody can tell, phase 1 stays. Phase 1's occlusion probability does not gate the
rule: where it is high (>= 0.5) the comparison still decides. Measured (below), gating it
(phase 1 kept there) leaves the harm where it is and gives back a third of the guard's gain
on the detail set: most such pixels are visible by GT (phase 1's occlusion is wrong there, at
thin structures and edges SGBM missed), and keeping phase 2 there instead raises the harm
(+0.005 px on the default set). The occlusion probability itself stays phase 2's (the guard
judges disparities only).

Why these values (python -m orstereo_ros.evaluate, 960x544 rendered pairs, phase1_width 320,
phase2_tiles all; harm = mean change of the error of the non-occluded pixels phase 1 has
within 1 px): without the guard phase 2 adds 0.020 px there on 6 pairs of the default scene
(0.053 px on the worst) and 0.018 px (0.039) on 4 of the detail scene, and moves the EPE by
+0.4 % / -0.7 %. With window 7 and margin 0.005 the harm is at most 0.003 px on any pair and
the EPE is below phase 1's on both sets (-0.05 % / -0.24 %); margin 0 keeps more of the
detail set's gain (-0.47 %) at up to 0.017 px of harm, 0.01 keeps almost nothing.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from orstereo_ros.model.photometric import photometric_error, reconstruction_error

__all__ = ['WINDOW', 'blend', 'guard_weight', 'window_error']

WINDOW = 7  # box side of the error means (px, odd)
_EPS = 1e-6


def window_error(error: torch.Tensor, in_view: torch.Tensor, window: int = WINDOW
                 ) -> torch.Tensor:
    """(B,1,H,W) per-pixel error -> its mean over the in-view pixels of each window x window
    box (0 where a box holds none)."""
    v = in_view.float()
    pad = window // 2
    num = F.avg_pool2d(error.float() * v, window, stride=1, padding=pad,
                       count_include_pad=False)
    den = F.avg_pool2d(v, window, stride=1, padding=pad, count_include_pad=False)
    return num / den.clamp_min(_EPS)


def guard_weight(left: torch.Tensor, right: torch.Tensor, d_init: torch.Tensor,
                 d_refined: torch.Tensor, margin: float,
                 warped_init: torch.Tensor | None = None,
                 in_view_init: torch.Tensor | None = None, window: int = WINDOW
                 ) -> torch.Tensor:
    """Phase 2's weight (B,1,H,W) in [0, 1] (the module's rule).

    Args:
        left, right: (B,3,H,W) float images in [0, 1].
        d_init: (B,1,H,W) the upsampled phase-1 disparity (level-0 px).
        d_refined: (B,1,H,W) phase 2's disparity.
        margin: how much lower (photometric error units) phase 2's window error must be.
        warped_init, in_view_init: right warped by d_init and its in-view mask
            (warp_by_disparity), when the caller has them already.
        window: box side of the error means.
    """
    if warped_init is None or in_view_init is None:
        e1, v1 = reconstruction_error(left, right, d_init)
    else:
        e1, v1 = photometric_error(left, warped_init), in_view_init.float()
    e2, v2 = reconstruction_error(left, right, d_refined)
    gain = window_error(e1, v1, window) - window_error(e2, v2, window) - margin
    weight = (gain / margin).clamp(0.0, 1.0) if margin > 0 else (gain > 0).float()
    usable = (v1 > 0) & (v2 > 0)
    return torch.where(usable, weight, torch.zeros_like(weight))


def blend(weight: torch.Tensor, init: torch.Tensor, refined: torch.Tensor) -> torch.Tensor:
    """init + weight x (refined - init): phase 2 where weight is 1, phase 1 where it is 0."""
    return torch.lerp(init.float(), refined.float(), weight)
