"""Test-time adaptation: fine-tune a checkpoint on a user's own real pairs, without ground
truth (`python -m orstereo_ros.adapt`).

Every real frame is prepared once, at the start, as the engine will see it:
- its **phase-1 view**: the pair resized to the engine's phase-1 size (phase1_width), with
  SGBM on it (the default pipeline's initial estimate, `initializer: sgbm`) and SGBM's
  confident matches as proxy labels;
- its **phase-2 view**: the pair at full resolution, with the engine's own upsampled phase 1
  from a pair `phase2_factor` times narrower (what phase 2 refines in deployment), computed
  by the starting weights, and full-resolution proxy labels.

Steps draw one frame and `batch_size` random crops of it (half flipped upside down, which
keeps the rows epipolar), and are of four kinds (AdaptMix): phase 1 on the phase-1 view
(the network alone, with its mirror for the left-right terms), refinement of SGBM on the
phase-1 view (the default pipeline), refinement of the upsampled phase 1 on the phase-2 view
(phase 2 learns the camera's detail), all self-supervised (training.self_supervised) with
the proxy labels as one more term; and steps on rendered pairs with exact ground truth, so
that what the renderer taught is not forgotten.

What is trained (AdaptConfig.trains): by default only the base estimators of the network
alone (BDE + BME), with SGBM's confident matches as the leading term (ADAPT_PROXY_WEIGHT);
the refinement, so the default pipeline and phase 2, stays bit for bit as it was. Why: every
adaptation of the refinement tried made the default pipeline's held-back photometric error
worse (session 20, on the no-GT pairs: +2.6 to +6.4 %; session 18: the default's EPE +1.7 %).
`trains='all'` with a refine / phase2 share in the mix adapts the refinement as well.
The proxy labels of the phase-1 steps (AdaptConfig.labels) are SGBM's confident matches, or
the default pipeline's own phase 1 (SGBM refined by the starting weights) wherever it sees
no occlusion: denser, so the network alone is also taught where SGBM is unsure, by the
pipeline it is meant to match.

Held back: with more than HOLD_OUT_MIN_FRAMES frames every HOLD_OUT_EVERY-th frame (evenly
over the inputs) is never trained on; with fewer, the bottom HOLD_OUT_BAND of every frame's
rows is never cropped. The guard (guard_scores) scores the start, and the weights every
`score_minutes` of training and at the end, on both the rendered validation set (EPE, both
modes) and the held-back pairs (the mean photometric reconstruction error of the default
pipeline and of the network alone); `evaluate_guard` fails weights worse than the start by
more than `tolerance` on any score. The result is the scored checkpoint that passes and is
best on the held-back pairs (`merit`); when none passes, the adaptation is rejected. With
`average_decay` the weights scored (and written) are an exponential moving average of the
steps' weights (Polyak averaging, torch.optim.swa_utils), not the last step's: single steps
of batch 2 move the held-back scores by +-30 % from one scoring to the next. Why a
choice among checkpoints: the real steps pull the network alone away from the rendered scenes
little by little (session 18: +5 to +10 % rendered EPE after 26 minutes), while its gain on
the held-back pairs comes early.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from orstereo_ros.engine.config import EngineConfig
from orstereo_ros.engine.engine import StereoEngine, phase1_shape, resolve_device
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.errors import CheckpointError, ConfigError, InputError, OrstereoError
from orstereo_ros.model.checkpoint import file_sha256, load_checkpoint, save_checkpoint
from orstereo_ros.model.orstereo import SIZE_MULTIPLE, ORStereo
from orstereo_ros.model.photometric import reconstruction_error
from orstereo_ros.training.data import (
    SampleConfig,
    channel_tensor,
    image_tensor,
    make_sample,
    validation_set,
    warp_image_np,
)
from orstereo_ros.training.loop import (
    batch_to,
    forward_mode,
    match_state_layout,
    to_channels_last,
    validate,
    warmup_cosine,
)
from orstereo_ros.training.losses import LossWeights, orstereo_loss
from orstereo_ros.training.real_pairs import label_range, proxy_labels
from orstereo_ros.training.self_supervised import SelfSupervisedWeights, self_supervised_objective

HOLD_OUT_MIN_FRAMES = 12  # more frames than this: whole frames are held back
HOLD_OUT_EVERY = 6  # ... every 6th of them
HOLD_OUT_BAND = 0.2  # else the bottom fifth of each frame's rows
AVERAGE_FILE = 'average.safetensors'  # the moving average's weights, in the state folder
MAX_HELD_OUT = 6  # pairs the guard scores (the first of the held-back ones, evenly)
RENDERED_FULL_SHARE = 0.8  # rendered steps in phase-1 mode (the rest refine)
RENDERED_SEED = 700_000_000  # rendered training pool (validation uses data.VALIDATION_SEED)
MIN_PHASE2_WIDTH = 192  # narrower frames get no phase-2 view
ADAPT_PROXY_WEIGHT = 1.0  # SelfSupervisedWeights.proxy in adaptation (training: 0.02)
TRAINS = ('all', 'base')  # AdaptConfig.trains
LR_SCHEDULES = ('cosine', 'constant')  # AdaptConfig.lr_schedule
LR_FLOOR = 0.1  # the cosine schedule ends at this share of lr
LABELS = ('sgbm', 'pipeline')  # AdaptConfig.labels
BASE_MODULES = ('bde.', 'bme.')  # the base estimators: phase 1 only


class AdaptationRejected(OrstereoError):
    """The guard found the adapted weights worse than the start (message says where)."""


@dataclass(frozen=True)
class AdaptMix:
    """Shares of the four step kinds (normalised to sum 1)."""

    # .9 / .1 (session 26; .8 / .2 in session 25, .6 / .4 before): on the GT-free pairs,
    # 25 min, lr 6e-4, the held-back proxy distance 3.17 -> 1.72 px with the cosine lr,
    # against 1.81 / 1.79 (two seeds) with .8 / .2 and 2.01 with .6 / .4; with no rendered
    # steps at all (1 / 0) the same 1.66 / 1.77, but the rendered EPE fails the guard from
    # minute ~18 on, so the rest of a longer budget is lost
    phase1: float = 0.9  # the network alone on the phase-1 view (+ mirror)
    # refinement steps (with trains 'all' only; session 18's mix: .25 / .15 / .2 / .4)
    refine: float = 0.0  # refine SGBM on the phase-1 view (the default pipeline)
    phase2: float = 0.0  # refine the upsampled phase 1 on the full-resolution view
    rendered: float = 0.1  # rendered pairs with GT (RENDERED_FULL_SHARE in phase-1 mode)

    def kinds(self) -> tuple[tuple[str, ...], np.ndarray]:
        """(names, probabilities)."""
        names = ('phase1', 'refine', 'phase2', 'rendered')
        p = np.array([getattr(self, n) for n in names], float)
        if (p < 0).any() or p.sum() <= 0:
            raise ConfigError(f'step mix must be >= 0 with a positive sum, got {asdict(self)}')
        return names, p / p.sum()


@dataclass(frozen=True)
class AdaptConfig:
    """The settings of one adaptation (saved in its state and in the weights' metadata)."""

    minutes: float = 30.0  # training time, in all (a resumed run counts what it did before)
    max_steps: int = 0  # 0: no step limit
    batch_size: int = 2
    crop_height: int = 256
    crop_width: int = 320
    # 6e-4 (session 25; 3e-4 from session 22, 1e-4 before): with the moving average, on the
    # GT-free pairs the proxy distance falls faster (2.01 px at step 312 against 2.09 at 382
    # for 3e-4); 1.2e-3 is no better (2.08, noisier) and, without the mix's .8, 6e-4 with
    # another seed failed the rendered guard (+2.3 %) at step 225
    lr: float = 6e-4
    warmup_steps: int = 20
    # after the warm-up: 'cosine' decay to LR_FLOOR x lr over the budget (minutes, or
    # max_steps when that ends the run first), or a 'constant' lr. Cosine (session 26): with
    # the mix's .9 / .1 the rendered EPE stays within the guard to the end (+1.8 % at 25
    # min; constant: +2.2 % from minute 21 on), so the whole budget counts
    lr_schedule: str = 'cosine'
    iters: int = 4
    phase1_width: int = EngineConfig.phase1_width
    phase2_factor: float = 3.0  # phase-2 steps refine a phase 1 this many times narrower
    max_disparity: int = EngineConfig.max_disparity  # full-resolution px
    # what the steps update: 'all' parameters, or only the 'base' estimators (BDE + BME) of
    # the network alone, leaving the refinement (the default pipeline, phase 2) as it was:
    # then there are no refinement steps and rendered steps run phase 1
    trains: str = 'base'
    mix: AdaptMix = field(default_factory=AdaptMix)
    # the SGBM proxy labels lead on phase-1 steps: the network alone is far from SGBM on
    # real pairs, and SGBM's confident matches teach it fastest (log, session 20)
    weights: SelfSupervisedWeights = field(
        default_factory=lambda: SelfSupervisedWeights(proxy=ADAPT_PROXY_WEIGHT))
    # the proxy labels of phase-1 steps: SGBM's confident matches ('sgbm'), or the default
    # pipeline's own disparity (SGBM refined by the start) where it sees no occlusion
    # ('pipeline': dense, so the network alone also learns where SGBM is unsure). Session 24,
    # GT-free pairs, 30 min, averaged: held-back proxy distance 3.17 -> 2.13 px against 2.25,
    # photometric 0.0756 -> 0.0729 against 0.0734, better at every scoring
    labels: str = 'pipeline'
    # the guard scores (and adapt writes) an exponential moving average of the weights with
    # this decay per step, not the last step's weights (0: the last step's). Session 24: the
    # last step's scores jumped +-30 % between scorings (session 22's choice was such a
    # jump); averaged over ~100 steps they fall steadily
    average_decay: float = 0.99
    rendered_pool: int = 24  # rendered training samples (rendered once, at the start)
    validation_pairs: int = 8  # rendered validation pairs the guard scores
    tolerance: float = 0.02  # the guard: at most this much worse on any score
    checkpoint_minutes: float = 3.0
    score_minutes: float = 3.0  # the guard scores the weights this often (0: at the end only)
    threads: int = 2
    device: str = 'auto'  # torch device (auto: cuda when available)
    seed: int = 0

    def __post_init__(self) -> None:
        EngineConfig(device=self.device)  # the engine's check of the name
        if self.minutes <= 0 and self.max_steps <= 0:
            raise ConfigError('adapt needs a time budget (minutes > 0) or max_steps > 0')
        for name in ('batch_size', 'iters', 'threads', 'rendered_pool', 'validation_pairs'):
            if getattr(self, name) < 1:
                raise ConfigError(f'{name} must be >= 1, got {getattr(self, name)}')
        for name in ('crop_height', 'crop_width'):
            value = getattr(self, name)
            if value < SIZE_MULTIPLE or value % SIZE_MULTIPLE:
                raise ConfigError(f'{name} must be a positive multiple of {SIZE_MULTIPLE}, '
                                  f'got {value}')
        if not 0 <= self.tolerance < 1:
            raise ConfigError(f'tolerance must be in [0, 1), got {self.tolerance}')
        if self.phase2_factor < 1.5:
            raise ConfigError(f'phase2_factor must be >= 1.5, got {self.phase2_factor}')
        if self.lr <= 0:
            raise ConfigError(f'lr must be > 0, got {self.lr}')
        if not 0 <= self.average_decay < 1:
            raise ConfigError(f'average_decay must be in [0, 1), got {self.average_decay}')
        if self.trains not in TRAINS:
            raise ConfigError(f'trains must be one of {", ".join(TRAINS)}, got {self.trains!r}')
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f'lr_schedule must be one of {", ".join(LR_SCHEDULES)}, got '
                              f'{self.lr_schedule!r}')
        if self.labels not in LABELS:
            raise ConfigError(f'labels must be one of {", ".join(LABELS)}, got {self.labels!r}')
        self.mix.kinds()


@dataclass
class View:
    """One view of a frame prepared for training: images (H, W, 3) uint8, the right image
    warped by the start, the start (disparity px, occlusion probability) and the proxy
    labels (disparity px, labelled) (H, W); crops come from rows [0, rows)."""

    left: np.ndarray
    right: np.ndarray
    warped: np.ndarray
    d_start: np.ndarray
    o_start: np.ndarray
    proxy: np.ndarray
    labelled: np.ndarray
    rows: int

    def crop(self, rng: np.random.Generator, height: int, width: int
             ) -> dict[str, torch.Tensor]:
        """A random crop (height x width, clamped to the view) with data.make_sample's keys;
        half are flipped upside down."""
        h, w = min(height, self.rows), min(width, self.left.shape[1])
        h, w = h - h % SIZE_MULTIPLE, w - w % SIZE_MULTIPLE
        y = int(rng.integers(0, self.rows - h + 1))
        x = int(rng.integers(0, self.left.shape[1] - w + 1))
        parts = [a[y:y + h, x:x + w] for a in (self.left, self.right, self.warped,
                                                self.d_start, self.o_start, self.proxy,
                                                self.labelled)]
        if rng.random() < 0.5:
            parts = [a[::-1] for a in parts]
        left, right, warped, d, o, proxy, labelled = (np.ascontiguousarray(a) for a in parts)
        return {'left': image_tensor(left), 'right': image_tensor(right),
                'warped': image_tensor(warped), 'd_init': channel_tensor(d),
                'o_init': channel_tensor(o),
                'disp': channel_tensor(np.where(labelled, proxy, 0).astype(np.float32)),
                'valid': channel_tensor(labelled),
                'occluded': channel_tensor(np.zeros_like(labelled))}


@dataclass
class PreparedFrame:
    """A training frame: its phase-1 view and its phase-2 view (None when too narrow)."""

    name: str
    phase1: View
    phase2: View | None


def trainable_rows(height: int, band: bool) -> int:
    """Rows of a frame that crops may use: all, or all but the held-back bottom band."""
    return height if not band else max(SIZE_MULTIPLE, int(height * (1 - HOLD_OUT_BAND)))


def split_frames(frames: Sequence[tuple[str, np.ndarray, np.ndarray]]
                 ) -> tuple[list[tuple[str, np.ndarray, np.ndarray]],
                            list[tuple[str, np.ndarray, np.ndarray]], bool]:
    """(training frames, held-back pairs, band): whole frames held back when there are more
    than HOLD_OUT_MIN_FRAMES, else the bottom band of each (then band is True and the
    held-back pairs are those bands). At most MAX_HELD_OUT held-back pairs are scored."""
    if not frames:
        raise InputError('no stereo frames to adapt on')
    if len(frames) > HOLD_OUT_MIN_FRAMES:
        held = set(range(HOLD_OUT_EVERY // 2, len(frames), HOLD_OUT_EVERY))
        train = [f for i, f in enumerate(frames) if i not in held]
        held_out = [f for i, f in enumerate(frames) if i in held]
        band = False
    else:
        train = list(frames)
        held_out = []
        for name, left, right in frames:
            top = trainable_rows(left.shape[0], True)
            if left.shape[0] - top >= 8:
                held_out.append((f'{name} (rows {top}-{left.shape[0]})', left[top:],
                                 right[top:]))
        band = True
    picks = np.unique(np.linspace(0, len(held_out) - 1, min(MAX_HELD_OUT, len(held_out)))
                      .round().astype(int)) if held_out else []
    return train, [held_out[i] for i in picks], band


def _resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w) -> area-resized copy (the image itself when already that size)."""
    if image.shape[:2] == size:
        return image
    return cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def _view(left: np.ndarray, right: np.ndarray, d_start: np.ndarray, o_start: np.ndarray,
          band: bool, labels: tuple[np.ndarray, np.ndarray] | None = None) -> View:
    """A view; its proxy labels are `labels` (disparity, labelled) or SGBM's confident
    matches."""
    proxy, labelled = labels or proxy_labels(left, right, label_range(left.shape[1]))
    d_start = np.nan_to_num(d_start.astype(np.float32))
    return View(left, right, warp_image_np(right, d_start), d_start,
                o_start.astype(np.float32), np.nan_to_num(proxy).astype(np.float32), labelled,
                trainable_rows(left.shape[0], band))


def pipeline_labels(left: np.ndarray, right: np.ndarray, model: ORStereo, cfg: AdaptConfig
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The default pipeline's phase 1 on a phase-1 view (no wider than cfg.phase1_width, so
    run at its own size): (disparity px, labelled: finite and not occluded, p < 0.5)."""
    engine = StereoEngine(model, EngineConfig(device=cfg.device, phase1_width=cfg.phase1_width,
                                              max_disparity=cfg.max_disparity,
                                              two_phase=False))
    result = engine.infer(left, right)
    disparity = result.disparity.astype(np.float32)
    return disparity, np.isfinite(disparity) & (result.occlusion < 0.5)


def prepare_frame(name: str, left: np.ndarray, right: np.ndarray, model: ORStereo,
                  cfg: AdaptConfig, band: bool) -> PreparedFrame:
    """Both views of a frame, their starts computed by `model` (the starting weights)."""
    if left.shape != right.shape or left.ndim != 3 or left.dtype != np.uint8:
        raise InputError(f'{name}: expected two uint8 RGB images of one size, got '
                         f'{left.shape} {left.dtype} and {right.shape} {right.dtype}')
    h, w = left.shape[:2]
    size1 = phase1_shape(h, w, cfg.phase1_width)
    if min(trainable_rows(size1[0], band), size1[1]) < SIZE_MULTIPLE:
        raise InputError(f'{name}: {w}x{h} is too small to adapt on')
    small_l, small_r = _resize(left, size1), _resize(right, size1)
    scale = size1[1] / w
    # SGBM as the engine's initializer runs it (engine._sgbm_init): range rounded up to 16
    sgbm_range = int(np.ceil(max(cfg.max_disparity * scale, 16) / 16.0)) * 16
    sgbm = SgbmBackend(SgbmConfig(max_disparity=sgbm_range, strict_uniqueness_ratio=0)
                       ).infer(small_l, small_r)
    labels = pipeline_labels(small_l, small_r, model, cfg) if cfg.labels == 'pipeline' \
        else None
    phase1 = _view(small_l, small_r, sgbm.disparity, sgbm.occlusion, band, labels)
    phase2 = None
    if w >= MIN_PHASE2_WIDTH:
        width1 = max(64, int(round(w / cfg.phase2_factor / SIZE_MULTIPLE)) * SIZE_MULTIPLE)
        engine = StereoEngine(model, EngineConfig(device=cfg.device, phase1_width=width1,
                                                  max_disparity=cfg.max_disparity,
                                                  two_phase=False), name='orstereo_phase1')
        start = engine.infer(left, right)
        phase2 = _view(left, right, start.disparity, start.occlusion, band)
    model.train()
    return PreparedFrame(name, phase1, phase2)


def rendered_pool(count: int, seed: int) -> list[dict[str, torch.Tensor]]:
    """`count` rendered training samples (data.make_sample, default SampleConfig)."""
    pool: list[dict[str, torch.Tensor]] = []
    index = 0
    while len(pool) < count:
        sample = make_sample(RENDERED_SEED + seed * 10_000 + index, SampleConfig())
        index += 1
        if sample is not None:
            pool.append(sample)
    return pool


@torch.no_grad()
def held_out_score(model: ORStereo, pairs: Sequence[tuple[str, np.ndarray, np.ndarray]],
                   cfg: AdaptConfig, initializer: str) -> float:
    """Mean photometric reconstruction error (model.photometric, in-view pixels) of the
    engine's disparity on the held-back pairs (lower is better)."""
    engine = StereoEngine(model, EngineConfig(device=cfg.device, initializer=initializer,
                                              phase1_width=cfg.phase1_width,
                                              max_disparity=cfg.max_disparity))
    scores = []
    for _, left, right in pairs:
        result = engine.infer(left, right)
        lt, rt = (image_tensor(np.ascontiguousarray(x))[None] for x in (left, right))
        # scored on the host: the same numbers on every device
        disp = torch.from_numpy(np.nan_to_num(result.disparity))[None, None]
        error, in_view = reconstruction_error(lt, rt, disp)
        scores.append(float((error * in_view).sum() / in_view.sum().clamp_min(1.0)))
    model.train()
    return float(np.mean(scores))


@torch.no_grad()
def held_out_proxy_distance(model: ORStereo,
                            pairs: Sequence[tuple[str, np.ndarray, np.ndarray]],
                            cfg: AdaptConfig) -> float:
    """Mean |D - SGBM| (px, at full resolution) of the network alone on the held-back pairs,
    over SGBM's confident matches (training.real_pairs.proxy_labels on the phase-1 view,
    scaled up): a second no-GT score, beside the photometric one (lower is better)."""
    engine = StereoEngine(model, EngineConfig(device=cfg.device, initializer='network',
                                              phase1_width=cfg.phase1_width,
                                              max_disparity=cfg.max_disparity,
                                              two_phase=False), name='orstereo_phase1')
    distances = []
    for _, left, right in pairs:
        size1 = phase1_shape(left.shape[0], left.shape[1], cfg.phase1_width)
        small_l, small_r = _resize(left, size1), _resize(right, size1)
        proxy, labelled = proxy_labels(small_l, small_r, label_range(size1[1]))
        if not labelled.any():
            continue
        scale = left.shape[1] / size1[1]
        disparity = _resize(np.nan_to_num(engine.infer(left, right).disparity), size1) / scale
        distances.append(float(np.abs(disparity - proxy)[labelled].mean() * scale))
    model.train()
    return float(np.mean(distances)) if distances else float('nan')


def guard_scores(model: ORStereo, held_out: Sequence[tuple[str, np.ndarray, np.ndarray]],
                 validation: list[dict[str, torch.Tensor]], cfg: AdaptConfig
                 ) -> dict[str, float]:
    """Every score the guard compares (lower is better for each)."""
    val = validate(model, validation, next(model.parameters()).device, cfg.iters)
    scores = {'rendered-full-epe': val['val-full-epe'],
              'rendered-refine-epe': val['val-refine-epe']}
    if held_out:
        scores['held-out-photometric-pipeline'] = held_out_score(model, held_out, cfg, 'sgbm')
        scores['held-out-photometric-network'] = held_out_score(model, held_out, cfg,
                                                                'network')
        proxy = held_out_proxy_distance(model, held_out, cfg)
        if math.isfinite(proxy):
            scores['held-out-proxy-network'] = proxy
    return scores


def evaluate_guard(start: dict[str, float], result: dict[str, float], tolerance: float
                   ) -> list[str]:
    """The scores on which `result` is worse than `start` by more than `tolerance` (relative),
    each as a sentence; empty when the result passes."""
    worse = []
    for key, before in start.items():
        after = result[key]
        if not math.isfinite(after) or after > before * (1 + tolerance):
            change = 100 * (after / before - 1) if before else math.inf
            worse.append(f'{key} {before:.4f} -> {after:.4f} ({change:+.1f} %)')
    return worse


def merit(start: dict[str, float], result: dict[str, float]) -> float:
    """How much better `result` is than `start`: the mean relative change of the held-back
    photometric scores (of every score when there are none); lower is better, 0 = as the
    start. The guard's choice among the scored checkpoints that pass it."""
    keys = [k for k in start if k.startswith('held-out')] or list(start)
    return float(np.mean([result[k] / start[k] - 1 for k in keys]))


def adapt_lr(cfg: AdaptConfig, step: int, seconds: float) -> float:
    """The learning rate of a step, `seconds` into the run: warm-up, then cfg.lr_schedule
    over the budget (the share of minutes or of max_steps spent, whichever is larger)."""
    if cfg.lr_schedule == 'constant':
        return cfg.lr * min(1.0, (step + 1) / max(1, cfg.warmup_steps))
    spent = [seconds / (cfg.minutes * 60)] if cfg.minutes > 0 else []
    if cfg.max_steps > 0:
        spent.append((step - cfg.warmup_steps) / max(1, cfg.max_steps - cfg.warmup_steps))
    return warmup_cosine(cfg.lr, step, cfg.warmup_steps, max(spent), LR_FLOOR)


def _signature(names: Sequence[str], cfg: AdaptConfig, start_sha: str) -> str:
    """What a resumed adaptation must share with the one it resumes."""
    recipe = asdict(cfg)
    for per_invocation in ('minutes', 'max_steps', 'threads', 'checkpoint_minutes', 'device'):
        recipe.pop(per_invocation)
    text = json.dumps({'frames': list(names), 'config': recipe, 'start': start_sha},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class AdaptOutcome:
    """What an adaptation did: steps, seconds, the guard's scores and its verdict."""

    steps: int
    seconds: float
    start_scores: dict[str, float]
    result_scores: dict[str, float]
    worse: list[str]
    frames: list[str]
    held_out: list[str]
    band: bool
    info: dict[str, Any]


class Adaptation:
    """One adaptation run in its state folder: prepare, train (resumable), guard.

    Args:
        start_weights: the checkpoint to adapt.
        frames: (name, left, right) uint8 RGB pairs, in input order.
        cfg: the settings.
        state_dir: checkpoints, optimizer state, progress and loss log (resumed when its
            progress matches these frames, settings and start weights).
        log: where progress lines go.
    """

    def __init__(self, start_weights: str | Path, frames: Sequence[tuple[str, np.ndarray,
                                                                          np.ndarray]],
                 cfg: AdaptConfig, state_dir: str | Path,
                 log: Callable[[str], None] = print) -> None:
        self.cfg, self.log = cfg, log
        self.start_path = Path(start_weights)
        self.state_dir = Path(state_dir)
        torch.set_num_threads(cfg.threads)
        self.start_model, self.start_info = load_checkpoint(self.start_path)
        self.start_sha = file_sha256(self.start_path)
        train, self.held_out, self.band = split_frames(frames)
        self.names = [name for name, _, _ in frames]
        self.signature = _signature(self.names, cfg, self.start_sha)
        self.progress = self._read_progress()
        resumed = bool(self.progress)
        self.device = resolve_device(cfg.device)
        self.model = load_checkpoint(self.state_dir / 'last.safetensors')[0] if resumed \
            else copy.deepcopy(self.start_model)
        self.model.to(self.device)
        # what the guard scores: the model itself, or its moving average (resumed with it)
        self.average: AveragedModel | None = None
        if cfg.average_decay:
            self.average = AveragedModel(self.model,
                                         multi_avg_fn=get_ema_multi_avg_fn(cfg.average_decay))
            if resumed:
                average = load_checkpoint(self.state_dir / AVERAGE_FILE)[0]
                self.average.module.load_state_dict(average.state_dict())
                self.average.n_averaged.fill_(int(self.progress['step']))
        log(f'adapt: {len(train)} training frames, {len(self.held_out)} held-back '
            f'{"bands" if self.band else "frames"}; '
            + (f'resuming at step {self.progress["step"]}' if resumed else 'starting'))
        self.frames = [prepare_frame(name, left, right, self.start_model, cfg, self.band)
                       for name, left, right in train]
        # rendered only when the mix takes rendered steps
        self.rendered = rendered_pool(cfg.rendered_pool, cfg.seed) if cfg.mix.rendered else []
        self.validation = validation_set(SampleConfig(), count=cfg.validation_pairs)
        self.loss_weights = LossWeights()
        self.proxy_weights = self.loss_weights.without_occlusion()
        # the best scored checkpoint that passes the guard: {'step', 'scores', 'merit'}
        self.best: dict[str, Any] | None = self.progress.get('best')
        self.scored: list[dict[str, Any]] = self.progress.get('scored', [])

    def _score(self, step: int, start: dict[str, float]) -> None:
        """Score the weights as they are now; keep them (best.safetensors) when they pass
        the guard and are the best so far."""
        scored = self.scored_model
        scored.eval()
        scores = guard_scores(scored, self.held_out, self.validation, self.cfg)
        scored.train()
        worse = evaluate_guard(start, scores, self.cfg.tolerance)
        value = merit(start, scores)
        self.scored.append({'step': step, 'scores': scores, 'merit': value, 'passes': not worse})
        verdict = 'fails the guard: ' + '; '.join(worse) if worse else f'merit {value:+.4f}'
        self.log(f'step {step}: ' + ', '.join(f'{k} {v:.4f}' for k, v in scores.items())
                 + f' ({verdict})')
        if not worse and (self.best is None or value < self.best['merit']):
            self.state_dir.mkdir(parents=True, exist_ok=True)
            save_checkpoint(self.state_dir / 'best.safetensors', scored,
                            {**self.start_info, 'adapt_step': step})
            self.best = {'step': step, 'scores': scores, 'merit': value}

    @property
    def scored_model(self) -> ORStereo:
        """The weights the guard scores: the moving average, or the model itself."""
        return self.model if self.average is None else self.average.module

    def _read_progress(self) -> dict[str, Any]:
        path = self.state_dir / 'progress.json'
        if not path.is_file():
            return {}
        try:
            progress = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise CheckpointError(f'{path}: unreadable adaptation state: {err}') from err
        if progress.get('signature') != self.signature:
            raise CheckpointError(
                f'{self.state_dir} holds an adaptation of other inputs, settings or start '
                'weights; remove it (or give another --out) to start afresh')
        if not (self.state_dir / 'last.safetensors').is_file():
            raise CheckpointError(f'{self.state_dir}: progress without weights')
        return progress

    def _save(self, opt: torch.optim.Optimizer, step: int, seconds: float,
              start_scores: dict[str, float]) -> None:
        self.state_dir.mkdir(parents=True, exist_ok=True)
        save_checkpoint(self.state_dir / 'last.safetensors', self.model,
                        {**self.start_info, 'adapt_step': step})
        if self.average is not None:
            save_checkpoint(self.state_dir / AVERAGE_FILE, self.average.module,
                            {**self.start_info, 'adapt_step': step})
        tmp = self.state_dir / 'optimizer.tmp'
        torch.save({'optimizer': opt.state_dict()}, tmp)
        tmp.replace(self.state_dir / 'optimizer.pt')
        progress = {'signature': self.signature, 'step': step, 'seconds': round(seconds, 1),
                    'start_scores': start_scores, 'best': self.best, 'scored': self.scored}
        (self.state_dir / 'progress.tmp').write_text(json.dumps(progress, indent=2))
        (self.state_dir / 'progress.tmp').replace(self.state_dir / 'progress.json')

    def _batch(self, kind: str, rng: np.random.Generator) -> tuple[dict[str, torch.Tensor], str]:
        """A batch of one step kind and the model mode it runs."""
        cfg = self.cfg
        if kind == 'rendered':
            picks = rng.integers(len(self.rendered), size=cfg.batch_size)
            batch = {k: torch.stack([self.rendered[i][k] for i in picks])
                     for k in self.rendered[0]}
            full = cfg.trains == 'base' or rng.random() < RENDERED_FULL_SHARE
            return batch, 'full' if full else 'refine'
        frames = [f for f in self.frames if kind != 'phase2' or f.phase2 is not None]
        frame = frames[int(rng.integers(len(frames)))]
        view = frame.phase2 if kind == 'phase2' else frame.phase1
        crops = [view.crop(rng, cfg.crop_height, cfg.crop_width) for _ in range(cfg.batch_size)]
        return ({k: torch.stack([c[k] for c in crops]) for k in crops[0]},
                'full' if kind == 'phase1' else 'refine')

    def run(self) -> AdaptOutcome:
        """Train for the budget left, then score start and result (the guard)."""
        cfg = self.cfg
        start_scores = self.progress.get('start_scores') or guard_scores(
            self.start_model, self.held_out, self.validation, cfg)
        self.log('start: ' + ', '.join(f'{k} {v:.4f}' for k, v in start_scores.items()))
        step = int(self.progress.get('step', 0))
        seconds = float(self.progress.get('seconds', 0.0))
        to_channels_last(self.model)
        self.model.train()
        if cfg.trains == 'base':  # no gradient for the rest: the optimizer leaves it untouched
            for name, param in self.model.named_parameters():
                param.requires_grad_(name.startswith(BASE_MODULES))
        opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=1e-5)
        if self.progress:
            opt.load_state_dict(torch.load(self.state_dir / 'optimizer.pt',
                                           map_location=self.device,
                                           weights_only=True)['optimizer'])
            match_state_layout(opt)
        kinds, probs = cfg.mix.kinds()
        if not any(f.phase2 is not None for f in self.frames):
            probs = np.where(np.array(kinds) == 'phase2', 0.0, probs)
        if cfg.trains == 'base':  # the refinement is not trained: no refinement steps
            probs = np.where(np.isin(kinds, ('refine', 'phase2')), 0.0, probs)
        if probs.sum() <= 0:
            raise ConfigError(f'the step mix {asdict(cfg.mix)} leaves no step to take')
        probs = probs / probs.sum()
        rng = np.random.default_rng(cfg.seed + step)
        budget = cfg.minutes * 60
        self.state_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.state_dir / 'log.csv'
        fields = ('step', 'seconds', 'kind', 'mode', 'lr', 'total', 'photo', 'smooth',
                  'lr-check', 'anchor', 'proxy', 'photo-mask', 'epe', 'grad_norm')
        new_log = not log_path.is_file()
        from tqdm import tqdm

        bar = tqdm(total=int(budget) if budget else cfg.max_steps, initial=int(seconds),
                   unit='s', desc='adapt', mininterval=5)
        last_save = time.time()
        last_score = seconds
        with log_path.open('a', newline='') as log_file:
            writer = csv.DictWriter(log_file, fieldnames=fields, extrasaction='ignore')
            if new_log:
                writer.writeheader()
            try:
                while (not budget or seconds < budget) and \
                        (not cfg.max_steps or step < cfg.max_steps):
                    t0 = time.time()
                    kind = kinds[int(rng.choice(len(kinds), p=probs))]
                    batch, mode = self._batch(kind, rng)
                    batch = batch_to(batch, self.device, True)
                    lr = adapt_lr(cfg, step, seconds)
                    for g in opt.param_groups:
                        g['lr'] = lr
                    if kind == 'rendered':
                        out = forward_mode(self.model, batch, mode, cfg.iters)
                        loss, terms = orstereo_loss(out, batch['disp'], batch['valid'],
                                                    batch['occluded'], self.loss_weights,
                                                    d_start=None if mode == 'full'
                                                    else batch['d_init'])
                    else:
                        loss, terms = self_supervised_objective(
                            self.model, batch, mode, cfg.iters, cfg.weights,
                            self.proxy_weights)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
                    if torch.isfinite(grad_norm):
                        opt.step()
                        if self.average is not None:
                            self.average.update_parameters(self.model)
                    step += 1
                    seconds += time.time() - t0
                    writer.writerow({'step': step, 'seconds': round(seconds, 1), 'kind': kind,
                                     'mode': mode, 'lr': lr, 'grad_norm': float(grad_norm),
                                     **terms})
                    bar.n = min(int(seconds), bar.total) if budget else step
                    bar.set_postfix(step=step, kind=kind, photo=f'{terms.get("photo", 0):.4f}',
                                    epe=f'{terms.get("epe", float("nan")):.2f}')
                    bar.update(0)
                    if cfg.score_minutes and seconds - last_score >= cfg.score_minutes * 60:
                        t1 = time.time()
                        self._score(step, start_scores)
                        seconds += time.time() - t1  # scoring counts in the budget
                        last_score = seconds
                    if time.time() - last_save > cfg.checkpoint_minutes * 60:
                        log_file.flush()
                        self._save(opt, step, seconds, start_scores)
                        last_save = time.time()
            finally:
                bar.close()
                self._save(opt, step, seconds, start_scores)
        if not self.scored or self.scored[-1]['step'] != step:
            self._score(step, start_scores)
            self._save(opt, step, seconds, start_scores)
        last = self.scored[-1]
        chosen = self.best or last
        worse = [] if self.best else evaluate_guard(start_scores, last['scores'],
                                                    cfg.tolerance)
        info = {**self.start_info, 'adapted': {
            'on': self.names, 'held_out': [name for name, _, _ in self.held_out],
            'held_out_kind': 'bands' if self.band else 'frames', 'steps': chosen['step'],
            'steps_trained': step, 'seconds': round(seconds, 1),
            'start_weights': str(self.start_path), 'start_sha256': self.start_sha,
            'config': asdict(cfg), 'start_scores': start_scores,
            'result_scores': chosen['scores'], 'scored': self.scored,
            'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}}
        return AdaptOutcome(chosen['step'], seconds, start_scores, chosen['scores'], worse,
                            self.names, [name for name, _, _ in self.held_out], self.band,
                            info)

    def write(self, out: str | Path, outcome: AdaptOutcome) -> None:
        """Write the chosen weights (the best scored checkpoint that passes the guard) with
        their metadata to `out` (atomically)."""
        model, _ = load_checkpoint(self.state_dir / 'best.safetensors')
        save_checkpoint(out, model, outcome.info)
