"""OpenCV SGBM (3-way): the matcher (SgbmBackend, also the learned engine's initializer and
training's) and the 'sgbm' backend behind the StereoBackend contract (SgbmEngine): baseline and
weight-free fallback."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from orstereo_ros.engine.confidence import combine, lr_factor
from orstereo_ros.engine.config import EngineConfig
from orstereo_ros.engine.result import StereoResult, check_pair, to_gray_u8
from orstereo_ros.errors import ConfigError


@dataclass(frozen=True)
class SgbmConfig:
    """SGBM settings. `max_disparity` is rounded up to a multiple of 16."""

    max_disparity: int = 256
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    lr_tolerance: float = 1.0  # px; left-right check threshold for occlusion
    # Confidence: a second left match at this stricter uniqueness ratio (e.g. 30) grades
    # uniqueness; it costs a third SGBM match (about 1.65x the time), so 0 (skip it: every
    # left-right consistent match counts as unique) is the default.
    strict_uniqueness_ratio: int = 0

    def __post_init__(self) -> None:
        if self.max_disparity < 1:
            raise ConfigError(f'max_disparity must be >= 1, got {self.max_disparity}')
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ConfigError(f'block_size must be odd and >= 1, got {self.block_size}')


def fill_holes_rowwise(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid pixels with the smaller of the nearest valid values left and right on
    the row (background fill, the usual choice for occlusions). Rows with no valid pixel
    get the image's median valid disparity (or 0)."""
    h, w = disp.shape
    idx = np.where(valid, np.arange(w)[None, :], -1)
    left_idx = np.maximum.accumulate(idx, axis=1)
    idx_r = np.where(valid, np.arange(w)[None, :], w)
    right_idx = np.minimum.accumulate(idx_r[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    big = np.float32(np.inf)
    left_val = np.where(left_idx >= 0, disp[rows, np.clip(left_idx, 0, w - 1)], big)
    right_val = np.where(right_idx < w, disp[rows, np.clip(right_idx, 0, w - 1)], big)
    filled = np.minimum(left_val, right_val)
    fallback = float(np.median(disp[valid])) if valid.any() else 0.0
    filled = np.where(np.isfinite(filled), filled, fallback)
    return np.where(valid, disp, filled).astype(np.float32)


class SgbmBackend:
    """Dense SGBM disparity with occlusion from a left-right consistency check (the matcher;
    the registered backend is SgbmEngine)."""

    name = 'sgbm'

    def __init__(self, config: SgbmConfig | None = None) -> None:
        self.config = config or SgbmConfig()

    def _matcher(self, width: int, uniqueness_ratio: int | None = None) -> cv2.StereoSGBM:
        c = self.config
        ratio = c.uniqueness_ratio if uniqueness_ratio is None else uniqueness_ratio
        num = int(np.ceil(c.max_disparity / 16.0)) * 16
        # OpenCV fails (a cv2.error) unless numDisparities < the (padded) image width.
        num = min(num, max(16, (2 * width - 1) // 16 * 16))
        return cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=num, blockSize=c.block_size,
            P1=8 * c.block_size ** 2, P2=32 * c.block_size ** 2, disp12MaxDiff=-1,
            uniquenessRatio=ratio, speckleWindowSize=c.speckle_window,
            speckleRange=c.speckle_range, preFilterCap=63, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)

    @staticmethod
    def _match(matcher: cv2.StereoSGBM, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Disparity of a against b, in px. Both are padded on the left by the range first:
        OpenCV leaves the first numDisparities columns unmatched otherwise, which would read
        as a band of false occlusion; matches that land in the padding are out of view and
        the left-right check marks them."""
        pad = matcher.getNumDisparities()
        ap = cv2.copyMakeBorder(a, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        bp = cv2.copyMakeBorder(b, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        return matcher.compute(ap, bp)[:, pad:].astype(np.float32) / 16.0

    def infer(self, left: np.ndarray, right: np.ndarray) -> StereoResult:
        """See StereoBackend.infer. Occlusion is 1 where the left-right check fails; the
        confidence combines the left-right difference and uniqueness (see
        _confidence)."""
        check_pair(left, right)
        t0 = time.perf_counter()
        gl, gr = to_gray_u8(left), to_gray_u8(right)
        matcher = self._matcher(gl.shape[1])
        disp_l = self._match(matcher, gl, gr)
        # Right-view disparity: match the mirrored pair, then mirror back.
        disp_r = self._match(matcher, gr[:, ::-1].copy(), gl[:, ::-1].copy())[:, ::-1]
        t1 = time.perf_counter()
        h, w = disp_l.shape
        valid_l = disp_l >= 0
        xs = np.arange(w, dtype=np.float32)[None, :]
        xr = np.rint(xs - disp_l).astype(np.int64)
        in_view = (xr >= 0) & (xr < w)
        rows = np.arange(h)[:, None]
        dr_at = disp_r[rows, np.clip(xr, 0, w - 1)]
        # Occluded: no left match (SGBM invalid), match out of view, or a valid right-view
        # disparity that disagrees (left-right check). Unknown right values do not count.
        inconsistent = in_view & (dr_at >= 0) & (np.abs(dr_at - disp_l) > self.config.lr_tolerance)
        occluded = ~valid_l | (valid_l & ~in_view) | (valid_l & inconsistent)
        good = valid_l & in_view & ~inconsistent
        dense = fill_holes_rowwise(disp_l, good)
        lr_diff = np.where(in_view & (dr_at >= 0), np.abs(dr_at - disp_l), np.float32(np.nan))
        strict = None
        if self.config.strict_uniqueness_ratio > 0:
            strict_disp = self._match(
                self._matcher(gl.shape[1], self.config.strict_uniqueness_ratio), gl, gr)
            strict = (strict_disp >= 0) & (np.abs(strict_disp - disp_l) <= 0.5)
        confidence = self._confidence(good, lr_diff, strict)
        t2 = time.perf_counter()
        return StereoResult(
            disparity=dense, occlusion=occluded.astype(np.float32),
            timings={'match': t1 - t0, 'postprocess': t2 - t1, 'total': t2 - t0},
            confidence=confidence)

    def _confidence(self, good: np.ndarray, lr_diff: np.ndarray, strict: np.ndarray | None
                    ) -> np.ndarray:
        """Confidence in [0, 1]: a left-right consistent match scores by its left-right
        difference, x 0.6 unless it is also unique at `strict_uniqueness_ratio`; a filled
        pixel (no consistent match) scores 0.05. (Texture was tried as a further factor: on
        the real scenes it made the upper deciles worse, so it is left out.)"""
        unique = np.float32(1.0) if strict is None else np.where(strict, 1.0, 0.6)
        matched = combine(lr_factor(lr_diff, self.config.lr_tolerance), unique)
        return np.where(good, matched, np.float32(0.05)).astype(np.float32)


class SgbmEngine:
    """The 'sgbm' backend: SgbmBackend with the EngineConfig's max_disparity (its other
    settings are kept unused, so that one config serves every backend)."""

    name = 'sgbm'
    device = 'cpu (OpenCV)'
    runtime = f'OpenCV {cv2.__version__}'

    def __init__(self, config: EngineConfig | None = None) -> None:
        self.config = config or EngineConfig()
        self._matcher = SgbmBackend(SgbmConfig(max_disparity=self.config.max_disparity))

    def configure(self, **changes: Any) -> None:
        """See StereoBackend.configure."""
        self.config = self.config.reconfigure(**changes)
        if self._matcher.config.max_disparity != self.config.max_disparity:
            self._matcher = SgbmBackend(SgbmConfig(max_disparity=self.config.max_disparity))

    def infer(self, left: np.ndarray, right: np.ndarray) -> StereoResult:
        """See SgbmBackend.infer."""
        return self._matcher.infer(left, right)
