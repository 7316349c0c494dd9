"""make_sample_bag: a bag of rectified left/right Image + CameraInfo from a real or rendered scene.

    python -m orstereo_ros.make_sample_bag moto --scene ../shared/data/middlebury2014_Q_motorcycle
    python -m orstereo_ros.make_sample_bag out_bag --synthetic --size 320x240 --frames 5
    python -m orstereo_ros.make_sample_bag out_png --synthetic --compressed png
"""

from __future__ import annotations

import argparse
import sys

from orstereo_ros.apps.sample import SampleSpec, real_frames, synthetic_frames, write_sample_bag
from orstereo_ros.errors import OrstereoError
from orstereo_ros.settings import parse_size


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='make_sample_bag', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('output', help="bag folder, or a file ending in '.mcap'; must not exist")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument('--scene', help='a real scene (Middlebury 2003/2005/2014, KITTI, ...)')
    src.add_argument('--synthetic', action='store_true', help='rendered scenes, exact GT')
    p.add_argument('--frames', type=int, default=5, help='frames to write (default 5)')
    p.add_argument('--rate', type=float, default=10.0, help='frame rate in Hz (default 10)')
    p.add_argument('--size', type=parse_size, default=(320, 240),
                   help='WxH of rendered scenes (default 320x240)')
    p.add_argument('--scale', type=float, default=1.0, help='downscale real scenes (0 < s <= 1)')
    p.add_argument('--max-disparity', type=float, default=48.0,
                   help='disparity range of rendered scenes, px (default 48)')
    p.add_argument('--seed', type=int, default=0, help='first render seed (default 0)')
    p.add_argument('--namespace', default='/stereo', help="topic namespace (default '/stereo')")
    p.add_argument('--compression', choices=['none', 'zstd', 'lz4'], default='zstd',
                   help='MCAP chunk compression (default zstd)')
    p.add_argument('--compressed', choices=['png', 'jpeg'], default=None,
                   help='write the images as sensor_msgs/CompressedImage on '
                   '<side>/image_rect/compressed (image_transport compressed), png (lossless) '
                   'or jpeg; default raw Image on <side>/image_rect')
    p.add_argument('--jpeg-quality', type=int, default=95, help='jpeg quality (default 95)')
    return p


def run_cli(args: argparse.Namespace) -> int:
    """Write the sample bag of a parsed command line; returns the exit status."""
    if args.frames < 1 or args.rate <= 0 or not 0 < args.scale <= 1:
        print('make_sample_bag: --frames >= 1, --rate > 0 and 0 < --scale <= 1 required',
              file=sys.stderr)
        return 2
    spec = SampleSpec(namespace=args.namespace, rate_hz=args.rate, compression=args.compression,
                      image_format=args.compressed or 'raw', jpeg_quality=args.jpeg_quality)
    try:
        if args.synthetic:
            width, height = args.size
            frames = synthetic_frames(args.frames, height, width, args.max_disparity, args.seed)
        else:
            frames = real_frames(args.scene, args.frames, args.scale)
        count, gt = write_sample_bag(args.output, frames, spec)
    except OrstereoError as err:
        print(f'make_sample_bag: {err}', file=sys.stderr)
        return 1
    where = f', ground truth in {gt}' if gt else ', no ground truth'
    print(f'{args.output}: {count} stereo frames on {spec.topic("left", spec.image_leaf)} '
          f'and {spec.topic("right", spec.image_leaf)}{where}')
    return 0
