"""The pre-rendered training cache: recipe checks, shard writing and the stream that reads
it (`python -m orstereo_ros.training.cache` renders one)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import IterableDataset

from orstereo_ros.errors import InputError
from orstereo_ros.training.data import SampleConfig, make_sample

RECIPE_FILE = 'recipe.json'
CACHE_FORMAT = 1
# SampleConfig fields added after format 1, with the value every older cache was rendered with.
LATER_FIELDS = {'scene': 'default'}
# Far from the seeds of the live stream (run seed * 1_000_003 + sample index) and of
# validation (data.VALIDATION_SEED).
CACHE_SEED = 400_000_000
IMAGE_KEYS = ('left', 'right', 'warped')
BOOL_KEYS = ('valid', 'occluded')
FLOAT_KEYS = ('disp', 'd_init', 'o_init')


def pack(samples: list[dict[str, torch.Tensor]]) -> dict[str, np.ndarray]:
    """Stack samples into compact arrays: images uint8, masks bool, disparities float32."""
    out: dict[str, np.ndarray] = {}
    for k in IMAGE_KEYS:
        out[k] = np.stack([np.round(s[k].numpy() * 255.0).astype(np.uint8) for s in samples])
    for k in BOOL_KEYS:
        out[k] = np.stack([s[k].numpy().astype(bool) for s in samples])
    for k in FLOAT_KEYS:
        out[k] = np.stack([s[k].numpy().astype(np.float32) for s in samples])
    return out


def unpack(arrays: dict[str, np.ndarray], i: int, flip: bool) -> dict[str, torch.Tensor]:
    """Sample i of a shard as the tensors make_sample returns (optionally flipped upside
    down)."""
    def take(k: str) -> np.ndarray:
        x = arrays[k][i]
        return np.ascontiguousarray(x[:, ::-1]) if flip else x

    s = {k: torch.from_numpy(take(k)).float() / 255.0 for k in IMAGE_KEYS}
    s.update({k: torch.from_numpy(take(k)) for k in BOOL_KEYS})
    s.update({k: torch.from_numpy(take(k)) for k in FLOAT_KEYS})
    return s


def recipe_of(cfg: SampleConfig) -> dict:
    return {'format': CACHE_FORMAT, 'sample': asdict(cfg)}


def check_recipe(root: Path, cfg: SampleConfig) -> None:
    """Raise InputError unless root holds a cache rendered with exactly this SampleConfig."""
    path = root / RECIPE_FILE
    if not path.is_file():
        raise InputError(f'{root} is not a training cache (no {RECIPE_FILE}); render one with '
                         f'python -m orstereo_ros.training.cache --out {root}')
    saved = json.loads(path.read_text())
    if isinstance(saved.get('sample'), dict):
        saved['sample'] = {**LATER_FIELDS, **saved['sample']}
    if saved != recipe_of(cfg):
        raise InputError(f'the cache {root} was rendered for {saved.get("sample")}, the run '
                         f'wants {asdict(cfg)}: render a cache for this recipe')


def write_cache(root: Path, cfg: SampleConfig, count: int, shard_size: int = 32,
                first_seed: int = CACHE_SEED, progress: bool = True) -> int:
    """Render `count` more samples into root, continuing after the shards already there.

    Returns the number of samples written. Safe to stop at any time: a shard appears only
    when it is complete.
    """
    root.mkdir(parents=True, exist_ok=True)
    recipe = root / RECIPE_FILE
    if recipe.is_file():
        check_recipe(root, cfg)
    else:
        recipe.write_text(json.dumps(recipe_of(cfg), indent=2))
    seeds_done = [int(p.stem.split('_')[1].split('-')[1]) for p in root.glob('shard_*.npz')]
    seed = max(seeds_done, default=first_seed - 1) + 1
    written = 0
    t0 = time.time()
    while written < count:
        first, batch = seed, []
        while len(batch) < min(shard_size, count - written):
            sample = make_sample(seed, cfg)
            seed += 1
            if sample is not None:
                batch.append(sample)
        tmp = root / f'.shard_{first:09d}-{seed - 1:09d}.tmp.npz'
        np.savez(tmp, **pack(batch))
        tmp.replace(root / f'shard_{first:09d}-{seed - 1:09d}.npz')
        written += len(batch)
        if progress:
            rate = written / max(time.time() - t0, 1e-6)
            print(f'cache {root}: {written}/{count} samples, {rate:.2f}/s', flush=True)
    return written


class CachedStream(IterableDataset):
    """Endless stream of cached samples: each pass re-lists the shards (new ones join),
    shuffles them and their samples, and flips a random half upside down."""

    def __init__(self, root: str | Path, cfg: SampleConfig, seed: int = 0) -> None:
        super().__init__()
        self.root = Path(root)
        check_recipe(self.root, cfg)
        self.seed = seed
        if not self.shards():
            raise InputError(f'the cache {self.root} has no shards yet')

    def shards(self) -> list[Path]:
        return sorted(self.root.glob('shard_*.npz'))

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        rng = np.random.default_rng(self.seed)
        while True:
            for path in rng.permutation(self.shards()):
                with np.load(path) as f:
                    arrays = {k: f[k] for k in f.files}
                for i in rng.permutation(len(arrays['left'])):
                    yield unpack(arrays, int(i), bool(rng.random() < 0.5))
