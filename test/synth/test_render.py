"""Synthetic renderer: exact GT, consistency of the two views, determinism and ranges."""

import hashlib

import cv2
import numpy as np
import pytest

from orstereo_ros.errors import ConfigError
from orstereo_ros.synth import (
    Layer,
    RenderConfig,
    occlusion_from_disparities,
    out_of_view_mask,
    render_layers,
    render_pair,
)
from orstereo_ros.synth.render import SCENE_PRESETS, scene_config
from orstereo_ros.synth.textures import EXCLUDED_PHOTOS, PHOTO_NAMES, photo_textures

CLEAN = RenderConfig(photometric=None)
DETAIL = scene_config('detail', photometric=None)


def _warp_right_to_left(right: np.ndarray, disp_left: np.ndarray) -> np.ndarray:
    h, w = disp_left.shape
    map_x = (np.arange(w, dtype=np.float32)[None, :] - disp_left).astype(np.float32)
    map_y = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
    return cv2.remap(right.astype(np.float32), map_x, map_y, cv2.INTER_CUBIC)


def _right_at_match(disp_left: np.ndarray, disp_right: np.ndarray) -> np.ndarray:
    h, w = disp_left.shape
    x1 = np.clip(np.rint(np.arange(w)[None, :] - disp_left).astype(int), 0, w - 1)
    return disp_right[np.arange(h)[:, None], x1]


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_right_image_warped_by_left_disparity_reproduces_left_where_visible(seed):
    pair = render_pair(seed, 96, 128, 48, CLEAN)
    visible = ~pair.occlusion
    err = np.abs(_warp_right_to_left(pair.right, pair.disp_left) - pair.left).mean(axis=2)
    assert visible.mean() > 0.4
    assert err[visible].mean() < 2.5  # grey levels; mostly anti-aliased edges
    assert np.median(err[visible]) < 1.0


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_right_disparity_agrees_with_left_disparity_at_visible_pixels(seed):
    pair = render_pair(seed, 96, 128, 48, CLEAN)
    visible = ~pair.occlusion
    diff = np.abs(_right_at_match(pair.disp_left, pair.disp_right) - pair.disp_left)[visible]
    # Slanted layers lose a few edge pixels to half-pixel rounding; the rest agree exactly.
    assert (diff < 0.5).mean() > 0.998


def test_fronto_parallel_scene_has_right_disparity_matching_everywhere_visible():
    config = RenderConfig(photometric=None, max_slope_x=0.0)
    pair = render_pair(5, 96, 128, 48, config)
    diff = np.abs(_right_at_match(pair.disp_left, pair.disp_right) - pair.disp_left)
    # The few misses are background pixels hidden by a layer nearer by less than the
    # occlusion rule's 1.5 px tolerance.
    assert (diff[~pair.occlusion] < 0.5).mean() > 0.999


def test_same_seed_renders_identical_pair_and_other_seed_differs():
    a = render_pair(7, 64, 80, 32)
    b = render_pair(7, 64, 80, 32)
    c = render_pair(8, 64, 80, 32)
    for name in ('left', 'right', 'disp_left', 'disp_right', 'occlusion'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.left, c.left)


def test_pair_has_documented_shapes_dtypes_and_positive_disparity():
    pair = render_pair(3, 60, 90, 40)
    assert pair.left.shape == pair.right.shape == (60, 90, 3)
    assert pair.left.dtype == pair.right.dtype == np.uint8
    for d in (pair.disp_left, pair.disp_right):
        assert d.dtype == np.float32 and d.shape == (60, 90)
        assert np.isfinite(d).all() and d.min() >= 0.0 and d.max() <= 40.0 + 1e-3
    assert pair.valid.all()
    assert pair.occlusion.dtype == bool and pair.out_of_view.dtype == bool
    assert not (pair.out_of_view & ~pair.occlusion).any()
    assert 0.3 * 40 <= pair.max_disparity <= 40


def _flat_layer(x0, y0, h, w, disparity, grey, mask=True):
    tex = np.full((h, w, 3), grey, np.float32)
    return Layer(x0, y0, tex, np.ones((h, w), np.float32) if mask else None,
                 (float(disparity), 0.0, 0.0))


def test_two_layer_scene_occludes_exactly_the_band_uncovered_by_the_nearer_layer():
    h, w = 20, 100
    background = _flat_layer(0, 0, h, w + 20, 10.0, 0.2, mask=False)
    front = _flat_layer(50, 5, 10, 20, 20.0, 0.8)  # x in [50, 70), rows [5, 15)
    _, _, disp_left, disp_right = render_layers([background, front], h, w)
    assert disp_left[10, 49] == 10.0 and disp_left[10, 50] == 20.0
    assert disp_right[10, 29] == 10.0 and disp_right[10, 30] == 20.0  # front at x_r 30..49
    occluded = occlusion_from_disparities(disp_left, disp_right)
    expected = np.zeros((h, w), bool)
    expected[:, :10] = True  # out of view: x - 10 < 0
    expected[5:15, 40:50] = True  # background hidden behind the front layer in the right view
    np.testing.assert_array_equal(occluded, expected)
    np.testing.assert_array_equal(out_of_view_mask(disp_left), expected & (np.arange(w) < 10))


def test_claim_rule_alone_marks_the_same_band_without_right_disparity():
    disp = np.full((3, 100), 10.0, np.float32)
    disp[:, 50:70] = 20.0
    occluded = occlusion_from_disparities(disp)
    assert occluded[0].nonzero()[0].tolist() == list(range(10)) + list(range(40, 50))


def test_slanted_layer_right_disparity_solves_the_plane_in_right_coordinates():
    a, b = 30.0, 0.2
    layer = Layer(0, 0, np.full((8, 200, 3), 0.5, np.float32), None, (a, b, 0.0))
    _, _, disp_left, disp_right = render_layers([layer], 8, 120)
    xr = np.arange(120)
    np.testing.assert_allclose(disp_left[0], a + b * xr, rtol=1e-6)
    np.testing.assert_allclose(disp_right[0], (a + b * xr) / (1 - b), rtol=1e-6)


def test_4k_render_reaches_over_800_px_disparity_with_1200_px_range():
    config = RenderConfig(photometric=None, disparity_fraction=(1.0, 1.0), front_at_max=1.0,
                          num_shapes=(4, 6))
    pair = render_pair(0, 3008, 4112, 1200, config)
    assert pair.left.shape == (3008, 4112, 3)
    assert pair.disp_left.max() > 800.0
    assert pair.disp_left.max() <= 1200.0


def test_texture_library_loads_photos_but_never_the_evaluation_scene():
    assert 'stereo_motorcycle' in EXCLUDED_PHOTOS
    assert 'stereo_motorcycle' not in PHOTO_NAMES
    photos = photo_textures()
    assert len(photos) >= 10
    assert all(p.dtype == np.float32 and p.ndim == 3 and p.shape[2] == 3 for p in photos)


def test_bad_render_arguments_raise_config_error():
    with pytest.raises(ConfigError, match='max_disparity must be > 0, got 0'):
        render_pair(0, 32, 32, 0)
    with pytest.raises(ConfigError, match='image size must be at least 8x8, got 4x32'):
        render_pair(0, 4, 32, 10)
    with pytest.raises(ConfigError, match='disparity_fraction'):
        RenderConfig(disparity_fraction=(0.0, 1.0))


# sha256 (first 16 hex digits) of left, right, disp_left, disp_right and occlusion of
# render_pair(seed, 64, 80, 32[, clean]), recorded before scene presets existed, with
# opencv 5.1.0 and numpy 2.4.6: seeds, caches and validation sets depend on these pairs.
DEFAULT_DIGESTS = {
    ('full', 0): 'a52082146a6dde29', ('full', 1): '50f83e623699f2c3',
    ('full', 11): '5c39b9b5e2dc87d1', ('full', 900000000): '31fc02ade95609a9',
    ('clean', 0): '943f3b6f41701055', ('clean', 1): '18598f2e26624dde',
    ('clean', 2): '79072ea35b8931e3', ('clean', 3): '8dadb81437687be2',
}


def _digest(pair) -> str:
    h = hashlib.sha256()
    for name in ('left', 'right', 'disp_left', 'disp_right', 'occlusion'):
        h.update(np.ascontiguousarray(getattr(pair, name)).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize('key', sorted(DEFAULT_DIGESTS, key=str))
def test_default_scene_renders_bit_for_bit_what_it_rendered_before_presets(key):
    if (cv2.__version__, np.__version__) != ('5.1.0', '2.4.6'):
        pytest.skip('digests were recorded with opencv 5.1.0 and numpy 2.4.6')
    photometric, seed = key
    config = scene_config('default', **({'photometric': None} if photometric == 'clean' else {}))
    assert config == (CLEAN if photometric == 'clean' else RenderConfig())
    assert _digest(render_pair(seed, 64, 80, 32, config)) == DEFAULT_DIGESTS[key]


def _thin_fraction(d: np.ndarray, step: float = 1.0) -> float:
    """Fraction of pixels on a 1-3 px wide structure: nearer by > step than both neighbours
    1 or 2 px away, along x or along y (planes, however slanted, have none)."""
    out = np.zeros(d.shape, bool)
    for k in (1, 2):
        for axis in (0, 1):
            p = np.pad(d, [(k, k) if a == axis else (0, 0) for a in (0, 1)], mode='edge')
            n = d.shape[axis]
            lo, hi = np.take(p, np.arange(n), axis), np.take(p, np.arange(2 * k, n + 2 * k), axis)
            out |= np.minimum(d - lo, d - hi) > step
    return float(out.mean())


def _edges(d: np.ndarray, step: float) -> np.ndarray:
    e = np.zeros(d.shape, np.uint8)
    e[:, 1:] |= np.abs(np.diff(d, axis=1)) > step
    e[1:] |= np.abs(np.diff(d, axis=0)) > step
    return e


def _scene_stats(config: RenderConfig, seeds: range) -> dict[str, float]:
    """Mean over seeds (128x160, 64 px range) of the thin-structure fraction, the fraction
    within 1 px of a > 2 px disparity step, and the fraction of smooth pixels slanted by
    > 0.3 px/px."""
    stats: dict[str, list[float]] = {'thin': [], 'edge': [], 'slant': []}
    for seed in seeds:
        d = render_pair(seed, 128, 160, 64, config).disp_left
        stats['thin'].append(_thin_fraction(d))
        stats['edge'].append(float(cv2.dilate(_edges(d, 2.0), np.ones((3, 3), np.uint8)).mean()))
        gy, gx = np.gradient(d)
        g = np.hypot(gx, gy)[cv2.dilate(_edges(d, 2.0), np.ones((3, 3), np.uint8)) == 0]
        stats['slant'].append(float((g > 0.3).mean()))
    return {k: float(np.mean(v)) for k, v in stats.items()}


def test_detail_scenes_have_more_thin_structure_edges_and_slant_than_default():
    seeds = range(8)
    default, detail = _scene_stats(CLEAN, seeds), _scene_stats(DETAIL, seeds)
    assert detail['thin'] > 2.5 * default['thin'] and detail['thin'] > 0.02
    assert detail['edge'] > 1.5 * default['edge']
    assert detail['slant'] > 3.0 * default['slant']


@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_detail_right_view_warped_by_gt_reproduces_left_and_disparities_agree(seed):
    pair = render_pair(seed, 128, 160, 64, DETAIL)
    visible = ~pair.occlusion
    err = np.abs(_warp_right_to_left(pair.right, pair.disp_left) - pair.left).mean(axis=2)
    # Away from disparity edges (where the many 1-3 px bars are anti-aliased) the error is
    # resampling only: fine 3 px gratings cost about 2 grey levels of bicubic interpolation.
    far = visible & (cv2.dilate(_edges(pair.disp_left, 0.5), np.ones((5, 5), np.uint8)) == 0)
    assert far.mean() > 0.2
    assert err[far].mean() < 3.5 and np.median(err[far]) < 2.5
    assert err[visible].mean() < 5.0 and np.median(err[visible]) < 2.5
    diff = np.abs(_right_at_match(pair.disp_left, pair.disp_right) - pair.disp_left)[visible]
    assert (diff < 0.5).mean() > 0.985  # more edges than default: more half-pixel rounding


def test_detail_preset_keeps_large_surfaces_and_bad_scene_names_raise():
    assert set(SCENE_PRESETS) == {'default', 'detail'}
    weights = SCENE_PRESETS['detail'].shape_weights
    assert sum(weights[k] for k in ('polygon', 'ellipse', 'blob', 'star')) > 0.25
    with pytest.raises(ConfigError, match="scene must be one of"):
        scene_config('fancy')
    with pytest.raises(ConfigError, match='shape_weights'):
        RenderConfig(shape_weights={'spiral': 1.0})
