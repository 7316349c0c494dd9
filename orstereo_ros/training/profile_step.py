"""Where a training step's time goes: `python -m orstereo_ros.training.profile_step`.

Times each stage of one step on this machine, in one process with nothing else running:
rendering a pair, SGBM inside the loader (full and low resolution), the rest of the sample
(initial estimates, warping), forward, loss, backward and optimizer step, for both training
modes; then the top operators of one step from `torch.profiler`. Prints Markdown tables.
"""

from __future__ import annotations

import argparse

from orstereo_ros.training.data import SampleConfig
from orstereo_ros.training.step_profile import report


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument('--profile', default='small')
    p.add_argument('--height', type=int, default=SampleConfig.height)
    p.add_argument('--width', type=int, default=SampleConfig.width)
    p.add_argument('--max-disparity', type=float, default=SampleConfig.max_disparity)
    p.add_argument('--batch-size', type=int, default=2)
    p.add_argument('--iters', type=int, default=4)
    p.add_argument('--repeats', type=int, default=5)
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--operators', type=int, default=15, help='rows of the operator table '
                   '(0: skip torch.profiler)')
    a = p.parse_args(argv)
    cfg = SampleConfig(height=a.height, width=a.width, max_disparity=a.max_disparity)
    report(cfg, a.profile, a.batch_size, a.iters, a.repeats, a.threads, a.operators)


if __name__ == '__main__':
    main()
