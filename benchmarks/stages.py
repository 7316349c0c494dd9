"""Where one frame's time goes: `python -m benchmarks.stages`.

SGBM (the backends benchmark's range: 256 px at 4K, scaled with the width) on the rendered pair
first, then one frame of the default engine (the node's parameters: --params-file, -p
NAME:=VALUE), in the same process. Each network pass is timed around the runner's call; the
engine's other stages are the cumulative seconds cProfile gives their functions (the profile
costs little: a frame makes a few thousand Python calls). Each stage is printed in seconds and
as a multiple of SGBM's time, as a Markdown table.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from typing import Any

import numpy as np

from benchmarks.backends import parse_size
from orstereo_ros.engine.engine import StereoEngine
from orstereo_ros.engine.sgbm import SgbmBackend, SgbmConfig
from orstereo_ros.errors import ConfigError
from orstereo_ros.metrics import disparity_metrics
from orstereo_ros.ros.parameters import table as P
from orstereo_ros.synth.render import render_pair


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='python -m benchmarks.stages',
                                description=__doc__.splitlines()[0])
    p.add_argument('--size', default=(2160, 3840), type=parse_size,
                   help='4k / 1080p / 540p or WxH (default 4k)')
    p.add_argument('--max-disparity', type=int, default=256,
                   help='SGBM range at 4K; scaled with the width for smaller sizes')
    P.add_arguments(p)
    return p


def _cumulative(stats: dict[Any, Any], name: str, caller: str | None = None) -> float:
    """Seconds in functions called `name` (only the calls from `caller`, if given)."""
    total = 0.0
    for (_, _, func), (_, _, _, cum, callers) in stats.items():
        if func != name:
            continue
        total += cum if caller is None else sum(v[3] for k, v in callers.items()
                                                if k[2] == caller)
    return total


def stage_rows(engine: StereoEngine, left: np.ndarray, right: np.ndarray
               ) -> tuple[list[tuple[str, float]], Any]:
    """[(stage, seconds)] of one engine.infer(left, right), and its result."""
    passes: list[float] = []
    refine = engine.runner.refine

    def timed(*args: Any) -> Any:
        t = time.perf_counter()
        out = refine(*args)
        passes.append(time.perf_counter() - t)
        return out

    engine.runner.refine = timed
    profile = cProfile.Profile()
    t = time.perf_counter()
    profile.enable()
    try:
        res = engine.infer(left, right)
    finally:
        profile.disable()
        del engine.runner.refine
    total = time.perf_counter() - t
    st = pstats.Stats(profile).stats
    tm = res.timings
    sgbm_init = tm.get('sgbm_init', 0.0)
    phase1_net = passes[0] if engine.config.initializer == 'sgbm' and passes else 0.0
    tiles = passes[1:] if phase1_net else passes
    refined = '' if res.phase2_tiles is None else \
        f', {res.phase2_tiles[0]} of {res.phase2_tiles[1]} tiles'
    confidence = _cumulative(st, '_confidence')
    rows = [
        ('engine total', total),
        ('phase 1', tm['phase1']),
        ('  SGBM initializer', sgbm_init),
        ('  refine pass (network)', phase1_net),
        ('  resize to the phase-1 width, warp, rest', tm['phase1'] - sgbm_init - phase1_net),
        ('upsample to full size', _cumulative(st, 'upsample_phase1')),
        ('phase 2', tm.get('phase2', 0.0)),
        ('  warp right by phase 1', _cumulative(st, 'warp_by_disparity', '_refine_tiled')),
        ('  tile choice (confidence map, tile means)',
         _cumulative(st, 'confidence_map', '_refine_tiled')
         + _cumulative(st, 'tile_means', '_refine_tiled')
         + _cumulative(st, 'select_tiles', '_refine_tiled')),
        ('  tile split (network inputs)', _cumulative(st, 'split', '_refine_tiled')),
        (f'  tile passes (network{refined})', sum(tiles)),
        ('  blend tiles', _cumulative(st, 'add', '_refine_tiled')
         + _cumulative(st, 'result', '_refine_tiled')
         + _cumulative(st, 'results', '_refine_tiled')),
        ('  guard (weight and blend)', tm.get('phase2_guard', 0.0)),
        ('confidence', confidence),
        ('input conversion, outputs, rest',
         total - tm['phase1'] - tm.get('phase2', 0.0) - confidence),
    ]
    return rows, res


def main(argv: list[str] | None = None) -> None:
    """Print the stage table of one frame of the default engine against SGBM."""
    args = build_parser().parse_args(argv)
    try:
        cfg = P.engine_config(P.values_from_args(args))
    except ConfigError as err:
        raise SystemExit(f'benchmark: {err}') from None
    h, w = args.size
    pair = render_pair(1, h, w, 1000.0 * w / 3840)
    ndisp = max(16, int(np.ceil(args.max_disparity * w / 3840 / 16)) * 16)
    load = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    t = time.perf_counter()
    sgbm = SgbmBackend(SgbmConfig(max_disparity=ndisp)).infer(pair.left, pair.right)
    t_sgbm = time.perf_counter() - t
    engine = StereoEngine.from_checkpoint(config=cfg)
    rows, res = stage_rows(engine, pair.left, pair.right)
    epe = {name: disparity_metrics(r.disparity, pair.disp_left, pair.valid,
                                   ~pair.occlusion)['epe_noc'] for name, r in
           (('sgbm', sgbm), ('engine', res))}
    print(f'{w}x{h}; runtime {engine.runtime}; load average {load} before, '
          f'{", ".join(f"{x:.2f}" for x in os.getloadavg())} after')
    print()
    print('| stage | s | x SGBM time |')
    print('|---|---:|---:|')
    print(f'| SGBM ({ndisp} disp), same process | {t_sgbm:.3f} | 1.00 |')
    for name, seconds in rows:
        print(f'| {name} | {seconds:.3f} | {seconds / t_sgbm:.2f} |')
    print(f'\nEPE noc px: SGBM {epe["sgbm"]:.3f}, engine {epe["engine"]:.3f}')


if __name__ == '__main__':
    sys.exit(main())
