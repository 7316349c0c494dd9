"""Rectified stereo camera model from two CameraInfo-like inputs; disparity -> depth and points.

No ROS import: the CameraInfo arguments are duck-typed (`.k`, `.p`, `.d`, `.width`, `.height`,
`.header.frame_id`), so plain objects, rclpy messages and decoded bag messages all work.

Conventions (the engine's): disparity `d` is in left-image pixels, positive, and
`x_right = x_left - d` (the raw pixel difference, *not* the offset-adjusted value that
stereo_msgs/DisparityImage stores). Points are in the left optical frame (X right, Y down,
Z forward), in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from orstereo_ros.errors import InputError

__all__ = ['MiddleburyCalib', 'StereoGeometry', 'read_middlebury_calib', 'valid_disparity']

# Tolerances for "the pair is rectified": equal fy (relative) and equal cy (pixels).
_FY_RTOL = 1e-6
_CY_ATOL = 1e-3


def valid_disparity(disparity: np.ndarray, offset: float = 0.0, *,
                    adjusted: np.ndarray | None = None) -> np.ndarray:
    """Where a raw disparity d (px) is usable, the one rule of the package: d finite, d > 0 (a
    match) and d - offset > 0 (in front of the cameras; offset = cx_l - cx_r).

    adjusted: d - offset (float32) when the caller has it already, which saves a pass.
    """
    d = np.asarray(disparity)
    with np.errstate(invalid='ignore', over='ignore'):
        if adjusted is None:
            adjusted = d.astype(np.float32) - np.float32(offset)
        valid = d > 0  # False for NaN
        valid &= adjusted > 0
        valid &= adjusted < np.inf  # d = +inf
    return valid


def _matrix(info: Any, field: str, shape: tuple[int, int], side: str) -> np.ndarray:
    values = np.asarray(getattr(info, field), dtype=np.float64).ravel()
    n = shape[0] * shape[1]
    if values.size != n:
        msg = f'{side} camera_info.{field}: expected {n} values, got {values.size}'
        raise InputError(msg)
    if not np.isfinite(values).all():
        raise InputError(f'{side} camera_info.{field}: contains NaN or inf: {values.tolist()}')
    return values.reshape(shape)


def _frame_id(info: Any) -> str:
    header = getattr(info, 'header', None)
    return str(getattr(header, 'frame_id', '') or '')


@dataclass(frozen=True)
class StereoGeometry:
    """A rectified stereo pair (pinhole, no distortion after rectification).

    Attributes:
        fx, fy: left focal lengths (px), from the left projection matrix P.
        cx, cy: left principal point (px).
        cx_right: right principal point x (px); differs from cx for verged set-ups
            (Middlebury's `doffs` = cx_right - cx).
        baseline: metres, positive (right camera to the right of the left one):
            `-P_r[0,3] / P_r[0,0]`.
        width, height: image size (px) both cameras share.
        fx_right: right focal length P_r[0,0] (DisparityImage `f`); defaults to fx.
        frame_id: the left optical frame, '' when unknown.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    cx_right: float
    baseline: float
    width: int
    height: int
    fx_right: float | None = None
    frame_id: str = ''

    def __post_init__(self) -> None:
        if self.fx_right is None:
            object.__setattr__(self, 'fx_right', self.fx)
        for name in ('fx', 'fy', 'fx_right'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f'{name} must be a positive finite focal length, got {value}')
        for name in ('cx', 'cy', 'cx_right'):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise InputError(f'{name} must be finite, got {value}')
        if not (math.isfinite(self.baseline) and self.baseline > 0):
            msg = f'baseline must be positive (metres), got {self.baseline}'
            raise InputError(msg)
        if self.width <= 0 or self.height <= 0:
            raise InputError(f'image size must be positive, got {self.width}x{self.height}')

    # -- construction ---------------------------------------------------------------------

    @classmethod
    def from_camera_info(cls, left_info: Any, right_info: Any) -> StereoGeometry:
        """Build from the left and right CameraInfo of a rectified pair (uses P, as
        image_geometry.StereoCameraModel does).

        Raises:
            InputError: sizes differ; P missing/zero; fy or cy differ (not rectified);
                P_r[0,3] zero (no baseline) or positive (wrong sign: right camera on the left).
        """
        p_l = _matrix(left_info, 'p', (3, 4), 'left')
        p_r = _matrix(right_info, 'p', (3, 4), 'right')
        size_l = (int(left_info.width), int(left_info.height))
        size_r = (int(right_info.width), int(right_info.height))
        if size_l != size_r:
            msg = (f'left and right camera_info sizes differ: left {size_l[0]}x{size_l[1]}, '
                   f'right {size_r[0]}x{size_r[1]}')
            raise InputError(msg)
        for side, p in (('left', p_l), ('right', p_r)):
            if p[0, 0] <= 0 or p[1, 1] <= 0:
                msg = (f'{side} camera_info.p: focal lengths must be positive (is the camera '
                       f'calibrated?), got P[0]={p[0, 0]}, P[5]={p[1, 1]}')
                raise InputError(msg)
        if not math.isclose(p_l[1, 1], p_r[1, 1], rel_tol=_FY_RTOL):
            msg = (f'pair is not rectified: fy differs, left P[5]={p_l[1, 1]}, '
                   f'right P[5]={p_r[1, 1]}')
            raise InputError(msg)
        if abs(p_l[1, 2] - p_r[1, 2]) > _CY_ATOL:
            msg = (f'pair is not rectified: cy differs, left P[6]={p_l[1, 2]}, '
                   f'right P[6]={p_r[1, 2]}')
            raise InputError(msg)
        tx = p_r[0, 3]
        if tx == 0:
            raise InputError('right camera_info.p: P[3] is 0, i.e. zero baseline; expected '
                             '-fx * baseline < 0 for the right camera of a rectified pair')
        if tx > 0:
            msg = (f'right camera_info.p: P[3]={tx} has the wrong sign; expected '
                   f'-fx * baseline < 0 (are left and right swapped?)')
            raise InputError(msg)
        return cls(fx=float(p_l[0, 0]), fy=float(p_l[1, 1]), cx=float(p_l[0, 2]),
                   cy=float(p_l[1, 2]), cx_right=float(p_r[0, 2]),
                   baseline=float(-tx / p_r[0, 0]), width=size_l[0], height=size_l[1],
                   fx_right=float(p_r[0, 0]), frame_id=_frame_id(left_info))

    @classmethod
    def from_middlebury(cls, calib: MiddleburyCalib, frame_id: str = '') -> StereoGeometry:
        """Build from a parsed Middlebury calib.txt (baseline mm -> m)."""
        k0, k1 = calib.cam0, calib.cam1
        return cls(fx=float(k0[0, 0]), fy=float(k0[1, 1]), cx=float(k0[0, 2]),
                   cy=float(k0[1, 2]), cx_right=float(k1[0, 2]),
                   baseline=calib.baseline_mm / 1000.0, width=calib.width,
                   height=calib.height, fx_right=float(k1[0, 0]), frame_id=frame_id)

    # -- derived quantities ---------------------------------------------------------------

    @property
    def disparity_offset(self) -> float:
        """cx_left - cx_right (px): DisparityImage stores d - disparity_offset."""
        return self.cx - self.cx_right

    @property
    def Q(self) -> np.ndarray:  # noqa: N802  (the standard name of the matrix)
        """(4, 4) float64 reprojection matrix, as image_geometry's C++ `updateQ`.

        `[X Y Z W]^T = Q [u v d 1]^T` with the raw disparity d (x_l - x_r); the point is
        (X, Y, Z) / W. Includes the (cx - cx_right) term that the Python image_geometry omits.
        """
        tx = -self.baseline
        fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
        return np.array([
            [fy * tx, 0.0, 0.0, -fy * cx * tx],
            [0.0, fx * tx, 0.0, -fx * cy * tx],
            [0.0, 0.0, 0.0, fx * fy * tx],
            [0.0, 0.0, -fy, fy * (cx - self.cx_right)],
        ])

    def check_image_size(self, height: int, width: int) -> None:
        """Raise InputError unless (height, width) is the calibrated image size."""
        if (int(height), int(width)) != (self.height, self.width):
            msg = (f'image size {width}x{height} does not match the camera_info size '
                   f'{self.width}x{self.height}')
            raise InputError(msg)

    def _check_disparity(self, disparity: np.ndarray) -> np.ndarray:
        disp = np.asarray(disparity)
        if disp.ndim != 2:
            raise InputError(f'disparity: expected an (H, W) array, got shape {disp.shape}')
        if disp.dtype.kind != 'f':
            raise InputError(f'disparity: expected a float array, got dtype {disp.dtype}')
        self.check_image_size(*disp.shape)
        return disp

    def depth_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """Depth Z (m) = fx * baseline / (d - disparity_offset).

        Args:
            disparity: (H, W) float, raw disparity (px).
        Returns:
            (H, W) float32 depth in metres. NaN where the disparity is invalid: not finite,
            d <= 0 (no match), or d - disparity_offset <= 0 (at or beyond infinity).
        """
        disp = self._check_disparity(disparity)
        adjusted = disp.astype(np.float32) - np.float32(self.disparity_offset)
        valid = valid_disparity(disp, adjusted=adjusted)
        depth = np.full(disp.shape, np.nan, dtype=np.float32)
        np.divide(np.float32(self.fx * self.baseline), adjusted, out=depth, where=valid)
        return depth

    def points_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 points (m) in the left optical frame; NaN where invalid
        (same rule as depth_from_disparity). Equal to Q applied per pixel."""
        disp = self._check_disparity(disparity)
        depth = self.depth_from_disparity(disp)
        u = (np.arange(self.width, dtype=np.float32) - np.float32(self.cx)) / np.float32(self.fx)
        v = (np.arange(self.height, dtype=np.float32) - np.float32(self.cy)) / np.float32(self.fy)
        points = np.empty((self.height, self.width, 3), dtype=np.float32)
        np.multiply(depth, u[None, :], out=points[..., 0])
        np.multiply(depth, v[:, None], out=points[..., 1])
        points[..., 2] = depth
        return points


@dataclass(frozen=True)
class MiddleburyCalib:
    """A Middlebury (2014 / MiddEval3) calib.txt: intrinsics in px, baseline in mm."""

    cam0: np.ndarray
    cam1: np.ndarray
    doffs: float
    baseline_mm: float
    width: int
    height: int
    ndisp: int


def _parse_matrix(text: str, key: str, path: Path) -> np.ndarray:
    try:
        rows = [[float(x) for x in row.split()] for row in text.strip().strip('[]').split(';')]
        mat = np.array(rows, dtype=np.float64)
    except ValueError as err:
        raise InputError(f'{path}: {key} is not a 3x3 matrix: {text!r}') from err
    if mat.shape != (3, 3):
        raise InputError(f'{path}: {key} expected a 3x3 matrix, got shape {mat.shape}')
    return mat


def read_middlebury_calib(path: str | Path) -> MiddleburyCalib:
    """Parse a Middlebury calib.txt (`cam0=[f 0 cx; 0 f cy; 0 0 1]`, `baseline=` mm, ...)."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise InputError(f'cannot read Middlebury calibration {path}: {err}') from err
    values = {k.strip(): v.strip() for k, v in (ln.split('=', 1) for ln in lines if '=' in ln)}
    missing = [k for k in ('cam0', 'cam1', 'baseline', 'width', 'height') if k not in values]
    if missing:
        raise InputError(f'{path}: missing keys {missing}')
    cam0 = _parse_matrix(values['cam0'], 'cam0', path)
    cam1 = _parse_matrix(values['cam1'], 'cam1', path)
    try:
        return MiddleburyCalib(
            cam0=cam0, cam1=cam1, doffs=float(values.get('doffs', 0.0)),
            baseline_mm=float(values['baseline']),
            width=int(values['width']), height=int(values['height']),
            ndisp=int(values.get('ndisp', 0)))
    except ValueError as err:
        raise InputError(f'{path}: bad number: {err}') from err
