"""StereoGeometry: construction from CameraInfo, Q, depth and points."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from orstereo_ros.errors import InputError
from orstereo_ros.geometry import StereoGeometry, read_middlebury_calib


def info(fx=500.0, fy=500.0, cx=320.0, cy=240.0, tx=0.0, width=640, height=480,
         frame_id='left_optical'):
    """A duck-typed CameraInfo (no ROS import)."""
    k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    p = [fx, 0.0, cx, tx, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return SimpleNamespace(k=k, p=p, d=[0.0] * 5, width=width, height=height,
                           header=SimpleNamespace(frame_id=frame_id))


def test_geometry_reads_focal_baseline_and_offset_from_camera_infos():
    g = StereoGeometry.from_camera_info(info(cx=320.0), info(cx=330.0, tx=-500.0 * 0.12))
    assert (g.fx, g.fy, g.cx, g.cy, g.cx_right) == (500.0, 500.0, 320.0, 240.0, 330.0)
    assert g.baseline == pytest.approx(0.12)
    assert g.disparity_offset == pytest.approx(-10.0)
    assert (g.width, g.height, g.frame_id) == (640, 480, 'left_optical')
    assert g.fx_right == 500.0


def test_q_matches_image_geometry_update_q():
    g = StereoGeometry.from_camera_info(info(fx=500, fy=510, cx=320, cy=240),
                                        info(fx=500, fy=510, cx=330, cy=240, tx=-60.0))
    tx = -0.12
    expected = np.array([
        [510 * tx, 0, 0, -510 * 320 * tx],
        [0, 500 * tx, 0, -500 * 240 * tx],
        [0, 0, 0, 500 * 510 * tx],
        [0, 0, -510, 510 * (320 - 330)],
    ])
    np.testing.assert_allclose(g.Q, expected, rtol=1e-12)


def test_depth_is_fx_baseline_over_offset_adjusted_disparity(motorcycle_dir):
    calib = read_middlebury_calib(motorcycle_dir / 'calib.txt')
    g = StereoGeometry.from_middlebury(calib)
    assert g.disparity_offset == pytest.approx(-calib.doffs)
    disp = np.full((g.height, g.width), 40.0, dtype=np.float32)
    depth = g.depth_from_disparity(disp)
    # Middlebury: Z[mm] = baseline * f / (d + doffs)
    expected_m = 193.001 * 999.421 / (40.0 + 32.778) / 1000.0
    np.testing.assert_allclose(depth, expected_m, rtol=1e-6)


def test_depth_is_nan_for_nonpositive_nonfinite_and_beyond_infinity_disparity():
    g = StereoGeometry(fx=500, fy=500, cx=100, cy=50, cx_right=90, baseline=0.1,
                       width=6, height=1)
    disp = np.array([[5.0, 0.0, -1.0, np.nan, np.inf, 10.0]], dtype=np.float32)
    depth = g.depth_from_disparity(disp)
    # offset = +10: d = 5 and d = 10 are at or beyond infinity
    assert np.isnan(depth).all()
    disp[0, 5] = 20.0
    assert g.depth_from_disparity(disp)[0, 5] == pytest.approx(500 * 0.1 / 10.0)


def test_points_equal_opencv_reproject_with_q():
    g = StereoGeometry(fx=400, fy=410, cx=30.5, cy=20.25, cx_right=35.0, baseline=0.2,
                       width=64, height=48)
    rng = np.random.default_rng(1)
    disp = rng.uniform(1.0, 60.0, (48, 64)).astype(np.float32)
    pts = g.points_from_disparity(disp)
    ref = cv2.reprojectImageTo3D(disp, g.Q)
    np.testing.assert_allclose(pts, ref, rtol=1e-4)


def test_check_image_size_names_both_sizes():
    g = StereoGeometry(fx=1, fy=1, cx=0, cy=0, cx_right=0, baseline=1, width=640, height=480)
    g.check_image_size(480, 640)
    with pytest.raises(InputError, match=r'image size 320x240 does not match .* 640x480'):
        g.check_image_size(240, 320)


@pytest.mark.parametrize(('left', 'right', 'pattern'), [
    (info(), info(fy=501.0, tx=-50.0), r'not rectified: fy differs, left P\[5\]=500.0, right'),
    (info(), info(cy=241.0, tx=-50.0), r'not rectified: cy differs, left P\[6\]=240.0, right'),
    (info(), info(tx=50.0), r'P\[3\]=50.0 has the wrong sign'),
    (info(), info(tx=0.0), r'P\[3\] is 0, i.e. zero baseline'),
    (info(), info(width=320, tx=-50.0), r'sizes differ: left 640x480, right 320x480'),
    (info(fx=0.0), info(tx=-50.0), r'left camera_info.p: focal lengths must be positive'),
])
def test_unrectified_pair_is_rejected(left, right, pattern):
    with pytest.raises(InputError, match=pattern):
        StereoGeometry.from_camera_info(left, right)


def test_camera_info_with_short_p_is_rejected():
    bad = info()
    bad.p = [1.0] * 9
    with pytest.raises(InputError, match=r'left camera_info.p: expected 12 values, got 9'):
        StereoGeometry.from_camera_info(bad, info(tx=-50.0))


def test_nonpositive_baseline_is_rejected_by_the_dataclass():
    with pytest.raises(InputError, match=r'baseline must be positive \(metres\), got -0.1'):
        StereoGeometry(fx=1, fy=1, cx=0, cy=0, cx_right=0, baseline=-0.1, width=2, height=2)


def test_middlebury_calib_is_parsed(motorcycle_dir):
    calib = read_middlebury_calib(motorcycle_dir / 'calib.txt')
    assert calib.cam0[0, 0] == 999.421 and calib.cam1[0, 2] == 326.96
    assert (calib.width, calib.height, calib.ndisp) == (741, 497, 70)
    assert calib.baseline_mm == 193.001 and calib.doffs == 32.778


def test_middlebury_calib_with_missing_keys_is_rejected(tmp_path):
    path = tmp_path / 'calib.txt'
    path.write_text('cam0=[1 0 0; 0 1 0; 0 0 1]\n')
    with pytest.raises(InputError, match=r"missing keys \['cam1', 'baseline'"):
        read_middlebury_calib(path)
