"""Every benchmark, by name: `python -m benchmarks [NAME] [options]` from the repository root
(or `python -m benchmarks.NAME [options]`). Not part of the installed package: they measure it.

`python -m benchmarks NAME --help` lists the options of NAME (default: backends).
Results: docs/BENCHMARKS.md. The benchmarks:
"""

from __future__ import annotations

import importlib
import sys

__all__ = ['BENCHMARKS', 'main']

# name -> what it measures (each is benchmarks.<name>, with main(argv))
BENCHMARKS = {
    'backends': 'speed and peak memory of every backend at 540p, 1080p and 4K',
    'confidence': 'EPE and bad-2 per confidence decile on scenes with GT',
    'pointcloud': 'the 4K point cloud in every layout against cv2.reprojectImageTo3D',
    'dds_stream': 'a stereo stream through stereo_node over localhost DDS',
    'fleet': 'process_bag --ray against the in-process path over rendered bags (--s3: '
             'flights in S3 on a ray start --head cluster, bags/hour)',
    'local_cluster': 'a moto S3 server and a Ray head on 127.0.0.1, as the fleet tests use '
                     '(until Ctrl-C)',
    'render': 'rendered training pairs per second',
    'adaptive_tiles': 'which phase-1 evidence predicts the phase-2 tiles that lower the error',
    'stages': "where one frame's time goes, stage by stage, against SGBM in the same process",
}


def main(argv: list[str] | None = None) -> int:
    """Run benchmark NAME (argv[0]), else backends with all of argv; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (['-h'], ['--help']):
        print(__doc__ + '\n'.join(f'  {name:<11} {what}' for name, what in BENCHMARKS.items()))
        print('\nbackends options:')
    name = argv.pop(0) if argv and argv[0] in BENCHMARKS else 'backends'
    return importlib.import_module(f'benchmarks.{name}').main(argv) or 0
