"""Every benchmark, by name: `python -m orstereo_ros.benchmark [NAME] [options]`.

`python -m orstereo_ros.benchmark NAME --help` lists the options of NAME (default: backends).
Results: docs/BENCHMARKS.md. The benchmarks:
"""

from __future__ import annotations

import importlib
import sys

# The default benchmark's command line, for callers that build or check it.
from orstereo_ros.benchmarks.backends import build_parser, engine_config

__all__ = ['BENCHMARKS', 'build_parser', 'engine_config', 'main']

# name -> what it measures (each is orstereo_ros.benchmarks.<name>, with main(argv))
BENCHMARKS = {
    'backends': 'speed and peak memory of every backend at 540p, 1080p and 4K',
    'confidence': 'EPE and bad-2 per confidence decile on scenes with GT',
    'pointcloud': 'the 4K point cloud in every layout against cv2.reprojectImageTo3D',
    'dds_stream': 'a stereo stream through stereo_node over localhost DDS',
    'fleet': 'process_bag --ray against the in-process path over rendered bags',
    'render': 'rendered training pairs per second',
    'adaptive_tiles': 'which phase-1 evidence predicts the phase-2 tiles that lower the error',
}


def main(argv: list[str] | None = None) -> int:
    """Entry point: run benchmark NAME (argv[0]), else backends with all of argv."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (['-h'], ['--help']):
        print(__doc__ + '\n'.join(f'  {name:<11} {what}' for name, what in BENCHMARKS.items()))
        print('\nbackends options:')
    name = argv.pop(0) if argv and argv[0] in BENCHMARKS else 'backends'
    return importlib.import_module(f'orstereo_ros.benchmarks.{name}').main(argv) or 0


if __name__ == '__main__':
    sys.exit(main())
