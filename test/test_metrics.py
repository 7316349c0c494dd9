"""Metrics: hand-computed values, explicit masks, NaN on empty masks."""

import math

import numpy as np
import pytest

from orstereo_ros.errors import InputError
from orstereo_ros.metrics import bad_n, disparity_metrics, epe, occlusion_iou


def _case():
    gt = np.array([[10.0, 10.0, 10.0, np.nan]], np.float32)
    pred = np.array([[10.5, 12.5, 14.0, 0.0]], np.float32)
    valid = np.isfinite(gt)
    return pred, gt, valid


def test_epe_is_the_mean_absolute_error_over_the_mask_ignoring_unknown_gt():
    pred, gt, valid = _case()
    assert epe(pred, gt, valid) == pytest.approx((0.5 + 2.5 + 4.0) / 3)
    assert epe(pred, gt, np.ones_like(valid)) == pytest.approx((0.5 + 2.5 + 4.0) / 3)


def test_bad_n_counts_errors_strictly_above_the_threshold_in_percent():
    pred, gt, valid = _case()
    assert bad_n(pred, gt, valid, 1.0) == pytest.approx(200.0 / 3)
    assert bad_n(pred, gt, valid, 2.5) == pytest.approx(100.0 / 3)
    assert bad_n(pred, gt, valid, 4.0) == 0.0


def test_metrics_over_an_empty_mask_are_nan():
    pred, gt, _ = _case()
    empty = np.zeros(gt.shape, bool)
    assert math.isnan(epe(pred, gt, empty)) and math.isnan(bad_n(pred, gt, empty, 1.0))


def test_disparity_metrics_split_non_occluded_and_all_pixels():
    pred, gt, valid = _case()
    nonocc = np.array([[True, True, False, False]])
    m = disparity_metrics(pred, gt, valid, nonocc)
    assert sorted(m) == sorted(['epe_noc', 'bad1_noc', 'bad2_noc', 'bad3_noc', 'epe_all',
                                'bad1_all', 'bad2_all', 'bad3_all'])
    assert m['epe_noc'] == pytest.approx(1.5) and m['bad2_noc'] == pytest.approx(50.0)
    assert m['epe_all'] == pytest.approx(7.0 / 3) and m['bad3_all'] == pytest.approx(100.0 / 3)
    assert disparity_metrics(pred, gt, valid, None)['epe_noc'] == pytest.approx(7.0 / 3)


def test_occlusion_iou_of_overlapping_masks():
    pred = np.array([[True, True, False, False]])
    gt = np.array([[False, True, True, False]])
    assert occlusion_iou(pred, gt) == pytest.approx(1.0 / 3)
    assert occlusion_iou(pred, gt, np.array([[False, True, True, True]])) == pytest.approx(0.5)
    assert math.isnan(occlusion_iou(~pred & ~gt & False, gt & False))


def test_metrics_raise_on_shape_mismatch():
    with pytest.raises(InputError, match=r'shape mismatch: pred \(1, 3\), gt \(1, 4\)'):
        epe(np.zeros((1, 3)), np.zeros((1, 4)), np.ones((1, 4), bool))
