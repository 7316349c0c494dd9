"""Render a fixed synthetic set in Middlebury 2014 scene format.

`python -m orstereo_ros.synth.make_set --out DIR --count N --height H --width W
--max-disparity D --seed S [--scene default|detail] [--full-range]` writes
DIR/synth_SSSSSS/ per pair (seed S + i): im0.png, im1.png (RGB), disp0GT.pfm, disp1GT.pfm
(float32 px, x_right = x_left - d), mask0nocc.png (255 = non-occluded, 128 = occluded or out
of view, 0 = no GT; Middlebury convention) and calib.txt (a plausible camera: f = 0.8 * width
px, baseline 100 mm, doffs 0). --scene picks a scene preset of synth.render.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from orstereo_ros.errors import ConfigError, InputError
from orstereo_ros.pfm import write_pfm
from orstereo_ros.synth.photometric import PHOTOMETRIC_PRESETS
from orstereo_ros.synth.render import SCENE_PRESETS, SyntheticPair, render_pair, scene_config


def calib_text(width: int, height: int, max_disparity: float) -> str:
    """Middlebury 2014 calib.txt contents for a synthetic rectified pair."""
    f = 0.8 * width
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    ndisp = int(math.ceil(max(max_disparity, 1.0) / 16.0)) * 16
    cam = f'[{f:.3f} 0 {cx:.3f}; 0 {f:.3f} {cy:.3f}; 0 0 1]'
    return (f'cam0={cam}\ncam1={cam}\ndoffs=0\nbaseline=100.0\nwidth={width}\nheight={height}\n'
            f'ndisp={ndisp}\nisint=0\nvmin=0\nvmax={int(math.ceil(max_disparity))}\n'
            'dyavg=0\ndymax=0\n')


def write_scene(folder: Path, pair: SyntheticPair) -> None:
    """Write one pair in Middlebury 2014 format into `folder` (created)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, img in (('im0.png', pair.left), ('im1.png', pair.right)):
        if not cv2.imwrite(str(folder / name), img[:, :, ::-1]):
            raise InputError(f'cannot write {folder / name}')
    write_pfm(folder / 'disp0GT.pfm', np.where(pair.valid, pair.disp_left, np.inf))
    write_pfm(folder / 'disp1GT.pfm', pair.disp_right)
    mask = np.where(pair.occlusion, 128, 255).astype(np.uint8)
    mask[~pair.valid] = 0
    cv2.imwrite(str(folder / 'mask0nocc.png'), mask)
    h, w = pair.disp_left.shape
    (folder / 'calib.txt').write_text(calib_text(w, h, float(np.max(pair.disp_left))))


def main(argv: list[str] | None = None) -> None:
    """Render --count pairs and write them as scene folders under --out."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', required=True, type=Path)
    ap.add_argument('--count', type=int, default=10)
    ap.add_argument('--height', type=int, default=3008)
    ap.add_argument('--width', type=int, default=4112)
    ap.add_argument('--max-disparity', type=float, default=1200.0)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--photometric', default='full', choices=sorted(PHOTOMETRIC_PRESETS),
                    help="photometric differences: 'full' (training ranges), 'mild' (a "
                         "well-calibrated rig) or 'none' (clean images)")
    ap.add_argument('--scene', default='default', choices=sorted(SCENE_PRESETS),
                    help="scene preset: 'default' or 'detail' (thin wires, lattices, trusses, "
                         "fine texture, strong slant: detail a low-resolution pass loses)")
    ap.add_argument('--full-range', action='store_true',
                    help='every pair spans nearly all of --max-disparity (its range is 0.95-1.0 '
                         'x it, its nearest shape at 0.9-1.0 x that): an evaluation set whose '
                         'every pair has the large disparities')
    args = ap.parse_args(argv)
    if args.count < 1:
        raise ConfigError(f'--count must be >= 1, got {args.count}')
    options: dict = {'photometric': PHOTOMETRIC_PRESETS[args.photometric]}
    if args.full_range:
        options.update(disparity_fraction=(0.95, 1.0), front_at_max=1.0)
    config = scene_config(args.scene, **options)
    for i in tqdm(range(args.count), desc='render'):
        seed = args.seed + i
        pair = render_pair(seed, args.height, args.width, args.max_disparity, config)
        write_scene(args.out / f'synth_{seed:06d}', pair)


if __name__ == '__main__':
    main()
