"""Disparity and occlusion metrics; every mask is explicit.

All functions take (H, W) float disparities in px; masks are (H, W) bool. A metric over an
empty mask is NaN (there is nothing to measure), never 0.
"""

from __future__ import annotations

import numpy as np

from orstereo_ros.errors import InputError

BAD_THRESHOLDS: tuple[float, ...] = (1.0, 2.0, 3.0)


def _abs_error(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> np.ndarray:
    if pred.shape != gt.shape or mask.shape != gt.shape:
        msg = f'shape mismatch: pred {pred.shape}, gt {gt.shape}, mask {mask.shape}'
        raise InputError(msg)
    m = mask & np.isfinite(gt) & np.isfinite(pred)
    return np.abs(pred[m].astype(np.float64) - gt[m].astype(np.float64))


def epe(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """Mean absolute disparity error (px) over mask (non-finite GT excluded)."""
    err = _abs_error(pred, gt, mask)
    return float(err.mean()) if err.size else float('nan')


def bad_n(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, threshold: float) -> float:
    """Percentage (0..100) of masked pixels with |pred - gt| > threshold px."""
    err = _abs_error(pred, gt, mask)
    return float((err > threshold).mean() * 100.0) if err.size else float('nan')


def occlusion_iou(pred_occluded: np.ndarray, gt_occluded: np.ndarray,
                  mask: np.ndarray | None = None) -> float:
    """Intersection over union of the occluded class (bool maps) within mask (default all).

    NaN when neither map has an occluded pixel in the mask.
    """
    if pred_occluded.shape != gt_occluded.shape:
        msg = f'shape mismatch: pred {pred_occluded.shape}, gt {gt_occluded.shape}'
        raise InputError(msg)
    m = np.ones(gt_occluded.shape, bool) if mask is None else mask
    p, g = pred_occluded & m, gt_occluded & m
    union = np.count_nonzero(p | g)
    return float(np.count_nonzero(p & g) / union) if union else float('nan')


def disparity_metrics(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray,
                      nonocc: np.ndarray | None) -> dict[str, float]:
    """EPE and bad-1/2/3 (%) on non-occluded GT pixels ('_noc') and all GT pixels ('_all').

    Args:
        pred: (H, W) float32 predicted left disparity, px.
        gt: (H, W) float32 GT, px (non-finite = unknown).
        valid: (H, W) bool, GT known.
        nonocc: (H, W) bool non-occluded pixels, or None: then '_noc' uses all valid pixels.

    Returns:
        {'epe_noc', 'bad1_noc', 'bad2_noc', 'bad3_noc', 'epe_all', 'bad1_all', 'bad2_all',
        'bad3_all'}.
    """
    out: dict[str, float] = {}
    masks = {'noc': valid if nonocc is None else valid & nonocc, 'all': valid}
    for suffix, mask in masks.items():
        out[f'epe_{suffix}'] = epe(pred, gt, mask)
        for t in BAD_THRESHOLDS:
            out[f'bad{int(t)}_{suffix}'] = bad_n(pred, gt, mask, t)
    return out
