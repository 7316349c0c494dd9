"""StereoEngine: phases, sizes, inputs and the SGBM backend behind the same interface."""

import numpy as np
import pytest
import torch

from orstereo_ros.engine import create_backend
from orstereo_ros.engine.engine import EngineConfig, StereoEngine
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig, fill_holes_rowwise
from orstereo_ros.errors import ConfigError, InputError
from orstereo_ros.model.orstereo import build_model
from orstereo_ros.synth.render import RenderConfig, render_pair


@pytest.fixture(scope='module')
def engine():
    torch.manual_seed(0)
    return StereoEngine(build_model('small'), EngineConfig(phase1_width=128, patch_size=64,
                                                           patch_overlap=16, phase1_iterations=2,
                                                           phase2_iterations=2, patch_batch=8),
                        device='cpu')


@pytest.fixture(scope='module')
def pair():
    return render_pair(5, 90, 150, 30.0, RenderConfig(photometric=None))


def test_small_input_stops_after_phase_1(engine, pair):
    left, right = pair.left[:, :120], pair.right[:, :120]
    res = engine.infer(left, right)
    assert res.disparity.shape == (90, 120) and res.disparity.dtype == np.float32
    assert res.occlusion.shape == (90, 120) and res.occlusion.dtype == np.float32
    assert 'phase1' in res.timings and 'phase2' not in res.timings
    assert np.isfinite(res.disparity).all()


def test_wide_input_runs_both_phases_at_full_resolution(engine, pair):
    res = engine.infer(pair.left, pair.right)
    assert res.disparity.shape == (90, 150)
    assert {'phase1', 'phase2', 'total'} <= set(res.timings)
    assert float(res.occlusion.min()) >= 0 and float(res.occlusion.max()) <= 1


def test_phase1_only_mode_upsamples_without_phase_2(engine, pair):
    engine.configure(two_phase=False)
    try:
        res = engine.infer(pair.left, pair.right)
    finally:
        engine.configure(two_phase=True)
    assert res.disparity.shape == (90, 150) and 'phase2' not in res.timings


def test_grayscale_and_16_bit_inputs_are_accepted(engine, pair):
    grey_l = pair.left.mean(axis=2).astype(np.uint8)
    grey_r = pair.right.mean(axis=2).astype(np.uint8)
    assert engine.infer(grey_l, grey_r).disparity.shape == (90, 150)
    res16 = engine.infer(pair.left.astype(np.uint16) * 257, pair.right.astype(np.uint16) * 257)
    res8 = engine.infer(pair.left, pair.right)
    np.testing.assert_allclose(res16.disparity, res8.disparity, atol=1e-3)


def test_left_and_right_of_different_sizes_is_a_value_error(engine, pair):
    with pytest.raises(ValueError, match='differ in size'):
        engine.infer(pair.left, pair.right[:, :100])


def test_nan_input_is_rejected(engine):
    img = np.zeros((64, 64), np.float32)
    img[3, 3] = np.nan
    with pytest.raises(InputError, match='NaN'):
        engine.infer(img, np.zeros((64, 64), np.float32))


def test_bad_engine_settings_are_rejected(engine):
    with pytest.raises(ConfigError, match='patch_size'):
        engine.configure(patch_size=100)
    with pytest.raises(ConfigError, match='patch_overlap'):
        EngineConfig(patch_size=64, patch_overlap=40)
    with pytest.raises(ConfigError, match='initializer'):
        EngineConfig(initializer='magic')
    assert engine.config.patch_size == 64  # a rejected change leaves the config alone


def test_sgbm_initializer_path_refines_sgbm(engine, pair):
    engine.configure(initializer='sgbm', max_disparity=48)
    try:
        res = engine.infer(pair.left, pair.right)
    finally:
        engine.configure(initializer='network')
    assert 'sgbm_init' in res.timings and res.disparity.shape == (90, 150)


def test_unknown_backend_is_a_config_error():
    with pytest.raises(ConfigError, match='unknown backend'):
        create_backend('nope')


def test_sgbm_backend_is_dense_and_accurate_on_a_rendered_pair():
    pair = render_pair(3, 120, 200, 40.0, RenderConfig(photometric=None))
    res = SgbmBackend(SgbmConfig(max_disparity=64)).infer(pair.left, pair.right)
    assert np.isfinite(res.disparity).all() and (res.disparity >= 0).all()
    visible = ~pair.occlusion
    err = np.abs(res.disparity - pair.disp_left)[visible]
    assert np.median(err) < 0.5 and (err > 3).mean() < 0.2
    assert set(np.unique(res.occlusion)) <= {0.0, 1.0}


def test_hole_filling_takes_the_background_neighbour():
    d = np.array([[5.0, 0.0, 0.0, 9.0]], np.float32)
    valid = np.array([[True, False, False, True]])
    assert fill_holes_rowwise(d, valid).tolist() == [[5.0, 5.0, 5.0, 9.0]]


def test_image_within_one_patch_is_refined_without_padding_to_the_patch(pair):
    torch.manual_seed(0)
    eng = StereoEngine(build_model('small'), EngineConfig(patch_size=512, phase1_iterations=1,
                                                          initializer='sgbm', max_disparity=48),
                       device='cpu')
    calls = []
    refine = eng.model.refine

    def spy(left, *args, **kwargs):
        calls.append(tuple(left.shape))
        return refine(left, *args, **kwargs)

    eng.model.refine = spy
    res = eng.infer(pair.left, pair.right)
    assert calls == [(1, 3, 96, 160)]  # 90x150 padded to multiples of 32, not to 512x512
    assert res.disparity.shape == (90, 150) and np.isfinite(res.disparity).all()
