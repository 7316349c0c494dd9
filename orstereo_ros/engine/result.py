"""What every stereo backend is (StereoBackend, the contract) and returns (StereoResult)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from orstereo_ros.engine.config import EngineConfig
from orstereo_ros.errors import InputError


@dataclass(frozen=True)
class Retry:
    """A setting the backend changed itself to finish a frame, e.g. patch_batch halved after
    CUDA out-of-memory (the backend's config holds the new value from then on)."""

    reason: str  # 'out_of_memory'
    setting: str
    previous: Any
    value: Any
    message: str


@dataclass
class StereoResult:
    """Output of one stereo inference.

    Attributes:
        disparity: (H, W) float32, full-resolution left-image pixels, positive,
            x_right = x_left - d. Dense: every pixel holds an estimate.
        occlusion: (H, W) float32 probability in [0, 1] that the left pixel is
            occluded (or out of view) in the right image.
        timings: seconds per stage, e.g. {'phase1': .., 'phase2': .., 'total': ..}.
        confidence: (H, W) float32 in [0, 1], higher = the disparity is more likely right
            (engine.confidence); None from a backend that computes none (then
            confidence.confidence_of uses 1 - occlusion).
        retries: what the backend changed and ran again to produce this result, in order.
        phase2_tiles: (tiles refined, tiles) of phase 2 (fewer with phase2_tiles adaptive);
            None where there was no phase 2 (sgbm, orstereo_phase1, inputs no wider than
            phase1_width).
    """

    disparity: np.ndarray
    occlusion: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    confidence: np.ndarray | None = None
    retries: tuple[Retry, ...] = ()
    phase2_tiles: tuple[int, int] | None = None


class StereoBackend(Protocol):
    """What every backend is: callers use these members only (no probing for others).

    Attributes:
        name: its name in BACKENDS.
        config: its settings now (after configure, and after changes it made itself, which
            StereoResult.retries report).
        device: where it runs; str() of it is shown ('cpu', 'cuda:0', 'cpu (OpenCV)').
        runtime: what computes it, shown on /diagnostics: 'torch (cpu)', 'onnxruntime
            (CUDAExecutionProvider)', 'OpenCV 5.1.0'.
    """

    name: str
    config: EngineConfig
    runtime: str

    @property
    def device(self) -> object: ...

    def configure(self, **changes: Any) -> None:
        """Apply live EngineConfig changes for the next frame (EngineConfig.reconfigure)."""
        ...

    def infer(self, left: np.ndarray, right: np.ndarray) -> StereoResult:
        """Estimate disparity and occlusion for a rectified pair.

        Args:
            left, right: (H, W) or (H, W, 3) RGB images, uint8, uint16 or float
                (floats in [0, 1]); same size.
        Raises:
            InputError: a pair that cannot be used.
            OutOfMemory: the device ran out of memory at the smallest patch_batch.
        """
        ...


def check_pair(left: np.ndarray, right: np.ndarray) -> None:
    """Raise InputError unless left/right are a usable image pair of one size."""
    for name, img in (('left', left), ('right', right)):
        if not isinstance(img, np.ndarray):
            raise InputError(f'{name} image: expected a numpy array, got {type(img).__name__}')
        if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3, 4)):
            raise InputError(f'{name} image: expected (H, W) or (H, W, 1|3|4), got {img.shape}')
        if img.shape[0] < 2 or img.shape[1] < 2:
            raise InputError(f'{name} image: too small, got {img.shape}')
        if img.dtype.kind == 'f' and not np.isfinite(img).all():
            raise InputError(f'{name} image: contains NaN or inf')
    if left.shape[:2] != right.shape[:2]:
        raise InputError(
            f'left and right images differ in size: left {left.shape[:2]}, right {right.shape[:2]}')


def to_gray_u8(img: np.ndarray) -> np.ndarray:
    """(H, W[, C]) uint8/uint16/float image -> (H, W) uint8 grey (RGB order assumed)."""
    return (to_rgb_float(img).mean(axis=2) * 255.0 + 0.5).astype(np.uint8) if img.ndim == 3 \
        else (to_float01(img) * 255.0 + 0.5).astype(np.uint8)


def to_float01(img: np.ndarray) -> np.ndarray:
    """Any supported dtype -> float32 in [0, 1], same shape."""
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 65535.0
    if img.dtype.kind == 'f':
        return np.clip(img.astype(np.float32), 0.0, 1.0)
    raise InputError(f'unsupported image dtype {img.dtype}; expected uint8, uint16 or float')


def to_rgb_float(img: np.ndarray) -> np.ndarray:
    """(H, W[, 1|3|4]) image -> (H, W, 3) float32 RGB in [0, 1] (alpha dropped)."""
    f = to_float01(img)
    if f.ndim == 2:
        return np.repeat(f[:, :, None], 3, axis=2)
    if f.shape[2] == 1:
        return np.repeat(f, 3, axis=2)
    return f[:, :, :3]
