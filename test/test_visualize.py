"""Pictures: colour ranges, error bins and PNG writing."""

import cv2
import numpy as np
import pytest

from orstereo_ros.errors import InputError
from orstereo_ros.visualize import (
    ERROR_BINS,
    colorize_disparity,
    error_map,
    occlusion_image,
    write_png,
)


def test_colorize_disparity_uses_the_fixed_range_and_blacks_out_unknown_pixels():
    disp = np.array([[0.0, 50.0, 100.0, np.nan]], np.float32)
    rgb = colorize_disparity(disp, 0.0, 200.0)
    assert rgb.shape == (1, 4, 3) and rgb.dtype == np.uint8
    assert rgb[0, 3].tolist() == [0, 0, 0]
    # turbo: low = dark blue, half range = green-ish, the default range maps 100 to deep red
    assert rgb[0, 0, 2] > rgb[0, 0, 0]
    full = colorize_disparity(disp)
    assert full[0, 2, 0] > full[0, 2, 2] and not np.array_equal(full[0, 2], rgb[0, 2])


def test_error_map_colours_follow_the_log_bins_and_ignore_pixels_without_gt():
    gt = np.full((40, 10), 10.0, np.float32)
    pred = gt.copy()
    pred[:, 1] += 0.1
    pred[:, 2] += 5.0
    pred[:, 3] += 100.0
    valid = np.ones(gt.shape, bool)
    valid[:, 4] = False
    img = error_map(pred, gt, valid, legend=False)
    assert img[0, 1].tolist() == list(ERROR_BINS[0][1])
    assert img[0, 2].tolist() == list(ERROR_BINS[5][1])
    assert img[0, 3].tolist() == list(ERROR_BINS[-1][1])
    assert img[0, 4].tolist() == [0, 0, 0]
    with_legend = error_map(pred, gt, valid)
    assert not np.array_equal(with_legend[-1], img[-1])


def test_occlusion_image_marks_hits_false_alarms_and_misses():
    prob = np.array([[0.9, 0.9, 0.1, 0.1]], np.float32)
    gt = np.array([[True, False, True, False]])
    img = occlusion_image(prob, gt)
    assert img[0, 0].tolist() == [0, 200, 0] and img[0, 1].tolist() == [220, 0, 0]
    assert img[0, 2].tolist() == [0, 80, 255] and img[0, 3].tolist() == [26, 26, 26]


def test_write_png_round_trips_rgb_and_raises_on_bad_path(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 255
    write_png(tmp_path / 'sub' / 'a.png', rgb)
    back = cv2.imread(str(tmp_path / 'sub' / 'a.png'))[:, :, ::-1]
    np.testing.assert_array_equal(back, rgb)
    with pytest.raises(InputError, match='cannot write PNG'):
        write_png(tmp_path / 'a.notanimage', rgb)
