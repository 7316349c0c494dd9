"""Writing rendered pairs as Middlebury 2014 scene folders (`python -m
orstereo_ros.synth.make_set` renders a set with it)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from orstereo_ros.errors import ConfigError, InputError
from orstereo_ros.pfm import write_pfm
from orstereo_ros.synth.photometric import PHOTOMETRIC_PRESETS
from orstereo_ros.synth.render import SyntheticPair, render_pair, scene_config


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


def render_set(out: Path, count: int, height: int, width: int, max_disparity: float,
               seed: int, photometric: str, scene: str, full_range: bool) -> None:
    """Render `count` pairs (seeds seed, seed + 1, ...) into out/synth_SSSSSS/."""
    if count < 1:
        raise ConfigError(f'--count must be >= 1, got {count}')
    options: dict = {'photometric': PHOTOMETRIC_PRESETS[photometric]}
    if full_range:
        options.update(disparity_fraction=(0.95, 1.0), front_at_max=1.0)
    config = scene_config(scene, **options)
    for i in tqdm(range(count), desc='render'):
        pair = render_pair(seed + i, height, width, max_disparity, config)
        write_scene(out / f'synth_{seed + i:06d}', pair)
