"""Pictures of disparity, error and occlusion maps (RGB uint8 arrays, PNG writing)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from orstereo_ros.errors import InputError

# KITTI devkit error colours: |err| upper bounds (px) and RGB, log-spaced from blue to red.
ERROR_BINS: tuple[tuple[float, tuple[int, int, int]], ...] = (
    (0.1875, (49, 54, 149)), (0.375, (69, 117, 180)), (0.75, (116, 173, 209)),
    (1.5, (171, 217, 233)), (3.0, (224, 243, 248)), (6.0, (254, 224, 144)),
    (12.0, (253, 174, 97)), (24.0, (244, 109, 67)), (48.0, (215, 48, 39)),
    (float('inf'), (165, 0, 38)),
)


def colorize_disparity(disp: np.ndarray, vmin: float | None = None,
                       vmax: float | None = None) -> np.ndarray:
    """(H, W) float px -> (H, W, 3) uint8 RGB with the turbo colormap (near = red).

    vmin / vmax fix the range (default: finite min / max). Non-finite pixels are black.
    """
    if disp.ndim != 2:
        raise InputError(f'disparity must be (H, W), got {disp.shape}')
    finite = np.isfinite(disp)
    lo = float(np.min(disp[finite])) if vmin is None and finite.any() else float(vmin or 0.0)
    hi = float(np.max(disp[finite])) if vmax is None and finite.any() else float(vmax or 1.0)
    t = np.clip((np.where(finite, disp, lo) - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    bgr = cv2.applyColorMap((t * 255.0 + 0.5).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = bgr[:, :, ::-1].copy()
    rgb[~finite] = 0
    return rgb


def error_map(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray,
              legend: bool = True) -> np.ndarray:
    """KITTI-style |pred - gt| picture: (H, W, 3) uint8 RGB, log colour bins, black = no GT.

    With legend, a strip of the bins (upper bound in px) is drawn along the bottom.
    """
    if pred.shape != gt.shape or valid.shape != gt.shape:
        raise InputError(f'shape mismatch: pred {pred.shape}, gt {gt.shape}, valid {valid.shape}')
    err = np.abs(np.where(valid, pred, 0.0) - np.where(valid, gt, 0.0))
    out = np.zeros(gt.shape + (3,), np.uint8)
    lower = 0.0
    for upper, colour in ERROR_BINS:
        out[valid & (err >= lower) & (err < upper)] = colour
        lower = upper
    if legend:
        _draw_legend(out)
    return out


def _draw_legend(img: np.ndarray) -> None:
    h, w = img.shape[:2]
    cell_w = max(1, w // len(ERROR_BINS))
    cell_h = max(8, min(h // 12, 24))
    y0 = h - cell_h
    if y0 < 0:
        return
    for i, (upper, colour) in enumerate(ERROR_BINS):
        x0 = i * cell_w
        img[y0:h, x0:x0 + cell_w] = colour
        label = '>48' if upper == float('inf') else f'{upper:g}'
        scale = cell_h / 40.0
        cv2.putText(img, label, (x0 + 2, h - cell_h // 4), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (0, 0, 0), 1, cv2.LINE_AA)


def occlusion_image(occlusion: np.ndarray, gt_occluded: np.ndarray | None = None) -> np.ndarray:
    """Occlusion probability (H, W) in [0, 1] -> (H, W, 3) uint8 RGB, white = occluded.

    With gt_occluded (bool), a comparison: green = both, red = predicted only,
    blue = missed (GT only), grey shading = probability elsewhere.
    """
    p = np.clip(np.nan_to_num(occlusion.astype(np.float32)), 0.0, 1.0)
    grey = (p * 255.0 + 0.5).astype(np.uint8)
    out = np.repeat(grey[:, :, None], 3, axis=2)
    if gt_occluded is not None:
        if gt_occluded.shape != occlusion.shape:
            msg = f'shape mismatch: occlusion {occlusion.shape}, gt {gt_occluded.shape}'
            raise InputError(msg)
        pred = p >= 0.5
        out[pred & gt_occluded] = (0, 200, 0)
        out[pred & ~gt_occluded] = (220, 0, 0)
        out[~pred & gt_occluded] = (0, 80, 255)
    return out


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB (or (H, W) grey) image as PNG, creating parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = rgb[:, :, ::-1] if rgb.ndim == 3 else rgb
    try:
        ok = cv2.imwrite(str(path), np.ascontiguousarray(img))
    except cv2.error as err:
        raise InputError(f'cannot write PNG {path}: {err}') from err
    if not ok:
        raise InputError(f'cannot write PNG {path}')
