"""Photometric agreement of a stereo pair under a disparity: the reconstruction error of
Monodepth2 (Godard et al., ICCV 2019) and MADNet (Tonioni et al., CVPR 2019).

The error of a pixel is alpha x (1 - SSIM) / 2 + (1 - alpha) x |left - reconstruction|, both
channel means, with SSIM over 3x3 windows (reflection padded) and alpha = 0.85. The right
image warped by the left disparity reconstructs the left one, so a lower error means a
disparity that agrees better with the images. Used by the self-supervised losses
(training.self_supervised), by the phase-2 guard (engine) and by adapt's photometric score.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from orstereo_ros.model.warp import warp_by_disparity

SSIM_ALPHA = 0.85
_C1 = 0.01 ** 2
_C2 = 0.03 ** 2

__all__ = ['SSIM_ALPHA', 'photometric_error', 'reconstruction_error', 'ssim_dissimilarity']


def _pool3(x: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode='reflect'), 3, stride=1)


def ssim_dissimilarity(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(B,C,H,W) images in [0, 1] -> (B,C,H,W) (1 - SSIM) / 2 in [0, 1], 3x3 windows.

    Computed in float32 whatever the input precision (the squares of fp16 values lose the
    small variances SSIM compares)."""
    x, y = x.float(), y.float()
    mu_x, mu_y = _pool3(x), _pool3(y)
    sigma_x = _pool3(x * x) - mu_x ** 2
    sigma_y = _pool3(y * y) - mu_y ** 2
    sigma_xy = _pool3(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + _C1) * (2 * sigma_xy + _C2)
    den = (mu_x ** 2 + mu_y ** 2 + _C1) * (sigma_x + sigma_y + _C2)
    return ((1 - num / den) / 2).clamp(0.0, 1.0)


def photometric_error(target: torch.Tensor, reconstruction: torch.Tensor,
                      alpha: float = SSIM_ALPHA) -> torch.Tensor:
    """(B,3,H,W) images -> (B,1,H,W) per-pixel error alpha x SSIM term + (1 - alpha) x L1."""
    l1 = (target.float() - reconstruction.float()).abs().mean(dim=1, keepdim=True)
    if alpha == 0:
        return l1
    ssim = ssim_dissimilarity(target, reconstruction).mean(dim=1, keepdim=True)
    return alpha * ssim + (1 - alpha) * l1


def reconstruction_error(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor,
                         alpha: float = SSIM_ALPHA) -> tuple[torch.Tensor, torch.Tensor]:
    """The left image reconstructed from the right one by `disparity` (B,1,H,W, level-0 px):
    (per-pixel photometric_error (B,1,H,W), in-view mask (B,1,H,W) float, 1 where the match
    falls inside the right image)."""
    warped, in_view = warp_by_disparity(right, disparity)
    return photometric_error(left, warped, alpha), in_view
