"""training.adaptation: held-back frames and bands, crops that never enter the band, the
guard's verdicts, the default pipeline's labels."""

from __future__ import annotations

import numpy as np
import pytest

from orstereo_ros.engine.engine import default_weights_path
from orstereo_ros.errors import ConfigError, InputError
from orstereo_ros.model.checkpoint import load_checkpoint
from orstereo_ros.synth.render import RenderConfig, render_pair
from orstereo_ros.training.adaptation import (
    HOLD_OUT_BAND,
    LR_FLOOR,
    AdaptConfig,
    AdaptMix,
    View,
    adapt_lr,
    evaluate_guard,
    pipeline_labels,
    split_frames,
    trainable_rows,
)
from orstereo_ros.training.real_pairs import label_range, proxy_labels


def frames(count: int, h: int = 100, w: int = 64):
    return [(f'f{i}', np.full((h, w, 3), i, np.uint8), np.full((h, w, 3), i, np.uint8))
            for i in range(count)]


def test_many_frames_hold_back_every_sixth_whole_frame():
    train, held, band = split_frames(frames(13))
    assert not band
    assert [n for n, _, _ in held] == ['f3', 'f9']
    assert [n for n, _, _ in train] == [f'f{i}' for i in range(13) if i not in (3, 9)]


def test_few_frames_hold_back_the_bottom_band_of_each():
    train, held, band = split_frames(frames(3))
    assert band and len(train) == 3
    top = trainable_rows(100, True)
    assert top == int(100 * (1 - HOLD_OUT_BAND)) == 80
    assert [n for n, _, _ in held] == [f'f{i} (rows 80-100)' for i in range(3)]
    assert all(left.shape == (20, 64, 3) for _, left, _ in held)
    with pytest.raises(InputError, match='no stereo frames'):
        split_frames([])


def test_crops_never_reach_the_held_back_rows():
    h, w = 100, 96
    left = np.zeros((h, w, 3), np.uint8)
    left[80:] = 255  # the held-back band
    zeros = np.zeros((h, w), np.float32)
    view = View(left, left, left, zeros, zeros, zeros, zeros > 0, trainable_rows(h, True))
    rng = np.random.default_rng(0)
    for _ in range(40):
        crop = view.crop(rng, 64, 64)
        assert tuple(crop['left'].shape) == (3, 64, 64)
        assert float(crop['left'].max()) == 0.0
    crop = view.crop(rng, 256, 320)  # clamped to the view, in multiples of 32
    assert tuple(crop['left'].shape) == (3, 64, 96)


def test_guard_names_every_score_that_got_worse_beyond_the_tolerance():
    start = {'a': 1.0, 'b': 2.0, 'c': 0.5}
    result = {'a': 1.019, 'b': 2.1, 'c': float('nan')}
    assert evaluate_guard(start, result, 0.02) == ['b 2.0000 -> 2.1000 (+5.0 %)',
                                                   'c 0.5000 -> nan (+nan %)']
    assert evaluate_guard(start, {'a': 0.5, 'b': 2.04, 'c': 0.1}, 0.02) == []


def test_config_is_checked():
    with pytest.raises(ConfigError, match='multiple of 32'):
        AdaptConfig(crop_height=100)
    with pytest.raises(ConfigError, match='time budget'):
        AdaptConfig(minutes=0, max_steps=0)
    with pytest.raises(ConfigError, match='labels must be one of sgbm, pipeline'):
        AdaptConfig(labels='gt')
    with pytest.raises(ConfigError, match='lr_schedule must be one of cosine, constant'):
        AdaptConfig(lr_schedule='step')
    with pytest.raises(ConfigError, match='step mix'):
        AdaptConfig(mix=AdaptMix(0, 0, 0, 0))
    names, p = AdaptMix(1, 1, 1, 1).kinds()
    assert names == ('phase1', 'refine', 'phase2', 'rendered') and p.tolist() == [0.25] * 4


def test_the_pipelines_labels_are_denser_than_sgbms_and_agree_on_its_matches():
    """On a rendered pair with exact GT (shipped weights): the default pipeline labels more
    pixels than SGBM's confident matches, is SGBM there, and is within a pixel or so of the
    truth on the pixels only it labels; the occluded pixels are mostly left out."""
    model = load_checkpoint(default_weights_path())[0].eval()
    pair = render_pair(1, 192, 256, 32.0, RenderConfig())
    disparity, labelled = pipeline_labels(pair.left, pair.right, model,
                                          AdaptConfig(device='cpu', max_disparity=64))
    sgbm, sgbm_labelled = proxy_labels(pair.left, pair.right, label_range(256))
    visible = ~pair.occlusion
    # measured 0.75 and 0.40; 0.016 px; 1.09 px (SGBM on its own labels: 0.46); 0.27
    assert labelled.mean() > sgbm_labelled.mean() + 0.2
    assert np.abs(disparity - sgbm)[labelled & sgbm_labelled].mean() < 0.05
    only = labelled & ~sgbm_labelled & visible
    assert np.abs(disparity - pair.disp_left)[only].mean() < 1.5
    assert (labelled & pair.occlusion).sum() < 0.4 * pair.occlusion.sum()


def test_the_lr_warms_up_then_falls_over_the_budget_to_its_floor():
    cfg = AdaptConfig(minutes=10, lr=1e-3, warmup_steps=10)
    assert adapt_lr(cfg, 0, 0.0) == pytest.approx(1e-4)
    assert adapt_lr(cfg, 9, 5.0) == pytest.approx(1e-3)
    assert adapt_lr(cfg, 50, 0.0) == pytest.approx(1e-3)
    assert adapt_lr(cfg, 50, 300.0) == pytest.approx(1e-3 * (LR_FLOOR + (1 - LR_FLOOR) / 2))
    assert adapt_lr(cfg, 50, 600.0) == adapt_lr(cfg, 50, 900.0) == pytest.approx(1e-4)
    # a step limit that ends the run first sets the pace
    steps = AdaptConfig(minutes=10, max_steps=110, lr=1e-3, warmup_steps=10)
    assert adapt_lr(steps, 60, 1.0) == pytest.approx(adapt_lr(cfg, 60, 300.0))
    constant = AdaptConfig(minutes=10, lr=1e-3, warmup_steps=10, lr_schedule='constant')
    assert adapt_lr(constant, 0, 0.0) == pytest.approx(1e-4)
    assert adapt_lr(constant, 50, 600.0) == pytest.approx(1e-3)
