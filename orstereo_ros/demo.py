"""Demo on a bundled real pair: Middlebury 2014 Motorcycle -> ROS messages -> synchronizer ->
SGBM -> DisparityImage + PointCloud2 -> a colourised disparity PNG and a .ply point cloud.

`python -m orstereo_ros.demo [--data DIR] [--out out/demo]`; prints a one-line summary with
the end-point error against the ground truth.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from orstereo_ros.engine import create_backend
from orstereo_ros.errors import InputError, OrstereoError
from orstereo_ros.geometry import StereoGeometry, read_middlebury_calib
from orstereo_ros.pfm import read_pfm
from orstereo_ros.ros.image_codec import image_to_rgb, numpy_to_image
from orstereo_ros.ros.messages import (
    camera_info_pair_from_calib,
    disparity_image_to_numpy,
    make_disparity_image,
    make_point_cloud,
)
from orstereo_ros.ros.sync import StereoSynchronizer, stamp_ns

DEFAULT_DATA = (Path(__file__).resolve().parents[1] / '..' / 'shared' / 'data'
                / 'middlebury2014_Q_motorcycle')
STAMP_NS = 1_700_000_000_000_000_000


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f'cannot read image {path}')
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def colourise(disparity: np.ndarray, max_disparity: float) -> np.ndarray:
    """(H, W) disparity -> (H, W, 3) BGR uint8 (turbo colour map, black where invalid)."""
    valid = np.isfinite(disparity) & (disparity > 0)
    scaled = np.clip(np.nan_to_num(disparity) / max_disparity * 255.0, 0, 255).astype(np.uint8)
    image = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    image[~valid] = 0
    return image


def write_ply(path: Path, cloud) -> int:
    """Write the finite points of a PointCloud2 (x, y, z [, rgb]) as binary PLY; returns count."""
    offsets = {f.name: f.offset for f in cloud.fields}
    raw = np.frombuffer(cloud.data, np.uint8).reshape(-1, cloud.point_step)
    xyz = np.stack([raw[:, offsets[a]:offsets[a] + 4].copy().view('<f4')[:, 0]
                    for a in 'xyz'], axis=1)
    keep = np.isfinite(xyz).all(axis=1)
    dtype = [('x', '<f4'), ('y', '<f4'), ('z', '<f4')]
    has_rgb = 'rgb' in offsets
    if has_rgb:
        dtype += [('red', 'u1'), ('green', 'u1'), ('blue', 'u1')]
    vertices = np.empty(int(keep.sum()), dtype=dtype)
    for i, axis in enumerate('xyz'):
        vertices[axis] = xyz[keep, i]
    if has_rgb:
        o = offsets['rgb']  # bytes b, g, r
        vertices['blue'], vertices['green'], vertices['red'] = (raw[keep, o + k] for k in range(3))
    header = ['ply', 'format binary_little_endian 1.0', f'element vertex {vertices.size}',
              'property float x', 'property float y', 'property float z']
    if has_rgb:
        header += ['property uchar red', 'property uchar green', 'property uchar blue']
    header.append('end_header')
    with path.open('wb') as f:
        f.write(('\n'.join(header) + '\n').encode('ascii'))
        f.write(vertices.tobytes())
    return int(vertices.size)


def run(data: Path, out: Path) -> str:
    """Run the demo; returns the summary line."""
    t0 = time.perf_counter()
    calib = read_middlebury_calib(data / 'calib.txt')
    left_info, right_info = camera_info_pair_from_calib(
        calib.cam0, calib.cam1, calib.width, calib.height, calib.baseline_mm / 1000.0,
        'left_optical', right_frame_id='right_optical', stamp=STAMP_NS)
    left_msg = numpy_to_image(read_rgb(data / 'im0.png'), 'rgb8', left_info.header)
    right_msg = numpy_to_image(read_rgb(data / 'im1.png'), 'rgb8', right_info.header)

    # The path a live node takes: four streams -> synchronizer -> one matched set.
    sync = StereoSynchronizer(queue_size=5)
    for stream, msg in (('left_image', left_msg), ('left_info', left_info),
                        ('right_image', right_msg), ('right_info', right_info)):
        sync.add(stream, msg, stamp_ns(msg.header))
    matched = sync.take(timeout=1.0)
    if matched is None:
        raise OrstereoError('the synchronizer matched no set')
    geometry = StereoGeometry.from_camera_info(matched.left_info, matched.right_info)
    left, right = image_to_rgb(matched.left_image), image_to_rgb(matched.right_image)
    geometry.check_image_size(*left.shape[:2])

    backend = create_backend('sgbm', max_disparity=calib.ndisp or 128)
    result = backend.infer(left, right)
    disparity = result.disparity
    header = matched.left_info.header
    disp_msg = make_disparity_image(disparity, geometry, header, min_disparity=0.0,
                                    max_disparity=float(calib.ndisp or disparity.max()))
    not_occluded = result.occlusion < 0.5
    cloud = make_point_cloud(disparity, geometry, header, colour=left, mask=not_occluded,
                             max_depth=20.0)

    gt = read_pfm(data / 'disp0GT.pfm')
    has_gt = np.isfinite(gt)
    error = np.abs(disparity - gt)
    epe = float(error[has_gt].mean())
    nocc_path = data / 'mask0nocc.png'
    nocc = cv2.imread(str(nocc_path), cv2.IMREAD_GRAYSCALE) == 255 if nocc_path.is_file() \
        else has_gt
    epe_nocc = float(error[nocc & has_gt].mean())
    bad2 = float((error[nocc & has_gt] > 2.0).mean() * 100.0)

    out.mkdir(parents=True, exist_ok=True)
    # The PNG shows the message's values back in raw pixels (what a subscriber would see).
    shown = disparity_image_to_numpy(disp_msg) + np.float32(geometry.disparity_offset)
    shown[disparity_image_to_numpy(disp_msg) < disp_msg.min_disparity] = np.nan
    cv2.imwrite(str(out / 'disparity.png'), colourise(shown, float(calib.ndisp or 128)))
    n_points = write_ply(out / 'cloud.ply', cloud)
    seconds = time.perf_counter() - t0
    return (f'demo: Motorcycle {calib.width}x{calib.height}, sgbm: EPE {epe:.2f} px '
            f'(non-occluded {epe_nocc:.2f} px, bad-2 {bad2:.1f} %), DisparityImage f={disp_msg.f}'
            f' t={disp_msg.t:.6f}, PointCloud2 {cloud.width}x{cloud.height} '
            f'({n_points} finite points) -> {out}/cloud.ply, {out}/disparity.png, '
            f'{seconds:.2f} s')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA,
                        help='folder with calib.txt, im0.png, im1.png, disp0GT.pfm')
    parser.add_argument('--out', type=Path, default=Path('out/demo'))
    args = parser.parse_args(argv)
    try:
        print(run(args.data.resolve(), args.out))
    except OrstereoError as err:
        print(f'demo failed: {err}')
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
