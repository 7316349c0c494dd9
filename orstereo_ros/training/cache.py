"""A pre-rendered training set on disk: render once (in the background), train on it often.

On a 2-core machine, rendering a pair and running SGBM on it inside the data loader takes
about as much CPU as a sixth of a training step, and the loader process competes with the
network's threads. `python -m orstereo_ros.training.cache --out DIR --count N` renders
samples of a recipe into shards (`shard_<first seed>.npz`, written to a temporary name and
renamed, so a shard on disk is always whole); `Trainer` with `cache_dir` reads them with no
loader process, and a renderer still running beside it adds shards that the next pass over
the folder picks up. Each pass shuffles shards and samples and flips a random half of them
vertically (a valid augmentation for rectified pairs). The cache itself lives in
training.sample_cache.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from orstereo_ros.errors import InputError
from orstereo_ros.synth.render import SCENE_PRESETS
from orstereo_ros.training.data import SampleConfig
from orstereo_ros.training.sample_cache import write_cache


def main(argv: list[str] | None = None) -> None:
    d = SampleConfig()
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--out', required=True, help='cache folder (created; resumed if present)')
    p.add_argument('--count', type=int, required=True, help='samples to add')
    p.add_argument('--from-run', metavar='RUN_DIR',
                   help="take the sample recipe from a run's train_config.json")
    p.add_argument('--height', type=int, default=d.height)
    p.add_argument('--width', type=int, default=d.width)
    p.add_argument('--max-disparity', type=float, default=d.max_disparity)
    p.add_argument('--scene', default=d.scene, choices=sorted(SCENE_PRESETS),
                   help='scene preset of synth.render')
    p.add_argument('--shard-size', type=int, default=32)
    a = p.parse_args(argv)
    if a.from_run:
        saved = json.loads((Path(a.from_run) / 'train_config.json').read_text())['sample']
        cfg = SampleConfig(**saved)
    else:
        cfg = SampleConfig(height=a.height, width=a.width, max_disparity=a.max_disparity,
                           scene=a.scene)
    try:
        write_cache(Path(a.out), cfg, a.count, a.shard_size)
    except InputError as err:
        p.error(str(err))


if __name__ == '__main__':
    main()
