"""The training loop: resumable, time-boxed, checkpoints every few minutes, CSV log."""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

try:
    from tqdm import tqdm
except ImportError:  # a bare GPU image may lack tqdm: train without a progress bar
    class tqdm:  # noqa: N801
        """Minimal stand-in with the calls the loop makes."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            self.n = 0

        def set_postfix(self, **kwargs: Any) -> None: ...

        def update(self, n: int = 1) -> None: ...

        def close(self) -> None: ...

        @staticmethod
        def write(text: str) -> None:
            print(text, flush=True)

from orstereo_ros.errors import CheckpointError, ConfigError
from orstereo_ros.model.checkpoint import (
    load_checkpoint,
    load_matching_weights,
    save_checkpoint,
)
from orstereo_ros.model.config import get_profile
from orstereo_ros.model.orstereo import SIZE_MULTIPLE, ORStereo, build_model, count_parameters
from orstereo_ros.model.warp import resize_disparity, warp_by_disparity
from orstereo_ros.training.data import SampleConfig, SyntheticStream, validation_set
from orstereo_ros.training.losses import LossWeights, orstereo_loss
from orstereo_ros.training.real_pairs import RealPairStream, build_pool, default_real_pairs
from orstereo_ros.training.sample_cache import CachedStream
from orstereo_ros.training.self_supervised import SelfSupervisedWeights, self_supervised_objective

LOG_FIELDS = ('step', 'time', 'mode', 'lr', 'total', 'd4', 'o', 'd1', 'o1', 'd', 'gate', 'epe',
              'grad_norm', 'photo', 'smooth', 'lr-check', 'anchor', 'proxy', 'photo-mask')
VAL_FIELDS = ('val-full-epe', 'val-refine-epe', 'val-init-epe')
SELF_START_FACTOR = 2  # a self-started refine step refines phase 1 of the pair at 1/2 size
SOFT_FACTORS = (1.5, 4.0)  # a softened pair is downsized by a factor drawn in this range
ZOOM_FACTORS = (1.5, 4.0)  # a zoomed pair is a crop upsampled by a factor drawn in this range


@dataclass
class TrainConfig:
    """Everything a run needs; saved beside the checkpoint."""

    run_dir: str = 'out/runs/orstereo_small'  # the committed active run: --run-dir runs/...
    profile: str = 'small'
    sample: SampleConfig = field(default_factory=SampleConfig)
    batch_size: int = 2
    iters: int = 4  # RRU iterations in training (paper: 4)
    lr: float = 3e-4
    weight_decay: float = 1e-5
    warmup_steps: int = 300
    max_steps: int = 200_000
    refine_fraction: float = 0.5  # share of steps in refine (phase-2-style) mode
    occluded_weight: float = 1.0  # weight of occluded pixels in the disparity losses
    final_l1: bool = False  # L1 instead of smooth-L1 on the final disparity
    keep_weight: float = 1.0  # weight of pixels the keep_from estimate has right
    keep_threshold: float = 1.0  # px: the initial estimate within this of GT is right
    keep_from: str = 'rru'  # what keep protects: 'rru' (the NLR's input) or 'start' (refine's)
    train_only: tuple[str, ...] = ()  # top-level modules to train (empty: all); rest frozen
    model_overrides: dict[str, Any] = field(default_factory=dict)  # ModelConfig fields
    init_from: str = ''  # a new run starts from this checkpoint's matching weights
    minutes: float = 60.0  # wall-time budget of this invocation
    cpu_minutes: float = 0.0  # CPU-time budget of this process (0: none); fair on a busy box
    checkpoint_minutes: float = 5.0
    validate_every: int = 500
    threads: int = 2
    workers: int = 1
    device: str = 'auto'
    amp: bool = True  # bf16 autocast on CUDA
    channels_last: bool = True  # 2-D convolutions in NHWC (faster with oneDNN and cuDNN)
    cache_dir: str = ''  # read pre-rendered samples from here (training.cache), no workers
    real_fraction: float = 0.0  # share of steps on real pairs with SGBM proxy labels
    real_pairs: tuple[str, ...] = ()  # their scene paths (empty: real_pairs.default_real_pairs)
    # share of the real steps that are self-supervised (training.self_supervised: reconstruction,
    # smoothness, left-right consistency, the proxy labels as one more term); the rest are
    # proxy-label steps only
    self_supervised_fraction: float = 0.0
    self_start_fraction: float = 0.0  # refine steps started from the model's own half-size phase 1
    soft_fraction: float = 0.0  # refine steps on a softened pair (downsized, upsampled back)
    zoom_fraction: float = 0.0  # refine steps on a zoomed pair (a crop upsampled, disparity too)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ('real_fraction', 'self_start_fraction', 'soft_fraction', 'zoom_fraction',
                     'self_supervised_fraction'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'{name} must be in [0, 1], got {getattr(self, name)}')
        side = SELF_START_FACTOR * SIZE_MULTIPLE
        if self.self_start_fraction > 0 and (self.sample.height % side or self.sample.width % side):
            raise ValueError(f'self_start_fraction needs crop sides that are multiples of {side}, '
                             f'got {self.sample.height}x{self.sample.width}')


@torch.no_grad()
def upsampled_phase1(model: ORStereo, left: torch.Tensor, right: torch.Tensor, iters: int,
                     factor: int = SELF_START_FACTOR) -> tuple[torch.Tensor, torch.Tensor]:
    """Phase 1 on the pair downsized by `factor`, upsampled to full size: the (disparity,
    occlusion probability) that phase 2 refines, in miniature."""
    phase1 = model(F.avg_pool2d(left, factor), F.avg_pool2d(right, factor), iters=iters)
    size = tuple(left.shape[-2:])
    occ = F.interpolate(phase1.occlusion_prob, size=size, mode='bilinear', align_corners=False)
    return resize_disparity(phase1.disparity, size), occ


def self_started(model: ORStereo, batch: dict[str, torch.Tensor], iters: int
                 ) -> dict[str, torch.Tensor]:
    """The batch with its refine start replaced by the model's own upsampled phase 1."""
    start, occ = upsampled_phase1(model, batch['left'], batch['right'], iters)
    return {**batch, 'd_init': start, 'o_init': occ,
            'warped': warp_by_disparity(batch['right'], start)[0]}


def softened(batch: dict[str, torch.Tensor], factor: float) -> dict[str, torch.Tensor]:
    """The batch with both images downsized by `factor` (antialiased) and upsampled back, and
    the right one warped again by the start: the soft pair phase 2 sees on an upsampled or
    blurry full-resolution image. Start and targets stay."""
    size = tuple(batch['left'].shape[-2:])
    small = (max(1, round(size[0] / factor)), max(1, round(size[1] / factor)))

    def soft(image: torch.Tensor) -> torch.Tensor:
        low = F.interpolate(image, size=small, mode='bilinear', antialias=True,
                            align_corners=False)
        return F.interpolate(low, size=size, mode='bilinear', align_corners=False)

    left, right = soft(batch['left']), soft(batch['right'])
    return {**batch, 'left': left, 'right': right,
            'warped': warp_by_disparity(right, batch['d_init'])[0]}


def zoomed(batch: dict[str, torch.Tensor], factor: float, rng: np.random.Generator
           ) -> dict[str, torch.Tensor]:
    """The batch upsampled by `factor` (images and start bilinear, disparities x factor; the
    GT and its masks nearest, as evaluate --scale), then cropped back to its size at a random
    place: what a phase-2 patch at 4K or --scale k sees, structures and disparities `factor`
    times those of training. The right image is warped by the start before the crop, so the
    warped view holds what lies left of the window."""
    h, w = batch['left'].shape[-2:]
    big = (max(h, round(h * factor)), max(w, round(w * factor)))
    top, left0 = int(rng.integers(0, big[0] - h + 1)), int(rng.integers(0, big[1] - w + 1))
    scale = big[1] / w

    def up(x: torch.Tensor, nearest: bool = False) -> torch.Tensor:
        mode = {'mode': 'nearest'} if nearest else {'mode': 'bilinear', 'align_corners': False}
        return F.interpolate(x.float(), size=big, **mode)

    def crop(x: torch.Tensor) -> torch.Tensor:  # a view: the caller's batch_to copies it
        return x[..., top:top + h, left0:left0 + w]

    d_init = up(batch['d_init']) * scale
    right = up(batch['right'])
    out = dict(batch)
    out.update(left=crop(up(batch['left'])), right=crop(right),
               warped=crop(warp_by_disparity(right, d_init)[0]),
               d_init=crop(d_init), o_init=crop(up(batch['o_init'])),
               disp=crop(up(batch['disp'], nearest=True) * scale))
    for key in ('valid', 'occluded'):
        out[key] = crop(up(batch[key], nearest=True)).to(batch[key].dtype)
    return out


def extend_log_columns(path: Path, fields: tuple[str, ...]) -> None:
    """Rewrite the CSV log at `path` with the columns of `fields` it lacks added at the end
    (empty in its rows), so that new loss terms are logged; a log that has them all stays."""
    with path.open(newline='') as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    missing = [name for name in fields if name not in rows[0]]
    if not missing:
        return
    tmp = path.with_suffix('.tmp')
    with tmp.open('w', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(rows[0] + missing)
        writer.writerows(row + [''] * len(missing) for row in rows[1:])
    tmp.replace(path)


def warmup_cosine(lr: float, step: int, warmup_steps: int, progress: float,
                  floor: float) -> float:
    """Linear warm-up over warmup_steps, then cosine decay from lr to floor x lr as
    progress (the share of the run done after the warm-up) goes from 0 to 1."""
    if step < warmup_steps:
        return lr * (step + 1) / warmup_steps
    t = min(1.0, max(0.0, progress))
    return lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * t)))


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine decay to 5 % over max_steps."""
    progress = (step - cfg.warmup_steps) / max(1, cfg.max_steps - cfg.warmup_steps)
    return warmup_cosine(cfg.lr, step, cfg.warmup_steps, progress, 0.05)


def to_channels_last(model: torch.nn.Module) -> None:
    """Store every 2-D convolution's weight NHWC (3-D convolutions keep their layout)."""
    for module in model.modules():
        if isinstance(module, torch.nn.Conv2d):
            module.weight.data = module.weight.data.contiguous(memory_format=torch.channels_last)


def match_state_layout(opt: torch.optim.Optimizer) -> None:
    """Give loaded optimizer moments the memory layout of their parameters."""
    for group in opt.param_groups:
        for param in group['params']:
            for key, value in opt.state.get(param, {}).items():
                if torch.is_tensor(value) and value.shape == param.shape and value.dim() == 4:
                    opt.state[param][key] = torch.empty_like(param).copy_(value)


def batch_to(batch: dict[str, torch.Tensor], device: torch.device, channels_last: bool
             ) -> dict[str, torch.Tensor]:
    """Move a batch to the device, images NHWC when channels_last."""
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    return {k: v.to(device, non_blocking=True).contiguous(memory_format=fmt) if v.dim() == 4
            else v.to(device, non_blocking=True) for k, v in batch.items()}


def forward_mode(model: ORStereo, batch: dict[str, torch.Tensor], mode: str, iters: int):
    """Run phase 1 ('full') or the refine mode on a batch."""
    if mode == 'full':
        return model(batch['left'], batch['right'], iters=iters)
    # 'refine', 'refine-self': refine mode
    return model.refine(batch['left'], batch['warped'], batch['d_init'], batch['o_init'],
                        iters=iters)


@torch.no_grad()
def validate(model: ORStereo, samples: list[dict[str, torch.Tensor]], device: torch.device,
             iters: int) -> dict[str, float]:
    """Mean EPE of both modes on the fixed validation set (and of the initial estimates)."""
    model.eval()
    res: dict[str, list[float]] = {k: [] for k in VAL_FIELDS}
    for s in samples:
        b = {k: v[None].to(device) for k, v in s.items()}
        m = b['valid'].float()
        for mode in ('full', 'refine'):
            out = forward_mode(model, b, mode, iters)
            epe = ((out.disparity - b['disp']).abs() * m).sum() / m.sum()
            res[f'val-{mode}-epe'].append(float(epe))
        res['val-init-epe'].append(float(((b['d_init'] - b['disp']).abs() * m).sum() / m.sum()))
    model.train()
    return {k: float(np.mean(v)) for k, v in res.items()}


class Trainer:
    """Owns model, optimizer and run directory; `run()` trains for cfg.minutes."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        torch.set_num_threads(cfg.threads)
        self.device = torch.device('cuda' if cfg.device == 'auto' and torch.cuda.is_available()
                                   else ('cpu' if cfg.device == 'auto' else cfg.device))
        self.run_dir = Path(cfg.run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.model_path = self.run_dir / 'last.safetensors'
        self.state_path = self.run_dir / 'optimizer.pt'
        self.step = 0
        self.seconds = 0.0
        if self.model_path.is_file():
            self.model, info = load_checkpoint(self.model_path, self.device)
            self.step = int(info.get('step', 0))
            self.seconds = float(info.get('train_seconds', 0.0))
        else:
            torch.manual_seed(cfg.seed)
            overrides = {k: tuple(v) if isinstance(v, list) else v
                         for k, v in cfg.model_overrides.items()}
            try:
                model_cfg = replace(get_profile(cfg.profile), **overrides)
            except TypeError as err:  # a name that is not a ModelConfig field
                raise ConfigError(f'model_overrides {sorted(overrides)}: {err}') from err
            self.model = build_model(model_cfg)
            if cfg.init_from:
                fresh = load_matching_weights(self.model, cfg.init_from)
                print(f'initialised from {cfg.init_from}; fresh: {fresh or "none"}', flush=True)
            self.model.to(self.device)
        if cfg.channels_last:
            to_channels_last(self.model)
        self.params = self._trainable_parameters()
        self.loss_weights = LossWeights(occluded_d=cfg.occluded_weight,
                                        final_l1=cfg.final_l1, keep=cfg.keep_weight,
                                        keep_threshold=cfg.keep_threshold,
                                        keep_from=cfg.keep_from)
        self.real_loss_weights = self.loss_weights.without_occlusion()
        self.self_supervised_weights = SelfSupervisedWeights()
        self.opt = torch.optim.AdamW(self.params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        if self.state_path.is_file() and self.step:
            try:
                state = torch.load(self.state_path, map_location=self.device, weights_only=True)
                self.opt.load_state_dict(state['optimizer'])
                match_state_layout(self.opt)
            except (RuntimeError, KeyError, ValueError) as err:
                raise CheckpointError(f'cannot resume optimizer from {self.state_path}: {err}'
                                      ) from err
        self.rng = np.random.default_rng(cfg.seed + self.step)
        # A bad cache fails here, before any training.
        self.cache = CachedStream(cfg.cache_dir, cfg.sample, seed=cfg.seed + self.step) \
            if cfg.cache_dir else None
        self.real = None  # and bad or missing real pairs fail here too
        if cfg.real_fraction > 0:
            pool = build_pool(cfg.real_pairs or default_real_pairs(), cfg.sample)
            labelled = sum(int(p.labelled.sum()) for p in pool) / sum(p.labelled.size
                                                                       for p in pool)
            print(f'{len(pool)} proxy-labelled real copies, {100 * labelled:.0f} % of their '
                  'pixels labelled', flush=True)
            self.real = RealPairStream(pool, cfg.sample, seed=cfg.seed + self.step)
        (self.run_dir / 'train_config.json').write_text(json.dumps(asdict(self.cfg), indent=2))

    def _trainable_parameters(self) -> list[torch.nn.Parameter]:
        """Freeze every top-level module not in cfg.train_only (when it is set)."""
        names = dict(self.model.named_children())
        unknown = sorted(set(self.cfg.train_only) - set(names))
        if unknown:
            raise ValueError(f'train_only names unknown modules {unknown}; the model has '
                             f'{sorted(names)}')
        if self.cfg.train_only:
            for name, module in names.items():
                module.requires_grad_(name in self.cfg.train_only)
        return [p for p in self.model.parameters() if p.requires_grad]

    def save(self, extra: dict[str, Any] | None = None) -> None:
        info = {'step': self.step, 'train_seconds': round(self.seconds, 1),
                'profile': self.cfg.profile, 'device': str(self.device),
                'crop': [self.cfg.sample.height, self.cfg.sample.width],
                'max_disparity': self.cfg.sample.max_disparity, **(extra or {})}
        save_checkpoint(self.model_path, self.model, info)
        tmp = self.state_path.with_suffix('.tmp')
        torch.save({'optimizer': self.opt.state_dict(), 'step': self.step}, tmp)
        tmp.replace(self.state_path)

    def run(self) -> None:
        cfg = self.cfg
        if self.cache is not None:  # pre-rendered: read here, both cores on the network
            stream, workers = self.cache, 0
        else:
            stream = SyntheticStream(cfg.sample, start_index=self.step * cfg.batch_size,
                                     base_seed=cfg.seed * 1_000_003)
            workers = cfg.workers
        loader = DataLoader(stream, batch_size=cfg.batch_size, num_workers=workers,
                            persistent_workers=workers > 0)
        batches = iter(loader)
        real_batches = iter(DataLoader(self.real, batch_size=cfg.batch_size)) \
            if self.real is not None else None
        val = validation_set(cfg.sample)
        log_path = self.run_dir / 'log.csv'
        new_log = not log_path.is_file()
        fields = LOG_FIELDS + VAL_FIELDS
        if not new_log:  # append in the log's columns, adding the ones it lacks at the end
            extend_log_columns(log_path, fields)
            with log_path.open(newline='') as f:
                fields = tuple(next(csv.reader(f), fields))
        log_file = log_path.open('a', newline='')
        writer = csv.DictWriter(log_file, fieldnames=fields, extrasaction='ignore')
        if new_log:
            writer.writeheader()
        print(f'model {cfg.profile}: {count_parameters(self.model)} parameters, device '
              f'{self.device}, starting at step {self.step}', flush=True)
        t_start, cpu_start = time.time(), time.process_time()
        last_ckpt = t_start
        self.model.train()
        # The bar counts the budget that ends the run: CPU seconds when one is set, else wall.
        bar = tqdm(total=int((cfg.cpu_minutes or cfg.minutes) * 60), unit='s',
                   desc='train (CPU s)' if cfg.cpu_minutes else 'train', mininterval=10)
        amp = self.device.type == 'cuda' and cfg.amp
        try:
            while True:
                # A real batch draws from the rng only when real pairs are on, so runs without
                # them keep their random sequence.
                real = real_batches is not None and self.rng.random() < cfg.real_fraction
                batch = next(real_batches if real else batches)
                t0 = time.time()
                cpu_out = 0 < cfg.cpu_minutes * 60 < time.process_time() - cpu_start
                if t0 - t_start > cfg.minutes * 60 or self.step >= cfg.max_steps or cpu_out:
                    break
                batch = batch_to(batch, self.device, cfg.channels_last)
                mode = 'refine' if self.rng.random() < cfg.refine_fraction else 'full'
                # Drawn only when on, so runs without self-starts keep their random sequence.
                if mode == 'refine' and cfg.self_start_fraction > 0 \
                        and self.rng.random() < cfg.self_start_fraction:
                    batch, mode = self_started(self.model, batch, cfg.iters), 'refine-self'
                # Drawn only when on, as above.
                if mode != 'full' and cfg.soft_fraction > 0 \
                        and self.rng.random() < cfg.soft_fraction:
                    batch = softened(batch, float(self.rng.uniform(*SOFT_FACTORS)))
                    mode = f'{mode}-soft'
                # Drawn only when on, as above.
                if mode != 'full' and cfg.zoom_fraction > 0 \
                        and self.rng.random() < cfg.zoom_fraction:
                    batch = batch_to(zoomed(batch, float(self.rng.uniform(*ZOOM_FACTORS)),
                                            self.rng), self.device, cfg.channels_last)
                    mode = f'{mode}-zoom'
                # Drawn only when on, as above.
                self_supervised = real and cfg.self_supervised_fraction > 0 \
                    and self.rng.random() < cfg.self_supervised_fraction
                lr = lr_at(self.step, cfg)
                for g in self.opt.param_groups:
                    g['lr'] = lr
                with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=amp):
                    if self_supervised:
                        loss, terms = self_supervised_objective(
                            self.model, batch, mode, cfg.iters, self.self_supervised_weights,
                            self.real_loss_weights)
                        mode = f'{mode}-self-supervised'
                    else:
                        out = forward_mode(self.model, batch, mode, cfg.iters)
                if not self_supervised:
                    loss, terms = orstereo_loss(out, batch['disp'], batch['valid'],
                                                batch['occluded'], self.real_loss_weights
                                                if real else self.loss_weights,
                                                d_start=None if mode == 'full'
                                                else batch['d_init'])
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                gn = torch.nn.utils.clip_grad_norm_(self.params, 1.0)
                if torch.isfinite(gn):
                    self.opt.step()
                self.step += 1
                dt = time.time() - t0
                self.seconds += dt
                row = {'step': self.step, 'time': round(self.seconds, 1),
                       'mode': f'{mode}-real' if real else mode,
                       'lr': lr, 'grad_norm': float(gn), **terms}
                if self.step % cfg.validate_every == 0:
                    row.update(validate(self.model, val, self.device, cfg.iters))
                    tqdm.write(f'step {self.step}: ' + ', '.join(
                        f'{k}={row[k]:.3f}' for k in VAL_FIELDS))
                writer.writerow(row)
                bar.n = int(time.process_time() - cpu_start if cfg.cpu_minutes
                            else time.time() - t_start)
                bar.set_postfix(step=self.step, epe=f'{terms["epe"]:.2f}', mode=mode)
                bar.update(0)
                if time.time() - last_ckpt > cfg.checkpoint_minutes * 60:
                    log_file.flush()
                    self.save()
                    last_ckpt = time.time()
        finally:
            self.loop_seconds = time.time() - t_start  # wall time, loader waits included
            log_file.close()
            bar.close()
            self.save()
            print(f'saved step {self.step} to {self.model_path}', flush=True)
