"""Occlusion labels from left and right ground-truth disparity (DESIGN.md §2 rule).

A left pixel x0 with disparity d lands on the right pixel x1 = round(x0 - d) of the same row.
- out of view: x1 < 0 or x1 >= W. **Out-of-view pixels count as occluded** (they have no
  match in the right image, which is what the network's occlusion head must flag); the
  separate `out_of_view_mask` lets a loss treat them apart.
- claim rule: when several left pixels land on one right pixel, those whose disparity is
  smaller than the largest claimant's by more than `claim_tolerance` (1 px) are occluded.
- right-GT rule: a left pixel whose right-view GT disparity at x1 exceeds d by more than
  `right_tolerance` (1.5 px) is occluded (something nearer covers that right pixel).
Pixels without a finite positive-or-zero left disparity are never labelled occluded.
"""

from __future__ import annotations

import numpy as np

from orstereo_ros.errors import InputError


def _check(disp: np.ndarray, name: str) -> None:
    if not isinstance(disp, np.ndarray) or disp.ndim != 2:
        shape = getattr(disp, 'shape', None)
        raise InputError(f'{name}: expected an (H, W) disparity array, got shape {shape}')


def _landing(disp_left: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-view column x1 (int64), in-view mask and finite-GT mask for each left pixel."""
    h, w = disp_left.shape
    finite = np.isfinite(disp_left)
    d = np.where(finite, disp_left, 0.0)
    x1 = np.rint(np.arange(w, dtype=np.float64)[None, :] - d).astype(np.int64)
    in_view = (x1 >= 0) & (x1 < w)
    return x1, in_view & finite, finite


def out_of_view_mask(disp_left: np.ndarray) -> np.ndarray:
    """(H, W) bool: left pixels whose match round(x - d) falls outside the right image."""
    _check(disp_left, 'disp_left')
    _, in_view, finite = _landing(disp_left)
    return finite & ~in_view


def occlusion_from_disparities(
    disp_left: np.ndarray,
    disp_right: np.ndarray | None = None,
    claim_tolerance: float = 1.0,
    right_tolerance: float = 1.5,
) -> np.ndarray:
    """Label left pixels occluded in the right view.

    Args:
        disp_left: (H, W) float, left-view disparity in px, x_right = x_left - d; non-finite
            values mean no GT.
        disp_right: (H, W) float right-view disparity (same convention), or None to use the
            claim rule alone. Non-finite values are ignored.
        claim_tolerance: px margin of the claim rule.
        right_tolerance: px margin of the right-GT rule.

    Returns:
        (H, W) bool, True = occluded in the right view or out of view.
    """
    _check(disp_left, 'disp_left')
    h, w = disp_left.shape
    x1, in_view, finite = _landing(disp_left)
    d = np.where(finite, disp_left, -np.inf).astype(np.float64)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    flat = rows * w + np.clip(x1, 0, w - 1)
    best = np.full(h * w, -np.inf)
    np.maximum.at(best, flat[in_view], d[in_view])
    occluded = in_view & (best[flat] > d + claim_tolerance)
    if disp_right is not None:
        _check(disp_right, 'disp_right')
        if disp_right.shape != disp_left.shape:
            msg = f'disp_right shape {disp_right.shape} differs from disp_left {disp_left.shape}'
            raise InputError(msg)
        dr = disp_right.reshape(-1)[flat]
        occluded |= in_view & np.isfinite(dr) & (dr > d + right_tolerance)
    return occluded | (finite & ~in_view)
