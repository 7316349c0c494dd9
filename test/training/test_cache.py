"""The pre-rendered training cache: exact round trip, flips, recipe checks, training on it."""

import csv
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from orstereo_ros.errors import InputError
from orstereo_ros.training.data import SampleConfig, make_sample
from orstereo_ros.training.loop import TrainConfig, Trainer
from orstereo_ros.training.sample_cache import CACHE_SEED, CachedStream, write_cache

CFG = SampleConfig(height=64, width=96, max_disparity=24)


def test_cached_samples_are_the_rendered_samples_and_flips_are_consistent(tmp_path):
    assert write_cache(tmp_path, CFG, 5, shard_size=2, progress=False) == 5
    shards = sorted(p.name for p in tmp_path.glob('shard_*.npz'))
    assert len(shards) == 3 and not list(tmp_path.glob('.*tmp*'))
    expected = [make_sample(CACHE_SEED + i, CFG) for i in range(5)]
    stream = iter(CachedStream(tmp_path, CFG, seed=3))
    seen = [next(stream) for _ in range(5)]  # one pass: every sample once
    flips = 0
    for s in seen:
        match = [e for e in expected
                 if torch.equal(e['disp'], s['disp']) or torch.equal(e['disp'].flip(1),
                                                                     s['disp'])]
        assert len(match) == 1
        e = match[0]
        flipped = not torch.equal(e['disp'], s['disp'])
        flips += flipped
        for k in e:
            want = e[k].flip(1) if flipped else e[k]
            assert s[k].dtype == want.dtype and s[k].shape == want.shape, k
            assert torch.allclose(s[k].float(), want.float(), atol=1e-6), k
    assert len({float(s['disp'].sum()) for s in seen}) == 5
    assert 0 <= flips <= 5


def test_cache_continues_after_its_shards_and_rejects_another_recipe(tmp_path):
    write_cache(tmp_path, CFG, 2, shard_size=2, progress=False)
    write_cache(tmp_path, CFG, 2, shard_size=2, progress=False)
    names = sorted(p.name for p in tmp_path.glob('shard_*.npz'))
    assert names == [f'shard_{CACHE_SEED:09d}-{CACHE_SEED + 1:09d}.npz',
                     f'shard_{CACHE_SEED + 2:09d}-{CACHE_SEED + 3:09d}.npz']
    other = SampleConfig(height=64, width=96, max_disparity=32)
    with pytest.raises(InputError, match='rendered for'):
        CachedStream(tmp_path, other)
    with pytest.raises(InputError, match='rendered for'):
        write_cache(tmp_path, other, 1, progress=False)
    with pytest.raises(InputError, match='not a training cache'):
        CachedStream(tmp_path / 'missing', CFG)


def test_recipe_records_the_scene_and_an_old_recipe_without_it_reads_as_default(tmp_path):
    write_cache(tmp_path, CFG, 1, shard_size=1, progress=False)
    recipe = tmp_path / 'recipe.json'
    saved = json.loads(recipe.read_text())
    assert saved['sample']['scene'] == 'default'
    del saved['sample']['scene']  # as written before SampleConfig had a scene
    recipe.write_text(json.dumps(saved))
    CachedStream(tmp_path, CFG)
    with pytest.raises(InputError, match='rendered for'):
        CachedStream(tmp_path, replace(CFG, scene='detail'))


def test_training_reads_the_cache_and_resumes_with_channels_last(tmp_path):
    cache = tmp_path / 'cache'
    write_cache(cache, CFG, 3, shard_size=3, progress=False)
    run = tmp_path / 'run'
    cfg = TrainConfig(run_dir=str(run), sample=CFG, batch_size=1, iters=2, max_steps=3,
                      warmup_steps=1, minutes=5, validate_every=100, threads=1, device='cpu',
                      cache_dir=str(cache), channels_last=True)
    Trainer(cfg).run()
    resumed = Trainer(TrainConfig(**{**cfg.__dict__, 'max_steps': 5}))
    assert resumed.step == 3
    conv = next(m for m in resumed.model.modules() if isinstance(m, torch.nn.Conv2d)
                and m.weight.shape[-1] > 1)
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    moments = resumed.opt.state[conv.weight]['exp_avg']
    assert moments.stride() == conv.weight.stride()
    resumed.run()
    with (run / 'log.csv').open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r['step']) for r in rows] == [1, 2, 3, 4, 5]
    assert all(np.isfinite(float(r['total'])) for r in rows)
