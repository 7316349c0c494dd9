"""Photometric augmentation of a rendered pair: shared colour changes and left/right differences."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PhotometricConfig:
    """Ranges of the photometric effects (each sampled uniformly per pair / per view).

    Shared by both views: gamma, per-channel gain (colour), brightness and contrast.
    Per view (the left/right differences): gain, gamma, Gaussian noise, blur, JPEG artefacts.
    """

    gamma: tuple[float, float] = (0.7, 1.4)
    channel_gain: tuple[float, float] = (0.8, 1.2)
    brightness: tuple[float, float] = (-0.08, 0.08)
    contrast: tuple[float, float] = (0.75, 1.25)
    view_gain: tuple[float, float] = (0.9, 1.1)
    view_gamma: tuple[float, float] = (0.92, 1.08)
    noise_sigma: tuple[float, float] = (0.0, 0.02)  # in [0, 1] intensity units
    blur_probability: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.2)  # px at a 256-px reference size
    jpeg_probability: float = 0.3
    jpeg_quality: tuple[int, int] = (35, 95)


# Photometric differences of a well-calibrated rig (matched exposure, little noise or
# compression): what the real evaluation pairs look like, and what the refine fine-tune sees.
MILD_PHOTOMETRIC = PhotometricConfig(
    gamma=(0.85, 1.2), channel_gain=(0.9, 1.1), brightness=(-0.04, 0.04), contrast=(0.85, 1.15),
    view_gain=(0.97, 1.03), view_gamma=(0.98, 1.02), noise_sigma=(0.0, 0.008),
    blur_probability=0.15, blur_sigma=(0.3, 0.8), jpeg_probability=0.15, jpeg_quality=(70, 95))

PHOTOMETRIC_PRESETS: dict[str, PhotometricConfig | None] = {
    'full': PhotometricConfig(), 'mild': MILD_PHOTOMETRIC, 'none': None}


def _u(rng: np.random.Generator, lohi: tuple[float, float], size: int | None = None):
    return rng.uniform(lohi[0], lohi[1], size)


def to_uint8(img: np.ndarray) -> np.ndarray:
    """(H, W, 3) float in [0, 1] -> uint8, rounded and clipped."""
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def augment_pair(left: np.ndarray, right: np.ndarray, rng: np.random.Generator,
                 config: PhotometricConfig, size_factor: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Apply shared and per-view photometric effects.

    Args:
        left, right: (H, W, 3) float32 RGB in [0, 1].
        size_factor: image size relative to a 256-px reference (scales the blur).

    Returns:
        left, right: (H, W, 3) uint8 RGB.
    """
    c = config
    gamma = float(_u(rng, c.gamma))
    gain = _u(rng, c.channel_gain, 3).astype(np.float32)
    bright = float(_u(rng, c.brightness))
    contrast = float(_u(rng, c.contrast))
    out = []
    for img in (left, right):
        x = np.clip(img, 0.0, 1.0) ** (gamma * float(_u(rng, c.view_gamma)))
        x = x * (gain * float(_u(rng, c.view_gain)))[None, None, :]
        x = (x - 0.5) * contrast + 0.5 + bright
        if rng.random() < c.blur_probability:
            sigma = float(_u(rng, c.blur_sigma)) * max(size_factor, 1.0) ** 0.5
            x = cv2.GaussianBlur(x.astype(np.float32), (0, 0), sigma)
        sigma_n = float(_u(rng, c.noise_sigma))
        if sigma_n > 0:
            x = x + rng.normal(0.0, sigma_n, x.shape).astype(np.float32)
        u8 = to_uint8(x)
        if rng.random() < c.jpeg_probability:
            quality = int(rng.integers(c.jpeg_quality[0], c.jpeg_quality[1] + 1))
            bgr = np.ascontiguousarray(u8[:, :, ::-1])
            ok, buf = cv2.imencode('.jpg', bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
            if ok:
                u8 = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])
        out.append(u8)
    return out[0], out[1]
