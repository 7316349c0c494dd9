"""Render a fixed synthetic set in Middlebury 2014 scene format.

`python -m orstereo_ros.synth.make_set --out DIR --count N --height H --width W
--max-disparity D --seed S [--scene default|detail] [--full-range]` writes
DIR/synth_SSSSSS/ per pair (seed S + i): im0.png, im1.png (RGB), disp0GT.pfm, disp1GT.pfm
(float32 px, x_right = x_left - d), mask0nocc.png (255 = non-occluded, 128 = occluded or out
of view, 0 = no GT; Middlebury convention) and calib.txt (a plausible camera: f = 0.8 * width
px, baseline 100 mm, doffs 0). --scene picks a scene preset of synth.render. The writing
lives in synth.render_set.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from orstereo_ros.synth.photometric import PHOTOMETRIC_PRESETS
from orstereo_ros.synth.render import SCENE_PRESETS
from orstereo_ros.synth.render_set import render_set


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
    render_set(args.out, args.count, args.height, args.width, args.max_disparity, args.seed,
               args.photometric, args.scene, args.full_range)


if __name__ == '__main__':
    main()
