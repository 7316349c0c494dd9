"""Training samples: determinism, the refine-mode initial estimates, config checks."""

import numpy as np
import pytest
import torch

from orstereo_ros.synth.render import render_pair, scene_config
from orstereo_ros.training.data import (
    SampleConfig,
    degraded_disparity,
    make_sample,
    near_gt_disparity,
    sgbm_disparity,
    warp_image_np,
)


def _shifted_pair(disparity: int = 8, h: int = 96, w: int = 160):
    rng = np.random.default_rng(3)
    base = (rng.random((h, w + disparity)) * 255).astype(np.uint8)
    base = np.repeat(base[:, :, None], 3, axis=2)
    left = np.ascontiguousarray(base[:, :w])
    right = np.ascontiguousarray(base[:, disparity:])  # x_right = x_left - d
    return left, right


@pytest.mark.parametrize('factor', [1, 2, 4])
def test_sgbm_init_recovers_a_constant_shift_at_every_factor(factor):
    left, right = _shifted_pair()
    d, o = sgbm_disparity(left, right, max_disparity=16, factor=factor)
    assert d.shape == o.shape == left.shape[:2] and d.dtype == np.float32
    inner = d[8:-8, 40:-8]
    assert abs(float(np.median(inner)) - 8.0) < 0.5
    assert float(o[8:-8, 40:-8].mean()) < 0.2


def test_make_sample_is_deterministic_and_complete():
    cfg = SampleConfig(height=64, width=96, max_disparity=32)
    a, b = make_sample(5, cfg), make_sample(5, cfg)
    assert set(a) == {'left', 'right', 'warped', 'disp', 'valid', 'occluded', 'd_init', 'o_init'}
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert a['left'].shape == (3, 64, 96) and a['d_init'].shape == (1, 64, 96)
    assert float(a['d_init'].min()) >= 0
    assert not torch.equal(make_sample(6, cfg)['left'], a['left'])


def test_warp_by_ground_truth_reproduces_the_left_view():
    left, right = _shifted_pair(disparity=5)
    warped = warp_image_np(right, np.full(left.shape[:2], 5.0, np.float32))
    assert np.array_equal(warped[:, 5:], left[:, 5:])
    assert not warped[:, :5].any()  # sampled outside the right image


def test_degraded_disparity_stays_close_and_non_negative():
    rng = np.random.default_rng(0)
    gt = np.tile(np.linspace(10, 60, 128, dtype=np.float32), (96, 1))
    d, o = degraded_disparity(gt, np.zeros_like(gt, bool), rng)
    assert d.shape == gt.shape and float(d.min()) >= 0
    assert 0 < float(np.abs(d - gt).mean()) < 10
    assert 0 <= float(o.min()) and float(o.max()) <= 1


def test_sample_config_rejects_fractions_over_one():
    with pytest.raises(ValueError, match='sum'):
        SampleConfig(sgbm_init_fraction=0.7, sgbm_low_fraction=0.5)


def test_near_gt_disparity_fattens_foreground_and_fills_occlusions_from_the_background():
    h, w = 64, 128
    gt = np.full((h, w), 5.0, np.float32)
    gt[:, 64:96] = 25.0  # a foreground bar; the background just left of it is seen by the
    occ = np.zeros((h, w), bool)  # left camera only
    occ[:, 44:64] = True
    errors = []
    for seed in range(20):
        d, o = near_gt_disparity(gt, occ, np.random.default_rng(seed))
        assert d.shape == gt.shape and float(d.min()) >= 0
        np.testing.assert_array_equal(d * 16, np.round(d * 16))  # 1/16 px steps, like SGBM
        assert np.median(d[:, 46:60]) == pytest.approx(5.0, abs=0.5)  # background fill
        assert np.median(d[:, 96]) == pytest.approx(25.0, abs=0.5)  # fattened foreground
        assert 0 <= float(o.min()) and float(o.max()) <= 1 and o[:, 50].all()
        errors.append(np.median(np.abs(d - gt)[:, 70:90]))
    assert 0 < float(np.mean(errors)) < 0.5  # sub-pixel errors away from the edge


def test_sample_config_checks_the_near_gt_fraction_and_the_photometric_preset():
    with pytest.raises(ValueError, match='sum'):
        SampleConfig(sgbm_init_fraction=0.5, sgbm_low_fraction=0.2, near_gt_fraction=0.4)
    with pytest.raises(ValueError, match='photometric'):
        SampleConfig(photometric='harsh')
    with pytest.raises(ValueError, match="scene must be one of \\['default', 'detail'\\]"):
        SampleConfig(scene='busy')


def test_scene_detail_samples_are_rendered_with_the_detail_preset():
    cfg = SampleConfig(height=64, width=96, max_disparity=24, photometric='none',
                       scene='detail')
    s = make_sample(3, cfg)
    pair = render_pair(3, 64, 96, 24, scene_config('detail', photometric=None))
    assert torch.equal(s['disp'][0], torch.from_numpy(pair.disp_left))
    default = make_sample(3, SampleConfig(height=64, width=96, max_disparity=24,
                                          photometric='none'))
    assert not torch.equal(s['disp'], default['disp'])


def test_mild_photometric_samples_keep_the_views_closer_than_full():
    def view_gap(photometric: str) -> float:
        cfg = SampleConfig(height=64, width=96, max_disparity=8, sgbm_init_fraction=0.0,
                           sgbm_low_fraction=0.0, near_gt_fraction=1.0, photometric=photometric)
        gaps = []
        for seed in range(12):
            s = make_sample(seed, cfg)
            warped = torch.from_numpy(warp_image_np(
                (s['right'].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                s['disp'][0].numpy())).float() / 255
            ok = ~s['occluded'][0]
            gaps.append(float((s['left'].permute(1, 2, 0) - warped).abs()[ok].mean()))
        return float(np.mean(gaps))

    assert view_gap('none') < view_gap('mild') < view_gap('full')


def test_max_sgbm_bad2_keeps_only_the_pairs_sgbm_matches_and_the_stream_skips_the_rest():
    from orstereo_ros.metrics import bad_n
    from orstereo_ros.training.data import SyntheticStream

    loose = SampleConfig(height=64, width=96, max_disparity=24, photometric='mild',
                         sgbm_init_fraction=1.0, sgbm_low_fraction=0.0)
    strict = SampleConfig(**{**loose.__dict__, 'max_sgbm_bad2': 20.0})
    kept = []
    for seed in range(12):
        full = make_sample(seed, loose)
        noc = full['valid'][0].numpy() & ~full['occluded'][0].numpy()
        bad2 = bad_n(full['d_init'][0].numpy(), full['disp'][0].numpy(), noc, 2.0)
        filtered = make_sample(seed, strict)
        assert (filtered is None) == (bad2 > 20.0)
        if filtered is not None:
            kept.append(seed)
            assert torch.equal(filtered['d_init'], full['d_init'])  # same sample when kept
    assert 0 < len(kept) < 12  # both outcomes occur in these seeds
    stream = iter(SyntheticStream(strict, start_index=0))
    first = next(stream)
    assert torch.equal(first['disp'], make_sample(kept[0], loose)['disp'])
    with pytest.raises(ValueError, match='max_sgbm_bad2'):
        SampleConfig(max_sgbm_bad2=0.0)
