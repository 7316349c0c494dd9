"""cloud_arrays: points equal OpenCV's reprojection with the same Q, NaN exactly where
invalid, each stereo_image_proc layout's byte size, decimation, depth range, mask, colour."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from orstereo_ros.errors import InputError
from orstereo_ros.geometry import StereoGeometry, read_middlebury_calib
from orstereo_ros.pointcloud import cloud_arrays, cloud_layout, pack_rgb, unpack_rgb


@pytest.fixture(scope='module')
def geometry(motorcycle_dir) -> StereoGeometry:
    return StereoGeometry.from_middlebury(read_middlebury_calib(motorcycle_dir / 'calib.txt'))


@pytest.fixture(scope='module')
def disparity(geometry) -> np.ndarray:
    """Smooth random disparity with invalid pixels of every kind sprinkled in."""
    rng = np.random.default_rng(7)
    d = rng.uniform(5.0, 70.0, (geometry.height, geometry.width)).astype(np.float32)
    flat = d.reshape(-1)
    idx = rng.choice(flat.size, 4000, replace=False)
    flat[idx[:1000]] = np.nan
    flat[idx[1000:2000]] = np.inf
    flat[idx[2000:3000]] = 0.0
    flat[idx[3000:]] = -3.0
    return d


def expected_valid(disp: np.ndarray, geometry: StereoGeometry) -> np.ndarray:
    with np.errstate(invalid='ignore'):
        return np.isfinite(disp) & (disp > 0) & (disp - geometry.disparity_offset > 0)


def reference(disp: np.ndarray, geometry: StereoGeometry) -> np.ndarray:
    """OpenCV with the same (full) Q: the independent computation."""
    return cv2.reprojectImageTo3D(np.nan_to_num(disp, nan=1.0, posinf=1.0), geometry.Q)


def reference64(disp: np.ndarray, geometry: StereoGeometry) -> np.ndarray:
    """Q applied per pixel in float64: [X Y Z W] = Q [u v d 1]."""
    h, w = disp.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    uvd1 = np.stack([u, v, disp.astype(np.float64), np.ones_like(u)], axis=-1)
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        xyzw = uvd1 @ geometry.Q.T
        return xyzw[..., :3] / xyzw[..., 3:]


def assert_points_close(actual: np.ndarray, expected: np.ndarray, rtol: float = 1e-4) -> None:
    """|p - p_ref| <= rtol |p_ref| per point (relative to the point, not per coordinate:
    a coordinate near 0, e.g. Y on the principal row, has no meaningful relative error)."""
    err = np.linalg.norm(actual.astype(np.float64) - expected, axis=-1)
    bound = rtol * np.linalg.norm(expected.astype(np.float64), axis=-1)
    assert np.all(err <= bound), f'max relative error {np.max(err / bound) * rtol:.3g}'


def test_organized_points_equal_opencv_reproject_and_nan_exactly_where_invalid(
        geometry, disparity):
    cloud = cloud_arrays(disparity, geometry)
    valid = expected_valid(disparity, geometry)
    assert valid.sum() == disparity.size - 4000  # nan, inf, 0 and -3 are all invalid
    np.testing.assert_array_equal(cloud.valid, valid)
    assert cloud.xyz.shape == (geometry.height, geometry.width, 3)
    nan = np.isnan(cloud.xyz)
    np.testing.assert_array_equal(nan.any(axis=-1), ~valid)
    np.testing.assert_array_equal(nan.all(axis=-1), ~valid)
    assert_points_close(cloud.xyz[valid], reference(disparity, geometry)[valid])
    np.testing.assert_allclose(cloud.xyz[valid], reference64(disparity, geometry)[valid],
                               rtol=1e-5)
    assert not cloud.is_dense
    # Middlebury depth formula as a third opinion: Z[mm] = B f / (d + doffs)
    z_mm = 193.001 * 999.421 / (disparity[valid] + 32.778)
    np.testing.assert_allclose(cloud.xyz[valid][:, 2] * 1000.0, z_mm, rtol=1e-5)


@pytest.mark.parametrize(('colour', 'padded', 'step', 'fields'), [
    (True, True, 32, (('x', 0), ('y', 4), ('z', 8), ('rgb', 16))),
    (False, True, 16, (('x', 0), ('y', 4), ('z', 8))),
    (True, False, 16, (('x', 0), ('y', 4), ('z', 8), ('rgb', 12))),
    (False, False, 12, (('x', 0), ('y', 4), ('z', 8))),
])
def test_each_layout_has_stereo_image_proc_point_step_and_byte_size(
        geometry, disparity, colour, padded, step, fields):
    assert cloud_layout(colour, padded) == (step, fields)
    image = np.full((geometry.height, geometry.width, 3), 9, np.uint8) if colour else None
    cloud = cloud_arrays(disparity, geometry, colour=image, padded=padded)
    assert (cloud.point_step, cloud.fields) == (step, fields)
    assert cloud.points.nbytes == geometry.width * geometry.height * step
    assert (cloud.height, cloud.width) == (geometry.height, geometry.width)
    valid = cloud.valid
    assert_points_close(cloud.xyz[valid], reference(disparity, geometry)[valid])
    raw = cloud.points.view(np.uint8).reshape(geometry.height, geometry.width, step)
    if padded:
        assert not raw[..., 12:16].any()
    if colour:
        offset = dict(fields)['rgb']
        np.testing.assert_array_equal(raw[0, 0, offset:offset + 4], [9, 9, 9, 0])
        if padded:
            assert not raw[..., 20:].any()


def test_unorganized_cloud_holds_valid_points_only_in_row_major_order(geometry, disparity):
    cloud = cloud_arrays(disparity, geometry, organized=False, padded=False)
    valid = expected_valid(disparity, geometry)
    n = int(valid.sum())
    assert (cloud.height, cloud.width, cloud.is_dense) == (1, n, True)
    assert cloud.points.nbytes == n * 12
    assert_points_close(cloud.xyz, reference(disparity, geometry)[valid])
    assert not np.isnan(cloud.xyz).any()


def test_stride_decimates_both_directions(geometry, disparity):
    cloud = cloud_arrays(disparity, geometry, stride=3)
    h, w = -(-geometry.height // 3), -(-geometry.width // 3)
    assert cloud.xyz.shape == (h, w, 3) and cloud.points.nbytes == h * w * 16
    ref = reference(disparity, geometry)[::3, ::3]
    valid = expected_valid(disparity, geometry)[::3, ::3]
    assert_points_close(cloud.xyz[valid], ref[valid])
    assert np.isnan(cloud.xyz[~valid]).all()


def test_depth_range_and_mask_turn_points_invalid(geometry, disparity):
    mask = np.ones(disparity.shape, bool)
    mask[:, :100] = False
    cloud = cloud_arrays(disparity, geometry, min_depth=2.5, max_depth=3.5, mask=mask)
    z = reference(disparity, geometry)[..., 2]
    keep = expected_valid(disparity, geometry) & mask & (z >= 2.5) & (z <= 3.5)
    # compare away from float rounding at the two limits
    near_limit = (np.abs(z - 2.5) < 1e-4) | (np.abs(z - 3.5) < 1e-4)
    np.testing.assert_array_equal(cloud.valid[~near_limit], keep[~near_limit])
    assert np.isnan(cloud.xyz[~cloud.valid]).all()
    assert np.nanmin(cloud.xyz[..., 2]) >= 2.5 - 1e-4 and np.nanmax(cloud.xyz[..., 2]) <= 3.5 + 1e-4
    assert 0 < cloud.valid.sum() < keep.size


def test_rgb_is_packed_as_pcl_bytes_b_g_r(geometry):
    d = np.full((geometry.height, geometry.width), 40.0, np.float32)
    image = np.zeros((geometry.height, geometry.width, 3), np.uint8)
    image[..., 0], image[..., 1], image[..., 2] = 10, 20, 30
    image[5, 6] = (255, 128, 1)
    cloud = cloud_arrays(d, geometry, colour=image)
    raw = cloud.points.view(np.uint8).reshape(geometry.height, geometry.width, 32)
    np.testing.assert_array_equal(raw[0, 0, 16:20], [30, 20, 10, 0])
    np.testing.assert_array_equal(raw[5, 6, 16:20], [1, 128, 255, 0])
    np.testing.assert_array_equal(unpack_rgb(cloud.rgb), image)
    packed = pack_rgb(np.array([255, 128, 1], np.uint8))
    assert packed.view(np.uint32) == 0x00FF8001


def test_grey_and_float_colour_are_accepted(geometry):
    d = np.full((geometry.height, geometry.width), 40.0, np.float32)
    grey = np.full(d.shape, 77, np.uint8)
    np.testing.assert_array_equal(unpack_rgb(cloud_arrays(d, geometry, colour=grey).rgb)[0, 0],
                                  [77, 77, 77])
    rgb = np.full(d.shape + (3,), 0.5, np.float32)
    np.testing.assert_array_equal(unpack_rgb(cloud_arrays(d, geometry, colour=rgb).rgb)[0, 0],
                                  [128, 128, 128])


def test_allocator_receives_the_exact_byte_count(geometry, disparity):
    sizes = []

    def allocate(n):
        sizes.append(n)
        return np.zeros(n, np.uint8)

    cloud = cloud_arrays(disparity, geometry, organized=False, allocate=allocate)
    assert sizes == [cloud.width * 16]


@pytest.mark.parametrize(('kwargs', 'pattern'), [
    ({'stride': 0}, r'stride: expected an integer >= 1, got 0'),
    ({'min_depth': 5.0, 'max_depth': 1.0}, r'expected 0 <= min_depth < max_depth, got 5.0, 1.0'),
    ({'mask': np.ones((3, 3), bool)}, r'mask: expected shape \(497, 741\), got \(3, 3\)'),
    ({'colour': np.zeros((3, 3, 3), np.uint8)}, r'colour: expected .* got \(3, 3, 3\)'),
])
def test_bad_arguments_are_named(geometry, disparity, kwargs, pattern):
    with pytest.raises(InputError, match=pattern):
        cloud_arrays(disparity, geometry, **kwargs)


def test_disparity_of_the_wrong_size_or_type_is_rejected(geometry):
    with pytest.raises(InputError, match=r'image size 10x4 does not match .* 741x497'):
        cloud_arrays(np.ones((4, 10), np.float32), geometry)
    pattern = r'disparity: expected \(H, W\) float, got \(497, 741\) int32'
    with pytest.raises(InputError, match=pattern):
        cloud_arrays(np.ones((497, 741), np.int32), geometry)
