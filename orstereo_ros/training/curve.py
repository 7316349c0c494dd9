"""Draw a run's training curve: `python -m orstereo_ros.training.curve RUN --out PNG`.

RUN is a run folder (or its log.csv). The picture shows the loop's validation EPE of phase 1,
of the refinement and of the refinement's starts against the step, with the hours of training
along the top (training.validation_curve); the same points are printed as a table. Example:
`python -m orstereo_ros.training.curve runs/orstereo_small --out docs/pictures/training_curve.png`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from orstereo_ros.training.validation_curve import SERIES, draw_curve, read_validation
from orstereo_ros.visualize import write_png


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('run', type=Path, help='run folder (with log.csv) or a log.csv')
    p.add_argument('--out', type=Path, required=True, help='PNG to write')
    a = p.parse_args(argv)
    log_csv = a.run / 'log.csv' if a.run.is_dir() else a.run
    points = read_validation(log_csv)
    write_png(a.out, draw_curve(points, title=f'{log_csv.parent.name}: loop validation'))
    print('| step | hours | ' + ' | '.join(label for _, label, _ in SERIES) + ' |')
    print('|---:|---:|' + '---:|' * len(SERIES))
    for pt in points:
        print(f'| {pt.step} | {pt.hours:.1f} | '
              + ' | '.join(f'{pt.epe[c]:.2f}' for c, _, _ in SERIES) + ' |')
    print(f'wrote {a.out}')


if __name__ == '__main__':
    main()
