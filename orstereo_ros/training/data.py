"""On-the-fly training samples from the synthetic renderer, for both training modes.

Each sample carries what phase 1 needs (left, right, GT) and what the refine (phase-2-style)
mode needs: an initial disparity D_init and occlusion probability O_init, with the right
image pre-warped by D_init. D_init is one of: OpenCV SGBM on the pair (the pluggable
initializer, as phase 1 sees it), SGBM on the pair downsized by 2 or 4 and upsampled (as
phase 2 sees an SGBM phase 1), a near-GT estimate with the errors of a good matcher on a
well-textured pair (what SGBM gives on real scenes), or a degraded GT that imitates an
upsampled network estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.metrics import bad_n
from orstereo_ros.synth.photometric import PHOTOMETRIC_PRESETS
from orstereo_ros.synth.render import SCENE_PRESETS, render_pair, scene_config
from orstereo_ros.synth.textures import value_noise

VALIDATION_SEED = 900_000_000


@dataclass(frozen=True)
class SampleConfig:
    """Crop size, disparity range and the mix of initial estimates for the refine mode.

    sgbm_init_fraction of the samples start from full-resolution SGBM, sgbm_low_fraction
    from upsampled low-resolution SGBM, near_gt_fraction from a near-GT estimate with a good
    matcher's errors, the rest from a degraded GT. photometric names a preset of
    synth.photometric ('full', 'mild', 'none'); scene names a scene preset of synth.render
    ('default', or 'detail': thin wires, lattices, fine texture, strong slant). Pairs where
    full-resolution SGBM has more than max_sgbm_bad2 % bad-2 (non-occluded) are skipped: at
    20 the refinement trains only on pairs SGBM handles, as it does the real scenes, not on
    flat, untextured layers.
    """

    height: int = 256
    width: int = 320
    max_disparity: float = 160.0
    sgbm_init_fraction: float = 0.4
    sgbm_low_fraction: float = 0.3
    near_gt_fraction: float = 0.0
    photometric: str = 'full'
    max_sgbm_bad2: float = 100.0
    scene: str = 'default'

    def __post_init__(self) -> None:
        fractions = (self.sgbm_init_fraction, self.sgbm_low_fraction, self.near_gt_fraction)
        if min(fractions) < 0 or sum(fractions) > 1:
            raise ValueError('sgbm_init_fraction, sgbm_low_fraction and near_gt_fraction must '
                             f'be >= 0 and sum to <= 1, got {fractions}')
        if self.photometric not in PHOTOMETRIC_PRESETS:
            raise ValueError(f'photometric must be one of {sorted(PHOTOMETRIC_PRESETS)}, got '
                             f'{self.photometric!r}')
        if self.scene not in SCENE_PRESETS:
            raise ValueError(f'scene must be one of {sorted(SCENE_PRESETS)}, got {self.scene!r}')
        if not 0 < self.max_sgbm_bad2 <= 100:
            raise ValueError(f'max_sgbm_bad2 must be in (0, 100], got {self.max_sgbm_bad2}')


def warp_image_np(right: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """Sample right at (x - d, y) with bilinear interpolation; outside -> 0. uint8 in/out."""
    h, w = disp.shape
    map_x = np.arange(w, dtype=np.float32)[None, :] - disp.astype(np.float32)
    map_y = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
    return cv2.remap(right, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0)


def random_disc(rng: np.random.Generator, h: int, w: int, r_lo: int, r_hi: int) -> np.ndarray:
    """(h, w) bool disc at a random centre, radius drawn from [r_lo, r_hi)."""
    cy, cx, r = rng.integers(0, h), rng.integers(0, w), int(rng.integers(r_lo, r_hi))
    yy, xx = np.ogrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 < r * r


def degraded_disparity(gt: np.ndarray, occ: np.ndarray, rng: np.random.Generator
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Imitate an upsampled phase-1 estimate: blur by down/up-sampling, smooth error field,
    a few wrong blobs. Returns (D_init, O_init probability)."""
    h, w = gt.shape
    f = int(rng.choice([2, 4, 8, 16]))
    small = cv2.resize(gt, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
    d = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    amp = rng.uniform(0.0, 0.03) * max(float(gt.max()), 10.0)
    d = d + amp * (value_noise(rng, h, w, scale=rng.uniform(16, 96)) * 2 - 1)
    for _ in range(int(rng.integers(0, 4))):
        blob = random_disc(rng, h, w, 4, max(5, min(h, w) // 6))
        d = np.where(blob, d + rng.uniform(-0.15, 0.15) * max(float(gt.max()), 10.0), d)
    d = np.maximum(d, 0.0).astype(np.float32)
    o_small = cv2.resize(occ.astype(np.float32), (max(1, w // f), max(1, h // f)),
                         interpolation=cv2.INTER_AREA)
    o = cv2.resize(o_small, (w, h), interpolation=cv2.INTER_LINEAR)
    o = np.clip(o + rng.normal(0, 0.1, size=o.shape), 0, 1).astype(np.float32)
    return d, o


def near_gt_disparity(gt: np.ndarray, occ: np.ndarray, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Imitate SGBM on a well-textured pair: GT with pixel locking and sub-pixel noise,
    foreground fattened by 1-4 px at discontinuities, occlusions filled from the background,
    a few small wrong patches, 1/16 px steps. Returns (D_init, O_init probability)."""
    h, w = gt.shape
    d = np.nan_to_num(gt.astype(np.float32))
    k = int(rng.integers(1, 5))
    fat = cv2.dilate(d, np.ones((2 * k + 1, 2 * k + 1), np.uint8))
    d = np.where(fat - d > 1.0, fat, d)  # discontinuities only: slanted planes stay put
    bg = cv2.erode(d, np.ones((1, 2 * int(rng.integers(4, 16)) + 1), np.uint8))
    d = np.where(occ, bg, d)
    lock = rng.uniform(0.0, 0.5)  # sub-pixel estimates pulled towards whole pixels
    d = np.round(d) + (d - np.round(d)) * (1.0 - lock)
    d = d + rng.uniform(0.0, 0.3) * (value_noise(rng, h, w, scale=rng.uniform(4, 32)) * 2 - 1)
    d = d + rng.normal(0.0, rng.uniform(0.0, 0.15), size=d.shape)
    o = occ.astype(np.float32)
    for _ in range(int(rng.integers(0, 7))):
        blob = random_disc(rng, h, w, 2, 12)
        d = np.where(blob, d + rng.choice([-1, 1]) * rng.uniform(2.0, 20.0), d)
        if rng.random() < 0.5:
            o = np.where(blob, 1.0, o)
    d = np.round(np.maximum(d, 0.0) * 16) / 16
    o = cv2.dilate(o, np.ones((3, 3), np.uint8)) if rng.random() < 0.5 else o
    return d.astype(np.float32), o.astype(np.float32)


def sgbm_disparity(left: np.ndarray, right: np.ndarray, max_disparity: float, factor: int = 1
                   ) -> tuple[np.ndarray, np.ndarray]:
    """SGBM on the pair downsized by `factor`, upsampled back: (D_init, O_init probability)."""
    h, w = left.shape[:2]
    if factor > 1:
        size = (max(16, w // factor), max(16, h // factor))
        left, right = (cv2.resize(x, size, interpolation=cv2.INTER_AREA) for x in (left, right))
    num = max(16, int(np.ceil(max_disparity * 1.1 / factor)))  # SGBM rounds it up to 16s
    res = SgbmBackend(SgbmConfig(max_disparity=num)).infer(left, right)
    d, o = res.disparity, res.occlusion.astype(np.float32)
    if factor > 1:
        d = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR) * (w / d.shape[1])
        o = cv2.resize(o, (w, h), interpolation=cv2.INTER_LINEAR)
    return d.astype(np.float32), o


def image_tensor(x: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))).float() / 255.0


def channel_tensor(x: np.ndarray) -> torch.Tensor:
    """(H, W) array -> (1, H, W) tensor of its dtype."""
    return torch.from_numpy(np.ascontiguousarray(x))[None]


def make_sample(seed: int, cfg: SampleConfig) -> dict[str, torch.Tensor] | None:
    """Render one pair and its refine-mode inputs; tensors (C, H, W). None when the pair
    fails cfg.max_sgbm_bad2."""
    rng = np.random.default_rng(seed + 7)
    pair = render_pair(seed, cfg.height, cfg.width, cfg.max_disparity,
                       scene_config(cfg.scene, photometric=PHOTOMETRIC_PRESETS[cfg.photometric]))
    full_sgbm = None
    if cfg.max_sgbm_bad2 < 100:
        full_sgbm = sgbm_disparity(pair.left, pair.right, pair.max_disparity)
        noc = pair.valid & ~pair.occlusion
        # NaN (nothing to measure) fails too.
        if not bad_n(full_sgbm[0], pair.disp_left, noc, 2.0) <= cfg.max_sgbm_bad2:
            return None
    u = rng.random()
    if u < cfg.sgbm_init_fraction:
        d_init, o_init = full_sgbm if full_sgbm is not None else sgbm_disparity(
            pair.left, pair.right, pair.max_disparity)
    elif u < cfg.sgbm_init_fraction + cfg.sgbm_low_fraction:
        factor = int(rng.choice([2, 4]))
        d_init, o_init = sgbm_disparity(pair.left, pair.right, pair.max_disparity, factor)
    elif u < cfg.sgbm_init_fraction + cfg.sgbm_low_fraction + cfg.near_gt_fraction:
        d_init, o_init = near_gt_disparity(pair.disp_left, pair.occlusion, rng)
    else:
        d_init, o_init = degraded_disparity(pair.disp_left, pair.occlusion, rng)
    warped = warp_image_np(pair.right, d_init)

    img, chan = image_tensor, channel_tensor
    return {'left': img(pair.left), 'right': img(pair.right), 'warped': img(warped),
            'disp': chan(pair.disp_left.astype(np.float32)), 'valid': chan(pair.valid),
            'occluded': chan(pair.occlusion), 'd_init': chan(d_init.astype(np.float32)),
            'o_init': chan(o_init.astype(np.float32))}


class SyntheticStream(IterableDataset):
    """Endless stream of rendered samples; seeds never repeat across workers or resumes."""

    def __init__(self, cfg: SampleConfig, start_index: int = 0, base_seed: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.start_index = start_index
        self.base_seed = base_seed

    def __iter__(self):
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info else (0, 1)
        i = self.start_index + wid
        while True:
            sample = make_sample(self.base_seed + i, self.cfg)
            if sample is not None:
                yield sample
            i += nw


def validation_set(cfg: SampleConfig, count: int = 8) -> list[dict[str, torch.Tensor]]:
    """A fixed validation set rendered once by seed, so curves compare across runs (the
    first `count` seeds from VALIDATION_SEED that pass cfg.max_sgbm_bad2)."""
    samples: list[dict[str, torch.Tensor]] = []
    for seed in range(VALIDATION_SEED, VALIDATION_SEED + 50 * count):
        sample = make_sample(seed, cfg)
        if sample is not None:
            samples.append(sample)
            if len(samples) == count:
                return samples
    raise ValueError(f'only {len(samples)} of {50 * count} rendered pairs pass max_sgbm_bad2='
                     f'{cfg.max_sgbm_bad2}; raise it')
