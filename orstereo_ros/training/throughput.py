"""Training throughput before and after: `python -m orstereo_ros.training.throughput`.

Runs the real training loop for a fixed wall time per arm, from the same weights, with the
arms interleaved (A B C D A B C D) so that drift in the machine's load hits all of them.
Each arm runs in a child process, since the OpenMP wait policy is fixed when torch loads:
- before: samples rendered on the fly by one loader process (SGBM inside it), NCHW
  convolutions, OpenMP's default wait policy (threads spin);
- + passive wait: OMP_WAIT_POLICY=PASSIVE (what `orstereo_ros.train` now sets);
- + channels_last: NHWC 2-D convolutions as well;
- after: samples read from a pre-rendered cache (training.cache) in the training process.
Prints, per arm, wall and CPU seconds per step (the child and its loader processes: CPU
time is what a busy machine distorts least), steps, samples and pixels per CPU-hour, and the
ratio to the first arm (Markdown). The arms live in training.throughput_arms.
"""

from __future__ import annotations

import argparse

from orstereo_ros.training.throughput_arms import child, compare


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--run-dir', default='runs/orstereo_small',  # the committed active run
                   help='the run whose weights and sample recipe are used')
    p.add_argument('--cache', default='', help='cache rendered for that recipe (required)')
    p.add_argument('--minutes', type=float, default=2.0, help='wall time per arm and round')
    p.add_argument('--rounds', type=int, default=2)
    p.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--no-channels-last', action='store_true', help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        child(a.run_dir, a.cache, a.minutes, not a.no_channels_last)
        return
    if not a.cache:
        p.error('--cache DIR is required (python -m orstereo_ros.training.cache --from-run '
                f'{a.run_dir} --out DIR --count 500)')
    compare(a.run_dir, a.cache, a.minutes, a.rounds)


if __name__ == '__main__':
    main()
