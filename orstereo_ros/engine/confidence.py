"""Per-pixel confidence in [0, 1] from what a stereo pipeline knows (numpy; no ROS, no torch).

Each cue maps to a factor in [0, 1]; the confidence is their product, so any one cue can veto
a pixel:

- occlusion probability p: 1 - p (an occluded pixel has no match to be sure of);
- a left-right disparity difference e (px): exp(-(e / scale)^2);
- the size u (px) of the last recurrent update: exp(-u / scale) (a converged RRU moves little);
- a photometric residual r (intensity in [0, 1], window mean): exp(-r / scale);
- SGBM's uniqueness: 1 where the match stays unique at a strict ratio, a lower value where it
  is unique only at the configured one, lower still where SGBM had no match (filled).
"""

from __future__ import annotations

import numpy as np

from orstereo_ros.engine.result import StereoResult

__all__ = ['ConfidenceScales', 'combine', 'confidence_of', 'lr_factor', 'photometric_factor',
           'update_factor']

EPS = 1e-6


class ConfidenceScales:
    """Scales of the cue factors (px for disparities, [0, 1] intensity for residuals)."""

    lr_px = 1.0
    update_px = 0.25
    photometric = 0.04


def lr_factor(difference: np.ndarray, scale: float = ConfidenceScales.lr_px) -> np.ndarray:
    """Left-right difference (px, NaN = unknown -> 0.5) -> factor in [0, 1]."""
    e = np.asarray(difference, np.float32)
    out = np.exp(-np.square(np.nan_to_num(e, nan=0.0) / scale))
    return np.where(np.isnan(e), np.float32(0.5), out).astype(np.float32)


def update_factor(update: np.ndarray, scale: float = ConfidenceScales.update_px) -> np.ndarray:
    """|last RRU update| (px) -> factor in [0, 1]."""
    return np.exp(-np.abs(np.asarray(update, np.float32)) / scale).astype(np.float32)


def photometric_factor(residual: np.ndarray, scale: float = ConfidenceScales.photometric
                       ) -> np.ndarray:
    """Window-mean |left - warped right| (intensity in [0, 1]) -> factor in [0, 1]."""
    return np.exp(-np.abs(np.asarray(residual, np.float32)) / scale).astype(np.float32)


def combine(*factors: np.ndarray | None) -> np.ndarray:
    """Product of the given factors (None skipped), each clipped to [0, 1], NaN -> 0."""
    present = [np.clip(np.nan_to_num(np.asarray(f, np.float32), nan=0.0), 0.0, 1.0)
               for f in factors if f is not None]
    if not present:
        raise ValueError('combine: no factor given')
    out = present[0].copy()
    for f in present[1:]:
        out *= f
    return np.clip(np.nan_to_num(out, nan=0.0), 0.0, 1.0).astype(np.float32)


def confidence_of(result: StereoResult) -> np.ndarray:
    """The result's confidence, or 1 - occlusion for a backend that gives none."""
    if result.confidence is not None:
        return np.clip(np.nan_to_num(np.asarray(result.confidence, np.float32), nan=0.0),
                       0.0, 1.0)
    occ = np.nan_to_num(np.asarray(result.occlusion, np.float32), nan=1.0)
    return np.clip(1.0 - occ, 0.0, 1.0).astype(np.float32)
