"""make_set writes Middlebury 2014 scene folders that read back exactly."""

import cv2
import numpy as np
import pytest

from orstereo_ros.pfm import read_pfm
from orstereo_ros.synth import render_pair
from orstereo_ros.synth.make_set import main
from orstereo_ros.synth.photometric import PHOTOMETRIC_PRESETS
from orstereo_ros.synth.render import RenderConfig, scene_config


def test_make_set_writes_middlebury_folders_matching_the_rendered_pair(tmp_path):
    main(['--out', str(tmp_path), '--count', '2', '--height', '48', '--width', '64',
          '--max-disparity', '30', '--seed', '11'])
    folders = sorted(p.name for p in tmp_path.iterdir())
    assert folders == ['synth_000011', 'synth_000012']
    scene = tmp_path / 'synth_000011'
    pair = render_pair(11, 48, 64, 30)
    np.testing.assert_array_equal(cv2.imread(str(scene / 'im0.png'))[:, :, ::-1], pair.left)
    np.testing.assert_array_equal(read_pfm(scene / 'disp0GT.pfm'), pair.disp_left)
    np.testing.assert_array_equal(read_pfm(scene / 'disp1GT.pfm'), pair.disp_right)
    mask = cv2.imread(str(scene / 'mask0nocc.png'), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(mask == 128, pair.occlusion)
    assert set(np.unique(mask)) <= {128, 255}
    calib = (scene / 'calib.txt').read_text()
    assert 'width=64' in calib and 'height=48' in calib and 'baseline=' in calib


def test_full_range_sets_reach_nearly_the_maximum_disparity(tmp_path):
    main(['--out', str(tmp_path), '--count', '3', '--height', '64', '--width', '160',
          '--max-disparity', '60', '--seed', '3', '--full-range'])
    for scene in sorted(tmp_path.iterdir()):
        d = read_pfm(scene / 'disp0GT.pfm')
        assert 0.9 * 0.95 * 60 - 0.5 <= float(d[np.isfinite(d)].max()) <= 60.5


@pytest.mark.parametrize('preset', ['none', 'mild'])
def test_photometric_presets_render_the_same_pairs_as_the_library(tmp_path, preset):
    main(['--out', str(tmp_path), '--count', '1', '--height', '48', '--width', '64',
          '--max-disparity', '20', '--seed', '5', '--photometric', preset])
    pair = render_pair(5, 48, 64, 20, RenderConfig(photometric=PHOTOMETRIC_PRESETS[preset]))
    left = cv2.imread(str(tmp_path / 'synth_000005' / 'im0.png'))[:, :, ::-1]
    np.testing.assert_array_equal(left, pair.left)
    assert (preset == 'none') == np.array_equal(left, render_pair(
        5, 48, 64, 20, RenderConfig(photometric=None)).left)


def test_scene_option_renders_the_detail_preset(tmp_path):
    main(['--out', str(tmp_path), '--count', '1', '--height', '48', '--width', '64',
          '--max-disparity', '20', '--seed', '4', '--scene', 'detail'])
    left = cv2.imread(str(tmp_path / 'synth_000004' / 'im0.png'))[:, :, ::-1]
    np.testing.assert_array_equal(left, render_pair(4, 48, 64, 20, scene_config('detail')).left)
    assert not np.array_equal(left, render_pair(4, 48, 64, 20).left)
